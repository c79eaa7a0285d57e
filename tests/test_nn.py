"""Tests for swarm_mjx.nn: sparsemax, the adaptive normaliser, attention and the swarm GNN."""

from __future__ import annotations

import dataclasses
import itertools

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.test_util import check_grads

from swarm_mjx.nn import (
    ATTENTIONS,
    AdaptiveSparsemax,
    MultiHeadAttention,
    attention_sparsity,
    make_network,
    masked_softmax,
    sparsemax,
)


@flax.struct.dataclass
class FakeObs:
    """Stands in for the env's Obs struct: the network only reads attributes."""

    self: jax.Array
    entities: jax.Array
    adjacency: jax.Array
    team: jax.Array


def random_obs(key: jax.Array, n: int, m: int, two_teams: bool = False, p_edge: float = 0.6) -> FakeObs:
    k_self, k_ent, k_adj, k_team = jax.random.split(key, 4)
    adjacency = jax.random.bernoulli(k_adj, p_edge, (n, n)) | jnp.eye(n, dtype=bool)
    team = jax.random.permutation(k_team, jnp.arange(n) % 2) if two_teams else jnp.zeros(n, jnp.int32)
    return FakeObs(
        self=jax.random.normal(k_self, (n, 4)),
        entities=jax.random.normal(k_ent, (n, m, 2)),
        adjacency=adjacency,
        team=team.astype(jnp.int32),
    )


def permute_obs(obs: FakeObs, perm: jax.Array) -> FakeObs:
    return FakeObs(
        self=obs.self[perm],
        entities=obs.entities[perm],
        adjacency=obs.adjacency[perm][:, perm],
        team=obs.team[perm],
    )


# ---------------------------------------------------------------- sparsemax


def test_sparsemax_matches_optax_projection() -> None:
    x = 3.0 * jax.random.normal(jax.random.key(0), (64, 9))
    expected = jax.vmap(optax.projections.projection_simplex)(x)
    p = sparsemax(x)
    np.testing.assert_allclose(p, expected, atol=1e-6)
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-6)
    assert jnp.all(p >= 0)
    assert jnp.mean(p == 0) > 0.3  # exact zeros, not merely small values
    np.testing.assert_allclose(sparsemax(x + 7.5), p, atol=1e-6)  # translation invariance


def test_sparsemax_axis_and_batch_dims() -> None:
    x = jax.random.normal(jax.random.key(1), (2, 5, 3, 4))
    p = sparsemax(x, axis=1)
    expected = jnp.moveaxis(sparsemax(jnp.moveaxis(x, 1, -1)), -1, 1)
    np.testing.assert_array_equal(p, expected)
    np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-6)


def test_sparsemax_float64_jvp_vjp_match_finite_differences() -> None:
    with jax.enable_x64(True):
        x = 2.0 * jax.random.normal(jax.random.key(2), (6, 8), dtype=jnp.float64)
        mask = jax.random.bernoulli(jax.random.key(3), 0.7, (6, 8)).at[:, 0].set(True)
        p = sparsemax(x, mask)
        assert p.dtype == jnp.float64
        # Finite differences are only valid away from the support's edges: check the margin.
        z = jnp.where(mask, x, jnp.inf)
        tau = jnp.min(jnp.where(p > 0, z - p, jnp.inf), axis=-1, keepdims=True)
        assert jnp.min(jnp.abs(jnp.where(mask, x - tau, jnp.inf))) > 1e-3
        assert jnp.any((p == 0) & mask)  # some allowed entries are cut off, so the support matters
        weights = jax.random.normal(jax.random.key(4), x.shape, dtype=jnp.float64)

        def f(x):
            return jnp.sum(jnp.sin(sparsemax(x, mask) * weights))

        check_grads(f, (x,), order=1, modes=("fwd", "rev"), eps=1e-6)
        check_grads(lambda x: sparsemax(x, mask), (x,), order=1, modes=("fwd", "rev"), eps=1e-6)
    assert jnp.ones(1).dtype == jnp.float32  # x64 did not leak into other tests


@pytest.mark.parametrize(
    "x",
    [
        np.array([1e9, 1e9 + 64, -1e9, 3.0, 0.0]),
        np.array([5.0, 5.0, 5.0, 5.0, 5.0]),
        np.array([3e38, -3e38, 1.0, 2.0, 0.0]),
        np.array([0.0, 1e6, 1e6, -1e6, 2.0]),
    ],
)
def test_masked_entries_exactly_zero(x: np.ndarray) -> None:
    x = jnp.asarray(x, jnp.float32)
    masks = jnp.array(list(itertools.product([False, True], repeat=5)))  # every mask of 5 entries
    allowed = masks.sum(-1)
    for fn in (sparsemax, masked_softmax):
        p = jax.vmap(fn, in_axes=(None, 0))(x, masks)
        assert jnp.all(jnp.isfinite(p)), fn.__name__
        assert jnp.all(p[~masks] == 0), fn.__name__
        np.testing.assert_allclose(p.sum(-1), (allowed > 0).astype(np.float32), atol=1e-5)
        single = allowed == 1
        np.testing.assert_array_equal(p[single], masks[single].astype(np.float32))


