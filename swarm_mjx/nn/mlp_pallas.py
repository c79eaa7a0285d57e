"""The adaptive normaliser's scalar MLPs as fused Pallas kernels: ``relu_mlp`` without its hidden layer in memory.

``swarm_mjx.nn.attention.relu_mlp`` computes ``sum_k w2_k relu(b1_k + x . w1[:, k])`` for every element of
``x [..., d]`` (d = 1 or 2, k over 16 or 64 hidden units): R*H*N^2 elements per hop and env, about 29M per
coverage-30 minibatch of 4096 samples. Written in XLA, whether the ``[..., hidden]`` layer reaches memory is up
to the backend's fusion; its hand-written backward materialises the hidden layer's gradient ``[E, hidden]``
before three thin dots. Here both passes are one kernel each, a block of elements per program with the
hidden layer in registers:

- forward: ``out[e] = sum_k w2_k relu(b1_k + sum_i x[e, i] w1[i, k])``;
- backward (recomputing the hidden layer): ``g_x[e, i]`` per element, and per program the partial sums of
  ``g_w1``, ``g_b1`` and ``g_w2`` over its block, added up in XLA afterwards (a few hundred floats per program).

Layout: elements are grouped, ``x [G, d, E]`` with one weight set per group (``w1 [G, d, K]``, ``b1``, ``w2
[G, K]``); each group's ``E`` is padded to a multiple of ``BLOCK`` with zeros, which the backward's zero
cotangents keep out of every weight gradient. Under ``jax.vmap`` every batch axis is folded into ``G``
(``pallas_grid.fold_batch_into_grid``; unbatched weights are broadcast), so the grid stays one flat axis
(CUDA's y and z grid axes stop at 65,535 programs) and a program's block never mixes two batch members: the
weight gradients come out per batch member, as ``vmap`` of the backward must give them.

Triton constraints respected (so that ``interpret=False`` can compile on a GPU): power-of-two block shapes
(``BLOCK``, ``d`` in {1, 2}, ``K`` padded to a power of two with zero weights, which add nothing), inputs
padded in XLA beforehand, only elementwise arithmetic, ``where`` and ``sum`` reductions along either axis of a
``[BLOCK, K]`` tile. Verified on the CPU: the values in interpret mode against the XLA version (tests/test_nn.py)
and that the compiled path lowers through Pallas's Triton backend. On one H200 (2026-12-20) it compiled and
trained coverage-30 sparse at 4096 envs (docs/BENCHMARKS.md); ``bench/normaliser_mlp.py`` times it alone against
the XLA forms, over ``block`` and ``num_warps``, for the GPU to choose the defaults.
"""

from __future__ import annotations

from functools import cache, partial

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from swarm_mjx.pallas_grid import fold_batch_into_grid, pow2, triton_options

__all__ = ["BLOCK", "relu_mlp_pallas"]

BLOCK = 128  # elements per program (coverage-30's 3600 per env and head set pad to 3712: 3% waste)
NUM_WARPS = 4  # Triton warps per program; to be tuned on a GPU


def _pre(x_ref, w1_ref, b1_ref):
    """The hidden layer's pre-activations ``[BLOCK, K]`` of one block, and its inputs ``[BLOCK]`` per column."""
    xs = [x_ref[i, :] for i in range(x_ref.shape[0])]
    pre = b1_ref[...][None, :]
    for i, xi in enumerate(xs):
        pre = pre + xi[:, None] * w1_ref[i, :][None, :]
    return xs, pre


def _fwd_kernel(x_ref, w1_ref, b1_ref, w2_ref, o_ref):
    _, pre = _pre(x_ref, w1_ref, b1_ref)
    o_ref[...] = jnp.sum(jnp.maximum(pre, 0.0) * w2_ref[...][None, :], axis=1)


def _bwd_kernel(x_ref, g_ref, w1_ref, b1_ref, w2_ref, gx_ref, gw1_ref, gb1_ref, gw2_ref):
    xs, pre = _pre(x_ref, w1_ref, b1_ref)
    g = g_ref[...]
    g_pre = jnp.where(pre > 0, g[:, None] * w2_ref[...][None, :], 0.0)  # [BLOCK, K]
    for i, xi in enumerate(xs):
        gx_ref[i, :] = jnp.sum(g_pre * w1_ref[i, :][None, :], axis=1)
        gw1_ref[i, :] = jnp.sum(xi[:, None] * g_pre, axis=0)
    gb1_ref[...] = jnp.sum(g_pre, axis=0)
    gw2_ref[...] = jnp.sum(g[:, None] * jnp.maximum(pre, 0.0), axis=0)


