"""Attention normalisers and masked multi-head scaled dot-product attention.

One string selects the normaliser (``ATTENTIONS``):

- ``"dense"``: masked softmax, the dense-attention baseline (Agarwal et al., 2019);
- ``"sparsemax"``: masked sparsemax (Martins & Astudillo, 2016);
- ``"sparse"``: the paper's adaptive generalised sparsemax ``y = sparsemax(gamma * G(x))`` with
  ``G_i(x) = psi(phi_1(x_i), sum_{j allowed} phi_2(x_j))``, order-preserving by construction.

docs/ATTENTION.md gives the formulas as implemented and the choices made where the paper is silent.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from swarm_mjx.nn import entity_pallas
from swarm_mjx.nn.sparsemax import masked_softmax, sparsemax

__all__ = [
    "ATTENTIONS",
    "AdaptiveSparsemax",
    "MultiHeadAttention",
    "RelationalAttention",
    "KERNELS",
    "MLPWeights",
    "SPARSE_INITS",
    "ScalarMLP",
    "check_attention",
    "check_kernel",
    "check_pool",
    "check_sparse_init",
    "relation_masks",
    "relu_mlp",
]

ATTENTIONS: tuple[str, ...] = ("dense", "sparsemax", "sparse")
POOLS: tuple[str, ...] = ("sum", "mean")
_PALLAS_MLPS = {
    "pallas": {"weight_grads": "sum"},
    "pallas-dot": {"weight_grads": "dot"},
    "pallas-acc": {"weight_grads": "acc"},
    "pallas-acc-hidden": {"weight_grads": "acc", "layout": "hidden"},
}
"""``ScalarMLP.kernel`` -> the ``relu_mlp_pallas`` options it names."""
KERNELS: tuple[str, ...] = ("xla", *_PALLAS_MLPS, "fused")
"""How the adaptive normaliser runs: its MLPs in jnp ("xla"), each MLP a Pallas kernel ("pallas",
``mlp_pallas``; "pallas-dot": the same kernels with the backward's weight gradients as ``tl.dot``s accumulated
per group, ``weight_grads="dot"``; "pallas-acc": summed elementwise over a group and reduced once,
``weight_grads="acc"``; "pallas-acc-hidden": that with ``[K, block]`` tiles, ``layout="hidden"``), or the
whole of ``AdaptiveSparsemax.scores`` one Pallas kernel ("fused",
``normaliser_pallas``)."""
SPARSE_INITS: tuple[str, ...] = ("paper", "sparsemax")


def check_attention(attention: str) -> str:
    """Return ``attention`` if it names a normaliser, else raise a ValueError listing the valid ones."""
    if attention not in ATTENTIONS:
        raise ValueError(f"unknown attention {attention!r}; valid: {', '.join(ATTENTIONS)}")
    return attention


def check_pool(pool: str) -> str:
    """Return ``pool`` if it names a pooling of the adaptive normaliser, else a ValueError listing them."""
    if pool not in POOLS:
        raise ValueError(f"unknown sparse_pool {pool!r}; valid: {', '.join(POOLS)}")
    return pool


def check_kernel(kernel: str) -> str:
    """Return ``kernel`` if it names a way to run the normaliser's MLPs, else a ValueError listing them."""
    if kernel not in KERNELS:
        raise ValueError(f"unknown normaliser_kernel {kernel!r}; valid: {', '.join(KERNELS)}")
    return kernel


def check_sparse_init(init: str) -> str:
    """Return ``init`` if it names an initialisation of the adaptive normaliser, else a ValueError listing them."""
    if init not in SPARSE_INITS:
        raise ValueError(f"unknown sparse_init {init!r}; valid: {', '.join(SPARSE_INITS)}")
    return init


def _softplus_inverse(y: float) -> float:
    return math.log(math.expm1(y))


def _hidden(x: jax.Array, w1: jax.Array, b1: jax.Array) -> jax.Array:
    # d is 1 or 2 here: the hidden layer as broadcast multiply-adds (a dot would materialise it).
    return b1 + sum(x[..., i, None] * w1[i] for i in range(x.shape[-1]))


