"""Tests for swarm_mjx.nn: sparsemax, the adaptive normaliser, attention and the swarm GNN.

Test data comes from numpy's RNG: drawing it with jax.random would compile a sampler for every new shape,
which on a 2-core machine costs more than the tests themselves.
"""

from __future__ import annotations

import functools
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
    """Stands in for the env's Obs struct: the network only reads these attributes."""

    self: jax.Array
    entities: jax.Array
    adjacency: jax.Array
    team: jax.Array


def normal(seed: int, *shape: int, scale: float = 1.0) -> np.ndarray:
    return (scale * np.random.default_rng(seed).standard_normal(shape)).astype(np.float32)


def bernoulli(seed: int, p: float, *shape: int) -> np.ndarray:
    return np.random.default_rng(seed).random(shape) < p


def random_obs(seed: int, n: int, m: int, two_teams: bool = False, p_edge: float = 0.6) -> FakeObs:
    rng = np.random.default_rng(seed)
    adjacency = (rng.random((n, n)) < p_edge) | np.eye(n, dtype=bool)
    team = rng.permutation(np.arange(n) % 2) if two_teams else np.zeros(n)
    return FakeObs(
        self=jnp.asarray(rng.standard_normal((n, 4)), jnp.float32),
        entities=jnp.asarray(rng.standard_normal((n, m, 2)), jnp.float32),
        adjacency=jnp.asarray(adjacency),
        team=jnp.asarray(team, jnp.int32),
    )


def permute_obs(obs: FakeObs, perm: np.ndarray) -> FakeObs:
    return FakeObs(
        self=obs.self[perm],
        entities=obs.entities[perm],
        adjacency=obs.adjacency[perm][:, perm],
        team=obs.team[perm],
    )


def stack_obs(batch: list[FakeObs]) -> FakeObs:
    return jax.tree.map(lambda *xs: jnp.stack(xs), *batch)


# ---------------------------------------------------------------- sparsemax


def test_sparsemax_matches_optax_projection() -> None:
    x = jnp.asarray(normal(0, 64, 9, scale=3.0))
    expected = jax.vmap(optax.projections.projection_simplex)(x)
    p = sparsemax(x)
    np.testing.assert_allclose(p, expected, atol=1e-6)
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-6)
    assert jnp.all(p >= 0)
    assert jnp.mean(p == 0) > 0.3  # exact zeros, not merely small values
    np.testing.assert_allclose(sparsemax(x + 7.5), p, atol=1e-6)  # translation invariance


def test_sparsemax_axis_and_batch_dims() -> None:
    x = jnp.asarray(normal(1, 2, 5, 3, 4))
    p = sparsemax(x, axis=1)
    expected = jnp.moveaxis(sparsemax(jnp.moveaxis(x, 1, -1)), -1, 1)
    np.testing.assert_array_equal(p, expected)
    np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-6)


def test_sparsemax_float64_jvp_vjp_match_finite_differences() -> None:
    with jax.enable_x64(True):
        x = jnp.asarray(normal(2, 6, 8, scale=2.0), jnp.float64)
        mask = jnp.asarray(bernoulli(3, 0.7, 6, 8)).at[:, 0].set(True)
        weights = jnp.asarray(normal(4, 6, 8), jnp.float64)
        p = sparsemax(x, mask)
        assert p.dtype == jnp.float64
        assert jnp.any((p == 0) & mask)  # some allowed entries are cut off, so the support matters
        # Finite differences hold only away from the support's edge: check the inputs keep a margin.
        tau = jnp.min(jnp.where(p > 0, x - p, jnp.inf), axis=-1, keepdims=True)
        assert jnp.min(jnp.abs(jnp.where(mask, x - tau, jnp.inf))) > 1e-3

        f = jax.jit(lambda x: sparsemax(x, mask))
        check_grads(f, (x,), order=1, modes=("fwd", "rev"), eps=1e-6)
        check_grads(lambda x: jnp.sum(jnp.sin(f(x) * weights)), (x,), order=1, eps=1e-6)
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
    x = jnp.asarray(normal(5, 5, 6)).at[0].set(0.0)  # row 0: all logits tie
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
    weights = jnp.asarray(normal(6, 5, 6))
    for fn in (sparsemax, masked_softmax):
        grad = jax.jit(jax.grad(lambda x, fn=fn: jnp.sum(fn(x, mask) * weights)))(x)
        assert jnp.all(jnp.isfinite(grad)), fn.__name__
        assert jnp.all(grad[~mask] == 0), fn.__name__
        assert jnp.all(grad[1:3] == 0), fn.__name__  # a single allowed entry: its weight is constant
        assert jnp.any(grad[0] != 0), fn.__name__  # ties still pass a gradient
        np.testing.assert_allclose(grad.sum(-1), 0.0, atol=1e-6)  # the simplex constraint


