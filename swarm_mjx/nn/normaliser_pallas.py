"""The adaptive normaliser's scores ``gamma * G(x)`` as one Pallas kernel per pass: nothing between its MLPs in memory.

``AdaptiveSparsemax.scores`` computes, over the last axis of ``x [..., d]`` with ``x`` zeroed where masked,

    own_i    = phi1(x_i)    = sum_k w2_k relu(b1_k + w1_k x_i) + b2 (+ s1 x_i with ``strict``)
    pooled   = sum_{j allowed} phi2(x_j)          (divided by max(count, 1) for ``pool="mean"``)
    G_i      = psi(own_i, pooled) = sum_k v2_k relu(c1_k + va_k own_i + vb_k pooled) + c2
                                    (+ sa own_i + sb pooled with ``strict``)
    scores_i = gamma G_i

(16, 16 and 64 hidden units). With ``normaliser_kernel="pallas"`` each MLP is its own kernel
(``mlp_pallas``), with XLA between them: the masking, phi2's row sum, psi's two-wide input, each kernel's
packing and slicing, and the per-block weight-gradient sums, each a pass over memory. Here the whole of
``scores`` is one kernel per pass over whole rows:

- forward: ``scores`` of a tile of whole rows, own, phi2, the row pool and psi in registers;
- backward (recomputing everything): ``g_x`` (zero where masked), and per program the partial sums of the
  gradients of every weight and scalar (phi1's w1, b1, w2, b2, s1; phi2's w1, b1, w2, b2; psi's va, vb, c1, v2,
  c2, sa, sb; gamma), added up in XLA afterwards.

The kernel takes the effective weights (``attention.MLPWeights``: after ``abs()`` of the positive MLPs' weights
and ``softplus`` of the skips' slopes) and ``gamma`` itself (after its ``softplus``): those maps stay in XLA,
where autodiff takes the gradient through them. Without ``strict`` the slopes are passed as zeros.

Layout: the rows ``[..., d]`` are flattened to ``[rows, d]`` and padded in XLA to ``[rows_p, Dp]``, ``Dp`` the
next power of two >= d, with ``x`` zero and the mask (float32, 1 where allowed; 4 bytes an entry where an int8
one would be 1, an option for the GPU to weigh) zero in every pad entry. A
tile is ``R`` whole rows, ``[R, Dp]`` (``rows``; default ``ELEMENTS // Dp``: coverage-30's rows of 30 pad to 32,
8 rows a tile), so a row's pool never leaves its program. The weights come packed, one operand each: ``phi [8,
Kp]`` (rows phi1 w1, b1, w2, phi2 w1, b1, w2 and two zero rows; ``Kp`` the larger phi width padded to a power of
two), ``psi [4, K3p]`` (va, vb, c1, v2) and ``scalars [8]`` (phi1 b2, s1, phi2 b2, psi c2, sa, sb, gamma, 0);
the gradients' partial sums come out in the same shapes per program. Pad rows and pad columns contribute
nothing: their mask is 0, so they are out of every pool, and their cotangent is 0, so they add nothing to any
gradient (their values are computed and sliced off).

Triton constraints respected (so that ``interpret=False`` can compile on a GPU): power-of-two block shapes
(``R``, ``Dp``, ``Kp``, ``K3p``, 8), inputs padded in XLA beforehand, loads and stores of whole tiles or rows (at
``pl.ds`` offsets in the backward's loop), the weights loaded one scalar at a time from their refs (the loops
over hidden units are Python loops, unrolled at trace time; the hidden sizes come from the weights' shapes), so
that every operation is elementwise on ``[R, Dp]`` tiles, a ``[R, 1]`` row broadcast, a ``where``, a 1-D
``iota`` or a ``sum`` over one or both axes of a tile (Pallas lowers the latter as two, with the layout
conversion between them that Triton needs); no 3-D values, reshapes, slices of values, atomics or dots.

The backward runs ``blocks`` tiles per program in a ``fori_loop`` (clipped to a member's tile count), carrying
the 360 partial sums as ten short vectors (16 or 64 long) and one of 8, and writes them once (392 floats with
the padding). With the defaults a coverage-30 program covers 64 rows: 24.6 KB of x, mask and cotangent in, 1.6
KB of partial sums out (6%); one tile per program would write half as many bytes of partial sums as it reads.
``blocks`` trades those bytes against the number of programs (parallelism); the carried sums do not grow with
it. Register pressure is set by the tile instead: about nine ``[R, Dp]`` tiles are live in the psi loop (x, the
mask, the cotangent, own, ``gamma g``, G and the cotangents of own and of the pool), 18 registers a thread at
256 elements and 4 warps, plus the carried sums (one register per vector); a larger tile or fewer warps
multiply the tiles' share. And each of the ~360 weight-gradient sums per tile is a reduction across the
program's threads, whose cross-warp step fewer warps (or a larger tile) make cheaper. Defaults are untimed
guesses.

Batching: under ``jax.vmap`` (the network is vmapped over envs and, in training, over seeds' weights) every
batch axis is folded into the kernels' leading group axis (``pallas_grid.fold_batch_into_grid``; unbatched
operands, weights included, are broadcast), so the grid stays one flat axis and a program never mixes two batch
members: the weight gradients come out per batch member, as ``vmap`` of the backward must give them.

Verified on the CPU only: values and gradients in interpret mode against ``AdaptiveSparsemax(kernel="xla")``
with the same parameters (both pools, ``strict`` on and off, both starts, row lengths not a power of two, fully
masked rows, several leading axes, ``vmap`` over envs and over seeds' weights; tests/test_normaliser_pallas.py),
the whole ``SwarmGNN`` against the "xla" one (tests/test_nn.py), and that the compiled path lowers through
Pallas's Triton backend (the lowering builds the Triton IR; Triton's own compilation, where register and
resource limits bite, runs only on a GPU). Interpreted on the CPU, the backward at the paper's sizes takes XLA
about 20 s to compile (its ~420 reductions, in one loop body); the tests use smaller hidden sizes where they
can. It has never been compiled by Triton nor timed on a GPU:
``bench/normaliser_mlp.py --mlps scores`` and ``bench/train_throughput.py --settings fast-fused`` are the
measurements to run first.
"""

