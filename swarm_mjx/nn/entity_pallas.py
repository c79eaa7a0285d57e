"""The agent-to-entity path as fused Pallas kernels: entity encodings that never reach memory.

Per environment, N agents each see M entities of F features (coverage-30: N = M = 30, F = 2); the entity
encoder ``x = relu(relu(e @ w1 + b1) @ w2 + b2)`` gives every (agent, entity) pair a D = 128 encoding, and the
attention consumes ``x [N, M, D]`` twice, through the logits and the pooled values. Written in XLA, ``x``,
its hidden layer and their gradients are ``[N, M, D]`` float32 tensors in memory (460 KB per env each, several
times per pass): the bytes XLA's cost analysis puts first. Here the encoder and each contraction that
consumes it are one kernel per pass, the encodings in registers:

- ``encoded_logits(e, w1, b1, w2, b2, qk) -> [N, H, M]``: ``logits[n, h, m] = sum_d qk[n, h, d] x[n, m, d]``;
- ``encoded_pool(e, w1, b1, w2, b2, w) -> [N, H, D]``: ``pooled[n, h, d] = sum_m w[n, h, m] x[n, m, d]``;
- their backward (a ``jax.custom_vjp`` each) recomputes the hidden layer and ``x`` and gives the gradients of
  every input: ``g_e`` and ``g_qk`` (or ``g_w``) per pair, and per program the partial sums of ``g_w1``,
  ``g_b1``, ``g_w2`` and ``g_b2`` over its blocks, added up in XLA afterwards. The two ops are each other's
  adjoint in their last argument: the pool's backward for ``w`` is the logits' contraction and vice versa.

Layout: a block is ``A`` whole agents with their ``Mp`` entities (M padded to a power of two), ``P = A * Mp``
pairs (``pairs``, default 128: coverage-30's 32 padded entities make 4 agents a block), so every per-agent
output (a logits row, pooled, ``g_qk``) is complete within one program. Pairs lie along the last axis
(``e [G, Fp, Np * Mp]``, the attention weights, logits and their cotangents ``[G, Hp, Np * Mp]``), agent-head rows
along the first (``qk``, pooled and their cotangents ``[G, Np * Hp, D]``). A block's ``[P, D]`` tiles: the
first layer as ``F`` outer-product updates (F is 2..8), ``h1 @ w2`` as one ``dot`` (Pallas's Triton ``dot``,
formerly ``pl.dot``), and each contraction as one ``dot`` with an agent-block-diagonal ``[A * Hp, P]`` operand
built in registers (the weights or cotangents of head ``h`` of agent ``a`` in row ``a * Hp + h``, zero off the
agent's own pairs). Padding, all in XLA beforehand: entities to ``Mp`` and features to ``Fp`` with zeros,
heads to ``Hp`` (so that ``A * Hp >= 16``) and agents to a multiple of ``A * blocks`` with zeros. A padded
pair's encoding is not zero (``relu(b...)``), so it is kept out of everything by what it meets: its logits are
sliced off, its attention weight and its logits cotangent are zero, so it adds nothing to pooled, to ``g_x``
and hence to every weight gradient, and its ``g_e`` is zero and sliced off; the padded features' zero ``w1``
rows add nothing. ``G`` groups are independent members (each with its own outputs); the weights come as
``[Gw, ...]`` with ``Gw`` 1 (shared by all groups) or a divisor of ``G`` (group ``g`` uses set ``g // (G / Gw)``).

Batching: under ``jax.vmap`` every batch axis is folded into ``G``, so the grid stays one flat axis (CUDA's y
and z grid axes stop at 65,535 programs) and a program never mixes two batch members; weights not batched
stay one set (``Gw = 1``, read by every program, never broadcast to the batch in memory), batched ones are
folded alike. A program's weight gradients are its member's, so ``vmap`` of the backward gives them per
member, as it must (``jax.custom_vjp`` then sums them over the batch for shared weights). The backward runs
``blocks`` blocks per program in a ``fori_loop``, so the partial sums are one ``[D, D] + (Fp + 2) D`` set per
``A * blocks`` agents: with the defaults, one per coverage-30 env (68 KB), 277 MB for 4096 envs, where one
``[N, M, D]`` tensor is 1.9 GB. One set per env is the floor while a program serves one batch member, which
``vmap``'s per-member semantics needs (``jax.custom_vjp``'s batched backward is an ordinary ``vmap``).

Triton constraints respected (so that ``interpret=False`` can compile on a GPU): power-of-two block shapes
(``P``, ``A * Hp >= 16``, ``Fp``, ``D``), every ``dot`` operand at least 16 along each axis (``P``, ``A * Hp``
and ``D``), inputs padded in XLA beforehand, loads and stores of whole rows or ``[rows, D]`` tiles at
``pl.ds`` offsets, elementwise arithmetic, ``where``, ``iota`` (a 1-D range broadcast), ``sum`` reductions
along either axis of a 2-D tile; no reshapes, slices of values, atomics or concatenation. Dots are full
float32 by default (``precision="highest"``: Triton's IEEE input precision; Pallas's default on Triton would
be TF32); ``"tf32x3"`` and ``"tf32"`` are offered for the GPU to time (interpret mode always computes in full
float32). Unknowns only a GPU can settle: register pressure (a block's ``[P, D]`` tiles are 64 KB each at the
defaults and the backward keeps several, with the ``[D, D]`` accumulator, live at once; ``num_warps`` 8 halves
each thread's share), and shared memory under software pipelining (``num_stages``: the backward's loop loads
``w2`` and the block's query or cotangent rows, all dot operands, every block). Verified on the CPU: values
and gradients in interpret mode against the jnp reference (tests/test_entity_pallas.py), and that the compiled
path lowers through Pallas's Triton backend (the lowering builds the Triton IR; Triton's own compilation,
where resource limits bite, runs only on a GPU). ``bench/entity_kernel.py`` times the kernels against the XLA
reference over ``pairs``, ``blocks``, ``num_warps``, ``num_stages`` and ``precision`` for the GPU to choose
the defaults; they are untimed guesses so far.
"""

