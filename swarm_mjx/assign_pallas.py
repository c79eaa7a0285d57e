"""Exact batched linear sum assignment as one Pallas kernel: one program per batch member.

:func:`swarm_mjx.assign.assignment_cost_warm` runs the shortest-augmenting-path search as a
``lax.while_loop`` whose every trip is a round of small XLA kernels; on a GPU each trip costs a launch and a
host read of the loop condition, so a batch pays for its slowest member's trip count. Here the whole solve
of one ``n x n`` matrix is the body of one Pallas program (``grid=(B,)``): the loops run inside the kernel,
with the matrix on chip, and no trip ever leaves the device. The JAX version stays the portable path
(``EnvConfig.assignment_impl`` picks one); both return the same optimum and interchangeable duals.

Two kernels: for ``n <= MAX_N`` (64) the *on-chip* kernel below does the whole solve with the padded matrix
on chip. For ``MAX_N < n <= MAX_N_SEARCH`` (512) the *search* kernel (``_search_kernel``): steps 1-3 below
run in XLA, vectorised over the batch (``assign._sanitize`` and ``assign._presolve``, the JAX version's own
code), and the kernel runs only step 4, reading each scanned row by a dynamic-slice load, its state ``[N]``
vectors only (a 512 x 512 block would not fit on chip). Both kernels share step 4 (``_search_free_rows``).
Both kernels' results match scipy's optimum in interpret mode on the CPU (tests/test_assign_pallas.py) and,
compiled by Triton on one H100 (2026-12-22, ``bench/assign_check.py``), at n = 5, 30, 64, 65, 100 and 300 and
along coverage-30 and -100 rollouts. There coverage-300 stepped at 2.53x JaxMARL-300 (docs/BENCHMARKS.md); both
kernels are the default on one GPU (``EnvConfig.assignment_solver``).

Algorithm (per program of the on-chip kernel; the search kernel does step 4)
----------------------------------------------------------------------------
The Jonker-Volgenant / Crouse (2016) method, as in ``swarm_mjx.assign``:

1. NaN / +inf entries become ``+M``, -inf ``-M`` with ``M = 2 n (max|finite| + 1)`` (as ``assign._sanitize``).
2. Start: cold, JV's column reduction and reduction transfer (``v = column minima``, each column to its
   first argmin row unless taken, matched rows raise ``u``); or warm, from given column duals ``v``
   (shifted to ``min v = 0``) with ``u = min_j (c - v)`` and nothing matched. Warm where every real entry of
   ``v_init`` is finite, else cold (NaN duals: a cold start), as ``assignment_cost_warm``.
3. ``assign._ARR_ROUNDS`` parallel augmenting row reduction rounds: ``assign._arr_round`` itself, its
   gathers passed in as one-hot reductions. They halve the rows left free for the search (Euclidean
   n = 30: 12.3 -> 5.2 cold, 30 -> 3.4 warm), and with them the search trips (99 -> 72 cold, 81 -> 28 warm).
4. ``lax.fori_loop`` over rows; for each still-free row a ``lax.while_loop`` Dijkstra search over reduced
   costs ``c - u - v``, one column into the tree per trip (ties: free columns first, then the lowest
   index), then the dual update and a second ``while_loop`` that flips the path back to the root.

Every search trip adds a column to the tree and a free column always exists while a row is free, so a
search ends within ``n`` trips and a path flip within ``n``; both loops are also capped at ``n`` trips, so
termination and the permutation property never depend on the values (a NaN cannot hang the kernel).
The result is optimal for the sanitised float32 matrix; ties may pick a different optimal matching than
the JAX version or scipy, never a different total cost.

Padding
-------
``n`` is padded to ``N = max(8, next power of two)`` (Triton block shapes are powers of two); ``n <= 512``
(``MAX_N_SEARCH``), else ``ValueError``. Pad rows are never searched, pad columns start inside every search tree
(never chosen, never free) and are masked out of every reduction; their entries hold the large finite cost
``4 M``, so even unmasked they could not win a minimum (in the row reduction rounds, ``+inf``: never a
minimiser; the NaNs that makes in pad lanes are always selected away by a ``where``). The search kernel
gets its matrix sanitised and padded in XLA, pad entries ``4 (max|c| + 1)``, pad ``u = v = 0`` and pad
``col4row = row4col = -1``.

Triton constraints respected (so that ``interpret=False`` can compile on a GPU)
--------------------------------------------------------------------------------
- Block shapes ``(N, N)`` and ``(N,)``, powers of two; the leading batch axis squeezed (``None``) and
  indexed by ``pl.program_id``-driven index maps; inputs padded in XLA beforehand, so no out-of-bounds
  block loads.
- No dynamic indexing into a vector value: every ``x[k]`` is ``sum(where(iota == k, x, 0))``, every vector
  gather ``x[idx_vec]`` a 2-D one-hot reduction; argmins are integer min-reductions over
  ``where(x == min, iota, N)``. The matrix row of the row being scanned is either a one-hot masked sum of the
  on-chip matrix (``row_gather="mask"``, the default) or a dynamic-slice load ``cost_ref[pl.ds(i, 1), :]``
  re-sanitised on the fly (``row_gather="load"``, O(N) per trip from L1/L2 instead of O(N^2) on chip).
- Only ``where``, ``min``, ``max``, ``sum``, comparisons and arithmetic on vectors (``any`` / ``all`` are
  integer max / min reductions: Pallas's Triton backend has no ``reduce_or`` / ``reduce_and``);
  ``fori_loop`` / ``while_loop`` with tuple carries; no sort, scatter, gather, ``nonzero`` or ``argmin``.

Verified on the CPU: the results in interpret mode (``tests/test_assign_pallas.py``, against scipy) and that
the compiled path lowers through Pallas's Triton backend to a Triton module (``lowering_platforms=("cuda",)``
needs no GPU; ``test_lowers_to_triton``). On one H100 (docs/BENCHMARKS.md): the on-chip kernel ran 4.9M solves/s
for 30 x 30 at B = 4096 (5.6M warm-started; 2026-12-21), the search kernel put coverage-300 at 2.53x JaxMARL
(2026-12-22), and both returned scipy's optimum compiled at n = 5 to 300 (``bench/assign_check.py``,
2026-12-22). Not measured: the best ``num_warps`` (``NUM_WARPS``, ``SEARCH_NUM_WARPS``), and the compiled
results between n = 300 and 512.
"""