from __future__ import annotations

from functools import cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl

from swarm_mjx.pallas_grid import fold_batch_into_grid, is_pow2, pow2, triton_options

__all__ = ["BLOCKS", "ELEMENTS", "NUM_WARPS", "adaptive_scores_pallas"]

ELEMENTS = 256  # elements per tile by default: R = ELEMENTS // Dp whole rows
BLOCKS = 8  # tiles per backward program: 64 coverage-30 rows, partial sums 6% of the bytes read
NUM_WARPS = 4  # Triton warps per program; to be tuned on a GPU

# Rows of the packed operands (see the module docstring).
_PHI1, _PHI2 = 0, 3  # phi's w1, b1, w2 at these rows and the next two
_VA, _VB, _C1, _V2 = range(4)  # psi's rows
_B2_1, _S1, _B2_2, _C2, _SA, _SB, _GAMMA = range(7)  # the scalars
_PHI_ROWS, _SCALARS = 8, 8


class _Cfg(NamedTuple):
    """A kernel's static configuration: hidden sizes, the pool, ``R`` rows a tile, tiles per backward program,
    and the compile options."""

    hidden: tuple[int, int, int]
    mean: bool
    rows: int  # R
    blocks: int
    interpret: bool
    num_warps: int


# --- the kernels ---------------------------------------------------------------------------------------------


def _phi(x, phi_ref, row: int, hidden: int):
    """``sum_k w2_k relu(b1_k + w1_k x)`` on a tile, the weights in rows ``row`` .. ``row + 2`` of ``phi``."""
    out = jnp.zeros_like(x)
    for k in range(hidden):
        out = out + phi_ref[row + 2, k] * jnp.maximum(phi_ref[row + 1, k] + phi_ref[row, k] * x, 0.0)
    return out


def _own_and_pooled(x, m, phi_ref, s_ref, cfg: _Cfg):
    """``own [R, Dp]``, ``pooled [R]`` and the pool's divisor ``[R]`` (None for the sum) of a tile."""
    k1, k2, _ = cfg.hidden
    own = _phi(x, phi_ref, _PHI1, k1) + s_ref[_B2_1] + s_ref[_S1] * x
    p2 = _phi(x, phi_ref, _PHI2, k2) + s_ref[_B2_2]
    pooled = jnp.sum(jnp.where(m > 0, p2, 0.0), axis=1)
    if not cfg.mean:
        return own, pooled, None
    count = jnp.maximum(jnp.sum(m, axis=1), 1.0)
    return own, pooled / count, count