from __future__ import annotations

import dataclasses
from functools import cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu

from swarm_mjx.pallas_grid import is_pow2, pow2, triton_options

__all__ = [
    "BLOCKS",
    "NUM_WARPS",
    "PAIRS",
    "PRECISIONS",
    "default_precision",
    "encoded_logits",
    "encoded_logits_reference",
    "encoded_pool",
    "encoded_pool_reference",
    "entity_encoding_reference",
]

PAIRS = 128  # (agent, entity) pairs per block: coverage-30's 30 entities pad to 32, so 4 agents a block
BLOCKS = 8  # blocks per backward program: 32 agents, one program (one set of partial sums) per coverage-30 env
NUM_WARPS = 4  # Triton warps per program; to be tuned on a GPU
PRECISIONS = {
    "highest": lax.Precision.HIGHEST,  # IEEE float32 (the reference's values up to rounding)
    "tf32x3": lax.DotAlgorithmPreset.TF32_TF32_F32_X3,  # three TF32 passes, about float32's accuracy
    "tf32": lax.Precision.HIGH,  # one TF32 pass: 10-bit mantissas
}
"""``precision`` choices of the kernels' dots on the GPU (interpret mode always computes in float32)."""


def default_precision() -> str:
    """The kernels' ``precision`` for the network: full float32 where JAX's ``jax_default_matmul_precision``
    asks for it ("highest", "float32"), else one TF32 pass, what XLA's GPU backend does with a float32 dot at its
    default precision (on the H200, 2026-12-15, "highest" trained coverage-30 at 11.7k env steps/s, the default
    at 14.4k)."""
    asked = str(jax.config.jax_default_matmul_precision or "default").lower()
    return "highest" if asked in ("highest", "float32") else "tf32"


# --- the spec ------------------------------------------------------------------------------------------------