from __future__ import annotations

from functools import cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.experimental import pallas as pl

from swarm_mjx import assign
from swarm_mjx.pallas_grid import fold_batch_into_grid, triton_options

__all__ = ["MAX_N", "MAX_N_SEARCH", "assignment_cost_pallas"]

MAX_N = 64
NUM_WARPS = 1  # Triton warps per program of the on-chip kernel (32 threads for N = 32 lanes); to be tuned on a GPU
MAX_N_SEARCH = 512  # the search kernel's limit (MAX_N < n <= MAX_N_SEARCH): its vectors are [N], never [N, N]
SEARCH_NUM_WARPS = 4  # Triton warps per program of the search kernel (N = 128..512 lanes); untimed, a guess;
# read when a call is traced (a benchmark may set it between traces)
ROW_GATHERS = ("mask", "load")
_INF = float("inf")


def padded_size(n: int) -> int:
    """The kernel's block size for an ``n x n`` problem: ``max(8, next power of two >= n)``."""
    return max(8, pl.next_power_of_2(n))


def _pick(x: jax.Array, at: jax.Array) -> jax.Array:
    """``x[k]`` for the one-hot mask ``at = iota == k`` (no dynamic index into a vector)."""
    return jnp.sum(jnp.where(at, x, jnp.zeros((), x.dtype)))


def _gather(x: jax.Array, ix: jax.Array) -> jax.Array:
    """``x[ix]`` for an index vector ``ix`` as a 2-D one-hot reduction (no gather in Triton)."""
    hit = ix[:, None] == lax.broadcasted_iota(jnp.int32, (ix.shape[0], x.shape[0]), 1)
    if x.dtype == jnp.bool_:
        return jnp.max(jnp.where(hit, x[None, :].astype(jnp.int32), 0), axis=1) > 0
    return jnp.sum(jnp.where(hit, x[None, :], jnp.zeros((), x.dtype)), axis=1)


