"""Tests for swarm_mjx.assign_pallas (the assignment as one Pallas kernel; Pallas interpret mode on the CPU)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_assign import _check, _distance_cost

from swarm_mjx import assign
from swarm_mjx.assign_pallas import MAX_N, MAX_N_SEARCH, assignment_cost_pallas, padded_size

_solve = jax.jit(assignment_cost_pallas, static_argnames=("interpret", "row_gather"))


def _families(rng, n: int) -> np.ndarray:
    """[14, n, n]: random, Euclidean, tie-rich integer and degenerate matrices, and two where every row
    prefers the same few columns (long claim/evict chains in the row reduction rounds)."""
    half = rng.uniform(size=(n, n))
    half[1::2] = half[0]
    hot = rng.integers(0, 3, size=(n, n)) + 5.0
    hot[:, : min(n, 3)] = rng.integers(0, 3, size=(n, min(n, 3)))
    graded = np.add.outer(rng.uniform(size=n), np.sort(rng.uniform(size=n))) + rng.uniform(0, 1e-3, (n, n))
    mats = [
        rng.uniform(size=(n, n)),
        rng.normal(size=(n, n)),
        rng.uniform(0.0, 1e3, size=(n, n)),
        _distance_cost(rng, n),
        rng.integers(0, 2, size=(n, n)),
        rng.integers(0, 4, size=(n, n)),
        np.zeros((n, n)),
        np.full((n, n), 3.25),
        np.tile(rng.uniform(size=(1, n)), (n, 1)),  # duplicate rows
        np.tile(rng.integers(0, 3, size=(1, n)), (n, 1)),
        np.tile(rng.uniform(size=(n, 1)), (1, n)),  # duplicate columns
        half,
        hot,
        graded,
    ]
    return np.stack(mats).astype(np.float32)


def _check_batch(costs: np.ndarray, out) -> None:
    col, assigned, duals = map(np.asarray, out)
    assert col.shape == assigned.shape == duals.shape == costs.shape[:2]
    assert np.all(np.isfinite(duals))
    for c, p, a in zip(costs, col, assigned, strict=True):
        _check(c, p)
        np.testing.assert_array_equal(a, c[np.arange(c.shape[0]), p])


@pytest.mark.parametrize("n", [1, 2, 5, 30])
def test_matches_scipy_cold_and_warm(n):
    """Cold, warm from the previous solve's duals (of a perturbed matrix), from arbitrary finite duals, and a
    batch mixing warm members with NaN-dual (cold) ones: scipy's optimum every time."""
    rng = np.random.default_rng(400 + n)
    costs = _families(rng, n)
    cold = _solve(costs)
    _check_batch(costs, cold)
    moved = (costs + rng.normal(0, 0.05, costs.shape)).astype(np.float32)
    _check_batch(moved, _solve(moved, cold[2]))
    arbitrary = rng.normal(0, 10, costs.shape[:2]).astype(np.float32)
    _check_batch(moved, _solve(moved, arbitrary))
    mixed = np.where(np.arange(len(costs))[:, None] % 3 == 0, np.nan, arbitrary).astype(np.float32)
    _check_batch(moved, _solve(moved, mixed))


def test_nan_duals_are_the_cold_solve_and_duals_are_interchangeable():
    rng = np.random.default_rng(41)
    costs = _distance_cost(rng, 12, (6,))
    cold = _solve(costs)
    nan = _solve(costs, jnp.full((6, 12), jnp.nan).at[:, 0].set(1.0))  # any non-finite entry: cold
    for a, b in zip(cold, nan, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    moved = (costs + rng.normal(0, 0.05, costs.shape)).astype(np.float32)
    jax_duals = jax.vmap(assign.assignment_cost_warm)(costs, jnp.full((6, 12), jnp.nan))[2]
    _check_batch(moved, _solve(moved, jax_duals))  # the JAX version's duals warm-start the kernel
    from_kernel = jax.vmap(assign.assignment_cost_warm)(moved, cold[2])  # and the other way round
    for c, p in zip(moved, np.asarray(from_kernel[0]), strict=True):
        _check(c, p)


def test_row_gathers_agree_and_batch_members_are_independent():
    """Both ways of reading a matrix row give the same solve; a member's result does not depend on its batch."""
    rng = np.random.default_rng(43)
    costs = np.concatenate([_families(rng, 9), _distance_cost(rng, 9, (4,))])
    duals = rng.normal(0, 1, costs.shape[:2]).astype(np.float32)
    masked = _solve(costs, duals)
    loaded = _solve(costs, duals, row_gather="load")
    single = _solve(costs[5:6], duals[5:6])
    for a, b, s in zip(masked, loaded, single, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a)[5:6], np.asarray(s))


