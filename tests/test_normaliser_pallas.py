"""Tests for swarm_mjx.nn.normaliser_pallas: the adaptive normaliser's scores as one fused Pallas kernel.

Interpret mode on the CPU, against ``AdaptiveSparsemax(kernel="xla")`` with the same parameters. Most cases use
small hidden sizes (``SMALL``, not powers of two): the kernels unroll their loops over hidden units, and XLA's
CPU compile time of the interpreted backward grows faster than linearly with them (about 20 s at the paper's
16, 16, 64, under 1 s at these); one case runs the paper's sizes. Test data comes from numpy's RNG, as in
tests/test_nn.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from swarm_mjx.nn import AdaptiveSparsemax, ScalarMLP
from swarm_mjx.nn.attention import MLPWeights
from swarm_mjx.nn.normaliser_pallas import BLOCKS, ELEMENTS, adaptive_scores_pallas

SMALL = (3, 2, 5)  # phi1, phi2, psi hidden units


def _case(seed: int, shape: tuple[int, ...]):
    """Logits ``x``, a mask with some rows fully masked and one with a single allowed entry, and a cotangent."""
    rng = np.random.default_rng(seed)
    x = (2.0 * rng.standard_normal(shape)).astype(np.float32)
    mask = rng.random(shape) < 0.7
    rows = mask.reshape(-1, shape[-1])
    rows[0] = False
    rows[-1] = False
    rows[1] = np.arange(shape[-1]) == 0
    x.reshape(-1, shape[-1])[0] = np.nan  # garbage where masked must not reach anything
    g = rng.standard_normal(shape).astype(np.float32)
    return jnp.asarray(x), jnp.asarray(mask), jnp.asarray(g)


def _vjp(module: AdaptiveSparsemax, params, x, mask, g):
    def scores(p, x):
        return module.apply(p, x, mask, method=AdaptiveSparsemax.scores)

    @jax.jit
    def out_and_grads(p, x, g):
        out, vjp = jax.vjp(scores, p, x)
        return out, vjp(g)

    return out_and_grads(params, x, g)


def _assert_close_grads(got, want, rtol: float = 1e-4) -> None:
    """Every leaf equal at the scale of its own largest entry (float32 sums in another order)."""
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(got), jax.tree.leaves(want), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype, jax.tree_util.keystr(path)
        scale = max(float(jnp.abs(b).max()), 1e-3)
        np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale, err_msg=jax.tree_util.keystr(path))


def _modules(**kw):
    return AdaptiveSparsemax(kernel="fused", **kw), AdaptiveSparsemax(kernel="xla", **kw)


@pytest.mark.parametrize(
    ("pool", "strict", "start", "shape"),
    [
        ("sum", True, "paper", (2, 3, 5)),
        ("mean", True, "sparsemax", (4, 30)),
        ("sum", False, "paper", (3, 30)),
        ("mean", False, "paper", (2, 2, 3, 5)),
        ("sum", True, "sparsemax", (40, 1)),
        ("mean", True, "paper", (70, 9)),
    ],
)
def test_fused_scores_match_the_xla_ones(pool: str, strict: bool, start: str, shape: tuple) -> None:
    """``kernel="fused"`` has the "xla" parameters (names, shapes, initial values) and, up to float rounding, its
    scores and their gradients in ``x`` and every parameter; for rows not a power of two (several tiles, and for
    (70, 9) rows not a multiple of a tile), fully masked rows and several leading axes. ``g_x`` is 0 where masked."""
    fused, ref = _modules(hidden=SMALL, pool=pool, strict=strict, start=start)
    x, mask, g = _case(int(np.prod(shape)) + strict, shape)
    params = jax.jit(ref.init)(jax.random.key(1), x, mask)
    jax.tree.map(np.testing.assert_array_equal, jax.jit(fused.init)(jax.random.key(1), x, mask), params)
    out, grads = _vjp(fused, params, x, mask, g)
    out_ref, grads_ref = _vjp(ref, params, x, mask, g)
    assert out.shape == shape and out.dtype == jnp.float32
    np.testing.assert_allclose(out, out_ref, rtol=1e-5, atol=1e-5 * float(jnp.abs(out_ref).max()))
    _assert_close_grads(grads, grads_ref)
    assert jnp.all(grads[1][~mask] == 0) and jnp.all(jnp.isfinite(grads[1]))


def test_fused_scores_at_the_paper_sizes() -> None:
    """The default hidden sizes (16, 16, 64), coverage-30's row length: values and gradients as "xla"."""
    fused, ref = _modules()
    x, mask, g = _case(3, (4, 30, 30))
    params = jax.jit(ref.init)(jax.random.key(4), x, mask)
    out, grads = _vjp(fused, params, x, mask, g)
    out_ref, grads_ref = _vjp(ref, params, x, mask, g)
    np.testing.assert_allclose(out, out_ref, rtol=1e-5, atol=1e-5 * float(jnp.abs(out_ref).max()))
    _assert_close_grads(grads, grads_ref)