class _Search(NamedTuple):
    spc: jax.Array  # [N] shortest path cost to each column
    path: jax.Array  # [N] predecessor row of each column
    row_dist: jax.Array  # [N] path cost at which a row was scanned
    sr: jax.Array  # [N] bool, rows scanned
    sc: jax.Array  # [N] bool, columns in the tree (pad columns from the start)
    i: jax.Array  # row to scan next
    min_val: jax.Array  # path cost of the last column added
    j: jax.Array  # last column added (the sink once done)
    done: jax.Array  # bool
    it: jax.Array


def _kernel(cost_ref, v_ref, col_ref, v_out_ref, *, n: int, row_gather: str):
    size = cost_ref.shape[-1]
    f32, i32 = jnp.float32, jnp.int32
    idx = lax.broadcasted_iota(i32, (size,), 0)
    rows2 = lax.broadcasted_iota(i32, (size, size), 0)
    cols2 = lax.broadcasted_iota(i32, (size, size), 1)
    real = idx < n
    real_r, real_c = rows2 < n, cols2 < n
    real2 = real_r & real_c

    raw = cost_ref[...].astype(f32)
    big = 2.0 * n * (jnp.max(jnp.where(real2 & jnp.isfinite(raw), jnp.abs(raw), 0.0)) + 1.0)

    def sanitize(x, mask):
        return jnp.where(mask, jnp.where(jnp.isfinite(x), x, jnp.where(x < 0, -big, big)), 4.0 * big)

    c = sanitize(raw, real2)

    def row_of(i):
        if row_gather == "load":
            return sanitize(jnp.sum(cost_ref[pl.ds(i, 1), :].astype(f32), axis=0), real)
        return jnp.sum(jnp.where(rows2 == i, c, 0.0), axis=0)

    # Cold start: column reduction (each column to its first argmin row unless that row took an earlier
    # column) and reduction transfer, as assign._cold_start, with every gather a one-hot reduction.
    v_c = jnp.where(real, jnp.min(jnp.where(real_r, c, _INF), axis=0), 0.0)
    argmin_row = jnp.min(jnp.where(real2 & (c == v_c[None, :]), rows2, size), axis=0)  # [N] per column
    first_col = jnp.min(jnp.where(argmin_row[None, :] == rows2, cols2, size), axis=1)  # [N] per row
    c4r_c = jnp.where(first_col < size, first_col, -1)
    owns = c4r_c[:, None] == cols2  # [row, col]
    r4c_c = jnp.min(jnp.where(owns, rows2, size), axis=0)
    r4c_c = jnp.where(r4c_c < size, r4c_c, -1)
    mu = jnp.min(jnp.where(real_c & ~owns, c - v_c[None, :], _INF), axis=1)
    u_c = jnp.where((c4r_c >= 0) & (mu < _INF), mu, 0.0)
    v_c = v_c - jnp.sum(jnp.where(owns, u_c[:, None], 0.0), axis=0)

    # Warm start from the given column duals (any finite ones), nothing matched (assign._warm_start).
    v_in = v_ref[...].astype(f32)
    warm = jnp.min(jnp.where(jnp.isfinite(v_in) | ~real, 1, 0)) > 0  # no reduce_and in Triton
    v_w = jnp.where(real & warm, v_in - jnp.min(jnp.where(real, v_in, _INF)), 0.0)
    u_w = jnp.where(real, jnp.min(jnp.where(real_c, c - v_w[None, :], _INF), axis=1), 0.0)

    u0 = jnp.where(warm, u_w, u_c)
    v0 = jnp.where(warm, v_w, v_c)
    c4r0 = jnp.where(warm, -1, c4r_c)
    r4c0 = jnp.where(warm, -1, r4c_c)
    # The JAX version's augmenting row reduction rounds (assign._arr_round), its gathers one-hot reductions;
    # pad columns at +inf are never claimed, pad rows never take part.
    c_inf = jnp.where(real2, c, _INF)
    for _ in range(assign._ARR_ROUNDS):
        u0, v0, c4r0, r4c0 = assign._arr_round(c_inf, u0, v0, c4r0, r4c0, take=_gather, rows=real)

    _search_free_rows(u0, v0, c4r0, r4c0, col_ref, v_out_ref, n=n, row_of=row_of)


