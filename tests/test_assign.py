"""Tests for swarm_mjx.assign (exact linear sum assignment in JAX)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from swarm_mjx.assign import assignment_cost, assignment_cost_warm, linear_sum_assignment

_lsa = jax.jit(linear_sum_assignment)


def _opt_cost(cost: np.ndarray) -> float:
    c = np.asarray(cost, np.float64)
    r, col = scipy.optimize.linear_sum_assignment(c)
    return float(c[r, col].sum())


def _check(cost: np.ndarray, perm) -> None:
    """perm is a permutation and attains scipy's optimal total cost."""
    perm = np.asarray(perm)
    n = cost.shape[0]
    assert perm.shape == (n,)
    assert perm.dtype == np.int32
    np.testing.assert_array_equal(np.sort(perm), np.arange(n))
    c = np.asarray(cost, np.float64)
    got = float(c[np.arange(n), perm].sum())
    np.testing.assert_allclose(got, _opt_cost(c), rtol=1e-5, atol=1e-5)


def _distance_cost(rng, n: int, batch=()) -> np.ndarray:
    agents = rng.uniform(-1.0, 1.0, (*batch, n, 2))
    marks = rng.uniform(-1.0, 1.0, (*batch, n, 2))
    d = np.linalg.norm(agents[..., :, None, :] - marks[..., None, :, :], axis=-1)
    return d.astype(np.float32)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 10, 30])
def test_random_matches_scipy(n):
    rng = np.random.default_rng(n)
    for _ in range(8):
        cost = rng.normal(size=(n, n)).astype(np.float32)
        _check(cost, _lsa(cost))
        cost = rng.uniform(0.0, 1e3, size=(n, n)).astype(np.float32)
        _check(cost, _lsa(cost))


@pytest.mark.parametrize("n", [2, 3, 5, 10, 30])
def test_ties_integer_costs(n):
    rng = np.random.default_rng(100 + n)
    for hi in (2, 4):
        for _ in range(6):
            cost = rng.integers(0, hi, size=(n, n)).astype(np.float32)
            _check(cost, _lsa(cost))


@pytest.mark.parametrize("n", [1, 2, 5, 30])
def test_degenerate_matrices(n):
    rng = np.random.default_rng(7)
    _check(np.zeros((n, n), np.float32), _lsa(np.zeros((n, n), np.float32)))
    equal = np.full((n, n), 3.25, np.float32)
    _check(equal, _lsa(equal))
    dup = np.tile(rng.uniform(size=(1, n)), (n, 1)).astype(np.float32)
    _check(dup, _lsa(dup))
    dup_int = np.tile(rng.integers(0, 3, size=(1, n)), (n, 1)).astype(np.float32)
    _check(dup_int, _lsa(dup_int))
    # Half the rows duplicated, columns duplicated.
    half = rng.uniform(size=(n, n)).astype(np.float32)
    half[1::2] = half[0]
    _check(half, _lsa(half))
    cols = np.tile(rng.uniform(size=(n, 1)), (1, n)).astype(np.float32)
    _check(cols, _lsa(cols))


def test_distance_matrices_n30():
    rng = np.random.default_rng(3)
    for _ in range(10):
        cost = _distance_cost(rng, 30)
        _check(cost, _lsa(cost))


def test_jit_vmap_matches_single():
    rng = np.random.default_rng(11)
    batch = _distance_cost(rng, 30, batch=(16,))
    batch[3] = rng.integers(0, 3, size=(30, 30))
    batch[4] = 1.0
    out = np.asarray(jax.jit(jax.vmap(linear_sum_assignment))(batch))
    assert out.shape == (16, 30) and out.dtype == np.int32
    for b in range(16):
        single = np.asarray(_lsa(batch[b]))
        np.testing.assert_array_equal(out[b], single)
        _check(batch[b], out[b])


def test_vmap_small_sizes():
    rng = np.random.default_rng(12)
    for n in (1, 2, 7):
        batch = rng.normal(size=(5, n, n)).astype(np.float32)
        out = jax.jit(jax.vmap(linear_sum_assignment))(batch)
        for b in range(5):
            _check(batch[b], out[b])


def test_n100():
    rng = np.random.default_rng(5)
    cost = _distance_cost(rng, 100)
    _check(cost, _lsa(cost))


