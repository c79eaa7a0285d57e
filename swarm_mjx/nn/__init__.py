"""Networks: masked sparsemax / softmax, the adaptive sparse normaliser, attention and the swarm GNN."""

from swarm_mjx.nn.attention import (
    ATTENTIONS,
    KERNELS,
    POOLS,
    SPARSE_INITS,
    AdaptiveSparsemax,
    MultiHeadAttention,
    RelationalAttention,
    ScalarMLP,
    check_attention,
    check_kernel,
    check_pool,
    check_sparse_init,
    relation_masks,
)
from swarm_mjx.nn.gnn import MLP, SwarmGNN, attention_sparsity, make_network
from swarm_mjx.nn.sparsemax import masked_softmax, sparsemax

__all__ = [
    "ATTENTIONS",
    "KERNELS",
    "MLP",
    "POOLS",
    "SPARSE_INITS",
    "AdaptiveSparsemax",
    "MultiHeadAttention",
    "RelationalAttention",
    "ScalarMLP",
    "SwarmGNN",
    "attention_sparsity",
    "check_attention",
    "check_kernel",
    "check_pool",
    "check_sparse_init",
    "make_network",
    "masked_softmax",
    "relation_masks",
    "sparsemax",
]