def _search_free_rows(u0, v0, c4r0, r4c0, col_ref, v_out_ref, *, n: int, row_of) -> None:
    """The shortest-augmenting-path phase of both kernels: ``lax.fori_loop`` over the ``n`` real rows, for each
    still-free one a ``while_loop`` Dijkstra search over reduced costs ``row_of(i) - u[i] - v`` (``row_of(i)``:
    row ``i`` of the sanitised, padded cost block as an ``[N]`` vector), the dual update and the path flip;
    stores the final ``col4row`` and ``v`` in ``col_ref`` / ``v_out_ref``. Pad rows are never searched, pad
    columns start inside every search tree."""
    size = u0.shape[0]
    f32, i32 = jnp.float32, jnp.int32
    idx = lax.broadcasted_iota(i32, (size,), 0)
    real = idx < n

    def solve_row(cur, carry):
        u, v, col4row, row4col = carry
        is_free = _pick(col4row, idx == cur) < 0

        def search_step(s: _Search) -> _Search:
            at_i = idx == s.i
            sr = s.sr | at_i
            row_dist = jnp.where(at_i, s.min_val, s.row_dist)
            r = s.min_val + (row_of(s.i) - _pick(u, at_i)) - v
            remaining = ~s.sc
            better = remaining & (r < s.spc)
            spc = jnp.where(better, r, s.spc)
            path = jnp.where(better, s.i, s.path)
            key = jnp.where(remaining, spc, _INF)
            cand = remaining & (key == jnp.min(key))
            # Lowest-index free minimiser, else lowest-index minimiser, else (NaN potentials only) any
            # remaining column: every trip adds a column.
            prio = jnp.where(
                cand & (row4col < 0), idx, jnp.where(cand, size + idx, jnp.where(remaining, 2 * size + idx, 3 * size))
            )
            j = jnp.min(prio) % size
            at_j = idx == j
            owner = _pick(row4col, at_j)
            return _Search(
                spc=spc,
                path=path,
                row_dist=row_dist,
                sr=sr,
                sc=s.sc | at_j,
                i=jnp.where(owner < 0, s.i, owner),
                min_val=_pick(spc, at_j),
                j=j,
                done=owner < 0,
                it=s.it + 1,
            )

        s0 = _Search(
            spc=jnp.full((size,), _INF, f32),
            path=jnp.full((size,), cur, i32),
            row_dist=jnp.zeros((size,), f32),
            sr=jnp.zeros((size,), bool),
            sc=~real,
            i=cur,
            min_val=jnp.zeros((), f32),
            j=jnp.zeros((), i32),
            done=~is_free,
            it=jnp.zeros((), i32),
        )
        s = lax.while_loop(lambda s: ~s.done & (s.it < n), search_step, s0)
        # Dual update once the sink is reached: reduced costs stay >= 0, tree edges tight.
        u = jnp.where(is_free, u + jnp.where(s.sr, s.min_val - s.row_dist, 0.0), u)
        v = jnp.where(is_free, v - jnp.where(s.sc & real, s.min_val - s.spc, 0.0), v)

        def flip(a):
            j, col4row, row4col, _, it = a
            ia = _pick(s.path, idx == j)
            row4col = jnp.where(idx == j, ia, row4col)
            at_ia = idx == ia
            next_j = _pick(col4row, at_ia)
            col4row = jnp.where(at_ia, j, col4row)
            return next_j, col4row, row4col, ia != cur, it + 1

        a0 = (s.j, col4row, row4col, is_free & s.done, jnp.zeros((), i32))
        _, col4row, row4col, _, _ = lax.while_loop(lambda a: a[3] & (a[4] < n), flip, a0)
        return u, v, col4row, row4col

    _, v, col4row, _ = lax.fori_loop(0, n, solve_row, (u0, v0, c4r0, r4c0))
    col_ref[...] = col4row
    v_out_ref[...] = v