def test_masked_entries_get_zero_gradient() -> None:
    x = jax.random.normal(jax.random.key(5), (5, 6))
    x = x.at[0].set(0.0)  # a row of ties
    mask = jnp.array(
        [
            [1, 1, 1, 0, 0, 1],
            [1, 0, 0, 0, 0, 0],  # all but one masked
            [0, 0, 0, 0, 0, 0],  # all masked
            [1, 1, 1, 1, 1, 1],
            [0, 1, 0, 1, 0, 1],
        ],
        bool,
    )
    weights = jax.random.normal(jax.random.key(6), x.shape)
    for fn in (sparsemax, masked_softmax):
        grad = jax.grad(lambda x: jnp.sum(fn(x, mask) * weights))(x)
        assert jnp.all(jnp.isfinite(grad)), fn.__name__
        assert jnp.all(grad[~mask] == 0), fn.__name__
        assert jnp.all(grad[1:3] == 0), fn.__name__  # a single allowed entry: its weight is constant
        np.testing.assert_allclose(grad.sum(-1), 0.0, atol=1e-6)  # the simplex constraint


# ---------------------------------------------------------------- adaptive normaliser


def randomise(params, key: jax.Array, scale: float = 1.0):
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(key, len(leaves))
    return jax.tree.unflatten(
        tree, [scale * jax.random.normal(k, leaf.shape) for k, leaf in zip(keys, leaves, strict=True)]
    )


def set_gamma(params, gamma_raw: float):
    params = flax.core.unfreeze(params)
    params["params"]["gamma_raw"] = jnp.asarray(gamma_raw, jnp.float32)
    return params


@pytest.mark.parametrize("strict", [True, False])
def test_adaptive_normaliser_preserves_order(strict: bool) -> None:
    module = AdaptiveSparsemax(strict=strict)
    x = 2.0 * jax.random.normal(jax.random.key(7), (16, 12))
    mask = jax.random.bernoulli(jax.random.key(8), 0.7, x.shape).at[:, 0].set(True)
    params = module.init(jax.random.key(9), x, mask)
    for seed in range(4):
        p = params if seed == 0 else randomise(params, jax.random.key(seed))
        scores = module.apply(p, x, mask, method=AdaptiveSparsemax.scores)
        y = module.apply(p, x, mask)
        pairs = mask[:, :, None] & mask[:, None, :] & (x[:, :, None] > x[:, None, :])
        assert pairs.sum() > 100
        s_i, s_j = scores[:, :, None], scores[:, None, :]
        assert jnp.all(jnp.where(pairs, s_i > s_j if strict else s_i >= s_j, True)), seed
        assert jnp.all(jnp.where(pairs, y[:, :, None] >= y[:, None, :], True)), seed
        assert jnp.all(y[~mask] == 0)
        np.testing.assert_allclose(y.sum(-1), 1.0, atol=1e-5)


def test_adaptive_normaliser_gamma_limits() -> None:
    module = AdaptiveSparsemax()
    x = jnp.linspace(-2.0, 2.0, 9)[jax.random.permutation(jax.random.key(10), 9)]
    mask = jnp.ones(9, bool).at[jnp.argmax(x)].set(False).at[3].set(False)
    params = module.init(jax.random.key(11), x, mask)
    np.testing.assert_allclose(module.apply(params, method=AdaptiveSparsemax.gamma), 1.0, rtol=1e-6)
    sharp = module.apply(set_gamma(params, 1e6), x, mask)
    best = jnp.argmax(jnp.where(mask, x, -jnp.inf))
    np.testing.assert_array_equal(sharp, jax.nn.one_hot(best, 9))
    flat = module.apply(set_gamma(params, -30.0), x, mask)
    np.testing.assert_allclose(flat, mask / mask.sum(), atol=1e-6)


# ---------------------------------------------------------------- attention and network


@pytest.mark.parametrize("attention", ATTENTIONS)
def test_attention_respects_mask(attention: str) -> None:
    h = jax.random.normal(jax.random.key(12), (6, 16))
    mask = jax.random.bernoulli(jax.random.key(13), 0.5, (6, 6)).at[0].set(False)
    module = MultiHeadAttention(attention, qkv_dim=32, num_heads=4)
    params = module.init(jax.random.key(14), h, h, mask)
    out, w = module.apply(params, h, h, mask)
    assert out.shape == (6, 32) and w.shape == (4, 6, 6)
    assert jnp.all(w[:, ~mask] == 0)
    assert jnp.all(out[0] == 0)  # a query with nothing allowed reads nothing
    np.testing.assert_allclose(w.sum(-1), jnp.broadcast_to(mask.any(-1), (4, 6)), atol=1e-5)


@pytest.fixture(scope="module", params=[(a, r) for a in ATTENTIONS for r in (False, True)])
def network(request):
    attention, multi_relational = request.param
    net = make_network(attention, multi_relational=multi_relational, hidden=32, qkv_dim=32)
    obs = random_obs(jax.random.key(20), 5, 3, two_teams=multi_relational)
    params = net.init(jax.random.key(21), obs)
    return net, params, multi_relational