def _relu_mlp(x: jax.Array, w1: jax.Array, b1: jax.Array, w2: jax.Array) -> jax.Array:
    return jnp.sum(nn.relu(_hidden(x, w1, b1)) * w2, axis=-1)


@jax.custom_vjp
def relu_mlp(x: jax.Array, w1: jax.Array, b1: jax.Array, w2: jax.Array) -> jax.Array:
    """``sum_k w2_k relu(b1_k + x . w1[:, k])`` over the last axis, ``[..., d] -> [...]``, whose backward
    pass recomputes the ``[..., hidden]`` layer from ``x`` rather than storing it.

    The forward is written as one reduction, which a backend may fuse without writing the hidden layer to
    memory (XLA's CPU backend still writes it; docs/BENCHMARKS.md, 2026-12-19). The backward is written by
    hand: the hidden layer's gradient once, then the weights' gradients as dots over all elements. Left to
    autodiff (even under ``jax.checkpoint``), XLA's CPU backend moved 1.8x the bytes for it. Same values;
    gradients equal up to float rounding (a relu's derivative at 0 is 0, as ``jax.nn.relu``'s).
    """
    return _relu_mlp(x, w1, b1, w2)


def _relu_mlp_fwd(x, w1, b1, w2):
    return _relu_mlp(x, w1, b1, w2), (x, w1, b1, w2)


def _relu_mlp_bwd(res, g):
    x, w1, b1, w2 = res
    pre = _hidden(x, w1, b1)
    hidden = pre.shape[-1]
    g_pre = jnp.where(pre > 0, g[..., None] * w2, 0).reshape(-1, hidden)
    # Full float32 dots: a GPU's default precision would round these sums' terms to TF32, which autodiff's
    # elementwise reductions do not. They are thin (one side is d or 1 wide): memory-bound either way.
    dot = functools.partial(jnp.matmul, precision=jax.lax.Precision.HIGHEST)
    g_x = dot(g_pre, w1.T).reshape(x.shape)
    g_w1 = dot(x.reshape(-1, x.shape[-1]).T, g_pre)
    g_w2 = dot(g.reshape(-1), nn.relu(pre).reshape(-1, hidden))
    return g_x, g_w1, jnp.sum(g_pre, axis=0), g_w2


relu_mlp.defvjp(_relu_mlp_fwd, _relu_mlp_bwd)


class MLPWeights(NamedTuple):
    """A ``ScalarMLP``'s effective weights (after ``abs()`` where positive, ``softplus`` of the skip's slopes)."""

    w1: jax.Array  # [d, K]
    b1: jax.Array  # [K]
    w2: jax.Array  # [K]
    b2: jax.Array  # []
    skip: jax.Array | None  # [d] slopes, None without a skip


