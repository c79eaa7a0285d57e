"""The adaptive normaliser's scalar MLPs as fused Pallas kernels: ``relu_mlp`` without its hidden layer in memory.

``swarm_mjx.nn.attention.relu_mlp`` computes ``sum_k w2_k relu(b1_k + x . w1[:, k])`` for every element of
``x [..., d]`` (d = 1 or 2, k over 16 or 64 hidden units): R*H*N^2 elements per hop and env, about 29M per
coverage-30 minibatch of 4096 samples. Written in XLA, whether the ``[..., hidden]`` layer reaches memory is up
to the backend's fusion; its hand-written backward materialises the hidden layer's gradient ``[E, hidden]``
before three thin dots. Here both passes are one kernel each, a block of elements per program with the
hidden layer in registers:

- forward: ``out[e] = sum_k w2_k relu(b1_k + sum_i x[e, i] w1[i, k])``;
- backward (recomputing the hidden layer), in one of two forms (``weight_grads``):

  - "sum" (the default): ``g_x[e, i]`` per element, and per program the partial sums of ``g_w1``, ``g_b1`` and
    ``g_w2`` over its block, added up in XLA afterwards (a few hundred floats per program). Those sums run along
    the element axis of the ``[BLOCK, K]`` tile: reductions across a program's threads in Triton, four per block.
  - "acc": the same one program per group as "dot", but each weight gradient summed elementwise into an
    ``[acc_block, K]`` accumulator carried over the group's blocks (a thread adds its own entries: no exchange
    between threads, no wasted products) and reduced along the element axis once per group, not once per block:
    ``d + 2`` accumulators in registers, so a small ``acc_block`` (``ACC_BLOCK``) keeps them from spilling. What
    the network uses on one GPU (``GNNConfig.normaliser_kernel="auto"``): 1.04x "sum" in a coverage-30 update on
    an H200.
  - "dot": ``g_x`` as before (a reduction along the hidden axis, as the forward's), and the weight gradients as
    matrix products, which Triton lowers to ``tl.dot``: with ``L [16, BLOCK]`` whose rows are ``x_0 .. x_{d-1}``,
    ones and zeros, ``L @ g_pre`` gives ``g_w1`` (rows ``0 .. d-1``) and ``g_b1`` (row ``d``); with ``M [16,
    BLOCK]`` holding ``g`` in row ``d + 1``, ``M @ relu(pre)`` gives ``g_w2`` there (``L`` and ``M`` are built in
    the kernel from ``iota`` and ``where``: stacked in XLA they would multiply the bytes read). The two products
    share one ``[16, K]`` accumulator (their nonzero rows are disjoint, so the sum is exact), carried in registers
    while one program loops over every block of its group (``fori_loop``); each group writes one ``[16, K]``
    result, not one per block: about 16 MB per call of ``psi`` at coverage-30 and 4096 samples where "sum" writes
    120 MB of partials. The dots run at ``Precision.HIGHEST`` (IEEE float32 in Triton, not TF32), so the
    gradients are float32 sums like "sum"'s, equal up to rounding. A group longer than ``blocks`` blocks (a large
    unbatched call) is split into groups of at most that many, sharing the weights, so the grid keeps enough
    programs; 29 blocks (one env of coverage-30) fit the default 32 in one.

Layout: elements are grouped, ``x [G, d, E]`` with one weight set per group (``w1 [G, d, K]``, ``b1``, ``w2
[G, K]``); each group's ``E`` is padded to a multiple of ``BLOCK`` with zeros, which the backward's zero
cotangents keep out of every weight gradient. Under ``jax.vmap`` every batch axis is folded into ``G``
(``pallas_grid.fold_batch_into_grid``; unbatched weights are broadcast), so the grid stays one flat axis
(CUDA's y and z grid axes stop at 65,535 programs) and a program's block never mixes two batch members: the
weight gradients come out per batch member, as ``vmap`` of the backward must give them.

Triton constraints respected (so that ``interpret=False`` can compile on a GPU): power-of-two block shapes
(``BLOCK``, ``d`` in {1, 2}, ``K`` padded to a power of two with zero weights, which add nothing), inputs
padded in XLA beforehand, only elementwise arithmetic, ``where`` and ``sum`` reductions along either axis of a
``[BLOCK, K]`` tile; for "dot" also ``tl.dot`` on ``[16, BLOCK] x [BLOCK, K]`` (every dimension a power of two
and at least 16: ``K`` is padded to 16 at least, ``block`` must be 16 or more), ``iota``, a ``fori_loop`` and
loads and stores of a group's blocks at dynamic offsets (a group's own block shape ``[d, E]`` need not be a
power of two: only what is loaded or stored must be). Verified on the CPU: the values in interpret mode against
the XLA version (tests/test_nn.py, tests/test_mlp_pallas.py) and that the compiled path lowers through Pallas's
Triton backend. On one H200 (2026-12-20) it compiled and
trained coverage-30 sparse at 4096 envs (docs/BENCHMARKS.md); ``bench/normaliser_mlp.py`` times it alone against
the XLA forms, over ``block`` and ``num_warps``, for the GPU to choose the defaults. The "dot" backward is
verified on the CPU only (interpret mode and the lowering to Triton IR), not yet compiled or timed on a GPU.
"""

