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
2. For each still-unassigned row a Dijkstra-like search over reduced costs
   ``cost[i, j] - u[i] - v[j]`` grows an alternating tree one column per step
   until it reaches a free column (the *sink*); ties prefer free columns, then
   the lowest index.  The potentials are then updated and the matching is
   flipped along the path, one column per step.

Everything is fixed-shape.  The whole solve is a *single* ``lax.while_loop``
whose body performs either one search step or one augmentation step, each
O(n) vectorised work (no scatters, one row gather).  Under ``jax.vmap`` every
batch member advances through its own state machine, so the loop runs for the
*maximum over the batch of the total step count*, instead of the sum over rows
of per-row maxima (as a ``fori_loop`` over rows with a nested ``while_loop``
would).

Complexity: at most ``2 n`` steps per unassigned row, hence O(n^2) loop steps
of O(n) work = O(n^3) time worst case, O(n^2) memory (the cost matrix itself;
the loop state is O(n)).  Typical instances need far fewer steps: n = 30
Euclidean distance matrices take ~146 steps on average and ~300 for the worst
of a batch of 1024 (the cap is 2 n^2 + n = 1830).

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
do not depend on the values at all: each search step adds a new column to the
tree and each augmentation step walks back towards the root, and the loop is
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

__all__ = ["assignment_cost", "linear_sum_assignment"]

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


def _solve(c: jax.Array, unroll: int = 1) -> jax.Array:
    """Core solver on a finite float32 [n, n] matrix; returns int32 [n]."""
    n = c.shape[0]
    i32 = jnp.int32
    f32 = jnp.float32
    idx = jnp.arange(n, dtype=i32)  # used for both rows and columns

    # --- Column reduction: tight partial matching, dual feasible. -----------
    v0 = jnp.min(c, axis=0)
    u0 = jnp.zeros((n,), f32)
    argmin_row = jnp.argmin(c, axis=0).astype(i32)  # [n] per column
    chose = argmin_row[None, :] == idx[:, None]  # [row, col]
    has = jnp.any(chose, axis=1)
    first_col = jnp.argmax(chose, axis=1).astype(i32)
    col4row0 = jnp.where(has, first_col, -1).astype(i32)
    row4col0 = jnp.where(first_col[argmin_row] == idx, argmin_row, -1).astype(i32)

    free0 = col4row0 < 0
    cur0 = jnp.argmax(free0).astype(i32)
    cur0 = jnp.where(jnp.any(free0), cur0, n).astype(i32)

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

    def body(s):
        # ---------------- search step: scan row i ----------------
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
        search = dict(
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

        # ---------------- augment step: flip one path edge ----------------
        ja = s["j"]
        ia = s["path"][ja]
        row4col_a = jnp.where(idx == ja, ia, s["row4col"])
        next_j = s["col4row"][ia]
        col4row_a = jnp.where(idx == ia, ja, s["col4row"])
        row_done = ia == s["cur"]
        free = col4row_a < 0
        nxt = jnp.min(jnp.where(free, idx, n)).astype(i32)  # n: all assigned
        augment = dict(
            s,
            col4row=col4row_a,
            row4col=row4col_a,
            j=next_j,
            aug=~row_done,
            cur=jnp.where(row_done, nxt, s["cur"]).astype(i32),
            i=jnp.where(row_done, nxt, s["i"]).astype(i32),
            path=jnp.where(row_done, nxt, s["path"]).astype(i32),
            spc=jnp.where(row_done, _INF, s["spc"]),
            sr=s["sr"] & ~row_done,
            sc=s["sc"] & ~row_done,
            min_val=jnp.where(row_done, 0.0, s["min_val"]).astype(f32),
        )

        out = jax.tree_util.tree_map(lambda a, b: jnp.where(s["aug"], a, b), augment, search)
        out["it"] = s["it"] + 1
        return out

    if unroll > 1:
        step = body

        def body(s):  # noqa: F811 -- ``unroll`` guarded steps per loop trip: one loop-condition check each
            for _ in range(unroll):
                s = jax.tree_util.tree_map(partial(jnp.where, cond(s)), step(s), s)
            return s

    final = jax.lax.while_loop(cond, body, state0)
    return _repair(final["col4row"])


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
    _check_shape(cost)
    if not isinstance(unroll, int) or unroll < 1:
        raise ValueError(f"unroll must be an integer >= 1, got {unroll!r}")
    c = jax.lax.stop_gradient(jnp.asarray(cost)).astype(jnp.float32)
    n = c.shape[0]
    if n == 0:
        return jnp.zeros((0,), jnp.int32)
    return _solve(_sanitize(c), unroll)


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