def test_non_finite_masked_logits_do_not_leak() -> None:
    x = jnp.array([jnp.nan, 1.0, jnp.inf, 2.0, -jnp.inf])
    mask = jnp.array([False, True, False, True, False])
    for fn in (sparsemax, masked_softmax):
        p, grad = jax.value_and_grad(lambda x, fn=fn: fn(x, mask)[1])(x)
        assert jnp.isfinite(p) and jnp.all(jnp.isfinite(grad)), fn.__name__
        assert jnp.all(grad[~mask] == 0), fn.__name__


# ---------------------------------------------------------------- adaptive normaliser


def randomise(params, seed: int, scale: float = 1.0):
    """Every parameter redrawn from N(0, scale^2): order preservation must not depend on the init."""
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda leaf: jnp.asarray(scale * rng.standard_normal(leaf.shape), leaf.dtype), params)


def set_gamma(params, gamma_raw: float):
    params = flax.core.unfreeze(params)
    params["params"]["gamma_raw"] = jnp.asarray(gamma_raw, jnp.float32)
    return params


@pytest.mark.parametrize("strict", [True, False])
def test_adaptive_normaliser_preserves_order(strict: bool) -> None:
    module = AdaptiveSparsemax(strict=strict)
    x = jnp.asarray(normal(7, 16, 12, scale=2.0))
    mask = jnp.asarray(bernoulli(8, 0.7, 16, 12)).at[:, 0].set(True)
    params = jax.jit(module.init)(jax.random.key(9), x, mask)

    @jax.jit
    def scores_and_weights(p):
        return module.apply(p, x, mask, method=AdaptiveSparsemax.scores), module.apply(p, x, mask)

    pairs = mask[:, :, None] & mask[:, None, :] & (x[:, :, None] > x[:, None, :])
    assert pairs.sum() > 100
    for seed in range(4):
        p = params if seed == 0 else randomise(params, seed, scale=1.0 + seed)
        scores, y = scores_and_weights(p)
        s_i, s_j = scores[:, :, None], scores[:, None, :]
        # With the positive skip G is strictly increasing; the paper-exact form only non-decreasing.
        assert jnp.all(jnp.where(pairs, s_i > s_j if strict else s_i >= s_j, True)), seed
        assert jnp.all(jnp.where(pairs, y[:, :, None] >= y[:, None, :], True)), seed
        assert jnp.all(y[~mask] == 0)
        np.testing.assert_allclose(y.sum(-1), 1.0, atol=1e-5)


def test_adaptive_normaliser_mean_pool_does_not_grow_with_the_row() -> None:
    """pool="mean": a row and the same row with every entry repeated 3 times get the same scores (the pooled
    term is a mean); the paper's sum pool changes them. Unknown pools are a ValueError naming the valid ones."""
    x = jnp.asarray(normal(12, 8, 5, scale=2.0))
    tiled = jnp.tile(x, (1, 3))
    for pool, same in (("mean", True), ("sum", False)):
        module = AdaptiveSparsemax(pool=pool)
        params = randomise(jax.jit(module.init)(jax.random.key(13), x), 14)
        scores = module.apply(params, x, method=AdaptiveSparsemax.scores)
        repeated = module.apply(params, tiled, method=AdaptiveSparsemax.scores)[:, :5]
        assert bool(jnp.allclose(scores, repeated, rtol=1e-5, atol=1e-6)) is same, pool
    with pytest.raises(ValueError, match="sparse_pool 'max'; valid: sum, mean"):
        AdaptiveSparsemax(pool="max").init(jax.random.key(0), x)
    with pytest.raises(ValueError, match="sparse_pool"):
        make_network("dense", sparse_pool="max")


def test_adaptive_normaliser_sparsemax_init_starts_as_sparsemax() -> None:
    """start="sparsemax": at initialisation the weights are within a few percent of plain sparsemax's, where
    the default initialisation's G amplifies the logits (more rows one-hot than sparsemax on the same logits).
    The default initialisation is unchanged by the option (the same parameters from the same key)."""
    x = jnp.asarray(normal(15, 256, 5))
    mask = jnp.asarray(np.random.default_rng(16).random((256, 5)) < 0.8).at[:, 0].set(True)
    plain = sparsemax(x, mask)
    for key in range(3):
        module = AdaptiveSparsemax(start="sparsemax")
        y = module.apply(module.init(jax.random.key(key), x, mask), x, mask)
        assert float(jnp.max(jnp.abs(y - plain))) < 0.05, key
        paper = AdaptiveSparsemax()
        params = paper.init(jax.random.key(key), x, mask)
        onehot = jnp.mean(jnp.max(paper.apply(params, x, mask), -1) > 0.999)
        assert float(onehot) > float(jnp.mean(jnp.max(plain, -1) > 0.999)), key
    default = AdaptiveSparsemax(start="paper").init(jax.random.key(0), x)
    jax.tree.map(np.testing.assert_array_equal, default, AdaptiveSparsemax().init(jax.random.key(0), x))
    with pytest.raises(ValueError, match="sparse_init 'zero'; valid: paper, sparsemax"):
        make_network("sparse", sparse_init="zero")
    with pytest.raises(ValueError, match="needs strict=True"):
        AdaptiveSparsemax(start="sparsemax", strict=False).init(jax.random.key(0), x)
    # The variant is named in the run's label wherever a network has an adaptive normaliser to start.
    from swarm_mjx.learners.ppo import GNNConfig

    assert GNNConfig(sparse_init="sparsemax").label == "sparse-init-sparsemax"
    assert GNNConfig("dense", entity_attention="sparse", sparse_init="sparsemax").label == (
        "dense-entity-sparse-init-sparsemax"
    )
    assert GNNConfig("dense", sparse_init="sparsemax").label == "dense"