from __future__ import annotations

from functools import cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from swarm_mjx.pallas_grid import fold_batch_into_grid, pow2, triton_options

__all__ = ["ACC_BLOCK", "BLOCK", "BLOCKS", "LAYOUTS", "WEIGHT_GRADS", "relu_mlp_pallas"]

BLOCK = 128  # elements per program (coverage-30's 3600 per env and head set pad to 3712: 3% waste)
NUM_WARPS = 4  # Triton warps per program; to be tuned on a GPU
ACC_BLOCK = 16  # "acc": elements per step of the backward's loop (4 accumulators [16, 64] for psi: 16 KB a program;
# on an H200 psi's backward took 4.55 ms at 16 against 4.85 ms at 32, 4 warps; docs/BENCHMARKS.md 2026-12-21)
BLOCKS = 32  # "dot": most blocks one backward program loops over (coverage-30's 29 per env: one program per env)
LAYOUTS: tuple[str, ...] = ("elements", "hidden")
"""A block's tile of elements by hidden units: ``[BLOCK, K]`` ("elements") or ``[K, BLOCK]`` ("hidden")."""
WEIGHT_GRADS: tuple[str, ...] = ("sum", "dot", "acc")
"""How the backward sums the weight gradients: element-axis reductions per block ("sum"), ``tl.dot``s ("dot") or
elementwise accumulators reduced once per group ("acc")."""
_ROWS = 16  # rows of the dots' left operands: Triton's dot needs every dimension >= 16


class _Tile(NamedTuple):
    """How a block's ``[elements, hidden]`` tile is laid out: ``LAYOUTS``' "elements" (``[BLOCK, K]``: the hidden
    axis last) or "hidden" (``[K, BLOCK]``: the elements last, the axis Triton spreads threads along first, so
    the sums over the hidden units stay within a thread)."""

    hidden_major: bool

    @property
    def hidden_axis(self) -> int:
        return 0 if self.hidden_major else 1

    @property
    def element_axis(self) -> int:
        return 1 - self.hidden_axis

    def per_element(self, v):  # [BLOCK] -> broadcast over the hidden units
        return v[None, :] if self.hidden_major else v[:, None]

    def per_unit(self, w):  # [K] -> broadcast over the elements
        return w[:, None] if self.hidden_major else w[None, :]

    def zeros(self, block: int, k: int):
        return jnp.zeros((k, block) if self.hidden_major else (block, k), jnp.float32)


_ELEMENT_MAJOR = _Tile(False)


def _tile(layout: str) -> _Tile:
    return _Tile(layout == "hidden")


