"""Tests for swarm_mjx.assign_pallas (the assignment as one Pallas kernel; Pallas interpret mode on the CPU)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_assign import _check, _distance_cost

from swarm_mjx import assign
from swarm_mjx.assign_pallas import MAX_N, assignment_cost_pallas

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
    with pytest.raises(ValueError, match=rf"n <= MAX_N = {MAX_N}"):
        assignment_cost_pallas(jnp.zeros((1, MAX_N + 1, MAX_N + 1)))
    with pytest.raises(ValueError, match=r"\[B, n, n\]"):
        assignment_cost_pallas(jnp.zeros((4, 4)))
    with pytest.raises(ValueError, match=r"\[B, n, n\]"):
        assignment_cost_pallas(jnp.zeros((2, 4, 3)))
    with pytest.raises(ValueError, match=r"v_init must have shape \(2, 4\)"):
        assignment_cost_pallas(jnp.zeros((2, 4, 4)), jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="row_gather must be one of 'mask', 'load'"):
        assignment_cost_pallas(jnp.zeros((2, 4, 4)), row_gather="gather")
    assert assignment_cost_pallas(jnp.zeros((3, 0, 0)))[0].shape == (3, 0)


@pytest.mark.parametrize(("n", "row_gather"), [(1, "mask"), (30, "mask"), (30, "load"), (MAX_N, "mask")])
def test_lowers_to_triton(n, row_gather):
    """The compiled path lowers through Pallas's Triton backend (no GPU needed to lower; compiling and running
    the Triton kernel is left to a GPU), also under vmap, whose batch is folded into the one grid axis."""
    f = jax.jit(lambda c, v: assignment_cost_pallas(c, v, interpret=False, row_gather=row_gather))
    text = f.trace(jnp.zeros((16, n, n)), jnp.zeros((16, n))).lower(lowering_platforms=("cuda",)).as_text()
    assert "__gpu$xla.gpu.triton" in text and "grid_x = 16" in text
    g = jax.jit(jax.vmap(lambda c: assignment_cost_pallas(c, None, interpret=False)))
    text = g.trace(jnp.zeros((8, 2, n, n))).lower(lowering_platforms=("cuda",)).as_text()
    assert "grid_x = 16 : i32, grid_y = 1 : i32" in text


def test_scene_solve_assignment_impls_agree():
    """The scenes' ``solve_assignment`` on formation's shape of batch (two rings, ``[2, m, m]``) and under a vmap
    over envs: 'pallas' gives 'jax''s assigned costs, cold and warm, and a carry that warm-starts either."""
    from swarm_mjx.env import EnvConfig
    from swarm_mjx.scenes.common import assignment_carry0, solve_assignment

    rng = np.random.default_rng(59)
    costs = jnp.asarray(_distance_cost(rng, 6, (3, 2)))  # [envs, rings, m, m]
    outs = {}
    for impl in ("jax", "pallas"):
        config = EnvConfig(assignment_impl=impl)
        step = jax.jit(jax.vmap(lambda c, carry, config=config: solve_assignment(c, carry, config)))
        carry = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), assignment_carry0(config, (2, 6)))
        cold, carry = step(costs, carry)
        warm, carry = step(costs + 0.01, carry)
        outs[impl] = cold, warm, jax.jit(jax.vmap(lambda c, config=config: solve_assignment(c, {}, config)[0]))(costs)
    for a, b in zip(outs["jax"], outs["pallas"], strict=True):
        np.testing.assert_allclose(np.asarray(b).sum(-1), np.asarray(a).sum(-1), rtol=1e-6)