class ScalarMLP(nn.Module):
    """One-hidden-layer ReLU MLP ``R^d -> R`` applied over the last axis: ``[..., d] -> [...]``.

    With ``positive=True`` every weight passes through ``abs()`` (biases stay free), which makes the
    output non-decreasing in every input (Dugas et al., 2009). ReLU units with positive weights are flat
    below their lowest kink, so ``skip=True`` adds a linear term with strictly positive slopes
    (``softplus`` of a parameter) to make the output strictly increasing everywhere.
    """

    hidden: int
    positive: bool = False
    skip: bool = False
    skip_init: float = 0.1
    out_scale: float = 1.0
    """Multiplies the output layer's initial weights: small values start the MLP near its skip term."""
    remat: bool = False
    """Recompute the hidden layer in the backward pass instead of storing it (``relu_mlp``)."""
    kernel: str = "xla"
    """"xla": the jnp form above (``remat`` picks its backward); "pallas": ``mlp_pallas.relu_mlp_pallas``, one
    fused kernel per pass that always recomputes the hidden layer (interpret mode on the CPU); "pallas-dot": the
    same with ``weight_grads="dot"`` (the backward's weight gradients as float32 ``tl.dot``s, one program per
    group of elements); "pallas-acc": with ``weight_grads="acc"`` (summed elementwise over a group, reduced
    once); "pallas-acc-hidden": that with ``layout="hidden"`` (``[K, block]`` tiles; not yet timed). Same values.
    ("fused" is ``AdaptiveSparsemax``'s, which then reads ``weights`` instead
    of calling the MLP.)"""

    @nn.compact
    def weights(self, d: int) -> MLPWeights:
        """The effective weights for ``d`` inputs, created on first use (w1, b1, w2, b2, skip: the parameters'
        names, shapes and creation order, on which their initial values depend)."""
        init = nn.initializers.lecun_normal()
        w1 = self.param("w1", init, (d, self.hidden))
        # Spread the hidden kinks over the usual logit range; zero biases would put every kink at 0 and
        # make a positive-weight network constant for all negative inputs at initialisation.
        b1 = self.param("b1", nn.initializers.normal(1.0), (self.hidden,))
        w2 = self.param(
            "w2", nn.initializers.variance_scaling(self.out_scale**2, "fan_in", "truncated_normal"), (self.hidden, 1)
        )
        b2 = self.param("b2", nn.initializers.zeros, (1,))
        if self.positive:
            w1, w2 = jnp.abs(w1), jnp.abs(w2)
        slope = None
        if self.skip:
            raw = self.param("skip", nn.initializers.constant(_softplus_inverse(self.skip_init)), (d,))
            slope = nn.softplus(raw)
        return MLPWeights(w1, b1, w2[:, 0], b2[0], slope)

    def __call__(self, x: jax.Array) -> jax.Array:
        d = x.shape[-1]
        w = self.weights(d)
        # The output as a sum over the hidden layer: one reduction, which a backend may fuse without writing
        # the [..., hidden] activations to memory (XLA's CPU backend does not). remat: the same function with
        # the hand-written recomputing backward; otherwise autodiff's, which stores the hidden layer.
        if self.kernel in _PALLAS_MLPS:
            from swarm_mjx.nn.mlp_pallas import relu_mlp_pallas  # noqa: PLC0415 -- Pallas only where asked for

            mlp = functools.partial(relu_mlp_pallas, **_PALLAS_MLPS[self.kernel])
        elif self.kernel == "xla":
            mlp = relu_mlp if self.remat else _relu_mlp
        else:
            valid = ", ".join(repr(k) for k in ("xla", *_PALLAS_MLPS))
            raise ValueError(f"ScalarMLP.kernel must be one of {valid}, got {self.kernel!r}")
        out = mlp(x, w.w1, w.b1, w.w2) + w.b2
        if w.skip is not None:
            out = out + sum(x[..., i] * w.skip[i] for i in range(d))
        return out