def entity_encoding_reference(e, w1, b1, w2, b2, precision=lax.Precision.HIGHEST):
    """``x = relu(relu(e @ w1 + b1) @ w2 + b2)``: ``[..., N, M, F] -> [..., N, M, D]``."""
    dot = partial(jnp.matmul, precision=precision)
    return jax.nn.relu(dot(jax.nn.relu(dot(e, w1) + b1), w2) + b2)


def encoded_logits_reference(e, w1, b1, w2, b2, qk, precision=lax.Precision.HIGHEST):
    """``logits[..., n, h, m] = sum_d qk[..., n, h, d] x[..., n, m, d]`` in jnp (what ``encoded_logits``
    computes): ``e [..., N, M, F]``, ``qk [..., N, H, D]`` -> ``[..., N, H, M]``."""
    x = entity_encoding_reference(e, w1, b1, w2, b2, precision)
    return jnp.einsum("...nhd,...nmd->...nhm", qk, x, precision=precision)


def encoded_pool_reference(e, w1, b1, w2, b2, w, precision=lax.Precision.HIGHEST):
    """``pooled[..., n, h, d] = sum_m w[..., n, h, m] x[..., n, m, d]`` in jnp (what ``encoded_pool``
    computes): ``e [..., N, M, F]``, ``w [..., N, H, M]`` -> ``[..., N, H, D]``."""
    x = entity_encoding_reference(e, w1, b1, w2, b2, precision)
    return jnp.einsum("...nhm,...nmd->...nhd", w, x, precision=precision)


# --- the kernels ---------------------------------------------------------------------------------------------


class _Block(NamedTuple):
    """A kernel's static configuration: the op, ``A`` agents of ``Mp`` entities per block, ``Hp`` heads,
    ``K`` blocks per backward program, and the compile options."""

    op: str  # "logits" or "pool"
    agents: int  # A
    mp: int
    hp: int
    blocks: int  # K
    interpret: bool
    num_warps: int
    num_stages: int | None
    precision: str


def _kernel_math(cfg: _Block):
    """The helpers a kernel body uses: ``dot``, ``encode``, and the block-diagonal operand and its inverse."""
    p, r = cfg.agents * cfg.mp, cfg.agents * cfg.hp
    prec = lax.Precision.HIGHEST if cfg.interpret else PRECISIONS[cfg.precision]
    dot = partial(plgpu.dot, precision=prec)

    def masks():
        row = lax.broadcasted_iota(jnp.int32, (r, p), 0)
        col = lax.broadcasted_iota(jnp.int32, (r, p), 1)
        same_agent = lax.div(row, cfg.hp) == lax.div(col, cfg.mp)
        head = lax.rem(row, cfg.hp)
        return [same_agent & (head == h) for h in range(cfg.hp)]

    def block_diagonal(per_head):
        """``[R, P]`` from ``Hp`` rows ``[P]``: head ``h``'s row at agent ``a``'s row ``a * Hp + h``, restricted
        to that agent's own pairs."""
        out = None
        for m, v in zip(masks(), per_head, strict=True):
            out = jnp.where(m, v[None, :], 0.0 if out is None else out)
        return out

    def diagonal(s):
        """``Hp`` rows ``[P]`` from ``s [R, P]``: the entries ``block_diagonal`` would place."""
        return [jnp.sum(jnp.where(m, s, 0.0), axis=0) for m in masks()]

    def encode(es, w1_ref, b1_ref, w2_ref, b2_ref):
        """The hidden layer and the encodings ``[P, D]`` of a block from its features, ``Fp`` rows ``[P]``."""
        pre = b1_ref[...][None, :]
        for i, ei in enumerate(es):
            pre = pre + ei[:, None] * w1_ref[i, :][None, :]
        h1 = jnp.maximum(pre, 0.0)
        x = jnp.maximum(dot(h1, w2_ref[...]) + b2_ref[...][None, :], 0.0)
        return h1, x

    return dot, encode, block_diagonal, diagonal