def _fwd_kernel(x_ref, m_ref, phi_ref, psi_ref, s_ref, o_ref, *, cfg: _Cfg):
    x, m = x_ref[...], m_ref[...]
    own, pooled, _ = _own_and_pooled(x, m, phi_ref, s_ref, cfg)
    pooled = pooled[:, None]
    g = jnp.zeros_like(x)
    for k in range(cfg.hidden[2]):
        pre = psi_ref[_C1, k] + psi_ref[_VA, k] * own + psi_ref[_VB, k] * pooled
        g = g + psi_ref[_V2, k] * jnp.maximum(pre, 0.0)
    g = g + s_ref[_C2] + s_ref[_SA] * own + s_ref[_SB] * pooled
    o_ref[...] = s_ref[_GAMMA] * g


def _total(t):
    """A tile's sum, a scalar: one reduction over both axes (Pallas's Triton lowering splits it into two, with
    the layout conversion between them that Triton needs)."""
    return jnp.sum(t)


class _Sums:
    """Weight-gradient accumulators: short vectors carried through the backward's loop, a tile's scalar sums
    added at their index."""

    def __init__(self, *vectors):
        self.vectors = list(vectors)
        self.lanes = {v.shape[0]: lax.broadcasted_iota(jnp.int32, v.shape, 0) for v in vectors}

    def add(self, i: int, k: int, s) -> None:
        """Add the scalar ``s`` at index ``k`` of vector ``i``."""
        v = self.vectors[i]
        self.vectors[i] = jnp.where(self.lanes[v.shape[0]] == k, v + s, v)


def _psi_bwd(own, pooled_rows, g_gg, psi_ref, s_ref, sums: _Sums, k3: int):
    """psi's backward on a tile, from ``pooled [R]`` and ``g_gg = gamma * g``: ``G``, ``g_own`` and ``g_pooled
    [R]`` (the cotangent of the pool before a mean's division); this tile's sums added to ``sums`` (va, vb, c1,
    v2)."""
    pooled = pooled_rows[:, None]
    big_g = jnp.zeros_like(own)
    g_own = s_ref[_SA] * g_gg
    g_pool = s_ref[_SB] * g_gg
    for k in range(k3):
        va, vb, c1, v2 = (psi_ref[i, k] for i in (_VA, _VB, _C1, _V2))
        pre = c1 + va * own + vb * pooled
        act = jnp.maximum(pre, 0.0)
        big_g = big_g + v2 * act
        g_pre = jnp.where(pre > 0, g_gg * v2, 0.0)
        g_own = g_own + va * g_pre
        g_pool = g_pool + vb * g_pre
        row_sums = jnp.sum(g_pre, axis=1)  # pooled is one value per row
        sums.add(_VA, k, _total(g_pre * own))
        sums.add(_VB, k, jnp.sum(row_sums * pooled_rows, axis=0))
        sums.add(_C1, k, jnp.sum(row_sums, axis=0))
        sums.add(_V2, k, _total(g_gg * act))
    big_g = big_g + s_ref[_C2] + s_ref[_SA] * own + s_ref[_SB] * pooled
    return big_g, g_own, jnp.sum(g_pool, axis=1)


def _phi_bwd(x, g_out, phi_ref, row: int, hidden: int, sums: _Sums):
    """A phi's backward on a tile from its output's cotangent: its part of ``g_x``; this tile's sums added to
    ``sums`` (w1, b1, w2 at ``row`` .. ``row + 2``)."""
    g_x = jnp.zeros_like(x)
    for k in range(hidden):
        w1, b1, w2 = (phi_ref[row + i, k] for i in range(3))
        pre = b1 + w1 * x
        g_pre = jnp.where(pre > 0, g_out * w2, 0.0)
        g_x = g_x + w1 * g_pre
        sums.add(row, k, _total(g_pre * x))
        sums.add(row + 1, k, _total(g_pre))
        sums.add(row + 2, k, _total(g_out * jnp.maximum(pre, 0.0)))
    return g_x