def _search_kernel(cost_ref, u_ref, v_ref, c4r_ref, r4c_ref, col_ref, v_out_ref, *, n: int):
    """The search kernel (``64 < n <= MAX_N_SEARCH``): only the shortest-augmenting-path phase, from the start
    ``(u, v, col4row, row4col)`` computed in XLA on the sanitised, padded matrix; each scanned row is one
    dynamic-slice load ``cost_ref[pl.ds(i, 1), :]`` (the ``N x N`` block is never loaded whole)."""

    def row_of(i):
        return jnp.sum(cost_ref[pl.ds(i, 1), :], axis=0)

    _search_free_rows(u_ref[...], v_ref[...], c4r_ref[...], r4c_ref[...], col_ref, v_out_ref, n=n, row_of=row_of)


def _batched_call(kernel, num_warps: int, interpret: bool):
    """``(cost [B, N, N], *vectors [B, N]) -> (col4row int32 [B, N], v float32 [B, N])``, one program per matrix.

    Under ``jax.vmap`` the batch axes are folded into ``B`` (``custom_vmap``) instead of becoming further grid
    axes: one flat grid, whose x axis on CUDA is not limited to 65,535 programs as y and z are."""
    extra = triton_options(interpret, num_warps)

    @jax.custom_batching.custom_vmap
    def call(c, *vectors):
        b, size = c.shape[0], c.shape[-1]
        row = pl.BlockSpec((None, size), lambda i: (i, 0))
        return pl.pallas_call(
            kernel,
            out_shape=(jax.ShapeDtypeStruct((b, size), jnp.int32), jax.ShapeDtypeStruct((b, size), jnp.float32)),
            grid=(b,),
            in_specs=[pl.BlockSpec((None, size, size), lambda i: (i, 0, 0))] + [row] * len(vectors),
            out_specs=[row, row],
            interpret=interpret,
            **extra,
        )(c, *vectors)

    call.def_vmap(fold_batch_into_grid(call, 2))
    return call


@cache
def _kernel_call(n: int, row_gather: str, interpret: bool):
    """The on-chip kernel (``n <= MAX_N``): ``(cost [B, N, N], v [B, N]) -> (col4row, v)``."""
    return _batched_call(partial(_kernel, n=n, row_gather=row_gather), NUM_WARPS, interpret)


@cache
def _search_call(n: int, num_warps: int, interpret: bool):
    """The search kernel: ``(cost, u, v, col4row, row4col) -> (col4row, v)``, all padded to ``N``."""
    return _batched_call(partial(_search_kernel, n=n), num_warps, interpret)


def _presolved(cost: jax.Array, v_init: jax.Array | None, size: int) -> tuple[jax.Array, ...]:
    """The search kernel's inputs, in XLA over the batch: each matrix sanitised (``assign._sanitize``) and
    presolved (``assign._presolve``: cold, or warm from its ``v_init`` row where that is all finite, then the
    row reduction rounds), padded to ``size``. Pad columns cost ``4 (max|c| + 1)`` of their matrix (more than
    any real entry; never read by a search, whose trees hold them from the start), pad rows the same (never
    searched); pad ``u, v`` are 0, pad ``col4row, row4col`` -1."""
    n = cost.shape[1]

    def one(c, v):
        c = assign._sanitize(c)
        return (c, *assign._presolve(c, v))

    c, u, v, c4r, r4c = jax.vmap(one)(cost, v_init)
    real = jnp.arange(size) < n
    pad_cost = 4.0 * (jnp.max(jnp.abs(c), axis=(1, 2)) + 1.0)
    c = jnp.pad(c, ((0, 0), (0, size - n), (0, size - n)))
    c = jnp.where(real[:, None] & real[None, :], c, pad_cost[:, None, None])
    vec = ((0, 0), (0, size - n))
    u, v = (jnp.pad(x, vec) for x in (u, v))
    c4r, r4c = (jnp.pad(x, vec, constant_values=-1) for x in (c4r, r4c))
    return c, u, v, c4r, r4c