def _pre(x_ref, w1_ref, b1_ref, t: _Tile):
    """The hidden layer's pre-activations (a ``t`` tile) of one block, and its inputs ``[BLOCK]`` per column."""
    xs = [x_ref[i, :] for i in range(x_ref.shape[0])]
    pre = t.per_unit(b1_ref[...])
    for i, xi in enumerate(xs):
        pre = pre + t.per_element(xi) * t.per_unit(w1_ref[i, :])
    return xs, pre


def _fwd_kernel(x_ref, w1_ref, b1_ref, w2_ref, o_ref, *, t: _Tile):
    _, pre = _pre(x_ref, w1_ref, b1_ref, t)
    o_ref[...] = jnp.sum(jnp.maximum(pre, 0.0) * t.per_unit(w2_ref[...]), axis=t.hidden_axis)


def _bwd_kernel(x_ref, g_ref, w1_ref, b1_ref, w2_ref, gx_ref, gw1_ref, gb1_ref, gw2_ref, *, t: _Tile):
    xs, pre = _pre(x_ref, w1_ref, b1_ref, t)
    g = t.per_element(g_ref[...])
    g_pre = jnp.where(pre > 0, g * t.per_unit(w2_ref[...]), 0.0)  # a tile
    for i, xi in enumerate(xs):
        gx_ref[i, :] = jnp.sum(g_pre * t.per_unit(w1_ref[i, :]), axis=t.hidden_axis)
        gw1_ref[i, :] = jnp.sum(t.per_element(xi) * g_pre, axis=t.element_axis)
    gb1_ref[...] = jnp.sum(g_pre, axis=t.element_axis)
    gw2_ref[...] = jnp.sum(g * jnp.maximum(pre, 0.0), axis=t.element_axis)


def _group_block(x_ref, g_ref, w1_ref, b1_ref, w2_ref, gx_ref, j, block: int, t: _Tile = _ELEMENT_MAJOR):
    """Block ``j`` of a group in the looped backwards: its ``g_x`` written, and (inputs ``[block]`` per column,
    cotangent ``[block]``, pre-activations and their cotangent, ``t`` tiles) returned for the weight gradients."""
    d = w1_ref.shape[0]
    w1 = [t.per_unit(w1_ref[i, :]) for i in range(d)]
    cols = pl.ds(pl.multiple_of(j * block, block), block)
    xs = [x_ref[i, cols] for i in range(d)]
    g = g_ref[cols]
    pre = t.per_unit(b1_ref[...])
    for xi, w in zip(xs, w1, strict=True):
        pre = pre + t.per_element(xi) * w
    g_pre = jnp.where(pre > 0, t.per_element(g) * t.per_unit(w2_ref[...]), 0.0)
    for i, w in enumerate(w1):
        gx_ref[i, cols] = jnp.sum(g_pre * w, axis=t.hidden_axis)
    return xs, g, pre, g_pre