def _bwd_kernel(x_ref, m_ref, g_ref, phi_ref, psi_ref, s_ref, gx_ref, gphi_ref, gpsi_ref, gs_ref, *, cfg: _Cfg):
    k1, k2, k3 = cfg.hidden
    r = cfg.rows

    def tile(j, acc):
        phi_sums, psi_sums, s_sums = _Sums(*acc[0]), _Sums(*acc[1]), _Sums(acc[2])
        rows = pl.ds(j * r, r)
        x, m, g = x_ref[rows, :], m_ref[rows, :], g_ref[rows, :]
        own, pooled, count = _own_and_pooled(x, m, phi_ref, s_ref, cfg)
        g_gg = s_ref[_GAMMA] * g
        big_g, g_own, g_pooled = _psi_bwd(own, pooled, g_gg, psi_ref, s_ref, psi_sums, k3)
        if count is not None:
            g_pooled = g_pooled / count
        g_p2 = jnp.where(m > 0, g_pooled[:, None], 0.0)
        g_x = _phi_bwd(x, g_p2, phi_ref, _PHI2, k2, phi_sums) + _phi_bwd(x, g_own, phi_ref, _PHI1, k1, phi_sums)
        gx_ref[rows, :] = jnp.where(m > 0, g_x + s_ref[_S1] * g_own, 0.0)
        scalar_sums = {
            _B2_1: _total(g_own),
            _S1: _total(g_own * x),
            _B2_2: _total(g_p2),
            _C2: _total(g_gg),
            _SA: _total(g_gg * own),
            _SB: jnp.sum(jnp.sum(g_gg, axis=1) * pooled, axis=0),
            _GAMMA: _total(g * big_g),
        }
        for i, s in scalar_sums.items():
            s_sums.add(0, i, s)
        return tuple(phi_sums.vectors), tuple(psi_sums.vectors), s_sums.vectors[0]

    zeros = partial(jnp.zeros, dtype=jnp.float32)
    init = ((zeros(gphi_ref.shape[-1]),) * 6, (zeros(gpsi_ref.shape[-1]),) * 4, zeros(_SCALARS))
    phi_sums, psi_sums, s_sums = lax.fori_loop(0, cfg.blocks, tile, init)
    for i, v in enumerate(phi_sums):
        gphi_ref[i, :] = v
    for i in range(len(phi_sums), _PHI_ROWS):
        gphi_ref[i, :] = zeros(gphi_ref.shape[-1])
    for i, v in enumerate(psi_sums):
        gpsi_ref[i, :] = v
    gs_ref[...] = s_sums