def test_nan_and_inf_terminate_and_are_avoided():
    rng = np.random.default_rng(47)
    n = 10
    costs = rng.uniform(size=(5, n, n)).astype(np.float32)
    for b, bad in enumerate((np.nan, np.inf, -np.inf)):
        costs[b][rng.uniform(size=(n, n)) < 0.3] = bad
    costs[3] = np.nan
    mask = np.roll(np.eye(n, dtype=bool), 1, axis=1)
    costs[4][mask] = np.nan  # one NaN per row off the identity: avoidable
    col = np.asarray(_solve(costs)[0])
    for p in col:
        np.testing.assert_array_equal(np.sort(p), np.arange(n))
    assert not mask[np.arange(n), col[4]].any()
    _check(np.where(mask, 1e6, costs[4]), col[4])


def test_gradient_is_the_assignment():
    rng = np.random.default_rng(53)
    costs = jnp.asarray(_distance_cost(rng, 7, (3,)))
    col = np.asarray(_solve(costs)[0])
    grad = jax.grad(lambda c: assignment_cost_pallas(c)[1].sum())(costs)
    np.testing.assert_array_equal(np.asarray(grad), np.eye(7)[col])


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match=rf"n <= MAX_N_SEARCH = {MAX_N_SEARCH}"):
        assignment_cost_pallas(jnp.zeros((1, MAX_N_SEARCH + 1, MAX_N_SEARCH + 1)))
    with pytest.raises(ValueError, match=r"\[B, n, n\]"):
        assignment_cost_pallas(jnp.zeros((4, 4)))
    with pytest.raises(ValueError, match=r"\[B, n, n\]"):
        assignment_cost_pallas(jnp.zeros((2, 4, 3)))
    with pytest.raises(ValueError, match=r"v_init must have shape \(2, 4\)"):
        assignment_cost_pallas(jnp.zeros((2, 4, 4)), jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="row_gather must be one of 'mask', 'load'"):
        assignment_cost_pallas(jnp.zeros((2, 4, 4)), row_gather="gather")
    assert assignment_cost_pallas(jnp.zeros((3, 0, 0)))[0].shape == (3, 0)


@pytest.mark.parametrize(("n", "row_gather"), [(1, "mask"), (30, "mask"), (30, "load"), (MAX_N, "mask"), (300, "load")])
def test_lowers_to_triton(n, row_gather):
    """The compiled path lowers through Pallas's Triton backend (no GPU needed to lower; compiling and running
    the Triton kernel is left to a GPU), also under vmap, whose batch is folded into the one grid axis."""
    f = jax.jit(lambda c, v: assignment_cost_pallas(c, v, interpret=False, row_gather=row_gather))
    text = f.trace(jnp.zeros((16, n, n)), jnp.zeros((16, n))).lower(lowering_platforms=("cuda",)).as_text()
    assert "__gpu$xla.gpu.triton" in text and "grid_x = 16" in text
    g = jax.jit(jax.vmap(lambda c: assignment_cost_pallas(c, None, interpret=False)))
    text = g.trace(jnp.zeros((8, 2, n, n))).lower(lowering_platforms=("cuda",)).as_text()
    assert "grid_x = 16 : i32, grid_y = 1 : i32" in text


@pytest.mark.parametrize("m", [6, 65])
def test_scene_solve_assignment_impls_agree(m):
    """The scenes' ``solve_assignment`` on formation's shape of batch (two rings, ``[2, m, m]``) and under a vmap
    over envs: 'pallas' gives 'jax''s assigned costs, cold and warm, and a carry that warm-starts either (m = 65:
    the search kernel)."""
    from swarm_mjx.env import EnvConfig
    from swarm_mjx.scenes.common import assignment_carry0, solve_assignment

    rng = np.random.default_rng(59)
    costs = jnp.asarray(_distance_cost(rng, m, (3, 2)))  # [envs, rings, m, m]
    outs = {}
    for impl in ("jax", "pallas"):
        config = EnvConfig(assignment_impl=impl)
        step = jax.jit(jax.vmap(lambda c, carry, config=config: solve_assignment(c, carry, config)))
        carry = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), assignment_carry0(config, (2, m)))
        cold, carry = step(costs, carry)
        warm, carry = step(costs + 0.01, carry)
        outs[impl] = cold, warm, jax.jit(jax.vmap(lambda c, config=config: solve_assignment(c, {}, config)[0]))(costs)
    for a, b in zip(outs["jax"], outs["pallas"], strict=True):
        np.testing.assert_allclose(np.asarray(b).sum(-1), np.asarray(a).sum(-1), rtol=1e-6)


# The search kernel (MAX_N < n <= MAX_N_SEARCH: presolve in XLA, the shortest-augmenting-path phase in the kernel).


def _search_families(rng, n: int) -> np.ndarray:
    """[6, n, n]: random, tie-rich integer, all-equal, constant-row, duplicate-row and Euclidean matrices."""
    mats = [
        rng.uniform(size=(n, n)),
        rng.integers(0, 4, size=(n, n)),
        np.full((n, n), 3.25),
        np.tile(rng.uniform(size=(n, 1)), (1, n)),  # every row constant
        np.tile(rng.integers(0, 3, size=(1, n)), (n, 1)),  # duplicate rows, ties
        _distance_cost(rng, n),
    ]
    return np.stack(mats).astype(np.float32)