def test_network_labels_name_every_setting_that_acts() -> None:
    """Two networks that differ get different labels (run folders, plots and cross-play key on them): the
    pool and the init act wherever an adaptive normaliser is, the entity normaliser where it differs."""
    import itertools

    from swarm_mjx.learners.ppo import GNNConfig

    labels: dict[str, tuple] = {}
    for attention, entity, pool, init in itertools.product(
        ("sparse", "dense", "sparsemax"),
        ("same", "sparse", "dense", "sparsemax"),
        ("sum", "mean"),
        ("paper", "sparsemax"),
    ):
        config = GNNConfig(attention, sparse_pool=pool, sparse_init=init, entity_attention=entity)
        adaptive = config.has_adaptive_normaliser
        acting = (
            attention,
            attention if entity == "same" else entity,
            pool if adaptive else None,
            init if adaptive else None,
        )
        assert labels.setdefault(config.label, acting) == acting, f"{config.label!r} names two networks"
    assert GNNConfig("dense", entity_attention="sparse", sparse_pool="mean").label == "dense-entity-sparse-mean"
    assert GNNConfig(sparse_pool="mean", entity_attention="dense").label == "sparse-mean-entity-dense"


def test_adaptive_normaliser_gamma_limits() -> None:
    module = AdaptiveSparsemax()
    x = jnp.asarray(np.random.default_rng(10).permutation(np.linspace(-2.0, 2.0, 9)), jnp.float32)
    mask = jnp.ones(9, bool).at[jnp.argmax(x)].set(False).at[3].set(False)
    params = jax.jit(module.init)(jax.random.key(11), x, mask)
    np.testing.assert_allclose(module.apply(params, method=AdaptiveSparsemax.gamma), 1.0, rtol=1e-6)
    apply = jax.jit(module.apply)
    sharp = apply(set_gamma(params, 1e6), x, mask)
    best = jnp.argmax(jnp.where(mask, x, -jnp.inf))  # the largest allowed logit, not the masked maximum
    np.testing.assert_array_equal(sharp, jax.nn.one_hot(best, 9))
    flat = apply(set_gamma(params, -30.0), x, mask)
    np.testing.assert_allclose(flat, mask / mask.sum(), atol=1e-6)


# ---------------------------------------------------------------- attention


@pytest.mark.parametrize("attention", ATTENTIONS)
def test_attention_respects_mask(attention: str) -> None:
    h = jnp.asarray(normal(12, 6, 16))
    mask = jnp.asarray(bernoulli(13, 0.5, 6, 6)).at[0].set(False)
    module = MultiHeadAttention(attention, qkv_dim=32, num_heads=4)
    params = jax.jit(module.init)(jax.random.key(14), h, h, mask)
    out, w = jax.jit(module.apply)(params, h, h, mask)
    assert out.shape == (6, 32) and w.shape == (4, 6, 6)
    assert jnp.all(w[:, ~mask] == 0)
    assert jnp.all(out[0] == 0)  # a query with nothing allowed reads nothing
    np.testing.assert_allclose(w.sum(-1), jnp.broadcast_to(mask.any(-1), (4, 6)), atol=1e-5)


# ---------------------------------------------------------------- network

# Every normaliser, and both relation modes (the relational wrapper does not depend on the normaliser).
# All fixture-based tests use N_AGENTS and N_ENTITIES (where the parameters are initialised), so each
# configuration compiles its forward pass once.
NETWORKS = [("dense", False), ("sparsemax", True), ("sparse", False)]
N_AGENTS, N_ENTITIES = 5, 2


@functools.cache
def build(attention: str, multi_relational: bool):
    net = make_network(attention, multi_relational=multi_relational, hidden=32, qkv_dim=32)
    obs = random_obs(20, N_AGENTS, N_ENTITIES, two_teams=multi_relational)
    return net, jax.jit(net.apply), net.init(jax.random.key(21), obs)