def test_fused_scores_under_vmap_over_envs_and_seeds() -> None:
    """Under ``vmap`` over envs (parameters shared) inside a ``vmap`` over seeds (parameters batched), each seed's
    loss gradient is that seed's unvmapped one, and the "xla" network's."""
    fused, ref = _modules(hidden=SMALL, pool="mean")
    x, mask, _ = _case(5, (2, 3, 4, 6))  # [seeds, envs, rows, d]
    x = jnp.where(mask, x, 0.0)
    seeds = [jax.jit(ref.init)(jax.random.key(s), x[0, 0], mask[0, 0]) for s in (6, 7)]
    stacked = jax.tree.map(lambda *p: jnp.stack(p), *seeds)

    def loss_grad(module):
        def loss(p, xs, ms):
            scores = jax.vmap(lambda x, m: module.apply(p, x, m, method=AdaptiveSparsemax.scores))(xs, ms)
            return jnp.sum(jnp.where(ms, jnp.sin(scores), 0.0))

        return jax.jit(jax.grad(loss, argnums=(0, 1)))

    got = jax.jit(jax.vmap(loss_grad(fused)))(stacked, x, mask)
    for s, p in enumerate(seeds):
        one = jax.tree.map(lambda a, s=s: a[s], got)
        _assert_close_grads(one, loss_grad(fused)(p, x[s], mask[s]), rtol=1e-5)
        _assert_close_grads(one, loss_grad(ref)(p, x[s], mask[s]))


def _weights(seed: int, hidden=SMALL, strict: bool = True):
    rng = np.random.default_rng(seed)

    def mlp(d: int, k: int, skip: bool, positive: bool) -> MLPWeights:
        w1, b1, w2, b2 = (rng.standard_normal(s).astype(np.float32) for s in ((d, k), (k,), (k,), ()))
        w1, w2 = (np.abs(w1), np.abs(w2)) if positive else (w1, w2)
        slopes = np.abs(rng.standard_normal(d)).astype(np.float32) if skip else None
        return MLPWeights(w1, b1, w2, b2, slopes)

    return mlp(1, hidden[0], strict, True), mlp(1, hidden[1], False, False), mlp(2, hidden[2], strict, True)


def test_tiles_and_blocks_change_nothing_but_the_rounding() -> None:
    """Other tile heights (``rows``) and tiles per backward program (``blocks``): the same scores and gradients."""
    x, mask, g = _case(8, (37, 12))
    weights = _weights(9)

    def vjp(**kw):
        def f(x, w):
            return adaptive_scores_pallas(x, mask, *w, jnp.float32(1.3), pool="mean", **kw)

        @jax.jit
        def out_and_grads(x, w, g):
            out, back = jax.vjp(f, x, w)
            return out, back(g)

        return out_and_grads(x, weights, g)

    out, grads = vjp()
    for kw in ({"rows": 1, "blocks": 1}, {"rows": 2, "blocks": 4}, {"rows": 32, "blocks": 2}):
        other, other_grads = vjp(**kw)
        np.testing.assert_allclose(other, out, rtol=1e-6, atol=1e-5, err_msg=str(kw))
        _assert_close_grads(other_grads, grads, rtol=1e-5)