def _fwd_kernel(e_ref, w1_ref, b1_ref, w2_ref, b2_ref, y_ref, o_ref, *, cfg: _Block):
    dot, encode, block_diagonal, diagonal = _kernel_math(cfg)
    _, x = encode([e_ref[i, :] for i in range(e_ref.shape[0])], w1_ref, b1_ref, w2_ref, b2_ref)
    if cfg.op == "logits":  # y: qk [R, D]; o: logits [Hp, P]
        for h, row in enumerate(diagonal(dot(y_ref[...], x, trans_b=True))):
            o_ref[h, :] = row
    else:  # y: w [Hp, P]; o: pooled [R, D]
        o_ref[...] = dot(block_diagonal([y_ref[h, :] for h in range(cfg.hp)]), x)


def _bwd_kernel(
    e_ref, w1_ref, b1_ref, w2_ref, b2_ref, y_ref, g_ref, ge_ref, gy_ref, gw1_ref, gb1_ref, gw2_ref, gb2_ref, *, cfg
):
    dot, encode, block_diagonal, diagonal = _kernel_math(cfg)
    fp, d = w1_ref.shape
    p, r = cfg.agents * cfg.mp, cfg.agents * cfg.hp

    def block(j, acc):
        g_w1, g_b1, g_w2, g_b2 = acc
        pairs, rows = pl.ds(j * p, p), pl.ds(j * r, r)
        es = [e_ref[i, pairs] for i in range(fp)]
        h1, x = encode(es, w1_ref, b1_ref, w2_ref, b2_ref)
        if cfg.op == "logits":  # y: qk [K R, D]; g: g_logits [Hp, K P]; gy: g_qk
            g_bd = block_diagonal([g_ref[h, pairs] for h in range(cfg.hp)])  # [R, P]
            g_x = dot(g_bd, y_ref[rows, :], trans_a=True)  # [P, D]
            gy_ref[rows, :] = dot(g_bd, x)
        else:  # y: w [Hp, K P]; g: g_pooled [K R, D]; gy: g_w
            g_p = g_ref[rows, :]
            g_x = dot(block_diagonal([y_ref[h, pairs] for h in range(cfg.hp)]), g_p, trans_a=True)
            for h, row in enumerate(diagonal(dot(g_p, x, trans_b=True))):
                gy_ref[h, pairs] = row
        g_z = jnp.where(x > 0, g_x, 0.0)  # x > 0 exactly where its pre-activation is
        g_pre = jnp.where(h1 > 0, dot(g_z, w2_ref[...], trans_b=True), 0.0)
        for i in range(fp):
            ge_ref[i, pairs] = jnp.sum(g_pre * w1_ref[i, :][None, :], axis=1)
        g_w1 = tuple(a + jnp.sum(ei[:, None] * g_pre, axis=0) for a, ei in zip(g_w1, es, strict=True))
        return g_w1, g_b1 + jnp.sum(g_pre, axis=0), g_w2 + dot(h1, g_z, trans_a=True), g_b2 + jnp.sum(g_z, axis=0)

    zeros = jnp.zeros((d,), jnp.float32)
    init = ((zeros,) * fp, zeros, jnp.zeros((d, d), jnp.float32), zeros)
    g_w1, g_b1, g_w2, g_b2 = lax.fori_loop(0, cfg.blocks, block, init)
    for i in range(fp):
        gw1_ref[i, :] = g_w1[i]
    gb1_ref[...] = g_b1
    gw2_ref[...] = g_w2
    gb2_ref[...] = g_b2


_WEIGHTS = (1, 2, 3, 4)  # positions of w1, b1, w2, b2 among a kernel call's arguments


def _fold_batch(call, n_out: int):
    """The ``custom_vmap`` rule of a kernel call: every batch axis folded into the group axis of the per-group
    arguments (broadcast where not batched), and into the weights' axis only where some weight is batched (or
    the weights already come per group set); shared weights stay one set. Outputs unfolded."""

    def rule(axis_size, in_batched, *args):
        def fold(a, batched):
            a = a if batched else jnp.broadcast_to(a, (axis_size, *a.shape))
            return a.reshape(-1, *a.shape[2:])

        w1 = args[_WEIGHTS[0]]
        shared = not any(in_batched[i] for i in _WEIGHTS) and w1.shape[0] == 1
        args = [
            a if shared and i in _WEIGHTS else fold(a, b) for i, (a, b) in enumerate(zip(args, in_batched, strict=True))
        ]
        outs = call(*args)
        return tuple(o.reshape(axis_size, -1, *o.shape[1:]) for o in outs), (True,) * n_out

    return rule


