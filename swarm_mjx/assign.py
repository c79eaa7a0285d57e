"""Exact linear sum (optimal one-to-one) assignment in pure JAX.

Algorithm
---------
Successive shortest augmenting paths with dual potentials ``u`` (rows) and
``v`` (columns), i.e. the Hungarian / Jonker-Volgenant method in the
formulation of Crouse (2016) that :func:`scipy.optimize.linear_sum_assignment`
also uses.  It is exact: for finite costs the result is an optimal assignment
up to float32 rounding (no epsilon-scaling or auction approximation).

1. *Column reduction* (JV initialisation): ``v[j] = min_i cost[i, j]``,
   ``u = 0``; every column is tentatively given to its first argmin row unless
   that row is already taken.  This is a tight, dual-feasible partial matching.
2. *Reduction transfer* (JV): each matched row raises ``u[i]`` to its smallest
   reduced cost off its column and lowers that column's ``v`` by as much (all
   rows at once, against the old ``v``).
3. *Augmenting row reduction* (LAPJV, Jonker & Volgenant 1987), run as
   ``_ARR_ROUNDS`` = 4 *parallel* rounds: every free row finds its smallest and
   second-smallest reduced cost ``u1 <= u2`` (columns ``j1``, ``j2``) and claims
   ``j1``, lowering ``v[j1]`` by ``u2 - u1``; on a tie it claims a free
   minimiser (the first at or after its own index, cyclically) if there is one,
   else ``j2``.  Each claimed column goes to its lowest-index claimant, whose
   previous owner becomes free.  ``v`` only decreases and each new row's ``u``
   is its minimum over the pre-round ``v``, so all reduced costs stay ``>= 0``
   and matched edges tight (the invariant step 4 needs; see ``_presolve``).
4. For each still-unassigned row a Dijkstra-like search over reduced costs
   ``cost[i, j] - u[i] - v[j]`` grows an alternating tree one column per step
   until it reaches a free column (the *sink*); ties prefer free columns, then
   the lowest index.  The potentials are then updated and the matching is
   flipped along the path, ``_AUG_FLIPS`` = 4 edges per step, the first ones
   in the step that reached the sink.

Steps 1-3 are O(n^2) vectorised work outside the loop (2 + ``_ARR_ROUNDS``
passes over the matrix).  Step 4 is a *single* ``lax.while_loop`` whose body
performs one search step and/or up to ``_AUG_FLIPS`` augmentation flips, O(n)
vectorised work (no scatters, one row gather).  Under ``jax.vmap`` every
batch member advances through its own state machine, so the loop runs for the
*maximum over the batch of the total step count*, instead of the sum over rows
of per-row maxima (as a ``fori_loop`` over rows with a nested ``while_loop``
would).  On a GPU each loop trip costs a fixed latency, so the trip count is
the cost.  (LAPJV's *sequential* row reduction, one attempt per loop trip,
was tried as an in-loop phase and saved about as many search trips as it
spent: ARR pays off here only when all free rows are reduced at once.)

Complexity: at most ``2 n`` steps per unassigned row, hence O(n^2) loop steps
of O(n) work = O(n^3) time worst case, O(n^2) memory (the cost matrix itself;
the loop state is O(n)).  Typical instances need far fewer steps.  Euclidean
distance matrices (uniform points in [-1, 1]^2), loop trips mean / max over a
batch of 512 (128 for n = 300), before -> after steps 2-3 and multi-edge
flips: n = 30: 141 / 266 -> 73 / 184; n = 100: 982 / 1853 -> 662 / 1401;
n = 300: 5464 / 8973 -> 4234 / 7257 (the loop cap is ``2 n^2 + n``).
All-equal and duplicate-row matrices need no loop trips at all.

Warm start
----------
:func:`assignment_cost_warm` replaces steps 1-2 by given column potentials ``v`` (those a previous solve
of a similar matrix ended with) and ``u = min_j (c - v)``, which is dual feasible for any finite ``v``,
then runs step 3 and the loop as above: the same optimum, fewer loop trips where the matching changed
little (coverage-30 along MJX rollouts: 66.7 -> 21.7 trips per solve; ``bench/assign_trips.py``).

The same method as one Pallas kernel (one program per matrix, the loops inside it; n <= 64 on chip, n <= 512
with the search kernel): ``swarm_mjx.assign_pallas``, which reuses ``_arr_round`` with a gather-free ``take``.

Shapes / dtypes
---------------
``cost`` is ``[n, n]`` (any real dtype; the search runs in float32).  The
result ``col_for_row`` is ``int32[n]``, a permutation of ``0..n-1``.  Batch
with ``jax.vmap(linear_sum_assignment)``.

Ties
----
Any optimal assignment may be returned; the choice is deterministic (depends
only on the input values).  All-equal matrices, duplicate rows and
integer-valued costs are handled (tests compare the total cost to scipy).

NaN / inf
---------
Before the search, NaN and ``+inf`` entries are replaced by a large finite
penalty ``M = 2 n (max|finite cost| + 1)`` and ``-inf`` by ``-M``.  Hence
NaN/+inf entries behave as "forbidden" edges: the result uses as few of them
as possible (none if some permutation avoids them all) and ``-inf`` entries
are strongly preferred.  The assignment is optimal for the sanitised matrix,
but with such a large ``M`` the finite part is only resolved to roughly
float32 ulp(M) (affects only matrices that contain non-finite entries).  Termination and the permutation property
do not depend on the values at all: steps 1-3 are a fixed number of vectorised
rounds, each search step adds a new column to the tree and each augmentation
flip walks back towards the root, and the loop is
additionally capped at ``2 n^2 + n`` steps, followed by a cheap repair pass
that fills any still-unassigned row with an unused column (never triggered in
practice).  So a NaN can never hang a GPU kernel or yield an invalid index.
``assignment_cost`` gathers from the *original* cost, so ``assigned`` contains
the NaN/inf values themselves (the environment masks such states).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["assignment_cost", "assignment_cost_warm", "linear_sum_assignment"]

_INF = float("inf")


def _check_shape(cost: jax.Array) -> None:
    shape = tuple(np.shape(cost))
    if len(shape) != 2 or shape[0] != shape[1]:
        raise ValueError(
            "linear_sum_assignment expects a square cost matrix of shape [n, n] "
            f"(use jax.vmap for batches); got shape {shape}"
        )


def _sanitize(c: jax.Array) -> jax.Array:
    """Replace NaN/+inf by +M and -inf by -M (finite; see module docstring)."""
    n = c.shape[0]
    finite = jnp.isfinite(c)
    amax = jnp.max(jnp.where(finite, jnp.abs(c), 0.0))
    big = 2.0 * n * (amax + 1.0)
    return jnp.where(finite, c, jnp.where(c < 0, -big, big))


_ARR_ROUNDS = 4  # parallel augmenting-row-reduction rounds before the loop (O(n^2) each, no loop trips)
_AUG_FLIPS = 4  # path edges flipped per loop trip (the first ones in the trip that finds the sink)


def _take(x: jax.Array, ix: jax.Array) -> jax.Array:
    """``x[ix]`` for an index vector ``ix`` (``_arr_round``'s gathers; ``assign_pallas`` passes a gather-free one)."""
    return x[ix]


def _arr_round(
    c: jax.Array,
    u: jax.Array,
    v: jax.Array,
    col4row: jax.Array,
    row4col: jax.Array,
    take=_take,
    rows: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """One augmenting row reduction (LAPJV) round for all free rows at once.

    Every free row ``i`` finds the smallest and second-smallest ``c[i, j] - v[j]``
    (``u1`` at ``j1``, ``u2`` at ``j2``, lowest indices first) and claims ``j1``, lowering
    ``v[j1]`` by ``u2 - u1`` so that ``u[i] = u2``.  On a tie (``u1 == u2``, no lowering)
    it claims the lowest-index free minimiser if there is one, else ``j2`` if ``j1``
    is taken (as LAPJV).  Each claimed column goes to its lowest-index claimant, whose
    ``u`` becomes its row minimum; the column's previous row (if any) becomes free.
    Invariant (given it on entry): all reduced costs ``c - u - v >= 0`` and matched
    edges are tight, since ``v`` only decreases, each changed ``v[j]`` belongs to a newly
    matched edge, and a new row's ``u`` is its minimum over the pre-round ``v``.
    O(n^2) vectorised work, no loop. ``take(x, ix)``: ``x[ix]``; ``rows``: the rows that take part (default
    all; padding rows are left out, padding columns hold ``+inf``).
    """
    n = c.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    free_row = (col4row < 0) if rows is None else (col4row < 0) & rows
    free_col = row4col < 0
    r = c - v[None, :]
    u1 = jnp.min(r, axis=1)
    tie1 = r == u1[:, None]
    j1 = jnp.min(jnp.where(tie1, idx, n + idx), axis=1) % n
    not_j1 = idx[None, :] != j1[:, None]
    u2 = jnp.min(jnp.where(not_j1, r, _INF), axis=1)
    j2 = jnp.min(jnp.where(not_j1 & (r == u2[:, None]), idx, n + idx), axis=1) % n
    free_tie = tie1 & free_col[None, :]
    # Free minimiser first at or after index i (cyclically), so tied rows spread over distinct columns.
    rot = (idx[None, :] - idx[:, None]) % n
    jf = (idx + jnp.min(jnp.where(free_tie, rot, n + rot), axis=1)) % n
    vj1 = take(v, j1)
    vj1_new = vj1 - (u2 - u1)
    lowers = (vj1_new < vj1) & jnp.isfinite(vj1_new)  # n == 1: u2 = inf, never lowers
    tie = (u2 == u1) & ~lowers
    any_free_tie = jnp.max(free_tie.astype(jnp.int32), axis=1) > 0
    jc = jnp.where(tie, jnp.where(any_free_tie, jf, jnp.where(take(free_col, j1), j1, j2)), j1)
    claim = free_row[:, None] & (jc[:, None] == idx[None, :])  # [row, col]
    winner = jnp.min(jnp.where(claim, idx[:, None], n), axis=0).astype(jnp.int32)  # [col]; n: none
    won = free_row & (take(winner, jc) == idx)
    has_w = winner < n
    w = jnp.minimum(winner, n - 1)
    v_new = jnp.where(has_w & take(lowers, w) & (take(j1, w) == idx), take(vj1_new, w), v)
    lost = (col4row >= 0) & take(has_w, jnp.maximum(col4row, 0))  # evicted: its column was claimed
    col4row_new = jnp.where(won, jc, jnp.where(lost, -1, col4row)).astype(jnp.int32)
    row4col_new = jnp.where(has_w, winner, row4col).astype(jnp.int32)
    u_new = jnp.where(won, jnp.where(lowers, u2, u1), u)
    return u_new, v_new, col4row_new, row4col_new


def _presolve(c: jax.Array, v_init: jax.Array | None = None) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Initial duals and partial matching ``(u, v, col4row, row4col)`` before the loop.

    Column reduction and reduction transfer (``_cold_start``), or ``_warm_start`` from ``v_init``
    where that is given and all finite, then ``_ARR_ROUNDS`` augmenting row reduction rounds (see
    the module docstring).  The result is dual feasible (``c - u[:, None] - v[None, :] >= 0``) with
    every matched edge tight, which is all the shortest-augmenting-path phase needs.
    ``col4row[i] = -1`` / ``row4col[j] = -1`` mark free rows / columns.
    """
    start = _cold_start(c)
    if v_init is not None:
        warm = jnp.all(jnp.isfinite(v_init))
        start = jax.tree_util.tree_map(partial(jnp.where, warm), _warm_start(c, jnp.where(warm, v_init, 0.0)), start)
    u, v, col4row, row4col = start
    for _ in range(_ARR_ROUNDS):
        u, v, col4row, row4col = _arr_round(c, u, v, col4row, row4col)
    return u, v, col4row, row4col


def _cold_start(c: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """JV's column reduction and reduction transfer: ``(u, v, col4row, row4col)``."""
    n = c.shape[0]
    i32 = jnp.int32
    idx = jnp.arange(n, dtype=i32)
    # Column reduction: every column goes to its first argmin row unless that row is taken.
    v = jnp.min(c, axis=0)
    argmin_row = jnp.argmin(c, axis=0).astype(i32)  # [n] per column
    chose = argmin_row[None, :] == idx[:, None]  # [row, col]
    has = jnp.any(chose, axis=1)
    first_col = jnp.argmax(chose, axis=1).astype(i32)
    col4row = jnp.where(has, first_col, -1).astype(i32)
    row4col = jnp.where(first_col[argmin_row] == idx, argmin_row, -1).astype(i32)
    # Reduction transfer: a matched row i (column j) raises u[i] to its smallest reduced cost off
    # j and lowers v[j] by as much.  All rows at once against the old v (still feasible: v only
    # decreases and each row's minimum was taken over the old, larger c - v).
    own = idx[None, :] == col4row[:, None]
    mu = jnp.min(jnp.where(own, _INF, c - v[None, :]), axis=1)
    u = jnp.where((col4row >= 0) & (mu < _INF), mu, 0.0).astype(jnp.float32)
    v = v - jnp.where(row4col >= 0, u[jnp.maximum(row4col, 0)], 0.0)
    return u, v, col4row, row4col


def _warm_start(c: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The start from given column potentials ``v`` (a previous solve's) instead of column reduction.

    Any finite ``v`` is a valid start: with ``u[i] = min_j (c[i, j] - v[j])`` every reduced cost is
    ``>= 0`` and, with no row matched yet, there is no tight-edge condition to meet. ``v`` is shifted
    to ``min(v) = 0`` first (the optimum is unchanged by a constant shift; repeated warm starts would
    otherwise drift). In the augmenting row reduction rounds that follow, where the optimal matching
    has barely changed since ``v`` was computed, most rows claim their old column in the first round.
    """
    n = c.shape[0]
    v = (v - jnp.min(v)).astype(jnp.float32)
    col4row = row4col = jnp.full((n,), -1, jnp.int32)
    return jnp.min(c - v[None, :], axis=1), v, col4row, row4col


def _solve(c: jax.Array, unroll: int = 1, v_init: jax.Array | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Core solver on a finite float32 [n, n] matrix; returns ``col4row`` int32 [n], the final ``v`` [n] and
    the number of solver steps the loop took (int32; ``bench/assign_trips.py`` counts them).

    ``v_init``: column potentials to start from (``_warm_start``); ignored (a cold start) unless all finite.
    """
    n = c.shape[0]
    i32 = jnp.int32
    f32 = jnp.float32
    idx = jnp.arange(n, dtype=i32)  # used for both rows and columns

    u0, v0, col4row0, row4col0 = _presolve(c, v_init)
    free0 = col4row0 < 0
    cur0 = jnp.where(jnp.any(free0), jnp.argmax(free0), n).astype(i32)

    state0 = dict(
        u=u0,
        v=v0,
        col4row=col4row0,
        row4col=row4col0,
        path=jnp.full((n,), cur0, i32),  # predecessor row of each column
        spc=jnp.full((n,), _INF, f32),  # shortest path cost to each column
        row_dist=jnp.zeros((n,), f32),  # path cost at which a row was scanned
        sr=jnp.zeros((n,), bool),  # scanned rows
        sc=jnp.zeros((n,), bool),  # columns in the tree
        cur=cur0,  # row being augmented; n == finished
        i=cur0,  # row to scan next
        min_val=jnp.zeros((), f32),
        aug=jnp.zeros((), bool),  # phase: False = search, True = augment
        j=jnp.zeros((), i32),  # augment: current column on the path
        it=jnp.zeros((), i32),
    )
    cap = 2 * n * n + n

    def cond(s):
        return (s["cur"] < n) & (s["it"] < cap)

    def search_step(s):
        i = s["i"]
        at_i = idx == i
        sr_s = s["sr"] | at_i
        row_dist_s = jnp.where(at_i, s["min_val"], s["row_dist"])
        r = s["min_val"] + (c[i] - s["u"][i]) - s["v"]
        remaining = ~s["sc"]
        better = remaining & (r < s["spc"])
        spc_s = jnp.where(better, r, s["spc"])
        path_s = jnp.where(better, i, s["path"])
        key = jnp.where(remaining, spc_s, _INF)
        lowest = jnp.min(key)
        cand = remaining & (key == lowest)
        free_cand = cand & (s["row4col"] < 0)
        # Lowest-index free column among the minimisers, else lowest-index
        # minimiser, else (only if `lowest` were NaN, which _sanitize rules
        # out unless potentials overflow) any remaining column, so every step
        # makes progress.  One integer min-reduction instead of argmaxes.
        prio = jnp.where(
            free_cand,
            idx,
            jnp.where(cand, n + idx, jnp.where(remaining, 2 * n + idx, 3 * n + idx)),
        )
        j_s = (jnp.min(prio) % n).astype(i32)
        new_min = spc_s[j_s]
        sc_s = s["sc"] | (idx == j_s)
        owner = s["row4col"][j_s]
        found = owner < 0
        # Dual update once the sink is reached (keeps reduced costs >= 0 and
        # the tree edges tight).
        u_f = s["u"] + jnp.where(sr_s, new_min - row_dist_s, 0.0)
        v_f = s["v"] - jnp.where(sc_s, new_min - spc_s, 0.0)
        return dict(
            s,
            u=jnp.where(found, u_f, s["u"]),
            v=jnp.where(found, v_f, s["v"]),
            path=path_s,
            spc=spc_s,
            row_dist=row_dist_s,
            sr=sr_s,
            sc=sc_s,
            i=jnp.where(found, i, owner).astype(i32),
            min_val=new_min,
            aug=found,
            j=j_s,
        )

    def body(s):
        # One search step unless a path is being flipped, then up to _AUG_FLIPS
        # flips of path edges (column j gets its predecessor row; guarded, so
        # no-ops unless augmenting), so a short path is flipped in the very
        # trip that reaches the sink.
        out = jax.tree_util.tree_map(partial(jnp.where, s["aug"]), s, search_step(s))
        col4row, row4col, j, aug = out["col4row"], out["row4col"], out["j"], out["aug"]
        for _ in range(_AUG_FLIPS):
            ia = out["path"][j]
            row4col = jnp.where(aug & (idx == j), ia, row4col)
            next_j = col4row[ia]
            col4row = jnp.where(aug & (idx == ia), j, col4row)
            j = jnp.where(aug, next_j, j)
            aug = aug & (ia != out["cur"])
        # After the root row: set up the search for the next free row.
        row_done = out["aug"] & ~aug
        nxt = jnp.min(jnp.where(col4row < 0, idx, n)).astype(i32)  # n: all assigned
        out = dict(
            out,
            col4row=col4row,
            row4col=row4col,
            j=j,
            aug=aug,
            cur=jnp.where(row_done, nxt, out["cur"]).astype(i32),
            i=jnp.where(row_done, nxt, out["i"]).astype(i32),
            path=jnp.where(row_done, nxt, out["path"]).astype(i32),
            spc=jnp.where(row_done, _INF, out["spc"]),
            sr=out["sr"] & ~row_done,
            sc=out["sc"] & ~row_done,
            min_val=jnp.where(row_done, 0.0, out["min_val"]).astype(f32),
            it=s["it"] + 1,
        )
        return out

    def trip(s):
        # ``unroll`` steps per loop trip (one loop-condition check, a host read on a GPU); the loop's own
        # condition admitted the first, each further one is guarded by it.
        s = body(s)
        for _ in range(unroll - 1):
            s = jax.tree_util.tree_map(partial(jnp.where, cond(s)), body(s), s)
        return s

    final = jax.lax.while_loop(cond, trip, state0)
    return _repair(final["col4row"]), final["v"], final["it"]


def _repair(col4row: jax.Array) -> jax.Array:
    """Turn a (possibly partial / non-injective) row->col map into a permutation.

    Identity on valid permutations.  Rows without a (first-owner) column get the
    unused columns in increasing order.  Only matters if the iteration cap hit.
    """
    n = col4row.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    valid = (col4row >= 0) & (col4row < n)
    safe = jnp.where(valid, col4row, n)  # n -> dropped
    owner = jnp.full((n,), n, jnp.int32).at[safe].min(idx, mode="drop")
    keep = valid & (owner[jnp.clip(safe, 0, n - 1)] == idx)
    taken = owner < n
    free_cols = jnp.argsort(jnp.where(taken, n + idx, idx)).astype(jnp.int32)
    rank = jnp.cumsum(~keep) - 1
    fill = free_cols[jnp.clip(rank, 0, n - 1)]
    return jnp.where(keep, col4row, fill).astype(jnp.int32)


def linear_sum_assignment(cost: jax.Array, unroll: int = 1) -> jax.Array:
    """Optimal assignment for a square cost matrix (minimisation).

    Args:
      cost: ``[n, n]`` real array.  Batch with ``jax.vmap``.
      unroll: solver steps per trip of the ``while_loop`` (each guarded by the loop condition, so the
        result is identical for every value). On a GPU each trip costs a device-to-host read of the
        condition; unrolling trades compile time for fewer of them.

    Returns:
      ``col_for_row``: ``int32[n]`` permutation minimising
      ``sum_i cost[i, col_for_row[i]]``.

    Raises:
      ValueError: at trace time if ``cost`` is not 2-D and square.

    The search runs on ``stop_gradient(cost)`` in float32 (jit/vmap-able,
    deterministic).  See the module docstring for the algorithm, complexity
    and the behaviour on ties and NaN/inf.
    """
    return _solve_checked(cost, unroll, None)[0]


def _solve_checked(cost, unroll: int, duals) -> tuple[jax.Array, jax.Array, jax.Array]:
    _check_shape(cost)
    if not isinstance(unroll, int) or unroll < 1:
        raise ValueError(f"unroll must be an integer >= 1, got {unroll!r}")
    c = jax.lax.stop_gradient(jnp.asarray(cost)).astype(jnp.float32)
    n = c.shape[0]
    if duals is not None:
        duals = jax.lax.stop_gradient(jnp.asarray(duals, jnp.float32))
        if duals.shape != (n,):
            raise ValueError(f"duals must have shape ({n},) for a cost matrix of shape {c.shape}, got {duals.shape}")
    if n == 0:
        return jnp.zeros((0,), jnp.int32), jnp.zeros((0,), jnp.float32), jnp.zeros((), jnp.int32)
    return _solve(_sanitize(c), unroll, duals)


def assignment_cost(cost: jax.Array, unroll: int = 1) -> tuple[jax.Array, jax.Array]:
    """Optimal assignment plus the per-row assigned costs.

    Args:
      cost: ``[n, n]`` real array.
      unroll: as for :func:`linear_sum_assignment`.

    Returns:
      ``(col_for_row, assigned)``: ``int32[n]`` permutation and ``[n]`` with
      ``assigned[i] = cost[i, col_for_row[i]]`` (same dtype as ``cost``).

    The permutation is computed on ``stop_gradient(cost)``; ``assigned`` is
    gathered from the original ``cost``, so ``jax.grad`` w.r.t. ``cost`` flows
    through the gather (a one-hot at the chosen entries, i.e. the envelope-
    theorem gradient of the optimal cost), never through the search.
    """
    _check_shape(cost)
    cost = jnp.asarray(cost)
    col_for_row = linear_sum_assignment(cost, unroll)
    assigned = jnp.take_along_axis(cost, col_for_row[:, None], axis=1)[:, 0]
    return col_for_row, assigned


def assignment_cost_warm(
    cost: jax.Array, duals: jax.Array | None, unroll: int = 1
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """:func:`assignment_cost` warm-started from the column potentials of a previous solve.

    For a sequence of similar matrices (agents that moved a little since the last step): pass the
    ``duals`` this function returned last time.  The result is the same optimal assignment as a cold
    solve (any finite potentials are a valid start, see ``_warm_start``); only the number of loop
    trips changes, and it falls where the matching changed little.  ``duals`` with any NaN or inf (e.g.
    ``jnp.full(n, jnp.nan)`` on the first step of an episode) means a cold start; ``None`` is the cold
    solve of :func:`assignment_cost` itself (no warm start computed and selected away).

    Args:
      cost: ``[n, n]`` real array.
      duals: ``[n]`` column potentials (float32), NaN for a cold start, or None.
      unroll: as for :func:`linear_sum_assignment`.

    Returns:
      ``(col_for_row, assigned, duals)``: as :func:`assignment_cost`, plus this solve's column
      potentials ``[n]`` float32 to pass to the next call.

    Raises:
      ValueError: at trace time if ``cost`` is not square or ``duals`` is not ``[n]``.
    """
    cost = jnp.asarray(cost)
    col_for_row, new_duals, _ = _solve_checked(cost, unroll, duals)
    assigned = jnp.take_along_axis(cost, col_for_row[:, None], axis=1)[:, 0]
    return col_for_row, assigned, new_duals