def test_deterministic_across_separate_paths_and_optimal():
    """On tie-rich inputs (where a solver's pick among equal optima could drift) the jitted solve, the
    eager one (``jax.disable_jit``: the loops run in Python), a second jit of its own and a vmapped batch
    give one permutation, bit for bit, and it attains scipy's optimum."""
    rng = np.random.default_rng(9)
    ties = [rng.integers(0, hi, size=(12, 12)) for hi in (2, 3, 3, 5)]
    costs = np.stack([*ties, np.ones((12, 12)), _distance_cost(rng, 12)]).astype(np.float32)
    batched = np.asarray(jax.jit(jax.vmap(linear_sum_assignment))(costs))
    second_jit = jax.jit(lambda c: linear_sum_assignment(c))
    for cost, from_batch in zip(costs, batched, strict=True):
        perm = np.asarray(_lsa(cost))
        _check(cost, perm)
        with jax.disable_jit():
            eager = np.asarray(linear_sum_assignment(cost))
        for other in (eager, np.asarray(second_jit(jnp.asarray(cost))), from_batch):
            np.testing.assert_array_equal(other, perm)


def test_input_dtypes():
    rng = np.random.default_rng(13)
    cost_i = rng.integers(0, 10, size=(6, 6))
    _check(cost_i, _lsa(jnp.asarray(cost_i, jnp.int32)))
    _check(cost_i, linear_sum_assignment(cost_i.tolist()))


def test_nan_and_inf_terminate():
    rng = np.random.default_rng(17)
    n = 10
    for bad in (np.nan, np.inf, -np.inf):
        cost = rng.uniform(size=(n, n)).astype(np.float32)
        cost[rng.uniform(size=(n, n)) < 0.3] = bad
        perm = np.asarray(_lsa(cost))
        assert perm.shape == (n,)
        np.testing.assert_array_equal(np.sort(perm), np.arange(n))
    for fill in (np.nan, np.inf):
        perm = np.asarray(_lsa(np.full((n, n), fill, np.float32)))
        np.testing.assert_array_equal(np.sort(perm), np.arange(n))
    # Batched with a NaN member: everything terminates and stays valid.
    batch = _distance_cost(rng, 8, batch=(4,))
    batch[1, 2, :] = np.nan
    out = np.asarray(jax.jit(jax.vmap(linear_sum_assignment))(batch))
    for b in range(4):
        np.testing.assert_array_equal(np.sort(out[b]), np.arange(8))
    _check(batch[0], out[0])


def test_nan_entries_avoided_when_possible():
    # A single NaN/inf per row off the identity: the optimum avoids them.
    rng = np.random.default_rng(19)
    n = 6
    cost = rng.uniform(size=(n, n)).astype(np.float32)
    mask = np.roll(np.eye(n, dtype=bool), 1, axis=1)
    cost[mask] = np.nan
    perm = np.asarray(_lsa(cost))
    assert not mask[np.arange(n), perm].any()
    finite = np.where(mask, 1e6, cost)
    _check(finite, perm)


@pytest.mark.parametrize("shape", [(3,), (2, 3), (3, 2), (2, 3, 3), ()])
def test_bad_shapes_raise(shape):
    with pytest.raises(ValueError, match=r"\[n, n\]"):
        linear_sum_assignment(jnp.zeros(shape))
    with pytest.raises(ValueError, match=r"\[n, n\]"):
        assignment_cost(jnp.zeros(shape))


def test_bad_shape_under_vmap_raises():
    with pytest.raises(ValueError, match=r"\[n, n\]"):
        jax.vmap(linear_sum_assignment)(jnp.zeros((4, 3, 2)))


def test_empty():
    assert linear_sum_assignment(jnp.zeros((0, 0))).shape == (0,)