@pytest.fixture(params=NETWORKS, ids=[f"{a}-{2 if r else 1}rel" for a, r in NETWORKS])
def network(request):
    attention, multi_relational = request.param
    return *build(attention, multi_relational), multi_relational


def test_network_shapes_and_aux(network) -> None:
    net, apply, params, multi_relational = network
    n, m, r = N_AGENTS, N_ENTITIES, 2 if multi_relational else 1
    obs = random_obs(22, n, m, two_teams=multi_relational)
    logits, value, aux = apply(params, obs)
    assert logits.shape == (n, 5) and value.shape == (n,)
    assert logits.dtype == value.dtype == jnp.float32
    assert aux["agent_attention"].shape == (2, r, 4, n, n)
    assert aux["comm_graph"].shape == (n, n)
    assert aux["entity_attention"].shape == (n, 4, m)
    assert jnp.all(aux["agent_attention"][..., ~obs.adjacency] == 0)
    np.testing.assert_allclose(aux["entity_attention"].sum(-1), 1.0, atol=1e-5)
    sparsity = attention_sparsity(aux["agent_attention"], aux["agent_mask"])
    assert 0.0 <= sparsity <= 1.0
    if net.attention == "dense":
        assert sparsity == 0.0


def test_network_permutation_equivariant(network) -> None:
    _, apply, params, multi_relational = network
    obs = random_obs(23, N_AGENTS, N_ENTITIES, two_teams=multi_relational)
    perm = np.random.default_rng(24).permutation(N_AGENTS)
    logits, value, aux = apply(params, obs)
    logits_p, value_p, aux_p = apply(params, permute_obs(obs, perm))
    np.testing.assert_allclose(logits_p, logits[perm], atol=1e-5)
    np.testing.assert_allclose(value_p, value[perm], atol=1e-5)
    np.testing.assert_allclose(aux_p["comm_graph"], aux["comm_graph"][perm][:, perm], atol=1e-5)


def test_network_vmap_and_gradients(network) -> None:
    # One compiled function gives both the batched outputs and the gradient: compiling is what costs here.
    net, apply, params, multi_relational = network
    n, m, r = N_AGENTS, N_ENTITIES, 2 if multi_relational else 1
    batch = [
        random_obs(26, n, m, two_teams=multi_relational, p_edge=0.2),  # mostly masked rows
        FakeObs(  # identical agents: every attention logit ties
            self=jnp.ones((n, 4)),
            entities=jnp.ones((n, m, 2)),
            adjacency=jnp.ones((n, n), bool),
            team=jnp.asarray(np.arange(n) % r, jnp.int32),
        ),
        random_obs(27, n, m, two_teams=multi_relational),
    ]

    @jax.jit
    def loss_and_grad(params, obs):
        def loss(params):
            out = jax.vmap(net.apply, in_axes=(None, 0))(params, obs)
            logits, value, _ = out
            return jnp.mean(jax.nn.log_softmax(logits)[..., 0]) + jnp.mean(value**2), out

        return jax.value_and_grad(loss, has_aux=True)(params)

    (_, (logits, value, aux)), grads = loss_and_grad(params, stack_obs(batch))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
    message = jax.tree.leaves(grads["params"]["message_attention"])
    assert any(bool(jnp.any(g != 0)) for g in message)
    assert aux["agent_attention"].shape == (3, 2, r, 4, n, n)
    assert 0.0 <= attention_sparsity(aux["agent_attention"], aux["agent_mask"]) <= 1.0
    for b, obs in enumerate(batch):
        logits_b, value_b, _ = apply(params, obs)
        np.testing.assert_allclose(logits[b], logits_b, atol=1e-5)
        np.testing.assert_allclose(value[b], value_b, atol=1e-5)


def test_network_runs_at_any_size(network) -> None:
    _, apply, params, multi_relational = network
    n, m = 50, 7  # the parameters were initialised at N_AGENTS = 5, N_ENTITIES = 2
    obs = random_obs(40, n, m, two_teams=multi_relational)
    logits, value, aux = apply(params, obs)
    assert logits.shape == (n, 5) and value.shape == (n,)
    assert jnp.all(jnp.isfinite(logits)) and jnp.all(jnp.isfinite(value))
    assert aux["entity_attention"].shape == (n, 4, m)
    np.testing.assert_allclose(aux["agent_attention"].sum(-1), 1.0, atol=1e-5)


