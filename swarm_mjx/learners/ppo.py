"""PPO as a learner of the run driver: ``swarm_mjx.ppo`` (the algorithm) with the swarm GNN as its network."""

from __future__ import annotations

import dataclasses
import functools
from typing import Literal

import jax.numpy as jnp

from swarm_mjx import ppo, sharding
from swarm_mjx.learners.base import Learner, LearnerSpec, check_positive
from swarm_mjx.nn import SwarmGNN, make_network
from swarm_mjx.pallas_grid import one_gpu


@dataclasses.dataclass(frozen=True)
class GNNConfig:
    """The policy-and-value GNN (``swarm_mjx.nn``)."""

    attention: Literal["sparse", "dense", "sparsemax"] = "sparse"
    """Attention normaliser: the paper's adaptive sparse one, softmax (dense-Att) or plain sparsemax."""
    hidden: int = 128
    """Width of the network's MLPs (the paper: 128)."""
    activations: Literal["float32", "bfloat16"] = "float32"
    """Dtype of the network's activations; parameters, optimizer state, attention normalisers, log-probs
    and losses stay float32 (``SwarmGNN.dtype``)."""

    sparse_pool: Literal["sum", "mean"] = "sum"
    """Where a network has the adaptive normaliser: pool its phi_2 over a row by its sum (the paper) or its
    mean (a variant, named "sparse-mean" or "<attention>-entity-sparse-mean", whose scale does not grow with n;
    for curricula over n)."""

    sparse_init: Literal["paper", "sparsemax"] = "paper"
    """The adaptive normalisers' initialisation: this code's for the paper's form, or "sparsemax", a variant
    (label suffix "-init-sparsemax") whose normalisers start as plain sparsemax and learn their deviation."""

    entity_attention: Literal["same", "sparse", "dense", "sparsemax"] = "same"
    """The agent-to-entity attention's normaliser: "same" as ``--attention`` (the default), or one for every
    network (e.g. "dense", a named variant "<attention>-entity-dense": the networks then differ only in the
    communication graph, which is where the paper puts its sparse attention)."""

    normaliser_kernel: Literal["auto", "xla", "pallas", "pallas-dot", "pallas-acc", "pallas-acc-hidden", "fused"] = (
        "auto"
    )
    """How the adaptive normaliser's scalar MLPs run: "xla" (jnp ops), "pallas" (one fused Pallas kernel per MLP
    and pass, the hidden layer recomputed in registers; Triton on a GPU, interpret mode on a CPU), "pallas-acc"
    (the same forward; the backward one program per env over its blocks, the weight gradients summed elementwise
    and reduced once, ``mlp_pallas``'s ``weight_grads="acc"``), "pallas-dot" (the same program, the weight
    gradients as float32 ``tl.dot``s, ``weight_grads="dot"``: 0.66x "pallas" on an H200), "pallas-acc-hidden"
    ("pallas-acc" with ``[K, block]`` tiles, ``layout="hidden"``, so that a tile's sum over the hidden units
    stays within a thread) or "fused" (the whole normaliser's scores one Pallas kernel per pass,
    ``swarm_mjx.nn.normaliser_pallas``: 0.93x). The same network and values; a matter of speed. "auto":
    "pallas-acc-hidden" where JAX runs on one GPU (on an H100, coverage-30 sparse, one process: 23.7k env steps/s
    against 19.9k for "pallas-acc", 1.19x; soccer-20 sparse 47.8k against 38.7k, 1.24x; on an H200 "pallas-acc"
    ran at 1.04x "pallas" and "pallas-dot" at 0.66x; "pallas" had replaced the XLA form, which spent minutes in
    XLA's autotuning of its reductions;
    docs/BENCHMARKS.md, 2026-12-20 to 2026-12-22), else "xla" (on a CPU Pallas only interprets; over several
    GPUs the kernel's sharding is not measured)."""

    entity_kernel: Literal["xla", "pallas"] = "xla"
    """How the entity encoder and the agent-to-entity attention run: "xla" (the ``[N, M, hidden]`` encodings in
    memory) or "pallas" (``swarm_mjx.nn.entity_pallas``: fused kernels that recompute the encodings in the
    backward pass instead of storing them; float32 activations only). The same network and values; a matter of
    speed, and slower: on an H100 (2026-12-22) the fused logits' gradient took 1.8-2.9x XLA's at 64 and 32 pairs a
    block (128 do not fit a Hopper SM's shared memory), so not the default (docs/BENCHMARKS.md)."""

    entity_layers: int = 2
    """Layers of the entity encoder: 2, the paper's, or 1, a cheaper variant (label suffix "-enc1"; as matrl's
    one-layer encoders) that drops the second 128-wide layer over the N x M agent-entity pairs: coverage-30 sparse
    trains 1.17x faster on an H200, but needs about 1.4x the env steps along the curriculum to coverage-5 on the
    CPU (docs/BENCHMARKS.md, docs/RESULTS.md). A different network, so parameters of one do not load into the
    other."""

    @property
    def has_adaptive_normaliser(self) -> bool:
        """Whether either attention uses the paper's adaptive normaliser (what ``sparse_init`` and the
        learner's ``normaliser_lr_scale`` act on)."""
        return "sparse" in (self.attention, self.entity_attention)

    @property
    def label(self) -> str:
        """The run's name for this network (run folders, plots, cross-play)."""
        label = self.attention
        if self.attention == "sparse" and self.sparse_pool != "sum":
            label = f"sparse-{self.sparse_pool}"
        if self.entity_attention not in ("same", self.attention):
            label += f"-entity-{self.entity_attention}"
            if self.entity_attention == "sparse" and self.sparse_pool != "sum":
                label += f"-{self.sparse_pool}"  # the pool acts on the entity attention alone here
        if self.sparse_init != "paper" and self.has_adaptive_normaliser:
            label += f"-init-{self.sparse_init}"
        if self.entity_layers != 2:
            label += f"-enc{self.entity_layers}"
        return label

    def kernel(self) -> str:
        """``normaliser_kernel`` with "auto" resolved for the backend JAX runs on now."""
        if self.normaliser_kernel != "auto":
            return self.normaliser_kernel
        return "pallas-acc-hidden" if one_gpu() else "xla"

    def validate(self) -> None:
        check_positive(self, ("hidden", "entity_layers"))
        if self.entity_kernel == "pallas" and self.entity_layers != 2:
            raise ValueError(
                f"--entity-kernel pallas fuses the paper's two-layer entity encoder, but --entity-layers is "
                f"{self.entity_layers}: use --entity-layers 2 or --entity-kernel xla"
            )
        if self.entity_kernel == "pallas" and self.activations != "float32":
            raise ValueError(
                f"--entity-kernel pallas computes in float32, but --activations is {self.activations}: "
                "use --activations float32 or --entity-kernel xla"
            )

    def build(self, env) -> SwarmGNN:
        """The GNN for ``env``'s action count; multi-relational (a relation per team pair) where it has teams."""
        self.validate()
        dtype = None if self.activations == "float32" else jnp.dtype(self.activations)
        return make_network(
            self.attention,
            env.num_actions,
            multi_relational=env.num_teams > 1,
            hidden=self.hidden,
            sparse_pool=self.sparse_pool,
            sparse_init=self.sparse_init,
            normaliser_kernel=self.kernel(),
            entity_kernel=self.entity_kernel,
            entity_attention=None if self.entity_attention == "same" else self.entity_attention,
            dtype=dtype,
            entity_layers=self.entity_layers,
        )