def assignment_cost_pallas(
    cost: jax.Array, v_init: jax.Array | None = None, interpret: bool | None = None, row_gather: str = "mask"
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Batched :func:`swarm_mjx.assign.assignment_cost_warm` as one Pallas kernel, one program per matrix.

    Args:
      cost: ``[B, n, n]`` real array, ``1 <= n <= MAX_N_SEARCH`` (512): the on-chip kernel for
        ``n <= MAX_N`` (64), above it the search kernel (presolve in XLA, the shortest-augmenting-path phase
        in the kernel; checked against scipy compiled on one H100 up to n = 300).
      v_init: ``[B, n]`` column duals to warm-start from (a previous solve's), or None for cold solves; a
        member whose duals hold any NaN/inf is solved cold.
      interpret: run the kernel in Pallas interpret mode (on any backend); None: on the CPU only
        (``jax.default_backend() == "cpu"``), else compiled (Triton on a GPU).
      row_gather: how a search trip of the on-chip kernel reads its matrix row: "mask" (one-hot sum over the
        on-chip matrix) or "load" (dynamic-slice load from the kernel's input ref); same results. The search
        kernel (``n > MAX_N``) always loads.

    Returns:
      ``(col_for_row, assigned, duals)``: ``int32[B, n]`` optimal permutations, ``[B, n]``
      ``assigned[b, i] = cost[b, i, col_for_row[b, i]]`` (gathered from the original ``cost``, so its
      gradient is the envelope-theorem one-hot, as ``assignment_cost``), and this solve's column duals
      ``float32[B, n]`` to pass as the next ``v_init`` (interchangeable with the JAX version's).

    Raises:
      ValueError: if ``cost`` is not ``[B, n, n]``, ``n > MAX_N_SEARCH``, ``v_init`` is not ``[B, n]`` or
        ``row_gather`` is unknown.
    """
    cost = jnp.asarray(cost)
    shape = tuple(cost.shape)
    if len(shape) != 3 or shape[1] != shape[2]:
        raise ValueError(f"assignment_cost_pallas expects a cost batch of shape [B, n, n]; got shape {shape}")
    b, n = shape[0], shape[1]
    if n > MAX_N_SEARCH:
        raise ValueError(
            f"assignment_cost_pallas supports n <= MAX_N_SEARCH = {MAX_N_SEARCH} (the on-chip kernel n <= MAX_N = "
            f"{MAX_N}, the search kernel above it); got n = {n}"
        )
    if row_gather not in ROW_GATHERS:
        raise ValueError(f"row_gather must be one of {', '.join(map(repr, ROW_GATHERS))}, got {row_gather!r}")
    if v_init is not None and tuple(np.shape(v_init)) != (b, n):
        raise ValueError(f"v_init must have shape ({b}, {n}) for a cost batch of shape {shape}, got {np.shape(v_init)}")
    if n == 0 or b == 0:
        return jnp.zeros((b, n), jnp.int32), jnp.zeros((b, n), cost.dtype), jnp.zeros((b, n), jnp.float32)
    if interpret is None:
        interpret = jax.default_backend() == "cpu"
    size = padded_size(n)
    c = lax.stop_gradient(cost).astype(jnp.float32)
    v = None if v_init is None else lax.stop_gradient(jnp.asarray(v_init, jnp.float32))
    if n > MAX_N:
        col, v_out = _search_call(n, SEARCH_NUM_WARPS, interpret)(*_presolved(c, v, size))
    else:
        v = jnp.full((b, n), jnp.nan, jnp.float32) if v is None else v
        pad = ((0, 0), (0, size - n))
        col, v_out = _kernel_call(n, row_gather, interpret)(jnp.pad(c, (*pad, (0, size - n))), jnp.pad(v, pad))
    col = col[:, :n]
    assigned = jnp.take_along_axis(cost, col[:, :, None], axis=2)[:, :, 0]
    return col, assigned, v_out[:, :n]