def test_assignment_cost_and_gradient():
    rng = np.random.default_rng(23)
    cost = jnp.asarray(_distance_cost(rng, 12))
    col, assigned = jax.jit(assignment_cost)(cost)
    _check(np.asarray(cost), col)
    np.testing.assert_allclose(np.asarray(assigned), np.asarray(cost)[np.arange(12), np.asarray(col)])
    grad = jax.jit(jax.grad(lambda c: -jnp.mean(assignment_cost(c)[1])))(cost)
    expected = -np.eye(12)[np.asarray(col)] / 12.0
    np.testing.assert_allclose(np.asarray(grad), expected, rtol=1e-6)
    # Batched use as in the reward.
    batch = jnp.asarray(_distance_cost(rng, 12, batch=(3,)))
    cols, vals = jax.vmap(assignment_cost)(batch)
    assert cols.shape == (3, 12) and vals.shape == (3, 12)
    for b in range(3):
        _check(np.asarray(batch[b]), cols[b])


@pytest.mark.parametrize("unroll", [3])
def test_unroll_gives_the_same_assignment(unroll):
    """Unrolled loop trips run the same steps, each guarded by the loop condition: identical results."""
    rng = np.random.default_rng(unroll)
    costs = np.concatenate([_distance_cost(rng, 12, (6,)), rng.integers(0, 3, (2, 12, 12)).astype(np.float32)])
    plain = jax.jit(jax.vmap(linear_sum_assignment))(costs)
    unrolled = jax.jit(jax.vmap(lambda c: linear_sum_assignment(c, unroll)))(costs)
    np.testing.assert_array_equal(np.asarray(plain), np.asarray(unrolled))
    for c, p in zip(costs, np.asarray(unrolled), strict=True):
        _check(c, p)


def test_bad_unroll_raises():
    with pytest.raises(ValueError, match="unroll"):
        linear_sum_assignment(jnp.zeros((3, 3)), 0)


def _presolve_checks(cost: np.ndarray, tol: float, v_init=None) -> int:
    """The pre-loop phase's invariant (cold, or warm from ``v_init``); returns the number of rows it left free."""
    from swarm_mjx.assign import _presolve, _sanitize

    c = np.asarray(_sanitize(jnp.asarray(cost, jnp.float32)))
    v_init = None if v_init is None else jnp.asarray(v_init)
    u, v, col4row, row4col = map(np.asarray, jax.jit(_presolve)(jnp.asarray(c), v_init))
    n = c.shape[0]
    reduced = c.astype(np.float64) - u[:, None] - v[None, :]
    scale = tol * (np.abs(c).max() + 1.0)
    assert reduced.min() >= -scale  # dual feasible
    matched = np.nonzero(col4row >= 0)[0]
    np.testing.assert_array_equal(row4col[col4row[matched]], matched)  # consistent matching
    assert (row4col >= 0).sum() == matched.size and (row4col < n).all() and (col4row < n).all()
    np.testing.assert_allclose(reduced[matched, col4row[matched]], 0.0, atol=scale)  # matched edges tight
    return n - matched.size


@pytest.mark.parametrize("n", [2, 5, 12, 30])
def test_presolve_dual_feasible_and_tight(n):
    """Column reduction + reduction transfer + augmenting row reduction keep c - u - v >= 0, matched edges tight."""
    rng = np.random.default_rng(200 + n)
    for _ in range(4):
        _presolve_checks(rng.normal(size=(n, n)), 1e-6)
        _presolve_checks(_distance_cost(rng, n), 1e-6)
        _presolve_checks(rng.integers(0, 3, size=(n, n)), 0.0)  # integer costs: exact
        _presolve_checks(rng.integers(0, 2, size=(n, 1)) + rng.integers(0, 3, size=(1, n)), 0.0)
    bad = rng.uniform(size=(n, n))
    bad[rng.uniform(size=(n, n)) < 0.3] = np.nan
    _presolve_checks(bad, 1e-6)


def test_presolve_resolves_all_equal_and_duplicate_rows():
    """Ties spread over distinct free columns: such matrices are fully matched before the loop."""
    rng = np.random.default_rng(29)
    for n in (1, 3, 30, 64):
        assert _presolve_checks(np.full((n, n), 2.5), 0.0) == 0
        assert _presolve_checks(np.tile(rng.integers(0, 4, size=(1, n)), (n, 1)), 0.0) == 0