def validate(config: ppo.PPOConfig) -> None:
    """Every size of ``config`` >= 1 and the batch divisible into minibatches; ValueError naming the field."""
    check_positive(config, ("num_envs", "num_steps", "total_steps", "update_epochs", "num_minibatches"))
    config.validate()


def make_learner(config: ppo.PPOConfig, network: GNNConfig, env) -> Learner:
    validate(config)
    if config.normaliser_lr_scale != 1.0 and not network.has_adaptive_normaliser:
        raise ValueError(
            f"normaliser_lr_scale={config.normaliser_lr_scale:g} scales the adaptive normalisers' learning rate, "
            f"but the network {network.label!r} has none (--attention sparse or --entity-attention sparse has)"
        )
    net = network.build(env)

    @functools.cache
    def make_update(k: int):
        return ppo.make_train(config, env, net, k).update

    def shard(state, mesh):
        return sharding.shard_runner(state, mesh, config.num_envs, batch_axis=1)  # axis 0: seeds

    init = ppo.make_train(config, env, net).init

    def portable(state):
        return state._replace(env_state=None)

    def warm_start(state, params):
        return state._replace(params=params)

    steps, updates = config.steps_per_update, config.num_updates
    return Learner(net, init, make_update, lambda s: s, portable, shard, steps, updates, 10, warm_start)


SPEC = LearnerSpec("ppo", ppo.PPOConfig, GNNConfig, make_learner)