def _bwd_dot_kernel(x_ref, g_ref, w1_ref, b1_ref, w2_ref, gx_ref, gw_ref, *, block: int):
    """One group: ``g_x`` of each of its blocks, and ``gw [16, K]`` = ``g_w1`` (rows ``0 .. d-1``), ``g_b1`` (row
    ``d``) and ``g_w2`` (row ``d + 1``) summed over all its blocks by two ``tl.dot``s a block."""
    d, k = w1_ref.shape
    rows = jax.lax.broadcasted_iota(jnp.int32, (_ROWS, block), 0)
    dot = partial(jnp.dot, precision=jax.lax.Precision.HIGHEST, preferred_element_type=jnp.float32)

    def step(j, acc):
        xs, g, pre, g_pre = _group_block(x_ref, g_ref, w1_ref, b1_ref, w2_ref, gx_ref, j, block)
        lhs = jnp.where(rows == d, 1.0, 0.0)  # [16, block]: x_0 .. x_{d-1}, ones, zeros
        for i, xi in enumerate(xs):
            lhs = jnp.where(rows == i, xi[None, :], lhs)
        lhs_g = jnp.where(rows == d + 1, g[None, :], 0.0)
        return acc + dot(lhs, g_pre) + dot(lhs_g, jnp.maximum(pre, 0.0))

    gw_ref[...] = jax.lax.fori_loop(0, x_ref.shape[-1] // block, step, jnp.zeros((_ROWS, k), jnp.float32))


def _bwd_acc_kernel(x_ref, g_ref, w1_ref, b1_ref, w2_ref, gx_ref, gw_ref, *, block: int, t: _Tile):
    """One group, as ``_bwd_dot_kernel`` but the weight gradients summed elementwise: ``d + 2`` accumulators
    (``t`` tiles of ``block`` elements) carried over the group's blocks (each thread adds its own entries, no
    exchange between threads), reduced along the element axis once at the end into ``gw``'s rows ``0 .. d+1``
    (the rest left unwritten: the caller reads those rows only)."""
    d, k = w1_ref.shape

    def step(j, acc):
        xs, g, pre, g_pre = _group_block(x_ref, g_ref, w1_ref, b1_ref, w2_ref, gx_ref, j, block, t)
        g = t.per_element(g)
        grads = [t.per_element(xi) * g_pre for xi in xs] + [g_pre, g * jnp.maximum(pre, 0.0)]
        return tuple(a + b for a, b in zip(acc, grads, strict=True))

    zero = tuple(t.zeros(block, k) for _ in range(d + 2))
    acc = jax.lax.fori_loop(0, x_ref.shape[-1] // block, step, zero)
    for i, a in enumerate(acc):
        gw_ref[i, :] = jnp.sum(a, axis=t.element_axis)


@cache
def _calls(interpret: bool, block: int = BLOCK, num_warps: int = NUM_WARPS, layout: str = "elements"):
    """The forward ``(x [G, d, E], w1 [G, d, K], b1 [G, K], w2 [G, K]) -> (out [G, E],)`` and the backward
    ``(x, g [G, E], w1, b1, w2) -> (g_x [G, d, E], g_w1 [G, nb, d, K], g_b1 [G, nb, K], g_w2 [G, nb, K])``,
    ``E`` a multiple of ``block`` (``nb = E / block`` blocks per group), one program per block."""
    extra = triton_options(interpret, num_warps)
    t = _tile(layout)

    def specs(x, nb):  # a block of elements: of x [G, d, E] and of a [G, E] array
        elems = pl.BlockSpec((None, x.shape[1], block), lambda p: (p // nb, 0, p % nb))
        vec = pl.BlockSpec((None, block), lambda p: (p // nb, p % nb))
        return elems, vec

    def weight_specs(w1, nb):
        d, k = w1.shape[1:]
        return [
            pl.BlockSpec((None, d, k), lambda p: (p // nb, 0, 0)),
            pl.BlockSpec((None, k), lambda p: (p // nb, 0)),
            pl.BlockSpec((None, k), lambda p: (p // nb, 0)),
        ]

    @jax.custom_batching.custom_vmap
    def fwd(x, w1, b1, w2):
        groups, _, e = x.shape
        nb = e // block
        elems, vec = specs(x, nb)
        out = pl.pallas_call(
            partial(_fwd_kernel, t=t),
            out_shape=jax.ShapeDtypeStruct((groups, e), jnp.float32),
            grid=(groups * nb,),
            in_specs=[elems, *weight_specs(w1, nb)],
            out_specs=vec,
            interpret=interpret,
            **extra,
        )(x, w1, b1, w2)
        return (out,)

    fwd.def_vmap(fold_batch_into_grid(fwd, 1))

    @jax.custom_batching.custom_vmap
    def bwd(x, g, w1, b1, w2):
        groups, d, e = x.shape
        k = w1.shape[-1]
        nb = e // block
        elems, vec = specs(x, nb)
        part = pl.BlockSpec((None, None, k), lambda p: (p // nb, p % nb, 0))
        f32 = jnp.float32
        return pl.pallas_call(
            partial(_bwd_kernel, t=t),
            out_shape=(
                jax.ShapeDtypeStruct((groups, d, e), f32),
                jax.ShapeDtypeStruct((groups, nb, d, k), f32),
                jax.ShapeDtypeStruct((groups, nb, k), f32),
                jax.ShapeDtypeStruct((groups, nb, k), f32),
            ),
            grid=(groups * nb,),
            in_specs=[elems, vec, *weight_specs(w1, nb)],
            out_specs=[elems, pl.BlockSpec((None, None, d, k), lambda p: (p // nb, p % nb, 0, 0)), part, part],
            interpret=interpret,
            **extra,
        )(x, g, w1, b1, w2)

    bwd.def_vmap(fold_batch_into_grid(bwd, 4))
    return fwd, bwd


@cache
def _dot_call(
    interpret: bool, block: int = BLOCK, num_warps: int = NUM_WARPS, form: str = "dot", layout: str = "elements"
):
    """The "dot" (or "acc") backward ``(x [G, d, E], g [G, E], w1 [G, d, K], b1 [G, K], w2 [G, K]) -> (g_x
    [G, d, E], gw [G, 16, K])``, ``E`` a multiple of ``block``, one program per group looping over its ``E /
    block`` blocks; ``gw``'s rows: ``g_w1`` (``0 .. d-1``), ``g_b1`` (``d``), ``g_w2`` (``d + 1``), then zeros
    ("dot") or unwritten ("acc")."""
    extra = triton_options(interpret, num_warps)
    kernel = _bwd_dot_kernel if form == "dot" else partial(_bwd_acc_kernel, t=_tile(layout))

    @jax.custom_batching.custom_vmap
    def bwd(x, g, w1, b1, w2):
        groups, d, e = x.shape
        k = w1.shape[-1]
        group = [
            pl.BlockSpec((None, d, e), lambda p: (p, 0, 0)),
            pl.BlockSpec((None, e), lambda p: (p, 0)),
            pl.BlockSpec((None, d, k), lambda p: (p, 0, 0)),
            pl.BlockSpec((None, k), lambda p: (p, 0)),
            pl.BlockSpec((None, k), lambda p: (p, 0)),
        ]
        return pl.pallas_call(
            partial(kernel, block=block),
            out_shape=(
                jax.ShapeDtypeStruct((groups, d, e), jnp.float32),
                jax.ShapeDtypeStruct((groups, _ROWS, k), jnp.float32),
            ),
            grid=(groups,),
            in_specs=group,
            out_specs=[group[0], pl.BlockSpec((None, _ROWS, k), lambda p: (p, 0, 0))],
            interpret=interpret,
            **extra,
        )(x, g, w1, b1, w2)

    bwd.def_vmap(fold_batch_into_grid(bwd, 2))
    return bwd


def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def _pack(x, w1, b1, w2, block: int, hidden: int | None = None, blocks: int | None = None):
    """Flat, padded kernel operands from ``relu_mlp``'s ``x [..., d]``, ``w1 [d, K]``, ``b1 [K]``, ``w2 [K]``:
    ``x [G, d, E]`` and the weights ``[G, ...]`` (``hidden`` units, default ``K`` padded to a power of two),
    one group unless ``blocks`` caps a group's length at that many blocks (the elements then split over the
    fewest groups that fit, the weights shared); and the element count."""
    d, k = w1.shape
    kp = pow2(k) if hidden is None else hidden
    flat = jnp.asarray(x, jnp.float32).reshape(-1, d).T  # [d, E]
    e = flat.shape[1]
    groups = 1 if blocks is None else max(1, _ceil_div(e, blocks * block))
    ep = max(1, _ceil_div(_ceil_div(e, groups), block)) * block  # per group
    xs = jnp.pad(flat, ((0, 0), (0, groups * ep - e)))
    xs = xs[None] if groups == 1 else xs.reshape(d, groups, ep).transpose(1, 0, 2)
    pad_k = (0, kp - k)
    w = (
        jnp.pad(jnp.asarray(w1, jnp.float32), ((0, 0), pad_k)),
        jnp.pad(jnp.asarray(b1, jnp.float32), pad_k),
        jnp.pad(jnp.asarray(w2, jnp.float32), pad_k),
    )
    return xs, tuple(jnp.broadcast_to(a, (groups, *a.shape)) for a in w), e


def _forward(x, w1, b1, w2, opts):
    interpret, block, num_warps, *_, layout = opts
    xs, w, e = _pack(x, w1, b1, w2, block)
    (out,) = _calls(interpret, block, num_warps, layout)[0](xs, *w)
    return out[0, :e].reshape(x.shape[:-1]).astype(jnp.result_type(x, w1))


@partial(jax.custom_vjp, nondiff_argnums=(4,))
def _relu_mlp(x, w1, b1, w2, opts):
    return _forward(x, w1, b1, w2, opts)


def _relu_mlp_fwd(x, w1, b1, w2, opts):
    return _forward(x, w1, b1, w2, opts), (x, w1, b1, w2)


def _relu_mlp_bwd(opts, res, g):
    interpret, block, num_warps, weight_grads, *_, layout = opts
    if weight_grads in ("dot", "acc"):
        return _relu_mlp_bwd_dot(opts, res, g)
    x, w1, b1, w2 = res
    k = w1.shape[1]
    xs, w, e = _pack(x, w1, b1, w2, block)
    gs = jnp.pad(jnp.asarray(g, jnp.float32).reshape(1, -1), ((0, 0), (0, xs.shape[-1] - e)))
    g_x, g_w1, g_b1, g_w2 = _calls(interpret, block, num_warps, layout)[1](xs, gs, *w)
    g_x = g_x[0, :, :e].T.reshape(x.shape).astype(x.dtype)
    return (
        g_x,
        g_w1[0].sum(0)[:, :k].astype(w1.dtype),
        g_b1[0].sum(0)[:k].astype(b1.dtype),
        g_w2[0].sum(0)[:k].astype(w2.dtype),
    )


def _relu_mlp_bwd_dot(opts, res, g):
    x, w1, b1, w2 = res
    d, k = w1.shape
    interpret, block, num_warps, form, blocks, acc_block, layout = opts
    if form == "acc":  # its loop steps over acc_block elements; a group spans as many elements as "dot"'s
        blocks, block = max(1, blocks * block // acc_block), acc_block
    xs, w, e = _pack(x, w1, b1, w2, block, hidden=max(_ROWS, pow2(k)), blocks=blocks)
    groups, _, ep = xs.shape
    gs = jnp.pad(jnp.asarray(g, jnp.float32).reshape(-1), (0, groups * ep - e)).reshape(groups, ep)
    g_x, gw = _dot_call(interpret, block, num_warps, form, layout)(xs, gs, *w)
    gw = gw[:, : d + 2]  # "acc" leaves the rows past d + 1 unwritten
    g_x = g_x.transpose(1, 0, 2).reshape(d, -1)[:, :e].T.reshape(x.shape).astype(x.dtype)
    gw = gw.sum(0)  # over the groups: [16, K]
    return g_x, gw[:d, :k].astype(w1.dtype), gw[d, :k].astype(b1.dtype), gw[d + 1, :k].astype(w2.dtype)


_relu_mlp.defvjp(_relu_mlp_fwd, _relu_mlp_bwd)


def relu_mlp_pallas(
    x: jax.Array,
    w1: jax.Array,
    b1: jax.Array,
    w2: jax.Array,
    interpret: bool | None = None,
    block: int = BLOCK,
    num_warps: int = NUM_WARPS,
    weight_grads: str = "sum",
    blocks: int = BLOCKS,
    acc_block: int = ACC_BLOCK,
    layout: str = "elements",
) -> jax.Array:
    """``attention.relu_mlp`` (``[..., d] -> [...]``) as a Pallas kernel per pass; same values up to float
    rounding, computed in float32.

    Args:
      x: ``[..., d]``.
      w1: ``[d, K]``; b1: ``[K]``; w2: ``[K]``.
      interpret: Pallas interpret mode (any backend); None: on the CPU only, else compiled (Triton on a GPU).
      block: elements per program, a power of two (``bench/normaliser_mlp.py`` times the choices on a GPU); for
        ``weight_grads="dot"`` 16 at least (the dots' inner dimension).
      num_warps: Triton warps per program (compiled path only).
      weight_grads: how the backward sums the weight gradients over a block (``WEIGHT_GRADS``): "sum", reductions
        along the element axis and per-block partials; or "dot", ``tl.dot``s at ``Precision.HIGHEST`` (IEEE
        float32) accumulated over a group's blocks by one program; or "acc", the same program with elementwise
        accumulators reduced once per group (the module's docstring). The same forward.
      blocks: for "dot" and "acc", the most blocks (of ``block`` elements) one backward program loops over (a
        positive integer).
      acc_block: for "acc", the elements one step of the backward's loop adds (its accumulators' height), a power
        of two: ``d + 2`` accumulators ``[acc_block, K]`` live in registers; the forward keeps ``block``.
      layout: how a block's tile of elements by hidden units is laid out (``LAYOUTS``): "elements" (``[block,
        K]``, the default) or "hidden" (``[K, block]``, for the forward and the "sum" and "acc" backwards; an
        experiment, not yet compiled by Triton or timed: with the elements last, Triton's threads run along them
        and the sums over the hidden units need no exchange between threads). The same values.

    Raises:
      ValueError: if the shapes do not fit together, ``block`` is not a power of two, ``weight_grads`` is not
        one of ``WEIGHT_GRADS``, or (for "dot") ``block`` is under 16, or (for "dot" and "acc") ``d`` is over 14 or
        ``blocks`` under 1.
    """
    if w1.ndim != 2 or b1.shape != (w1.shape[1],) or w2.shape != (w1.shape[1],) or x.shape[-1:] != w1.shape[:1]:
        raise ValueError(
            "relu_mlp_pallas expects x [..., d], w1 [d, K], b1 [K], w2 [K]; got "
            f"x {x.shape}, w1 {w1.shape}, b1 {b1.shape}, w2 {w2.shape}"
        )
    if block < 1 or block & (block - 1):
        raise ValueError(f"relu_mlp_pallas: block must be a power of two, got {block}")
    if weight_grads not in WEIGHT_GRADS:
        raise ValueError(f"relu_mlp_pallas: unknown weight_grads {weight_grads!r}; valid: {', '.join(WEIGHT_GRADS)}")
    if weight_grads == "dot" and block < _ROWS:
        raise ValueError(f"relu_mlp_pallas: weight_grads='dot' needs block >= {_ROWS} (Triton's dot), got {block}")
    if weight_grads in ("dot", "acc"):
        if w1.shape[0] > _ROWS - 2:
            raise ValueError(
                f"relu_mlp_pallas: weight_grads={weight_grads!r} takes d <= {_ROWS - 2} inputs (d + 2 rows of its "
                f"[{_ROWS}, K] result), got d = {w1.shape[0]}"
            )
        if blocks < 1:
            raise ValueError(f"relu_mlp_pallas: blocks must be a positive integer, got {blocks}")
    if weight_grads == "acc" and (acc_block < 1 or acc_block & (acc_block - 1)):
        raise ValueError(f"relu_mlp_pallas: acc_block must be a power of two, got {acc_block}")
    if layout not in LAYOUTS or (layout == "hidden" and weight_grads == "dot"):
        raise ValueError(
            f"relu_mlp_pallas: layout must be one of {', '.join(map(repr, LAYOUTS))} ('hidden' not with "
            f"weight_grads='dot'), got {layout!r} with weight_grads={weight_grads!r}"
        )
    if interpret is None:
        interpret = jax.default_backend() == "cpu"
    opts = (bool(interpret), int(block), int(num_warps), weight_grads, int(blocks), int(acc_block), layout)
    return _relu_mlp(x, w1, b1, w2, opts)