@cache
def _calls(interpret: bool, block: int = BLOCK, num_warps: int = NUM_WARPS):
    """The forward ``(x [G, d, E], w1 [G, d, K], b1 [G, K], w2 [G, K]) -> (out [G, E],)`` and the backward
    ``(x, g [G, E], w1, b1, w2) -> (g_x [G, d, E], g_w1 [G, nb, d, K], g_b1 [G, nb, K], g_w2 [G, nb, K])``,
    ``E`` a multiple of ``block`` (``nb = E / block`` blocks per group), one program per block."""
    extra = triton_options(interpret, num_warps)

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
            _fwd_kernel,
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
            _bwd_kernel,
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


def _pack(x, w1, b1, w2, block: int):
    """Flat, padded kernel operands (one group) from ``relu_mlp``'s ``x [..., d]``, ``w1 [d, K]``, ``b1 [K]``,
    ``w2 [K]``; and the element count."""
    d, k = w1.shape
    kp = pow2(k)
    flat = jnp.asarray(x, jnp.float32).reshape(-1, d).T  # [d, E]
    e = flat.shape[1]
    ep = max(block, -(-e // block) * block)
    xs = jnp.pad(flat, ((0, 0), (0, ep - e)))[None]
    pad_k = (0, kp - k)
    w = (
        jnp.pad(jnp.asarray(w1, jnp.float32), ((0, 0), pad_k))[None],
        jnp.pad(jnp.asarray(b1, jnp.float32), pad_k)[None],
        jnp.pad(jnp.asarray(w2, jnp.float32), pad_k)[None],
    )
    return xs, w, e


def _forward(x, w1, b1, w2, opts):
    xs, w, e = _pack(x, w1, b1, w2, opts[1])
    (out,) = _calls(*opts)[0](xs, *w)
    return out[0, :e].reshape(x.shape[:-1]).astype(jnp.result_type(x, w1))


@partial(jax.custom_vjp, nondiff_argnums=(4,))
def _relu_mlp(x, w1, b1, w2, opts):
    return _forward(x, w1, b1, w2, opts)


def _relu_mlp_fwd(x, w1, b1, w2, opts):
    return _forward(x, w1, b1, w2, opts), (x, w1, b1, w2)


def _relu_mlp_bwd(opts, res, g):
    x, w1, b1, w2 = res
    d, k = w1.shape
    xs, w, e = _pack(x, w1, b1, w2, opts[1])
    gs = jnp.pad(jnp.asarray(g, jnp.float32).reshape(1, -1), ((0, 0), (0, xs.shape[-1] - e)))
    g_x, g_w1, g_b1, g_w2 = _calls(*opts)[1](xs, gs, *w)
    g_x = g_x[0, :, :e].T.reshape(x.shape).astype(x.dtype)
    return (
        g_x,
        g_w1[0].sum(0)[:, :k].astype(w1.dtype),
        g_b1[0].sum(0)[:k].astype(b1.dtype),
        g_w2[0].sum(0)[:k].astype(w2.dtype),
    )


_relu_mlp.defvjp(_relu_mlp_fwd, _relu_mlp_bwd)


def relu_mlp_pallas(
    x: jax.Array,
    w1: jax.Array,
    b1: jax.Array,
    w2: jax.Array,
    interpret: bool | None = None,
    block: int = BLOCK,
    num_warps: int = NUM_WARPS,
) -> jax.Array:
    """``attention.relu_mlp`` (``[..., d] -> [...]``) as a Pallas kernel per pass; same values up to float
    rounding, computed in float32.

    Args:
      x: ``[..., d]``.
      w1: ``[d, K]``; b1: ``[K]``; w2: ``[K]``.
      interpret: Pallas interpret mode (any backend); None: on the CPU only, else compiled (Triton on a GPU).
      block: elements per program, a power of two (``bench/normaliser_mlp.py`` times the choices on a GPU).
      num_warps: Triton warps per program (compiled path only).

    Raises:
      ValueError: if the shapes do not fit together, or ``block`` is not a power of two.
    """
    if w1.ndim != 2 or b1.shape != (w1.shape[1],) or w2.shape != (w1.shape[1],) or x.shape[-1:] != w1.shape[:1]:
        raise ValueError(
            "relu_mlp_pallas expects x [..., d], w1 [d, K], b1 [K], w2 [K]; got "
            f"x {x.shape}, w1 {w1.shape}, b1 {b1.shape}, w2 {w2.shape}"
        )
    if block < 1 or block & (block - 1):
        raise ValueError(f"relu_mlp_pallas: block must be a power of two, got {block}")
    if interpret is None:
        interpret = jax.default_backend() == "cpu"
    return _relu_mlp(x, w1, b1, w2, (bool(interpret), int(block), int(num_warps)))