@cache
def _calls(cfg: _Block):
    """The forward ``(e [G, Fp, Q], w1 [Gw, Fp, D], b1 [Gw, D], w2 [Gw, D, D], b2 [Gw, D], y) -> (out,)`` and
    the backward ``(e, w1, b1, w2, b2, y, g) -> (g_e, g_y, g_w1 [G, n, Fp, D], g_b1 [G, n, D], g_w2 [G, n, D,
    D], g_b2 [G, n, D])`` (``n`` programs per group), with ``Q = Np * Mp`` pairs per group and, for "logits",
    ``y = qk [G, Np * Hp, D]``, ``out = logits [G, Hp, Q]``; for "pool", ``y = w [G, Hp, Q]``, ``out = pooled
    [G, Np * Hp, D]`` (``g`` and ``g_y`` like ``out`` and ``y``). The forward runs one block per program, the
    backward ``K``."""
    extra = triton_options(cfg.interpret, cfg.num_warps)
    if extra and cfg.num_stages is not None:
        extra = {"compiler_params": dataclasses.replace(extra["compiler_params"], num_stages=cfg.num_stages)}
    p, r, hp = cfg.agents * cfg.mp, cfg.agents * cfg.hp, cfg.hp
    f32 = jnp.float32

    def specs(e, w1, span):
        """BlockSpecs of ``span`` blocks per program: the pair arrays, head rows, agent-head rows and weights."""
        groups, fp, q = e.shape
        n = q // (span * p)  # programs per group
        ratio = groups // w1.shape[0]
        d = w1.shape[-1]
        pair = pl.BlockSpec((None, fp, span * p), lambda i: (i // n, 0, i % n))
        heads = pl.BlockSpec((None, hp, span * p), lambda i: (i // n, 0, i % n))
        rows = pl.BlockSpec((None, span * r, d), lambda i: (i // n, i % n, 0))
        weights = [
            pl.BlockSpec((None, fp, d), lambda i: (i // n // ratio, 0, 0)),
            pl.BlockSpec((None, d), lambda i: (i // n // ratio, 0)),
            pl.BlockSpec((None, d, d), lambda i: (i // n // ratio, 0, 0)),
            pl.BlockSpec((None, d), lambda i: (i // n // ratio, 0)),
        ]
        return groups * n, n, pair, heads, rows, weights

    def y_and_out(heads, rows):
        return (rows, heads) if cfg.op == "logits" else (heads, rows)

    @jax.custom_batching.custom_vmap
    def fwd(e, w1, b1, w2, b2, y):
        grid, _, pair, heads, rows, weights = specs(e, w1, 1)
        y_spec, out_spec = y_and_out(heads, rows)
        groups, _, q = e.shape
        d = w1.shape[-1]
        out_shape = (groups, hp, q) if cfg.op == "logits" else (groups, q // cfg.mp * hp, d)
        out = pl.pallas_call(
            partial(_fwd_kernel, cfg=cfg),
            out_shape=jax.ShapeDtypeStruct(out_shape, f32),
            grid=(grid,),
            in_specs=[pair, *weights, y_spec],
            out_specs=out_spec,
            interpret=cfg.interpret,
            **extra,
        )(e, w1, b1, w2, b2, y)
        return (out,)

    fwd.def_vmap(_fold_batch(fwd, 1))

    @jax.custom_batching.custom_vmap
    def bwd(e, w1, b1, w2, b2, y, g):
        grid, n, pair, heads, rows, weights = specs(e, w1, cfg.blocks)
        y_spec, g_spec = y_and_out(heads, rows)
        groups, fp, _ = e.shape
        d = w1.shape[-1]
        vec = pl.BlockSpec((None, None, d), lambda i: (i // n, i % n, 0))
        return pl.pallas_call(
            partial(_bwd_kernel, cfg=cfg),
            out_shape=(
                jax.ShapeDtypeStruct(e.shape, f32),
                jax.ShapeDtypeStruct(y.shape, f32),
                jax.ShapeDtypeStruct((groups, n, fp, d), f32),
                jax.ShapeDtypeStruct((groups, n, d), f32),
                jax.ShapeDtypeStruct((groups, n, d, d), f32),
                jax.ShapeDtypeStruct((groups, n, d), f32),
            ),
            grid=(grid,),
            in_specs=[pair, *weights, y_spec, g_spec],
            out_specs=[
                pair,
                y_spec,
                pl.BlockSpec((None, None, fp, d), lambda i: (i // n, i % n, 0, 0)),
                vec,
                pl.BlockSpec((None, None, d, d), lambda i: (i // n, i % n, 0, 0)),
                vec,
            ],
            interpret=cfg.interpret,
            **extra,
        )(e, w1, b1, w2, b2, y, g)

    bwd.def_vmap(_fold_batch(bwd, 6))
    return fwd, bwd


# --- packing in XLA ------------------------------------------------------------------------------------------


class _Opts(NamedTuple):
    """The public call's static options."""

    op: str
    interpret: bool
    pairs: int
    blocks: int
    num_warps: int
    num_stages: int | None
    precision: str


def _layout(opts: _Opts, n: int, m: int, h: int) -> tuple[_Block, int]:
    """The kernel configuration for ``N = n`` agents, ``m`` entities and ``h`` heads, and the padded agent
    count ``Np`` (a multiple of ``A * K``)."""
    mp = pow2(m)
    agents = max(1, opts.pairs // mp)
    hp = max(pow2(h), 16 // min(agents, 16))
    blocks = min(opts.blocks, pow2(-(-n // agents)))  # no more blocks per program than a group has
    span = agents * blocks
    cfg = _Block(opts.op, agents, mp, hp, blocks, opts.interpret, opts.num_warps, opts.num_stages, opts.precision)
    return cfg, -(-n // span) * span


def _pack(opts: _Opts, e, w1, b1, w2, b2, y, g=None):
    """The kernel's operands (one group, one weight set) from one member's arrays; and its configuration."""
    n, m, f = e.shape
    h = y.shape[1]
    cfg, np_ = _layout(opts, n, m, h)
    mp, hp, fp = cfg.mp, cfg.hp, pow2(f)
    d = w2.shape[0]
    pairs = jnp.pad(e, ((0, np_ - n), (0, mp - m), (0, fp - f))).reshape(np_ * mp, fp).T[None]

    def heads(a):  # [N, H, M] -> [1, Hp, Np * Mp]
        return jnp.pad(a, ((0, np_ - n), (0, hp - h), (0, mp - m))).transpose(1, 0, 2).reshape(1, hp, np_ * mp)

    def rows(a):  # [N, H, D] -> [1, Np * Hp, D]
        return jnp.pad(a, ((0, np_ - n), (0, hp - h), (0, 0))).reshape(1, np_ * hp, d)

    y_pack, g_pack = (rows, heads) if opts.op == "logits" else (heads, rows)
    weights = (jnp.pad(w1, ((0, fp - f), (0, 0)))[None], b1[None], w2[None], b2[None])
    args = (pairs, *weights, y_pack(y))
    return cfg, np_, args if g is None else (*args, g_pack(g))


def _unpack_heads(a, n: int, h: int, m: int, np_: int, mp: int):  # [1, Hp, Np * Mp] -> [N, H, M]
    return a[0].reshape(-1, np_, mp)[:h, :n, :m].transpose(1, 0, 2)


def _unpack_rows(a, n: int, h: int, np_: int):  # [1, Np * Hp, D] -> [N, H, D]
    return a[0].reshape(np_, -1, a.shape[-1])[:n, :h]


def _forward(opts: _Opts, e, w1, b1, w2, b2, y):
    cfg, np_, args = _pack(opts, e, w1, b1, w2, b2, y)
    (out,) = _calls(cfg)[0](*args)
    n, m, _ = e.shape
    h = y.shape[1]
    return _unpack_heads(out, n, h, m, np_, cfg.mp) if opts.op == "logits" else _unpack_rows(out, n, h, np_)


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _encoded(opts, e, w1, b1, w2, b2, y):
    return _forward(opts, e, w1, b1, w2, b2, y)


def _encoded_fwd(opts, e, w1, b1, w2, b2, y):
    return _forward(opts, e, w1, b1, w2, b2, y), (e, w1, b1, w2, b2, y)


def _encoded_bwd(opts, res, g):
    e, w1, b1, w2, b2, y = res
    cfg, np_, args = _pack(opts, *res, g)
    g_e, g_y, g_w1, g_b1, g_w2, g_b2 = _calls(cfg)[1](*args)
    n, m, f = e.shape
    h = y.shape[1]
    g_e = g_e[0].T.reshape(np_, cfg.mp, -1)[:n, :m, :f]
    g_y = _unpack_rows(g_y, n, h, np_) if opts.op == "logits" else _unpack_heads(g_y, n, h, m, np_, cfg.mp)
    return g_e, g_w1[0].sum(0)[:f], g_b1[0].sum(0), g_w2[0].sum(0), g_b2[0].sum(0), g_y


_encoded.defvjp(_encoded_fwd, _encoded_bwd)


# --- the API -------------------------------------------------------------------------------------------------


def _check(name: str, last: str, e, w1, b1, w2, b2, y) -> None:
    args = {"e": e, "w1": w1, "b1": b1, "w2": w2, "b2": b2, last: y}
    shapes = ", ".join(f"{k} {tuple(jnp.shape(v))}" for k, v in args.items())
    y_shape = "[..., N, H, D]" if last == "qk" else "[..., N, H, M]"
    expected = f"{name} expects e [..., N, M, F], w1 [F, D], b1 [D], w2 [D, D], b2 [D], {last} {y_shape}"
    e_s, y_s = jnp.shape(e), jnp.shape(y)
    ok = len(e_s) >= 3 and len(y_s) == len(e_s) and y_s[:-3] == e_s[:-3] and y_s[-3] == e_s[-3] and y_s[-2] >= 1
    ok = ok and jnp.ndim(w1) == 2 and w1.shape[0] == e_s[-1] and min(e_s[-3:]) >= 1
    d = w1.shape[-1] if jnp.ndim(w1) == 2 else -1
    ok = ok and jnp.shape(b1) == (d,) and jnp.shape(w2) == (d, d) and jnp.shape(b2) == (d,)
    ok = ok and y_s[-1] == (d if last == "qk" else e_s[-2])
    if not ok:
        raise ValueError(f"{expected}; got {shapes}")
    if d < 16 or not is_pow2(d):
        raise ValueError(f"{name}: the encoding width D must be a power of two >= 16, got D = {d}")
    bad = [f"{k} {jnp.result_type(v)}" for k, v in args.items() if jnp.result_type(v) != jnp.float32]
    if bad:
        raise ValueError(f"{name}: float32 inputs only (cast them before the call); got {', '.join(bad)}")


def _options(name: str, op: str, interpret, pairs, blocks, num_warps, num_stages, precision) -> _Opts:
    if pairs < 16 or not is_pow2(pairs):
        raise ValueError(f"{name}: pairs must be a power of two >= 16, got {pairs}")
    if not is_pow2(blocks):
        raise ValueError(f"{name}: blocks must be a power of two >= 1, got {blocks}")
    if not is_pow2(num_warps):
        raise ValueError(f"{name}: num_warps must be a power of two, got {num_warps}")
    if num_stages is not None and num_stages < 1:
        raise ValueError(f"{name}: num_stages must be None (Pallas's default) or >= 1, got {num_stages}")
    if precision not in PRECISIONS:
        raise ValueError(f"{name}: precision must be one of {', '.join(PRECISIONS)}; got {precision!r}")
    interpret = jax.default_backend() != "gpu" if interpret is None else bool(interpret)
    stages = None if num_stages is None else int(num_stages)
    return _Opts(op, interpret, int(pairs), int(blocks), int(num_warps), stages, precision)


def _apply(opts: _Opts, e, w1, b1, w2, b2, y):
    f = partial(_encoded, opts)
    for _ in range(jnp.ndim(e) - 3):  # leading batch axes of e and y: vmap, weights shared
        f = jax.vmap(f, in_axes=(0, None, None, None, None, 0))
    return f(e, w1, b1, w2, b2, y)


def encoded_logits(
    e: jax.Array,
    w1: jax.Array,
    b1: jax.Array,
    w2: jax.Array,
    b2: jax.Array,
    qk: jax.Array,
    *,
    interpret: bool | None = None,
    pairs: int = PAIRS,
    blocks: int = BLOCKS,
    num_warps: int = NUM_WARPS,
    num_stages: int | None = None,
    precision: str = "highest",
) -> jax.Array:
    """``logits[..., n, h, m] = sum_d qk[..., n, h, d] x[..., n, m, d]`` with the entity encodings ``x =
    relu(relu(e @ w1 + b1) @ w2 + b2)`` computed in the kernel and never stored (``encoded_logits_reference``
    up to float rounding); differentiable in every argument, the backward recomputing ``x``.

    Args:
      e: ``[..., N, M, F]`` entity features (any leading axes: a ``vmap``, weights shared).
      w1: ``[F, D]``; b1: ``[D]``; w2: ``[D, D]``; b2: ``[D]``, D a power of two >= 16.
      qk: ``[..., N, H, D]`` each agent's queries in the encodings' space, H >= 1.
      interpret: Pallas interpret mode; None: interpret unless the default backend is a GPU.
      pairs: (agent, entity) pairs per block, a power of two >= 16; a block holds ``max(1, pairs // Mp)``
        whole agents, ``Mp`` the entity count padded to a power of two.
      blocks: blocks per backward program (a power of two), clipped to a member's block count: the partial
        weight gradients are one set per program.
      num_warps: Triton warps per program (compiled path only).
      num_stages: Triton's software-pipelining stages (compiled path only); None: Pallas's default (3 on CUDA).
      precision: the dots' precision on the GPU, one of ``PRECISIONS`` ("highest": full float32).

    Returns:
      ``[..., N, H, M]`` float32.

    Raises:
      ValueError: if the shapes do not fit together, D is not a power of two >= 16, an input is not float32
        or a tunable is out of range.
    """
    opts = _options("encoded_logits", "logits", interpret, pairs, blocks, num_warps, num_stages, precision)
    _check("encoded_logits", "qk", e, w1, b1, w2, b2, qk)
    return _apply(opts, e, w1, b1, w2, b2, qk)


def encoded_pool(
    e: jax.Array,
    w1: jax.Array,
    b1: jax.Array,
    w2: jax.Array,
    b2: jax.Array,
    w: jax.Array,
    *,
    interpret: bool | None = None,
    pairs: int = PAIRS,
    blocks: int = BLOCKS,
    num_warps: int = NUM_WARPS,
    num_stages: int | None = None,
    precision: str = "highest",
) -> jax.Array:
    """``pooled[..., n, h, d] = sum_m w[..., n, h, m] x[..., n, m, d]`` with the entity encodings ``x`` computed
    in the kernel and never stored (``encoded_pool_reference`` up to float rounding); differentiable in every
    argument, the backward recomputing ``x``. A masked entity takes weight 0.

    Args:
      e, w1, b1, w2, b2: as for ``encoded_logits``.
      w: ``[..., N, H, M]`` attention weights.
      interpret, pairs, blocks, num_warps, num_stages, precision: as for ``encoded_logits``.

    Returns:
      ``[..., N, H, D]`` float32.

    Raises:
      ValueError: as for ``encoded_logits``.
    """
    opts = _options("encoded_pool", "pool", interpret, pairs, blocks, num_warps, num_stages, precision)
    _check("encoded_pool", "w", e, w1, b1, w2, b2, w)
    return _apply(opts, e, w1, b1, w2, b2, w)