class AdaptiveSparsemax(nn.Module):
    """The paper's adaptive normaliser ``y = sparsemax(gamma * G(x))`` over the last axis.

    ``G_i(x) = psi(phi_1(x_i), sum_{j allowed} phi_2(x_j))`` with one hidden layer each (16, 16, 64),
    ReLU. All weights of ``phi_1`` and ``psi`` pass through ``abs()`` (as in the paper: only ``psi``'s
    first input column and output layer need it, the rest is a harmless extra restriction); with
    ``strict=True`` both also carry a positive linear skip so that ``G`` is strictly order-preserving in
    ``x_i``. ``gamma = softplus(gamma_raw) > 0``, initialised to ``gamma_init``.

    ``pool="mean"`` is a variant, not the paper's: ``psi``'s second input is the mean of ``phi_2`` over the
    allowed entries instead of their sum, so its scale does not grow with the row's length (the number of
    agents or landmarks): for carrying a network trained at one n to another. Order preservation holds
    either way (the pooled term is the same for every entry of a row).

    ``start="sparsemax"`` is a variant as well: the MLPs' output layers start at 1% of their usual scale and the
    skips' slopes at 1, so that ``G(x)`` starts within about 1% of ``x`` plus a constant per row and the
    normaliser starts as plain sparsemax (``gamma`` = 1), learning its deviation from there. "paper" (the
    default) is this code's initialisation of the paper's form, which the paper does not specify: ``G`` then
    starts with a slope of about 5 on the logits (more one-hot rows than sparsemax on the same logits).
    """

    hidden: Sequence[int] = (16, 16, 64)
    gamma_init: float = 1.0
    strict: bool = True
    pool: str = "sum"
    """How ``phi_2`` is pooled over a row: "sum" (the paper) or "mean" (the variant above)."""
    remat: bool = True
    """Recompute the MLPs' hidden layers in the backward pass instead of storing them (``relu_mlp``'s
    hand-written backward): R*H*N^2*64 activations per hop that would otherwise go to memory and back. Same
    values; gradients equal up to float rounding."""
    start: str = "paper"
    """"paper" or "sparsemax": start as plain sparsemax (a variant; see above). Needs ``strict``.
    (Not named ``init``: that is flax's ``Module.init``.)"""
    kernel: str = "xla"
    """How the MLPs run: "xla", "pallas" or "pallas-dot" (``ScalarMLP.kernel``), or "fused": the whole of ``scores``
    one Pallas kernel per pass (``normaliser_pallas``; its backward always recomputes, whatever ``remat``), over the
    MLPs' own parameters. Same parameters and values."""

    def setup(self) -> None:
        check_pool(self.pool)
        if check_sparse_init(self.start) == "sparsemax" and not self.strict:
            raise ValueError("start='sparsemax' needs strict=True: G starts as its skip term, which strict adds")
        h1, h2, h_psi = self.hidden
        start = {"out_scale": 0.01, "skip_init": 1.0} if self.start == "sparsemax" else {}
        # "fused" reads the MLPs' weights, never calls them: they are the "xla" network's modules and parameters.
        run = {"remat": self.remat, "kernel": "xla" if check_kernel(self.kernel) == "fused" else self.kernel}
        self.phi1 = ScalarMLP(h1, positive=True, skip=self.strict, **run, **start)
        self.phi2 = ScalarMLP(h2, **run, **start)
        self.psi = ScalarMLP(h_psi, positive=True, skip=self.strict, **run, **start)
        init = nn.initializers.constant(_softplus_inverse(self.gamma_init))
        self.gamma_raw = self.param("gamma_raw", init, ())

    def gamma(self) -> jax.Array:
        """The scale ``gamma > 0`` (a scalar)."""
        return nn.softplus(self.gamma_raw)

    def scores(self, x: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """``gamma * G(x)`` over the last axis. ``x: [..., d]``, ``mask`` broadcastable -> ``[..., d]``.

        Masked entries are zeroed before entering the MLPs (so garbage there cannot reach a gradient) and
        left out of the sum; their scores are meaningless and are masked again by sparsemax.
        """
        x = jnp.asarray(x, jnp.float32)
        mask = jnp.ones(x.shape, bool) if mask is None else jnp.broadcast_to(mask, x.shape)
        if self.kernel == "fused":
            from swarm_mjx.nn.normaliser_pallas import adaptive_scores_pallas  # noqa: PLC0415 -- where asked for

            weights = (self.phi1.weights(1), self.phi2.weights(1), self.psi.weights(2))
            return adaptive_scores_pallas(x, mask, *weights, self.gamma(), pool=self.pool)
        x = jnp.where(mask, x, 0)
        own = self.phi1(x[..., None])
        pooled = jnp.sum(jnp.where(mask, self.phi2(x[..., None]), 0), axis=-1, keepdims=True)
        if self.pool == "mean":
            count = jnp.sum(mask, axis=-1, keepdims=True)
            pooled = pooled / jnp.maximum(count, 1).astype(pooled.dtype)
        g = self.psi(jnp.stack([own, jnp.broadcast_to(pooled, own.shape)], axis=-1))
        return self.gamma() * g

    def __call__(self, x: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """Weights ``[..., d]`` on the simplex over allowed entries (all 0 on a fully masked row)."""
        return sparsemax(self.scores(x, mask), mask)


class MultiHeadAttention(nn.Module):
    """Masked multi-head scaled dot-product attention with a selectable normaliser.

    ``w_ij = sigma(q_i . k_j / sqrt(d_head))`` per head over the allowed ``j``; the output is the
    concatenation over heads of ``sum_j w_ij v_j`` (no output projection, as in the paper), of width
    ``qkv_dim``. Q, K and V are bias-free linear maps of width ``qkv_dim`` split into ``num_heads``.

    ``fold=True`` computes the same function without projecting every key: ``q_h . (W_k,h^T x_j) =
    (W_k,h q_h) . x_j`` and ``sum_j w_hj W_v,h^T x_j = W_v,h^T (sum_j w_hj x_j)``. That is cheaper when
    there are few queries per key set (the agent-to-entity attention: one query, M keys), and equal up to
    float rounding; the parameters are the same either way.

    ``dtype`` is the activations' dtype (e.g. bfloat16; parameters stay float32); logits are normalised in
    float32 whatever it is.
    """

    attention: str = "sparse"
    qkv_dim: int = 128
    num_heads: int = 4
    fold: bool = False
    dtype: Any = None
    remat: bool = True
    """For ``attention="sparse"``: recompute the normaliser's hidden layers in the backward pass."""
    sparse_pool: str = "sum"
    """For ``attention="sparse"``: ``AdaptiveSparsemax.pool``."""
    sparse_init: str = "paper"
    """For ``attention="sparse"``: ``AdaptiveSparsemax.start``."""
    normaliser_kernel: str = "xla"
    """For ``attention="sparse"``: ``AdaptiveSparsemax.kernel``."""

    @nn.compact
    def __call__(
        self,
        queries: jax.Array,
        keys: jax.Array,
        mask: jax.Array | None = None,
        encoder: tuple[jax.Array, ...] | None = None,
    ) -> tuple[jax.Array, jax.Array]:
        """Attend from queries to keys.

        Args:
          queries: ``[..., Nq, Dq]``.
          keys: ``[..., Nk, Dk]`` (also the source of the values).
          mask: bool ``[..., Nq, Nk]`` (broadcastable); True where query i may attend to key j.
          encoder: with ``fold`` and one query per row (``Nq = 1``): the parameters ``(w1, b1, w2, b2)`` of a
            two-layer ReLU encoder whose outputs are the keys; ``keys`` are then its inputs ``[..., Nk, F]`` and
            the encoder runs inside the fused Pallas kernels of ``swarm_mjx.nn.entity_pallas``, its
            ``[..., Nk, Dk]`` outputs never stored (float32 only). The same function as encoding first.

        Returns:
          ``(out [..., Nq, qkv_dim], weights [..., H, Nq, Nk])``; a query with no allowed key gets
          zero weights and a zero output.
        """
        check_attention(self.attention)
        if self.qkv_dim % self.num_heads:
            raise ValueError(f"qkv_dim {self.qkv_dim} is not divisible by num_heads {self.num_heads}")
        head_dim = self.qkv_dim // self.num_heads

        def heads(y: jax.Array) -> jax.Array:
            return y.reshape(*y.shape[:-1], self.num_heads, head_dim)  # [..., N, H, dh]

        def dense(name: str) -> nn.Dense:
            return nn.Dense(self.qkv_dim, use_bias=False, dtype=self.dtype, name=name)

        q = heads(dense("query")(queries))
        if encoder is not None:
            self._check_encoder(q)
            kernel_kw = {"precision": entity_pallas.default_precision()}
        if self.fold:
            if encoder is None and self.dtype is not None:
                keys = jnp.asarray(keys, self.dtype)
            d_k = keys.shape[-1] if encoder is None else encoder[2].shape[-1]  # the encodings' width
            w_k = heads(_Kernel(self.qkv_dim, name="key")(d_k)).astype(keys.dtype)  # [Dk, H, dh]
            w_v = heads(_Kernel(self.qkv_dim, name="value")(d_k)).astype(keys.dtype)
            q_keyspace = jnp.einsum("...qhd,ehd->...qhe", q.astype(keys.dtype), w_k)
            if encoder is None:
                logits = jnp.einsum("...qhe,...ke->...hqk", q_keyspace, keys)
            else:  # keys are the encoder's inputs; one query per row: [..., H, Dk] in, [..., H, 1, Nk] out
                logits = entity_pallas.encoded_logits(keys, *encoder, q_keyspace[..., 0, :, :], **kernel_kw)
                logits = logits[..., None, :]
        else:
            k, v = heads(dense("key")(keys)), heads(dense("value")(keys))
            logits = jnp.einsum("...qhd,...khd->...hqk", q, k)
        logits = logits.astype(jnp.float32) / math.sqrt(head_dim)
        if mask is None:
            mask = jnp.ones(logits.shape, bool)
        else:  # the same mask for every head
            mask = jnp.broadcast_to(jnp.expand_dims(jnp.asarray(mask, bool), -3), logits.shape)
        weights = self._normalise(logits, mask)
        if self.fold:
            if encoder is None:
                pooled = jnp.einsum("...hqk,...ke->...qhe", weights.astype(keys.dtype), keys)
            else:
                pooled = entity_pallas.encoded_pool(keys, *encoder, weights[..., 0, :], **kernel_kw)[..., None, :, :]
            out = jnp.einsum("...qhe,ehd->...qhd", pooled, w_v)
        else:
            out = jnp.einsum("...hqk,...khd->...qhd", weights.astype(v.dtype), v)
        return out.reshape(*out.shape[:-2], self.qkv_dim), weights

    def _check_encoder(self, q: jax.Array) -> None:
        """What an ``encoder`` needs: the folded form, one query per row and float32 activations."""
        if not self.fold or q.shape[-3] != 1:
            raise ValueError(
                f"MultiHeadAttention: an encoder runs in the fused kernels only with fold=True and one query per "
                f"row; got fold={self.fold} and {q.shape[-3]} queries"
            )
        if self.dtype is not None and jnp.dtype(self.dtype) != jnp.float32:
            raise ValueError(f"MultiHeadAttention: the fused entity kernels compute in float32; dtype {self.dtype}")

    def _normalise(self, logits: jax.Array, mask: jax.Array) -> jax.Array:
        if self.attention == "dense":
            return masked_softmax(logits, mask)
        if self.attention == "sparsemax":
            return sparsemax(logits, mask)
        return AdaptiveSparsemax(
            pool=self.sparse_pool,
            remat=self.remat,
            start=self.sparse_init,
            kernel=self.normaliser_kernel,
            name="normaliser",
        )(logits, mask)


class _Kernel(nn.Module):
    """The kernel of a bias-free ``nn.Dense(features)``, same name, shape and initialiser, not applied."""

    features: int

    @nn.compact
    def __call__(self, d_in: int) -> jax.Array:
        return self.param("kernel", nn.initializers.lecun_normal(), (d_in, self.features))


def relation_masks(adjacency: jax.Array, team: jax.Array, num_relations: int) -> jax.Array:
    """Per-relation attention masks ``[R, N, N]`` from ``adjacency [N, N]`` and ``team [N]``.

    ``R = 1``: the adjacency itself (one homogeneous relation). ``R = 2``: teammates
    (``adjacency & same team``, which keeps the diagonal) and opponents (``adjacency & other team``).
    """
    adjacency = jnp.asarray(adjacency, bool)
    if num_relations == 1:
        return adjacency[None]
    if num_relations == 2:
        same = team[:, None] == team[None, :]
        return jnp.stack([adjacency & same, adjacency & ~same])
    raise ValueError(f"num_relations must be 1 or 2, got {num_relations}")


class RelationalAttention(nn.Module):
    """Multi-relational attention over agents: one ``MultiHeadAttention`` (own parameters) per relation.

    Relation 0 is teammates (or everyone allowed when ``num_relations == 1``), relation 1 opponents; the
    outputs are concatenated, as in the paper's ``Att+ || Att-``.
    """

    attention: str = "sparse"
    num_relations: int = 1
    qkv_dim: int = 128
    num_heads: int = 4
    dtype: Any = None
    remat: bool = True
    sparse_pool: str = "sum"
    sparse_init: str = "paper"
    normaliser_kernel: str = "xla"

    @nn.compact
    def __call__(self, h: jax.Array, adjacency: jax.Array, team: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``h [N, D]``, ``adjacency [N, N]`` bool, ``team [N]`` int ->
        ``(out [N, R * qkv_dim], weights [R, H, N, N])``."""
        masks = relation_masks(adjacency, team, self.num_relations)
        outs, weights = [], []
        for r in range(self.num_relations):
            att = MultiHeadAttention(
                self.attention,
                self.qkv_dim,
                self.num_heads,
                dtype=self.dtype,
                remat=self.remat,
                sparse_pool=self.sparse_pool,
                sparse_init=self.sparse_init,
                normaliser_kernel=self.normaliser_kernel,
                name=f"relation_{r}",
            )
            out, w = att(h, h, masks[r])
            outs.append(out)
            weights.append(w)
        return jnp.concatenate(outs, axis=-1), jnp.stack(weights)