def test_network_shapes_and_aux(network) -> None:
    net, params, multi_relational = network
    obs = random_obs(jax.random.key(22), 7, 4, two_teams=multi_relational)
    logits, value, aux = jax.jit(net.apply)(params, obs)
    r = 2 if multi_relational else 1
    assert logits.shape == (7, 5) and value.shape == (7,)
    assert aux["agent_attention"].shape == (2, r, 4, 7, 7)
    assert aux["comm_graph"].shape == (7, 7)
    assert aux["entity_attention"].shape == (7, 4, 4)
    assert jnp.all(aux["agent_attention"][..., ~obs.adjacency] == 0)
    sparsity = attention_sparsity(aux["agent_attention"], aux["agent_mask"])
    assert 0.0 <= sparsity <= 1.0
    if net.attention == "dense":
        assert sparsity == 0.0


def test_network_permutation_equivariant(network) -> None:
    net, params, multi_relational = network
    obs = random_obs(jax.random.key(23), 8, 3, two_teams=multi_relational)
    perm = jax.random.permutation(jax.random.key(24), 8)
    apply = jax.jit(net.apply)
    logits, value, aux = apply(params, obs)
    logits_p, value_p, aux_p = apply(params, permute_obs(obs, perm))
    np.testing.assert_allclose(logits_p, logits[perm], atol=1e-5)
    np.testing.assert_allclose(value_p, value[perm], atol=1e-5)
    np.testing.assert_allclose(aux_p["comm_graph"], aux["comm_graph"][perm][:, perm], atol=1e-5)


def test_network_vmap_matches_single_calls(network) -> None:
    net, params, multi_relational = network
    keys = jax.random.split(jax.random.key(25), 3)
    batch = [random_obs(k, 6, 2, two_teams=multi_relational) for k in keys]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[dataclasses.asdict(o) for o in batch])
    logits, value, _ = jax.jit(jax.vmap(net.apply, in_axes=(None, 0)))(params, FakeObs(**stacked))
    for b, obs in enumerate(batch):
        logits_b, value_b, _ = net.apply(params, obs)
        np.testing.assert_allclose(logits[b], logits_b, atol=1e-5)
        np.testing.assert_allclose(value[b], value_b, atol=1e-5)


def test_network_gradients_finite(network) -> None:
    net, params, multi_relational = network
    obs = random_obs(jax.random.key(26), 6, 3, two_teams=multi_relational, p_edge=0.2)
    tied = FakeObs(  # identical agents: every attention logit ties
        self=jnp.ones((6, 4)),
        entities=jnp.ones((6, 3, 2)),
        adjacency=jnp.ones((6, 6), bool),
        team=obs.team,
    )

    def loss(params, obs):
        logits, value, _ = net.apply(params, obs)
        return jnp.sum(jax.nn.log_softmax(logits)[:, 0]) + jnp.sum(value**2)

    for o in (obs, tied):
        grads = jax.jit(jax.grad(loss))(params, o)
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
        assert any(bool(jnp.any(g != 0)) for g in jax.tree.leaves(grads["params"]["message_attention"]))


def test_network_runs_at_any_size(network) -> None:
    net, params, multi_relational = network
    for n, m in ((5, 2), (50, 7)):
        obs = random_obs(jax.random.key(n), n, m, two_teams=multi_relational)
        logits, value, aux = jax.jit(net.apply)(params, obs)
        assert logits.shape == (n, 5) and value.shape == (n,)
        assert jnp.all(jnp.isfinite(logits)) and jnp.all(jnp.isfinite(value))
        assert aux["entity_attention"].shape[-1] == m


def test_multi_relational_masks_split_teams() -> None:
    net = make_network("sparse", multi_relational=True, hidden=32, qkv_dim=32)
    obs = random_obs(jax.random.key(27), 8, 3, two_teams=True, p_edge=1.0)
    params = net.init(jax.random.key(28), obs)
    _, _, aux = net.apply(params, obs)
    same = obs.team[:, None] == obs.team[None, :]
    teammates, opponents = aux["agent_attention"][:, 0], aux["agent_attention"][:, 1]
    assert jnp.all(teammates[..., ~same] == 0)
    assert jnp.all(opponents[..., same] == 0)
    np.testing.assert_allclose(teammates.sum(-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(opponents.sum(-1), 1.0, atol=1e-5)
    relations = params["params"]["message_attention"]
    assert set(relations) == {"relation_0", "relation_1"}  # separate parameters per relation


def test_make_network_rejects_unknown_options() -> None:
    with pytest.raises(ValueError, match="dense, sparsemax, sparse"):
        make_network("softmax")
    with pytest.raises(ValueError, match="unknown SwarmGNN option"):
        make_network("sparse", hiden=64)


def test_attention_sparsity_counts_exact_zeros() -> None:
    weights = jnp.array([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]])
    mask = jnp.array([[True, True, True], [True, True, False]])
    np.testing.assert_allclose(attention_sparsity(weights, mask), 2 / 5)