def test_fused_kernel_refuses_what_it_cannot_serve() -> None:
    """Shapes that do not fit, an unknown pool, tunables that are not powers of two; ``ScalarMLP`` keeps its three
    kernels; the config offers "fused" without making it the default."""
    x = jnp.zeros((3, 4))
    phi1, phi2, psi = _weights(10)
    one = jnp.float32(1.0)
    with pytest.raises(ValueError, match=r"expects x \[..., d\], phi1 and phi2 with w1 \[1, K\]"):
        adaptive_scores_pallas(x, None, phi1, phi2, phi1, one)
    with pytest.raises(ValueError, match="and gamma"):
        adaptive_scores_pallas(x, None, phi1, phi2, psi, jnp.ones(2))
    with pytest.raises(ValueError, match="phi2 has no skip"):
        adaptive_scores_pallas(x, None, phi1, phi1, psi, one)
    with pytest.raises(ValueError, match="unknown pool 'max'; valid: sum, mean"):
        adaptive_scores_pallas(x, None, phi1, phi2, psi, one, pool="max")
    with pytest.raises(ValueError, match="rows must be a power of two, got 3"):
        adaptive_scores_pallas(x, None, phi1, phi2, psi, one, rows=3)
    with pytest.raises(ValueError, match="blocks must be a power of two, got 6"):
        adaptive_scores_pallas(x, None, phi1, phi2, psi, one, blocks=6)
    with pytest.raises(ValueError, match="ScalarMLP.kernel must be one of 'xla', 'pallas', .*, got 'fused'"):
        ScalarMLP(4, kernel="fused").init(jax.random.key(0), jnp.zeros((3, 1)))
    from swarm_mjx.learners.ppo import GNNConfig
    from swarm_mjx.nn import make_network

    valid = "xla, pallas, pallas-dot, pallas-acc, pallas-acc-hidden, fused"
    with pytest.raises(ValueError, match=f"unknown normaliser_kernel 'triton'; valid: {valid}"):
        make_network("sparse", normaliser_kernel="triton")
    with pytest.raises(ValueError, match="unknown entity_kernel 'fused'; valid: xla, pallas"):
        make_network("sparse", entity_kernel="fused")
    assert GNNConfig(normaliser_kernel="fused").kernel() == "fused"
    assert jax.default_backend() == "cpu" and GNNConfig().kernel() == "xla"
    assert GNNConfig(normaliser_kernel="fused").label == GNNConfig().label == "sparse"


def test_fused_kernel_lowers_through_triton() -> None:
    """The compiled path (``interpret=False``) of both passes lowers through Pallas's Triton backend at the paper's
    sizes, under a vmap over seeds' weights and one over envs, the batch folded into one flat grid axis (lowering
    builds the Triton IR; no GPU needed)."""
    seeds, envs, heads, n = 2, 16, 4, 30
    weights = jax.tree.map(lambda *w: jnp.stack(w), *(_weights(s, hidden=(16, 16, 64)) for s in (11, 12)))
    xs = jnp.zeros((seeds, envs, heads, n, n))
    masks = jnp.ones((seeds, envs, heads, n, n), bool)

    def loss(w, xs, masks):
        def env(x, m):
            return adaptive_scores_pallas(x, m, *w, jnp.float32(1.0), interpret=False)

        return jnp.sum(jax.vmap(env)(xs, masks) ** 2)

    grad = jax.vmap(jax.grad(loss, argnums=(0, 1)))
    text = jax.jit(grad).trace(weights, xs, masks).lower(lowering_platforms=("cuda",)).as_text()
    # Per env: 120 rows of 30 entries (padded to 32), 8 rows a tile, 15 tiles; the backward's 8 tiles a program
    # make 2 programs, the rows padded to 128; the forward's one tile a program, 16.
    assert ELEMENTS // 32 == 8 and BLOCKS == 8
    fwd_programs, bwd_programs = seeds * envs * 16, seeds * envs * 2
    assert text.count("__gpu$xla.gpu.triton") == 2
    assert text.count(f"grid_x = {fwd_programs} : i32, grid_y = 1") == 1
    assert text.count(f"grid_x = {bwd_programs} : i32, grid_y = 1") == 1
