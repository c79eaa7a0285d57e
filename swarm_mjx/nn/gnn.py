"""The sparse-attention GNN policy/value network, shared by all agents (Sun, Shen & How, 2020).

For one environment's observation (N agents, M entities each)::

    U_i   = f_a(self_i)                                       agent encoder
    E_i   = Att_ent(U_i; f_e(entity_i1..iM))                  agent-to-entity attention
    h^1_i = f_mp(U_i || E_i)
    h^{l+1}_i = f_mp2(h^l_i || Att^+_i(h^l) [|| Att^-_i(h^l)])   l = 1..L, parameters shared over hops
    logits_i = pi(h^{L+1}_i),  value_i = v(h^{L+1}_i)

Every size is independent of N and M, so parameters trained at one swarm size run at any other. Batch over
environments with ``jax.vmap`` (or ``nn.vmap``) around ``apply``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from swarm_mjx.nn.attention import (
    MultiHeadAttention,
    RelationalAttention,
    check_attention,
    check_kernel,
    check_pool,
    check_sparse_init,
    relation_masks,
)

__all__ = ["MLP", "SwarmGNN", "attention_sparsity", "check_entity_kernel", "make_network"]

_RELU_GAIN = 2.0**0.5


class MLP(nn.Module):
    """ReLU MLP ``[..., D_in] -> [..., features[-1]]``; ReLU after the last layer too unless ``head``.

    Orthogonal initialisation (gain sqrt 2 for hidden layers, ``out_scale`` for a head's last layer)
    follows common PPO practice: a small policy scale starts near a uniform policy.
    """

    features: Sequence[int]
    head: bool = False
    out_scale: float = 1.0
    dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.features):
            last = i == len(self.features) - 1
            scale = self.out_scale if (last and self.head) else _RELU_GAIN
            x = nn.Dense(width, kernel_init=nn.initializers.orthogonal(scale), dtype=self.dtype)(x)
            if not (last and self.head):
                x = nn.relu(x)
        return x


class _MLPParams(nn.Module):
    """The parameters of a bias-carrying ``MLP(features)`` (same names, shapes and initialisers), not applied:
    ``((kernel, bias), ...)`` per layer, for a kernel that runs the MLP itself."""

    features: Sequence[int]

    @nn.compact
    def __call__(self, d_in: int) -> tuple[tuple[jax.Array, jax.Array], ...]:
        layers = []
        for i, width in enumerate(self.features):
            layers.append(_DenseParams(width, name=f"Dense_{i}")(d_in))
            d_in = width
        return tuple(layers)


class _DenseParams(nn.Module):
    features: int

    @nn.compact
    def __call__(self, d_in: int) -> tuple[jax.Array, jax.Array]:
        kernel = self.param("kernel", nn.initializers.orthogonal(_RELU_GAIN), (d_in, self.features))
        return kernel, self.param("bias", nn.initializers.zeros_init(), (self.features,))


class SwarmGNN(nn.Module):
    """Policy and value network over one environment's agents.

    Attributes:
      attention: the normaliser, one of ``ATTENTIONS`` ("dense", "sparsemax", "sparse").
      num_actions: policy logits per agent.
      multi_relational: two relations (teammates, opponents) with separate attention parameters, for
        team games; False uses one relation over the whole adjacency (cooperative scenes).
      hidden: width of every MLP layer.
      qkv_dim: total width of queries, keys and values (split over heads).
      num_heads: heads per attention module.
      num_hops: rounds of message passing L.
      fold_entity_attention: compute the agent-to-entity attention without projecting each of the N x M
        entity encodings to keys and values (``MultiHeadAttention.fold``): the same function, about a
        third of the forward FLOPs at coverage-30.
      remat: recompute the adaptive normaliser's hidden layers in the backward pass (same gradients).
      entity_kernel: how the entity encoder and the agent-to-entity attention's two contractions run: "xla"
        (the encodings ``[N, M, hidden]`` in memory) or "pallas" (``swarm_mjx.nn.entity_pallas``: fused kernels
        that recompute the encodings in the backward pass and never store them; needs
        ``fold_entity_attention`` and float32 activations). The same parameters and values.
      normaliser_kernel: how the adaptive normaliser's MLPs run: "xla" (jnp; ``remat`` picks the backward),
        "pallas" (one fused Pallas kernel per MLP and pass, always recomputing; ``ScalarMLP.kernel``), "pallas-dot"
        (the same, the backward's weight gradients as ``tl.dot``s; ``mlp_pallas``'s ``weight_grads="dot"``),
        "pallas-acc" (summed elementwise over a group and reduced once, ``weight_grads="acc"``), "pallas-acc-hidden"
        (that with ``[K, block]`` tiles) or "fused"
        (the whole normaliser's scores one Pallas kernel per pass; ``swarm_mjx.nn.normaliser_pallas``). Same values.
      entity_attention: the agent-to-entity attention's normaliser; None: the same as ``attention`` (the
        paper names sparse attention for the communication graph only; "dense" makes the three networks
        differ in the graph alone).
      sparse_pool: the adaptive normaliser's pooling, "sum" (the paper) or "mean" (a variant for carrying
        a network across n; ``AdaptiveSparsemax.pool``). Only ``attention="sparse"`` reads it.
      sparse_init: the adaptive normaliser's initialisation, "paper" or "sparsemax" (a variant that starts as
        plain sparsemax; ``AdaptiveSparsemax.start``). Only the sparse normalisers read it.
      dtype: activations' dtype, e.g. ``jnp.bfloat16`` (parameters stay float32; attention logits, the
        normalisers, the policy logits and values are float32). None: float32 throughout.
      entity_layers: layers of the entity encoder f_e: 2, the paper's (every MLP here has two), or 1, a cheaper
        variant (as matrl's one-layer encoders): the ``[N, M, hidden]`` path loses its second 128-wide layer,
        about half of coverage-30's forward FLOPs. A different network, not a speed setting.
    """

    attention: str = "sparse"
    num_actions: int = 5
    multi_relational: bool = False
    hidden: int = 128
    qkv_dim: int = 128
    num_heads: int = 4
    num_hops: int = 2
    fold_entity_attention: bool = True
    remat: bool = True
    normaliser_kernel: str = "xla"
    entity_kernel: str = "xla"
    entity_attention: str | None = None
    sparse_pool: str = "sum"
    sparse_init: str = "paper"
    dtype: Any = None
    entity_layers: int = 2

    @property
    def num_relations(self) -> int:
        return 2 if self.multi_relational else 1

    @nn.compact
    def __call__(self, obs: Any) -> tuple[jax.Array, jax.Array, dict[str, jax.Array]]:
        """Run the network on one environment.

        Args:
          obs: any object with attributes ``self`` float ``[N, 4]``, ``entities`` float ``[N, M, F]``,
            ``adjacency`` bool ``[N, N]`` and ``team`` int ``[N]``; an optional ``entity_mask`` bool
            ``[N, M]`` hides entities.

        Returns:
          ``(logits [N, A], value [N], aux)`` with ``aux``:
            ``agent_attention`` ``[L, R, H, N, N]``: weights of every hop, relation and head (row i is
            what agent i reads; rows sum to 1 over the relation's allowed set, or are all 0);
            ``agent_mask`` bool ``[1, R, 1, N, N]``: the allowed set per relation, shaped to broadcast
            against ``agent_attention`` (also after vmap): ``attention_sparsity(att, mask)`` just works;
            ``comm_graph`` ``[N, N]``: last hop, mean over heads, summed over relations (whose masks
            are disjoint), the edges to draw;
            ``entity_attention`` ``[N, H, M]``: agent-to-entity weights;
            ``entity_mask`` bool ``[N, 1, M]``: the allowed entities, broadcastable likewise.
        """
        check_attention(self.attention)
        check_pool(self.sparse_pool)
        check_sparse_init(self.sparse_init)
        check_kernel(self.normaliser_kernel)
        check_entity_kernel(self.entity_kernel, self.fold_entity_attention, self.dtype, self.entity_layers)
        entity_normaliser = check_attention(self.entity_attention or self.attention)
        x_self = jnp.asarray(obs.self, jnp.float32)
        entities = jnp.asarray(obs.entities, jnp.float32)
        adjacency = jnp.asarray(obs.adjacency, bool)
        team = jnp.asarray(obs.team)
        entity_mask = getattr(obs, "entity_mask", None)
        if entity_mask is None:
            entity_mask = jnp.ones(entities.shape[:2], bool)

        width = (self.hidden, self.hidden)
        dt = self.dtype
        u = MLP(width, dtype=dt, name="agent_encoder")(x_self)  # [N, D]
        if self.entity_kernel == "pallas":  # the encoder runs inside the attention's kernels
            (w1, b1), (w2, b2) = _MLPParams(width, name="entity_encoder")(entities.shape[-1])
            ent, encoder = entities, (w1, b1, w2, b2)
        else:
            ent_width = (self.hidden,) * self.entity_layers
            ent, encoder = MLP(ent_width, dtype=dt, name="entity_encoder")(entities), None  # [N, M, D]
        ent_att = MultiHeadAttention(
            entity_normaliser,
            self.qkv_dim,
            self.num_heads,
            fold=self.fold_entity_attention,
            dtype=dt,
            remat=self.remat,
            sparse_pool=self.sparse_pool,
            sparse_init=self.sparse_init,
            normaliser_kernel=self.normaliser_kernel,
            name="entity_attention",
        )
        e, w_ent = ent_att(u[:, None, :], ent, entity_mask[:, None, :], encoder)  # [N, 1, D], [N, H, 1, M]
        h = MLP(width, dtype=dt, name="f_mp")(jnp.concatenate([u, e[:, 0]], axis=-1))

        # One attention module and one update MLP, called every hop: parameters are shared across hops.
        message = RelationalAttention(
            self.attention,
            self.num_relations,
            self.qkv_dim,
            self.num_heads,
            dtype=dt,
            remat=self.remat,
            sparse_pool=self.sparse_pool,
            sparse_init=self.sparse_init,
            normaliser_kernel=self.normaliser_kernel,
            name="message_attention",
        )
        update = MLP(width, dtype=dt, name="f_mp2")
        hop_weights = []
        for _ in range(self.num_hops):
            m, w = message(h, adjacency, team)
            h = update(jnp.concatenate([h, m], axis=-1))
            hop_weights.append(w)

        policy = MLP((self.hidden, self.num_actions), head=True, out_scale=0.01, dtype=dt, name="policy")
        logits = policy(h).astype(jnp.float32)
        value = MLP((self.hidden, 1), head=True, out_scale=1.0, dtype=dt, name="value")(h)[..., 0]
        value = value.astype(jnp.float32)
        agent_attention = jnp.stack(hop_weights)  # [L, R, H, N, N]
        aux = {
            "agent_attention": agent_attention,
            "agent_mask": relation_masks(adjacency, team, self.num_relations)[None, :, None],
            "comm_graph": jnp.sum(jnp.mean(agent_attention[-1], axis=1), axis=0),
            "entity_attention": w_ent[:, :, 0, :],
            "entity_mask": entity_mask[:, None, :],
        }
        return logits, value, aux


ENTITY_KERNELS: tuple[str, ...] = ("xla", "pallas")  # the normaliser's KERNELS have "fused" too, this path not


def check_entity_kernel(kernel: str, fold: bool, dtype: Any, layers: int = 2) -> str:
    """Return ``kernel`` if it names a way to run the entity path that fits ``fold``, ``dtype`` and the encoder's
    ``layers``, else raise a ValueError saying what was expected."""
    if isinstance(layers, bool) or not isinstance(layers, int) or layers < 1:
        raise ValueError(f"entity_layers must be an int >= 1 (the paper: 2); got {layers!r}")
    if kernel not in ENTITY_KERNELS:
        raise ValueError(f"unknown entity_kernel {kernel!r}; valid: {', '.join(ENTITY_KERNELS)}")
    if kernel == "pallas" and not fold:
        raise ValueError("entity_kernel='pallas' needs fold_entity_attention=True (the kernels fold the keys)")
    if kernel == "pallas" and dtype is not None and jnp.dtype(dtype) != jnp.float32:
        raise ValueError(f"entity_kernel='pallas' computes in float32; got dtype {jnp.dtype(dtype)} (use 'xla')")
    if kernel == "pallas" and layers != 2:
        raise ValueError(
            f"entity_kernel='pallas' fuses a two-layer entity encoder; got entity_layers={layers} (use 'xla')"
        )
    return kernel


def attention_sparsity(weights: jax.Array, mask: jax.Array) -> jax.Array:
    """Fraction of exact zeros among allowed entries.

    Args:
      weights: attention weights, e.g. ``aux["agent_attention"]`` ``[..., L, R, H, N, N]``.
      mask: bool, broadcastable to ``weights`` (``aux["agent_mask"]`` for ``aux["agent_attention"]``).

    Returns:
      A float32 scalar in [0, 1]; 0 when nothing is allowed.
    """
    mask = jnp.broadcast_to(jnp.asarray(mask, bool), weights.shape)
    zeros = jnp.sum((weights == 0) & mask)
    return (zeros / jnp.maximum(jnp.sum(mask), 1)).astype(jnp.float32)


def make_network(attention: str, num_actions: int = 5, multi_relational: bool = False, **kw: Any) -> SwarmGNN:
    """Build the GNN with the given normaliser; ``kw`` sets other ``SwarmGNN`` fields (hidden, ...).

    Raises:
      ValueError: unknown ``attention`` (the message lists the valid ones) or unknown keyword.
    """
    check_attention(attention)
    check_pool(kw.get("sparse_pool", "sum"))
    check_sparse_init(kw.get("sparse_init", "paper"))
    check_kernel(kw.get("normaliser_kernel", "xla"))
    check_entity_kernel(
        kw.get("entity_kernel", "xla"),
        kw.get("fold_entity_attention", True),
        kw.get("dtype"),
        kw.get("entity_layers", 2),
    )
    if kw.get("entity_attention") is not None:
        check_attention(kw["entity_attention"])
    fields = set(SwarmGNN.__dataclass_fields__) - {"parent", "name"}
    unknown = set(kw) - fields
    if unknown:
        raise ValueError(f"unknown SwarmGNN option(s) {sorted(unknown)}; valid: {sorted(fields)}")
    return SwarmGNN(attention=attention, num_actions=num_actions, multi_relational=multi_relational, **kw)