@cache
def _calls(cfg: _Cfg):
    """The forward ``(x [G, rows_p, Dp], m, phi [G, 8, Kp], psi [G, 4, K3p], scalars [G, 8]) -> (scores [G,
    rows_p, Dp],)`` and the backward ``(x, m, g, phi, psi, scalars) -> (g_x, g_phi [G, n, 8, Kp], g_psi [G, n, 4,
    K3p], g_scalars [G, n, 8])``, ``n`` backward programs per group; the forward runs one tile per program."""
    extra = triton_options(cfg.interpret, cfg.num_warps)

    def specs(x, phi, psi, span):
        """The programs per group and the BlockSpecs of ``span`` tiles per program: rows, then the weights."""
        groups, rows_p, dp = x.shape
        n = rows_p // (span * cfg.rows)
        tile = pl.BlockSpec((None, span * cfg.rows, dp), lambda p: (p // n, p % n, 0))
        weights = [
            pl.BlockSpec((None, *phi.shape[1:]), lambda p: (p // n, 0, 0)),
            pl.BlockSpec((None, *psi.shape[1:]), lambda p: (p // n, 0, 0)),
            pl.BlockSpec((None, _SCALARS), lambda p: (p // n, 0)),
        ]
        return n, tile, weights

    @jax.custom_batching.custom_vmap
    def fwd(x, m, phi, psi, scalars):
        n, tile, weights = specs(x, phi, psi, 1)
        out = pl.pallas_call(
            partial(_fwd_kernel, cfg=cfg),
            out_shape=jax.ShapeDtypeStruct(x.shape, jnp.float32),
            grid=(x.shape[0] * n,),
            in_specs=[tile, tile, *weights],
            out_specs=tile,
            interpret=cfg.interpret,
            **extra,
        )(x, m, phi, psi, scalars)
        return (out,)

    fwd.def_vmap(fold_batch_into_grid(fwd, 1))

    @jax.custom_batching.custom_vmap
    def bwd(x, m, g, phi, psi, scalars):
        n, tile, weights = specs(x, phi, psi, cfg.blocks)
        groups = x.shape[0]
        f32 = jnp.float32
        return pl.pallas_call(
            partial(_bwd_kernel, cfg=cfg),
            out_shape=(
                jax.ShapeDtypeStruct(x.shape, f32),
                jax.ShapeDtypeStruct((groups, n, *phi.shape[1:]), f32),
                jax.ShapeDtypeStruct((groups, n, *psi.shape[1:]), f32),
                jax.ShapeDtypeStruct((groups, n, _SCALARS), f32),
            ),
            grid=(groups * n,),
            in_specs=[tile, tile, tile, *weights],
            out_specs=[
                tile,
                pl.BlockSpec((None, None, *phi.shape[1:]), lambda p: (p // n, p % n, 0, 0)),
                pl.BlockSpec((None, None, *psi.shape[1:]), lambda p: (p // n, p % n, 0, 0)),
                pl.BlockSpec((None, None, _SCALARS), lambda p: (p // n, p % n, 0)),
            ],
            interpret=cfg.interpret,
            **extra,
        )(x, m, g, phi, psi, scalars)

    bwd.def_vmap(fold_batch_into_grid(bwd, 4))
    return fwd, bwd


# --- packing in XLA ------------------------------------------------------------------------------------------


def _pack_rows(a, rows_p: int, dp: int):
    """``[rows, d] -> [1, rows_p, Dp]`` float32, zero-padded."""
    rows, d = a.shape
    return jnp.pad(jnp.asarray(a, jnp.float32), ((0, rows_p - rows), (0, dp - d)))[None]


def _pack_tiles(x, mask, rows_p: int, dp: int):
    """The masked ``x`` and the float mask, packed."""
    return _pack_rows(jnp.where(mask, x, 0.0), rows_p, dp), _pack_rows(mask, rows_p, dp)


def _forward(cfg: _Cfg, rows_p: int, x, mask, phi, psi, scalars):
    rows, d = x.shape
    dp = pow2(d)
    (out,) = _calls(cfg)[0](*_pack_tiles(x, mask, rows_p, dp), phi[None], psi[None], scalars[None])
    return out[0, :rows, :d]


@partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _scores(cfg, rows_p, x, mask, phi, psi, scalars):
    return _forward(cfg, rows_p, x, mask, phi, psi, scalars)


def _scores_fwd(cfg, rows_p, x, mask, phi, psi, scalars):
    return _forward(cfg, rows_p, x, mask, phi, psi, scalars), (x, mask, phi, psi, scalars)


def _scores_bwd(cfg, rows_p, res, g):
    x, mask, phi, psi, scalars = res
    rows, d = x.shape
    dp = pow2(d)
    xs, ms = _pack_tiles(x, mask, rows_p, dp)
    g_x, g_phi, g_psi, g_s = _calls(cfg)[1](xs, ms, _pack_rows(g, rows_p, dp), phi[None], psi[None], scalars[None])
    return g_x[0, :rows, :d], None, g_phi[0].sum(0), g_psi[0].sum(0), g_s[0].sum(0)


_scores.defvjp(_scores_fwd, _scores_bwd)


def _row(v, width: int):
    return jnp.pad(jnp.asarray(v, jnp.float32), (0, width - v.shape[0]))


def _slope(mlp, i: int):
    return jnp.zeros((), jnp.float32) if mlp.skip is None else jnp.asarray(mlp.skip[i], jnp.float32)


def _pack_weights(phi1, phi2, psi, gamma):
    """``phi [8, Kp]``, ``psi [4, K3p]`` and ``scalars [8]`` from the MLPs' effective weights (differentiable: the
    kernel's weight gradients come back through these pads and stacks)."""
    kp, k3p = pow2(max(phi1.b1.shape[0], phi2.b1.shape[0])), pow2(psi.b1.shape[0])
    phi_rows = [phi1.w1[0], phi1.b1, phi1.w2, phi2.w1[0], phi2.b1, phi2.w2]
    phi = jnp.stack([_row(v, kp) for v in phi_rows] + [jnp.zeros(kp, jnp.float32)] * (_PHI_ROWS - len(phi_rows)))
    psi_packed = jnp.stack([_row(v, k3p) for v in (psi.w1[0], psi.w1[1], psi.b1, psi.w2)])
    scalars = [phi1.b2, _slope(phi1, 0), phi2.b2, psi.b2, _slope(psi, 0), _slope(psi, 1), gamma, 0.0]
    return phi, psi_packed, jnp.stack([jnp.asarray(s, jnp.float32) for s in scalars])


# --- the API -------------------------------------------------------------------------------------------------


def _check(x, phi1, phi2, psi, gamma) -> None:
    def fits(mlp, d: int) -> bool:
        k = jnp.shape(mlp.b1)
        ok = len(k) == 1 and jnp.shape(mlp.w1) == (d, *k) and jnp.shape(mlp.w2) == k and jnp.shape(mlp.b2) == ()
        return ok and (mlp.skip is None or jnp.shape(mlp.skip) == (d,))

    if jnp.ndim(x) < 1 or not (fits(phi1, 1) and fits(phi2, 1) and fits(psi, 2)) or jnp.shape(gamma) != ():
        raise ValueError(
            "adaptive_scores_pallas expects x [..., d], phi1 and phi2 with w1 [1, K], b1 [K], w2 [K], b2 [], skip "
            "[1] or None, psi with w1 [2, K], b1 [K], w2 [K], b2 [], skip [2] or None, and gamma []; got "
            f"x {jnp.shape(x)}, phi1 {_shapes(phi1)}, phi2 {_shapes(phi2)}, psi {_shapes(psi)}, "
            f"gamma {jnp.shape(gamma)}"
        )
    if phi2.skip is not None:
        raise ValueError("adaptive_scores_pallas: phi2 has no skip in the adaptive normaliser")


def _shapes(mlp) -> str:
    return "(" + ", ".join("None" if a is None else str(tuple(jnp.shape(a))) for a in mlp) + ")"


def adaptive_scores_pallas(
    x: jax.Array,
    mask: jax.Array | None,
    phi1,
    phi2,
    psi,
    gamma: jax.Array,
    *,
    pool: str = "sum",
    interpret: bool | None = None,
    rows: int | None = None,
    blocks: int = BLOCKS,
    num_warps: int = NUM_WARPS,
) -> jax.Array:
    """``AdaptiveSparsemax.scores`` (``gamma * G(x)`` over the last axis) as one Pallas kernel per pass; the same
    values up to float rounding, computed in float32, differentiable in ``x`` and every weight.

    Args:
      x: ``[..., d]`` logits (any leading axes).
      mask: bool, broadcastable to ``x``; True where allowed. None: all allowed.
      phi1, phi2, psi: the MLPs' effective weights, ``attention.MLPWeights`` (``ScalarMLP.weights``): ``w1 [d_in,
        K]``, ``b1 [K]``, ``w2 [K]``, ``b2 []`` and ``skip [d_in]`` slopes or None (none for ``phi2``); ``d_in`` 1
        for phi1 and phi2, 2 for psi (own, pooled).
      gamma: ``[]``, the scale (after its softplus).
      pool: "sum" or "mean" (``AdaptiveSparsemax.pool``).
      interpret: Pallas interpret mode; None: on the CPU only, else compiled (Triton on a GPU).
      rows: rows per tile, a power of two; None: ``max(1, ELEMENTS // Dp)``, ``Dp`` the row length padded to a
        power of two.
      blocks: tiles per backward program (a power of two), clipped to the tile count: the weight gradients'
        partial sums are one set per program.
      num_warps: Triton warps per program (compiled path only).

    Returns:
      ``[..., d]`` float32 scores (masked entries get a value too, meaningless, as in ``scores``).

    Raises:
      ValueError: if the shapes do not fit together, ``pool`` is unknown, or a tunable is not a power of two.
    """
    _check(x, phi1, phi2, psi, gamma)
    if pool not in ("sum", "mean"):
        raise ValueError(f"adaptive_scores_pallas: unknown pool {pool!r}; valid: sum, mean")
    for name, value in (("rows", 1 if rows is None else rows), ("blocks", blocks), ("num_warps", num_warps)):
        if not is_pow2(value):
            raise ValueError(f"adaptive_scores_pallas: {name} must be a power of two, got {value}")
    x = jnp.asarray(x, jnp.float32)
    mask = jnp.ones(x.shape, bool) if mask is None else jnp.broadcast_to(jnp.asarray(mask, bool), x.shape)
    d = x.shape[-1]
    flat = x.reshape(-1, d)
    r = int(rows) if rows is not None else max(1, ELEMENTS // pow2(d))
    tiles = -(-flat.shape[0] // r)
    span = min(int(blocks), pow2(tiles)) * r  # rows per backward program
    rows_p = max(1, -(-flat.shape[0] // span)) * span
    hidden = (int(phi1.b1.shape[0]), int(phi2.b1.shape[0]), int(psi.b1.shape[0]))
    if interpret is None:
        interpret = jax.default_backend() == "cpu"
    cfg = _Cfg(hidden, pool == "mean", r, span // r, bool(interpret), int(num_warps))
    packed = _pack_weights(phi1, phi2, psi, gamma)
    return _scores(cfg, rows_p, flat, mask.reshape(-1, d), *packed).reshape(x.shape)
