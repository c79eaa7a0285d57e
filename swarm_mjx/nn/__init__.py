"""Networks: masked sparsemax / softmax, the adaptive sparse normaliser, attention and the swarm GNN."""

from swarm_mjx.nn.attention import (
    ATTENTIONS,
    POOLS,
    AdaptiveSparsemax,
    MultiHeadAttention,
    RelationalAttention,
    ScalarMLP,
    check_attention,
    check_pool,
    relation_masks,
)
from swarm_mjx.nn.gnn import MLP, SwarmGNN, attention_sparsity, make_network
from swarm_mjx.nn.sparsemax import masked_softmax, sparsemax

__all__ = [
    "ATTENTIONS",
    "MLP",
    "POOLS",
    "AdaptiveSparsemax",
    "MultiHeadAttention",
    "RelationalAttention",
    "ScalarMLP",
    "SwarmGNN",
    "attention_sparsity",
    "check_attention",
    "check_pool",
    "make_network",
    "masked_softmax",
    "relation_masks",
    "sparsemax",
]