def test_arr_eviction_chains_and_ties():
    """All rows prefer the same few columns (long claim/evict chains, many ties): still optimal."""
    rng = np.random.default_rng(31)
    n = 20
    costs = []
    for _ in range(12):
        base = rng.integers(0, 3, size=(n, n)).astype(np.float32) + 5.0
        hot = rng.choice(n, size=3, replace=False)
        base[:, hot] = rng.integers(0, 3, size=(n, 3))  # everybody's cheapest columns
        costs.append(base)
        graded = np.add.outer(rng.uniform(size=n), np.sort(rng.uniform(size=n))) + rng.uniform(0, 1e-3, (n, n))
        costs.append(graded.astype(np.float32))  # nearly rank-1: one preference order for all rows
    costs = np.stack(costs)
    out = np.asarray(jax.jit(jax.vmap(linear_sum_assignment))(costs))
    for c, p in zip(costs, out, strict=True):
        _check(c, p)


@pytest.mark.parametrize(("rounds", "flips"), [(0, 1), (1, 2), (8, 8)])
def test_presolve_rounds_and_flips_do_not_change_optimality(monkeypatch, rounds, flips):
    """The pre-loop rounds and edges flipped per trip only change the trip count, never the optimal cost."""
    import swarm_mjx.assign as assign_mod

    monkeypatch.setattr(assign_mod, "_ARR_ROUNDS", rounds)
    monkeypatch.setattr(assign_mod, "_AUG_FLIPS", flips)
    rng = np.random.default_rng(37 + rounds)
    costs = np.concatenate(
        [_distance_cost(rng, 16, (6,)), rng.integers(0, 3, (4, 16, 16)).astype(np.float32), np.ones((1, 16, 16))]
    ).astype(np.float32)
    out = np.asarray(jax.jit(jax.vmap(lambda c: linear_sum_assignment(c)))(costs))
    for c, p in zip(costs, out, strict=True):
        _check(c, p)


@pytest.mark.parametrize("n", [2, 12, 30])
def test_warm_presolve_dual_feasible_and_tight(n):
    """From any finite column potentials (a previous solve's, or arbitrary) the warm start keeps the invariant."""
    rng = np.random.default_rng(300 + n)
    for _ in range(4):
        cost = _distance_cost(rng, n)
        v_prev = np.asarray(assignment_cost_warm(cost, jnp.full(n, jnp.nan))[2])
        moved = cost + rng.normal(0, 0.05, cost.shape).astype(np.float32)
        _presolve_checks(moved, 1e-6, v_prev)
        _presolve_checks(moved, 1e-6, rng.normal(0, 10, n).astype(np.float32))


def test_warm_start_matches_scipy_along_a_trajectory():
    """Warm starts along moving points (and from stale duals) give scipy's optimum and a permutation."""
    rng = np.random.default_rng(31)
    batch, n = 16, 30
    agents = rng.uniform(-1, 1, (batch, n, 2))
    marks = rng.uniform(-1, 1, (batch, n, 2))
    solve = jax.jit(jax.vmap(assignment_cost_warm))
    duals = jnp.full((batch, n), jnp.nan)
    for t in range(12):
        agents = agents + rng.normal(0, 0.1, agents.shape) if t != 6 else rng.uniform(-1, 1, agents.shape)
        cost = np.linalg.norm(agents[:, :, None] - marks[:, None], axis=-1).astype(np.float32)
        perm, assigned, duals = solve(jnp.asarray(cost), duals)
        assert np.all(np.isfinite(np.asarray(duals)))
        for b in range(batch):
            _check(cost[b], perm[b])
            np.testing.assert_allclose(float(np.asarray(assigned[b]).sum()), _opt_cost(cost[b]), rtol=1e-5)


def test_warm_start_nan_duals_is_the_cold_solve():
    rng = np.random.default_rng(32)
    cost = _distance_cost(rng, 20, (8,))
    cold = jax.vmap(assignment_cost)(cost)
    duals = jnp.full((8, 20), jnp.nan).at[:, 3].set(1.0)  # any non-finite entry: cold
    warm = jax.vmap(assignment_cost_warm)(cost, duals)
    np.testing.assert_array_equal(np.asarray(warm[0]), np.asarray(cold[0]))
    np.testing.assert_array_equal(np.asarray(warm[1]), np.asarray(cold[1]))


def test_warm_start_bad_duals_shape_raises():
    with pytest.raises(ValueError, match=r"duals must have shape \(4,\)"):
        assignment_cost_warm(jnp.zeros((4, 4)), jnp.zeros(3))