def test_multi_relational_masks_split_teams() -> None:
    _, apply, params = build("sparsemax", True)
    obs = random_obs(27, N_AGENTS, N_ENTITIES, two_teams=True, p_edge=1.0)
    _, _, aux = apply(params, obs)
    same = obs.team[:, None] == obs.team[None, :]
    teammates, opponents = aux["agent_attention"][:, 0], aux["agent_attention"][:, 1]
    assert jnp.all(teammates[..., ~same] == 0)
    assert jnp.all(opponents[..., same] == 0)
    np.testing.assert_allclose(teammates.sum(-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(opponents.sum(-1), 1.0, atol=1e-5)
    assert set(params["params"]["message_attention"]) == {"relation_0", "relation_1"}  # own parameters


def test_make_network_rejects_unknown_options() -> None:
    with pytest.raises(ValueError, match="dense, sparsemax, sparse"):
        make_network("softmax")
    with pytest.raises(ValueError, match="unknown SwarmGNN option"):
        make_network("sparse", hiden=64)


def test_entity_attention_can_have_its_own_normaliser() -> None:
    """entity_attention="dense": the agent-to-entity weights are a softmax (no exact zeros, no adaptive
    normaliser's parameters there) while the communication graph keeps the sparse one."""
    obs = random_obs(25, N_AGENTS, N_ENTITIES)
    net = make_network("sparse", hidden=32, qkv_dim=32, entity_attention="dense")
    params = net.init(jax.random.key(26), obs)
    assert "normaliser" not in params["params"]["entity_attention"]
    assert "normaliser" in params["params"]["message_attention"]["relation_0"]
    apply = jax.jit(net.apply)
    assert bool(jnp.all(apply(params, obs)[2]["entity_attention"] > 0))
    aux = apply(randomise(params, 27, scale=3.0), obs)[2]  # sharp logits: the sparse graph has exact zeros
    assert attention_sparsity(aux["agent_attention"], aux["agent_mask"]) > 0
    with pytest.raises(ValueError, match="unknown attention 'soft'"):
        make_network("sparse", entity_attention="soft")


def test_one_layer_entity_encoder_is_a_named_variant() -> None:
    """entity_layers=1 (the cheaper variant): the entity encoder has one layer and the network still runs and
    normalises; its label says so, and the fused entity kernels (a two-layer encoder) and bad values are refused."""
    from swarm_mjx.learners.ppo import GNNConfig

    obs = random_obs(28, N_AGENTS, N_ENTITIES)

    def encoder_layers(layers: int) -> list[str]:
        params = make_network("sparse", hidden=32, qkv_dim=32, entity_layers=layers).init(jax.random.key(29), obs)
        return sorted(params["params"]["entity_encoder"])

    assert encoder_layers(1) == ["Dense_0"] and encoder_layers(2) == ["Dense_0", "Dense_1"]
    net = make_network("sparse", hidden=32, qkv_dim=32, entity_layers=1)
    params = net.init(jax.random.key(29), obs)
    logits, value, aux = jax.jit(net.apply)(params, obs)
    assert logits.shape == (N_AGENTS, 5) and bool(jnp.isfinite(value).all())
    np.testing.assert_allclose(aux["entity_attention"].sum(-1), 1.0, atol=1e-5)
    assert GNNConfig(entity_layers=1).label == "sparse-enc1" and GNNConfig().label == "sparse"
    with pytest.raises(ValueError, match="entity_layers must be an int >= 1"):
        make_network("sparse", entity_layers=0)
    with pytest.raises(ValueError, match="two-layer entity encoder"):
        make_network("sparse", entity_layers=1, entity_kernel="pallas")
    with pytest.raises(ValueError, match="--entity-layers 2 or --entity-kernel xla"):
        GNNConfig(entity_layers=1, entity_kernel="pallas").validate()
    with pytest.raises(ValueError, match="entity_layers must be an integer >= 1"):
        GNNConfig(entity_layers=0).validate()


def test_attention_sparsity_counts_exact_zeros() -> None:
    weights = jnp.array([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]])
    mask = jnp.array([[True, True, True], [True, True, False]])
    np.testing.assert_allclose(attention_sparsity(weights, mask), 2 / 5)


# ---------------------------------------------------------------- the speed levers: same function


def test_pairwise_threshold_matches_the_sorted_one() -> None:
    """The sort-free threshold (rows up to PAIRWISE_MAX_D) against the sorted one, with ties and masks."""
    from swarm_mjx.nn.sparsemax import _threshold_pairwise, _threshold_sorted

    rng = np.random.default_rng(50)
    x = rng.standard_normal((400, 30)).round(1)  # one decimal: many ties
    x[:50] = 0.0  # whole rows tied
    mask = rng.random((400, 30)) < 0.7
    mask[50:60] = False  # fully masked rows
    mask[60:70, 1:] = False  # one allowed entry
    z = np.where(mask, x - np.where(mask, x, -np.inf).max(-1, keepdims=True), np.finfo(np.float32).min)
    z, mask = jnp.asarray(z, jnp.float32), jnp.asarray(mask)
    np.testing.assert_allclose(_threshold_pairwise(z, mask), _threshold_sorted(z, mask), atol=1e-6)


def _fast_and_reference(attention: str, multi_relational: bool, num_hops: int = 2, **fast):
    kw = dict(multi_relational=multi_relational, hidden=32, qkv_dim=32, num_hops=num_hops)
    return make_network(attention, **kw, **fast), make_network(
        attention, **kw, fold_entity_attention=False, remat=False
    )


@pytest.mark.parametrize("attention", ["sparse", "dense"])
def test_folded_entity_attention_and_remat_compute_the_same_network(attention: str) -> None:
    """Folding the entity K/V projections and rematerialising the normaliser change neither the parameters
    (same names, shapes and initial values) nor, beyond float rounding, the outputs and gradients."""
    fast, ref = _fast_and_reference(attention, False)
    obs = stack_obs([random_obs(60 + i, 6, 9) for i in range(3)])
    one = jax.tree.map(lambda x: x[0], obs)
    p_fast, p_ref = fast.init(jax.random.key(61), one), ref.init(jax.random.key(61), one)
    assert jax.tree.structure(p_fast) == jax.tree.structure(p_ref)
    for a, b in zip(jax.tree.leaves(p_fast), jax.tree.leaves(p_ref), strict=True):
        np.testing.assert_array_equal(a, b)

    _assert_same_outputs_and_gradients(fast, ref, p_ref, obs, atol=1e-6)


def _assert_same_outputs_and_gradients(fast, ref, params, obs, atol: float) -> None:
    """Two networks over one set of parameters: the same logits and values (``rtol`` 1e-5, ``atol``) and the
    same loss gradients."""

    def loss_and_grad(net):
        def loss(p):
            logits, value, _ = jax.vmap(net.apply, in_axes=(None, 0))(p, obs)
            return jnp.mean(jax.nn.log_softmax(logits)[..., 0]) + jnp.mean(value**2), (logits, value)

        return jax.jit(jax.value_and_grad(loss, has_aux=True))(params)

    (_, out_fast), g_fast = loss_and_grad(fast)
    (_, out_ref), g_ref = loss_and_grad(ref)
    for a, b in zip(out_fast, out_ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=atol)
    # Some normaliser gradients are exactly 0 in exact arithmetic (sparsemax ignores a shift of all scores)
    # and rounding noise in float32: compare every leaf at the scale of the largest gradient.
    scale = max(float(jnp.abs(g).max()) for g in jax.tree.leaves(g_ref))
    for a, b in zip(jax.tree.leaves(g_fast), jax.tree.leaves(g_ref), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5 * scale)


@pytest.mark.parametrize("d", [1, 2])
def test_relu_mlp_hand_written_backward_matches_autodiff(d: int) -> None:
    """The normaliser MLPs' recomputing backward against autodiff of the same expression, with hidden units
    exactly at their kink (a relu's derivative at 0 is 0 in both) and several leading axes."""
    from swarm_mjx.nn.attention import relu_mlp

    rng = np.random.default_rng(80)
    x = rng.standard_normal((3, 5, 7, d)).astype(np.float32)
    x[0, 0] = 0.0
    w1 = rng.standard_normal((d, 16)).astype(np.float32)
    b1 = rng.standard_normal(16).astype(np.float32)
    b1[:4] = 0.0  # with x = 0 above: pre-activations exactly 0
    w2 = rng.standard_normal(16).astype(np.float32)
    g = rng.standard_normal((3, 5, 7)).astype(np.float32)

    def autodiff(x, w1, b1, w2):
        return jnp.sum(jax.nn.relu(b1 + sum(x[..., i, None] * w1[i] for i in range(d))) * w2, axis=-1)

    out, vjp = jax.vjp(relu_mlp, x, w1, b1, w2)
    out_ref, vjp_ref = jax.vjp(autodiff, x, w1, b1, w2)
    np.testing.assert_array_equal(out, out_ref)
    for a, b in zip(vjp(g), vjp_ref(g), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_bfloat16_network_keeps_float32_parameters_and_outputs() -> None:
    net = make_network("sparse", multi_relational=True, hidden=32, qkv_dim=32, dtype=jnp.bfloat16)
    obs = random_obs(70, 6, 3, two_teams=True)
    params = net.init(jax.random.key(71), obs)
    assert {x.dtype for x in jax.tree.leaves(params)} == {jnp.dtype(jnp.float32)}
    logits, value, aux = jax.jit(net.apply)(params, obs)
    assert logits.dtype == value.dtype == aux["agent_attention"].dtype == jnp.float32
    np.testing.assert_allclose(aux["agent_attention"].sum(-1), 1.0, atol=1e-5)  # normalised in float32
    ref = make_network("sparse", multi_relational=True, hidden=32, qkv_dim=32)
    logits_32, _, _ = jax.jit(ref.apply)(params, obs)
    np.testing.assert_allclose(logits, logits_32, atol=0.05 * float(jnp.abs(logits_32).max()) + 1e-4)


def _mlp_case(rng, shape, d: int, k: int):
    x = rng.standard_normal((*shape, d)).astype(np.float32)
    x.reshape(-1, d)[:3] = 0.0
    w1, b1, w2 = (rng.standard_normal(s).astype(np.float32) for s in ((d, k), (k,), (k,)))
    b1[:2] = 0.0  # with x = 0 above: pre-activations exactly at the kink
    return x, w1, b1, w2


@pytest.mark.parametrize(("d", "k", "shape"), [(1, 16, (3, 5, 7)), (2, 64, (2, 30, 30)), (2, 10, (5,))])
def test_pallas_normaliser_mlp_matches_the_xla_one(d: int, k: int, shape: tuple) -> None:
    """``relu_mlp_pallas`` (interpret mode) against ``relu_mlp``: values and gradients, with element counts
    that are not a multiple of the kernel's block, a hidden width that is not a power of two and units at
    their kink; under a vmap over envs (weights shared) and over seeds (weights batched too)."""
    from swarm_mjx.nn.attention import relu_mlp
    from swarm_mjx.nn.mlp_pallas import relu_mlp_pallas

    rng = np.random.default_rng(90 + d + k)
    x, w1, b1, w2 = _mlp_case(rng, shape, d, k)
    g = rng.standard_normal(shape).astype(np.float32)
    out, vjp = jax.vjp(relu_mlp_pallas, x, w1, b1, w2)
    out_ref, vjp_ref = jax.vjp(relu_mlp, x, w1, b1, w2)
    assert out.shape == out_ref.shape and out.dtype == out_ref.dtype
    np.testing.assert_allclose(out, out_ref, rtol=1e-5, atol=1e-5)
    for a, b in zip(vjp(g), vjp_ref(g), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)

    def loss(mlp):
        def f(w1, b1, w2, xs):
            return jnp.sum(jnp.sin(jax.vmap(lambda xe: mlp(xe, w1, b1, w2))(xs)))

        return jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))

    envs = np.stack([x, -x, 0.5 * x])
    for a, b in zip(loss(relu_mlp_pallas)(w1, b1, w2, envs), loss(relu_mlp)(w1, b1, w2, envs), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
    seeds = [np.stack([w, 0.5 * w]) for w in (w1, b1, w2)]
    got = jax.vmap(loss(relu_mlp_pallas))(*seeds, np.stack([envs, -envs]))
    want = jax.vmap(loss(relu_mlp))(*seeds, np.stack([envs, -envs]))
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(("attention", "two_teams"), [("sparse", False), ("dense", True)])
def test_pallas_entity_kernel_is_the_same_network(attention: str, two_teams: bool) -> None:
    """``entity_kernel="pallas"`` (the entity encoder inside the attention's fused kernels) has the parameters of
    "xla" (names, shapes, initial values) and, up to float rounding, its outputs and gradients; the settings it
    cannot serve are refused with the reason."""
    fast, ref = _fast_and_reference(attention, two_teams, entity_kernel="pallas")
    obs = stack_obs([random_obs(90 + i, 6, 9, two_teams=two_teams) for i in range(2)])
    one = jax.tree.map(lambda x: x[0], obs)
    params = ref.init(jax.random.key(91), one)
    for a, b in zip(jax.tree.leaves(fast.init(jax.random.key(91), one)), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(a, b)
    assert jax.tree.structure(fast.init(jax.random.key(91), one)) == jax.tree.structure(params)
    _assert_same_outputs_and_gradients(fast, ref, params, obs, atol=1e-5)
    with pytest.raises(ValueError, match="unknown entity_kernel 'cuda'"):
        make_network(attention, entity_kernel="cuda")
    with pytest.raises(ValueError, match="needs fold_entity_attention=True"):
        make_network(attention, entity_kernel="pallas", fold_entity_attention=False)
    with pytest.raises(ValueError, match="computes in float32; got dtype bfloat16"):
        make_network(attention, entity_kernel="pallas", dtype=jnp.bfloat16)
    from swarm_mjx.learners.ppo import GNNConfig

    with pytest.raises(ValueError, match="--entity-kernel pallas computes in float32, but --activations is bf"):
        GNNConfig(entity_kernel="pallas", activations="bfloat16").validate()


def test_fused_normaliser_is_the_same_network() -> None:
    """``normaliser_kernel="fused"`` (the whole adaptive normaliser one Pallas kernel per pass, interpret mode here)
    has the parameters of "xla" (names, shapes, initial values) and, up to float rounding, its outputs. The
    gradients, every parameter's through the abs() and softplus() outside the kernel included, are held to the
    "xla" normaliser's in tests/test_normaliser_pallas.py, module by module: at the network's level each call
    site's interpreted backward takes XLA ~20 s to compile on this CPU, which the suite's time cannot spare."""
    fast, ref = _fast_and_reference("sparse", False, num_hops=1, normaliser_kernel="fused")
    obs = stack_obs([random_obs(75 + i, 6, 9) for i in range(2)])
    one = jax.tree.map(lambda x: x[0], obs)
    params = jax.jit(ref.init)(jax.random.key(76), one)
    p_fast = jax.jit(fast.init)(jax.random.key(76), one)
    assert jax.tree.structure(p_fast) == jax.tree.structure(params)
    for a, b in zip(jax.tree.leaves(p_fast), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(a, b)
    forward = [jax.jit(jax.vmap(net.apply, in_axes=(None, 0)))(params, obs) for net in (fast, ref)]
    for a, b in zip(jax.tree.leaves(forward[0]), jax.tree.leaves(forward[1]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_normaliser_kernel_auto_is_pallas_acc_hidden_on_one_gpu_only(monkeypatch) -> None:
    """``GNNConfig.normaliser_kernel="auto"`` resolves to "pallas-acc-hidden" where JAX runs on one GPU (the fastest
    backward measured, docs/BENCHMARKS.md) and to "xla" elsewhere; a kernel named is kept either way."""
    from swarm_mjx.learners import ppo as ppo_learner

    gpu, cpu = ppo_learner.GNNConfig(), ppo_learner.GNNConfig(normaliser_kernel="pallas")
    assert gpu.kernel() == "xla" and cpu.kernel() == "pallas"  # this machine: JAX on the CPU
    monkeypatch.setattr(ppo_learner, "one_gpu", lambda: True)
    assert gpu.kernel() == "pallas-acc-hidden" and cpu.kernel() == "pallas"


def test_pallas_normaliser_network_and_its_triton_lowering() -> None:
    """``normaliser_kernel="pallas"`` is the same network (parameters, outputs, gradients) as "xla", an unknown
    kernel is refused, and the compiled path lowers through Pallas's Triton backend, its batch folded into one
    grid axis (no GPU needed to lower)."""
    from swarm_mjx.nn.mlp_pallas import BLOCK, relu_mlp_pallas

    fast, ref = _fast_and_reference("sparse", True, normaliser_kernel="pallas")
    obs = stack_obs([random_obs(70 + i, 6, 9, two_teams=True) for i in range(2)])
    one = jax.tree.map(lambda x: x[0], obs)
    params = ref.init(jax.random.key(71), one)
    assert jax.tree.structure(fast.init(jax.random.key(71), one)) == jax.tree.structure(params)

    _assert_same_outputs_and_gradients(fast, ref, params, obs, atol=1e-5)
    valid = "xla, pallas, pallas-dot, pallas-acc, pallas-acc-hidden, fused"
    with pytest.raises(ValueError, match=f"unknown normaliser_kernel 'triton'; valid: {valid}"):
        make_network("sparse", normaliser_kernel="triton")
    # The config's "auto" (the default) is the XLA form on this CPU; a named kernel is kept; the label (run
    # folders, cross-play) does not change with it: it is the same network.
    import swarm_mjx
    from swarm_mjx.learners.ppo import GNNConfig

    env = swarm_mjx.make("coverage", n_agents=3)
    assert jax.default_backend() == "cpu" and GNNConfig().build(env).normaliser_kernel == "xla"
    assert GNNConfig(normaliser_kernel="pallas").build(env).normaliser_kernel == "pallas"
    assert GNNConfig(normaliser_kernel="pallas").label == GNNConfig().label == "sparse"
    with pytest.raises(ValueError, match=r"expects x \[..., d\], w1 \[d, K\]"):
        relu_mlp_pallas(jnp.zeros((4, 3)), jnp.zeros((2, 8)), jnp.zeros(8), jnp.zeros(8))
    with pytest.raises(ValueError, match="block must be a power of two, got 96"):
        relu_mlp_pallas(jnp.zeros((4, 2)), jnp.zeros((2, 8)), jnp.zeros(8), jnp.zeros(8), block=96)
    x, *w = _mlp_case(np.random.default_rng(72), (3, 50), 2, 16)  # another block size, the same values
    np.testing.assert_allclose(relu_mlp_pallas(x, *w, block=32), relu_mlp_pallas(x, *w), rtol=1e-6, atol=1e-6)

    w1, b1, w2 = jnp.zeros((2, 64)), jnp.zeros(64), jnp.zeros(64)
    xs = jnp.zeros((16, 4, 30, 30, 2))  # 3600 elements per env: 29 blocks

    def grad(w1, xs):
        def loss(w):
            return jnp.sum(jax.vmap(lambda x: relu_mlp_pallas(x, w, b1, w2, interpret=False) ** 2)(xs))

        return jax.grad(loss)(w1)

    text = jax.jit(grad).trace(w1, xs).lower(lowering_platforms=("cuda",)).as_text()
    blocks = 16 * -(-3600 // BLOCK)
    assert text.count("__gpu$xla.gpu.triton") == 2 and text.count(f"grid_x = {blocks} : i32, grid_y = 1") == 2