@pytest.mark.parametrize("n", [65, 100])
def test_search_kernel_matches_scipy_cold(n):
    assert MAX_N < n <= MAX_N_SEARCH
    costs = _search_families(np.random.default_rng(600 + n), n)
    for batch in (costs[:3], costs[3:]):
        _check_batch(batch, _solve(batch))


def test_search_kernel_at_coverage_300():
    """At the scaling suite's n = 300 (padded to 512): Euclidean costs as the env's, cold, then warm from its own
    duals after the agents moved a little; scipy's optimum both times."""
    rng = np.random.default_rng(300)
    costs = _distance_cost(rng, 300, (2,))
    cold = _solve(costs)
    _check_batch(costs, cold)
    moved = (costs + rng.normal(0, 0.01, costs.shape)).astype(np.float32)
    _check_batch(moved, _solve(moved, cold[2]))


def test_search_kernel_warm_starts():
    """Warm from the JAX version's duals and from its own, cold where a member's duals hold a NaN: the same
    optimum, and its duals warm-start the JAX version; a member's result does not depend on its batch."""
    rng = np.random.default_rng(61)
    n = 70
    costs = _distance_cost(rng, n, (3,))
    moved = (costs + rng.normal(0, 0.05, costs.shape)).astype(np.float32)
    cold = _solve(costs)
    _check_batch(costs, cold)
    jax_duals = jax.vmap(assign.assignment_cost_warm)(costs, jnp.full((3, n), jnp.nan))[2]
    _check_batch(moved, _solve(moved, jax_duals))
    own = _solve(moved, cold[2])
    _check_batch(moved, own)
    _check_batch(moved, _solve(moved, rng.normal(0, 10, (3, n)).astype(np.float32)))  # nearly every row searched
    mixed = np.asarray(cold[2]).copy()
    mixed[1, 5] = np.nan
    out = _solve(moved, mixed)
    _check_batch(moved, out)
    cold_moved = _solve(moved[1:2])
    for a, b, w in zip(out, cold_moved, own, strict=True):
        np.testing.assert_array_equal(np.asarray(a)[1:2], np.asarray(b))  # the NaN member: the cold solve
        np.testing.assert_array_equal(np.asarray(a)[::2], np.asarray(w)[::2])  # the others: as before
    from_kernel = jax.vmap(assign.assignment_cost_warm)(moved, cold[2])
    for c, p in zip(moved, np.asarray(from_kernel[0]), strict=True):
        _check(c, p)


def test_search_kernel_nan_and_inf_as_the_jax_version():
    """NaN / +inf / -inf entries: the optimum of the sanitised matrix (``assign._sanitize``), as the JAX version;
    an avoidable NaN per row is avoided."""
    rng = np.random.default_rng(67)
    n = 70
    costs = rng.uniform(size=(3, n, n)).astype(np.float32)
    for b, bad in enumerate((np.nan, np.inf, -np.inf)):
        costs[b][rng.uniform(size=(n, n)) < 0.3] = bad
    mask = np.roll(np.eye(n, dtype=bool), 1, axis=1)
    costs[0][~mask & ~np.isfinite(costs[0])] = 0.5
    costs[0][mask] = np.nan  # one NaN per row off the identity: avoidable
    col = np.asarray(_solve(costs)[0])
    jax_col = np.asarray(jax.vmap(lambda c: assign.assignment_cost(c)[0])(costs))
    assert not mask[np.arange(n), col[0]].any()
    for c, p, q in zip(costs, col, jax_col, strict=True):
        s = np.asarray(assign._sanitize(jnp.asarray(c)))
        _check(s, p)
        np.testing.assert_allclose(s[np.arange(n), p].sum(), s[np.arange(n), q].sum(), rtol=1e-5)


def test_search_kernel_loads_rows_only():
    """The search kernel's body holds no value bigger than one row: the ``N x N`` block is never loaded whole."""

    def eqns(jaxpr):
        for eqn in jaxpr.eqns:
            yield eqn
            for p in eqn.params.values():
                for q in p if isinstance(p, (tuple, list)) else (p,):
                    q = getattr(q, "jaxpr", q)
                    if hasattr(q, "eqns"):
                        yield from eqns(q)

    n = 300
    size = padded_size(n)
    jaxpr = jax.make_jaxpr(lambda c: assignment_cost_pallas(c, interpret=False))(jnp.zeros((2, n, n))).jaxpr
    (call,) = [e for e in eqns(jaxpr) if e.primitive.name == "pallas_call"]
    shapes = {tuple(v.aval.shape) for e in eqns(call.params["jaxpr"]) for v in e.outvars if hasattr(v.aval, "shape")}
    assert (1, size) in shapes  # the row loads
    assert max(int(np.prod(sh)) for sh in shapes) == size
