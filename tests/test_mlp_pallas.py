"""Tests for swarm_mjx.nn.mlp_pallas's "dot" and "acc" backwards (``weight_grads``; ``normaliser_kernel="pallas-dot"``).

Interpret mode on the CPU against ``jax.vjp`` of the XLA ``attention.relu_mlp`` and of the "sum" kernel (the
default backward, tested in tests/test_nn.py), and the compiled path lowered to Triton IR (no GPU needed to lower).
Gradients are held to float32 rounding: ``rtol`` 1e-5, with an ``atol`` at 1e-5 of each array's largest entry
(sums over a thousand elements in another order differ by a few ulps of their largest terms).
"""

from __future__ import annotations

from functools import partial

import flax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from swarm_mjx.nn import make_network
from swarm_mjx.nn.attention import relu_mlp
from swarm_mjx.nn.mlp_pallas import BLOCK, relu_mlp_pallas

dot_mlp = partial(relu_mlp_pallas, weight_grads="dot")


def _case(seed: int, shape: tuple[int, ...], d: int, k: int):
    """``x [*shape, d]``, ``w1 [d, K]``, ``b1``, ``w2`` and a cotangent ``[*shape]``; some hidden units exactly at
    their kink (x = 0 where b1 = 0), where a relu's derivative is 0 in every form."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((*shape, d)).astype(np.float32)
    x.reshape(-1, d)[:3] = 0.0
    w1, b1, w2 = (rng.standard_normal(s).astype(np.float32) for s in ((d, k), (k,), (k,)))
    b1[:2] = 0.0
    return x, w1, b1, w2, rng.standard_normal(shape).astype(np.float32)


def _assert_close(got, want, rtol: float = 1e-5) -> None:
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * max(float(jnp.abs(b).max()), 1e-6))


def _vjp(mlp, x, w, g):
    @jax.jit
    def run(x, w, g):
        out, back = jax.vjp(mlp, x, *w)
        return out, back(g)

    return run(x, w, g)


@pytest.mark.parametrize(
    ("d", "k", "shape", "kw"),
    [
        (1, 16, (3, 5, 7), {}),  # 105 elements: one block, mostly padding
        (2, 64, (2, 30, 30), {}),  # 1800: 15 blocks, one group
        (2, 16, (2, 30, 30), {"block": 16, "blocks": 4}),  # 1800 elements in 29 groups of 4 blocks of 16
        (1, 64, (300,), {"block": 32, "blocks": 1}),  # a group a block
        (2, 10, (5,), {}),  # K not a power of two (padded to 16 with zero weights)
        (2, 5, (70,), {}),  # K under 16: the dots' width is padded to 16
    ],
)
@pytest.mark.parametrize("form", ["dot", "acc"])
def test_dot_backward_matches_xla_and_the_sum_kernel(d: int, k: int, shape: tuple, kw: dict, form: str) -> None:
    """g_x, g_w1, g_b1 and g_w2 of the "dot" and "acc" backwards against ``relu_mlp``'s and the "sum" kernel's,
    for element counts that are not multiples of a block, several groups a call and hidden widths padded; the
    forward is the "sum" one's, bit for bit."""
    x, w1, b1, w2, g = _case(10 * d + k, shape, d, k)
    out, grads = _vjp(partial(relu_mlp_pallas, weight_grads=form, **kw), x, (w1, b1, w2), g)
    out_sum, grads_sum = _vjp(relu_mlp_pallas, x, (w1, b1, w2), g)
    out_ref, grads_ref = _vjp(relu_mlp, x, (w1, b1, w2), g)
    if not kw:
        np.testing.assert_array_equal(out, out_sum)
    np.testing.assert_allclose(out, out_ref, rtol=1e-5, atol=1e-5)
    _assert_close(grads, grads_ref)
    _assert_close(grads, grads_sum)


@pytest.mark.parametrize("form", ["dot", "acc"])
def test_dot_backward_under_vmap_over_weights_and_envs(form: str) -> None:
    """Under ``vmap`` over envs (weights shared) inside a ``vmap`` over seeds (weights batched), each seed's loss
    gradient is that seed's unvmapped one and the XLA form's: the batch folded into the grid gives per-member
    weight gradients."""
    x, w1, b1, w2, _ = _case(3, (4, 9, 9), 2, 64)  # [envs, rows, n]: 324 elements an env, 3 blocks
    seeds = [np.stack([w, 0.5 * w - 0.1]) for w in (w1, b1, w2)]
    xs = np.stack([x, -0.5 * x])

    def loss_grad(mlp):
        def loss(w1, b1, w2, xs):
            return jnp.sum(jnp.sin(jax.vmap(lambda xe: mlp(xe, w1, b1, w2))(xs)))

        return jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))

    mlp = partial(relu_mlp_pallas, weight_grads=form)
    got = jax.jit(jax.vmap(loss_grad(mlp)))(*seeds, xs)
    for s in range(2):
        one = [w[s] for w in seeds]
        mine = jax.tree.map(lambda a, s=s: a[s], got)
        _assert_close(mine, loss_grad(mlp)(*one, xs[s]))
        _assert_close(mine, loss_grad(relu_mlp)(*one, xs[s]))
        _assert_close(mine, loss_grad(relu_mlp_pallas)(*one, xs[s]))


def _triton_modules(lowered) -> list[str] | None:
    """The Triton IR of each Pallas call in ``lowered``, as text; None where this JAX's internals differ (the
    IR is serialised bytecode in the custom call, read back with Pallas's private Triton context)."""
    try:
        from jax._src.lib.mlir import ir
        from jax._src.pallas.triton.lowering import _new_ir_context
    except ImportError:
        return None
    found = []

    def walk(op) -> None:
        for region in op.regions:
            for block in region.blocks:
                for inner in block.operations:
                    if inner.operation.name == "stablehlo.custom_call":
                        found.append(ir.StringAttr(inner.attributes["mhlo.backend_config"]["ir"]).value_bytes)
                    walk(inner.operation)

    walk(lowered.compiler_ir("stablehlo").operation)
    with _new_ir_context():
        return [str(ir.Module.parse(b)) for b in found]


def test_dot_backward_lowers_through_triton() -> None:
    """The compiled path (``interpret=False``) of both passes lowers through Pallas's Triton backend at ``psi``'s
    size and coverage-30's element count per env, under a vmap over seeds' weights and one over envs: the forward
    one program per block, the backward one per env (29 blocks looped over), each grid one flat axis; the backward's
    two ``tt.dot``s IEEE float32 (no TF32) inside one ``scf.for``."""
    seeds, envs = 2, 8
    w = [jnp.zeros((seeds, *s)) for s in ((2, 64), (64,), (64,))]
    xs = jnp.zeros((seeds, envs, 4, 30, 30, 2))  # 3600 elements per env: 29 blocks of 128

    def grad(w1, b1, w2, xs):
        def loss(w1, b1, w2):
            return jnp.sum(jax.vmap(lambda x: dot_mlp(x, w1, b1, w2, interpret=False) ** 2)(xs))

        return jax.grad(loss, argnums=(0, 1, 2))(w1, b1, w2)

    lowered = jax.jit(jax.vmap(grad)).trace(*w, xs).lower(lowering_platforms=("cuda",))
    text = lowered.as_text()
    blocks = -(-3600 // BLOCK)
    assert blocks == 29
    assert text.count("__gpu$xla.gpu.triton") == 2
    assert text.count(f"grid_x = {seeds * envs * blocks} : i32, grid_y = 1") == 1
    assert text.count(f"grid_x = {seeds * envs} : i32, grid_y = 1") == 1
    assert f"tensor<{seeds * envs}x16x64xf32>" in text  # one [16, K] weight gradient per env, not per block
    modules = _triton_modules(lowered)
    if modules is not None:
        bwd = [m for m in modules if "_bwd_dot_kernel" in m or "tt.dot" in m]
        assert len(bwd) == 1 and bwd[0].count("tt.dot") == 2 and bwd[0].count("scf.for") == 1
        assert "tf32" not in bwd[0] and "tensor<16x128xf32> * tensor<128x64xf32>" in bwd[0]


def test_acc_backward_lowers_through_triton() -> None:
    """The "acc" backward's compiled path lowers through Triton as one program per env looping over its blocks
    (32 elements each here, its accumulators' size), with no dot: the sums are elementwise, reduced once."""
    w = [jnp.zeros(s) for s in ((2, 64), (64,), (64,))]
    xs = jnp.zeros((8, 4, 30, 30, 2))

    def grad(w1, b1, w2, xs):
        def loss(w1, b1, w2):
            mlp = partial(relu_mlp_pallas, interpret=False, weight_grads="acc", block=32, blocks=128)
            return jnp.sum(jax.vmap(lambda x: mlp(x, w1, b1, w2) ** 2)(xs))

        return jax.grad(loss, argnums=(0, 1, 2))(w1, b1, w2)

    lowered = jax.jit(grad).trace(*w, xs).lower(lowering_platforms=("cuda",))
    text = lowered.as_text()
    assert text.count("__gpu$xla.gpu.triton") == 2 and text.count("grid_x = 8 : i32, grid_y = 1") == 1
    modules = _triton_modules(lowered)
    if modules is not None:
        (bwd,) = [m for m in modules if "scf.for" in m]
        assert "tt.dot" not in bwd and bwd.count("scf.for") == 1


@pytest.mark.parametrize("form", ["sum", "acc"])
@pytest.mark.parametrize(("d", "k", "shape"), [(2, 64, (2, 30, 30)), (1, 16, (3, 5, 7)), (2, 10, (70,))])
def test_hidden_major_layout_is_the_same_mlp(form: str, d: int, k: int, shape: tuple) -> None:
    """``layout="hidden"`` (``[K, block]`` tiles) gives the "elements" layout's values and gradients and the XLA
    form's, for the forward and the "sum" and "acc" backwards, also under ``vmap`` over envs and seeds."""
    x, w1, b1, w2, g = _case(7 * d + k, shape, d, k)
    hidden = partial(relu_mlp_pallas, weight_grads=form, layout="hidden")
    out, grads = _vjp(hidden, x, (w1, b1, w2), g)
    out_el, grads_el = _vjp(partial(relu_mlp_pallas, weight_grads=form), x, (w1, b1, w2), g)
    out_ref, grads_ref = _vjp(relu_mlp, x, (w1, b1, w2), g)
    _assert_close(out, out_el)  # sums over the hidden units in another order: float32 rounding
    _assert_close(out, out_ref)
    _assert_close(grads, grads_el)
    _assert_close(grads, grads_ref)
    seeds = [np.stack([w, 0.5 * w - 0.1]) for w in (w1, b1, w2)]

    def loss(mlp):
        return lambda w1, b1, w2: jnp.sum(jnp.sin(jax.vmap(lambda xe: mlp(xe, w1, b1, w2))(x)))

    got = jax.jit(jax.vmap(jax.grad(loss(hidden), argnums=(0, 1, 2))))(*seeds)
    want = jax.vmap(jax.grad(loss(relu_mlp), argnums=(0, 1, 2)))(*seeds)
    _assert_close(got, want)


def test_hidden_major_layout_lowers_through_triton() -> None:
    """With ``layout="hidden"`` both passes lower through Triton with ``[K, block]`` tiles (64 x 128 forward, 64 x 16
    in the "acc" backward's loop); ``layout="hidden"`` with ``weight_grads="dot"``, or an unknown layout, is
    refused."""
    w = [jnp.zeros(s) for s in ((2, 64), (64,), (64,))]
    xs = jnp.zeros((8, 4, 30, 30, 2))
    mlp = partial(relu_mlp_pallas, interpret=False, weight_grads="acc", layout="hidden")

    def grad(w1, b1, w2, xs):
        return jax.grad(lambda *w: jnp.sum(jax.vmap(lambda x: mlp(x, *w) ** 2)(xs)), argnums=(0, 1, 2))(w1, b1, w2)

    lowered = jax.jit(grad).trace(*w, xs).lower(lowering_platforms=("cuda",))
    assert lowered.as_text().count("__gpu$xla.gpu.triton") == 2
    modules = _triton_modules(lowered)
    if modules is not None:
        (fwd,) = [m for m in modules if "scf.for" not in m]
        (bwd,) = [m for m in modules if "scf.for" in m]
        assert "tensor<64x128xf32>" in fwd and "tensor<128x64xf32>" not in fwd
        assert "tensor<64x16xf32>" in bwd and "tensor<16x64xf32>" not in bwd
    x, w = jnp.zeros((4, 2)), (jnp.zeros((2, 8)), jnp.zeros(8), jnp.zeros(8))
    with pytest.raises(ValueError, match="layout must be one of 'elements', 'hidden'"):
        relu_mlp_pallas(x, *w, weight_grads="dot", layout="hidden")
    with pytest.raises(ValueError, match="got 'rows' with weight_grads='sum'"):
        relu_mlp_pallas(x, *w, layout="rows")


def test_dot_backward_refuses_what_it_cannot_serve() -> None:
    """An unknown ``weight_grads``, a block under Triton's dot's 16, more inputs than its 16 rows hold, ``blocks``
    under 1: each refused with what was expected."""
    x, w = jnp.zeros((4, 2)), (jnp.zeros((2, 8)), jnp.zeros(8), jnp.zeros(8))
    with pytest.raises(ValueError, match="unknown weight_grads 'mma'; valid: sum, dot, acc"):
        relu_mlp_pallas(x, *w, weight_grads="mma")
    with pytest.raises(ValueError, match="weight_grads='dot' needs block >= 16"):
        dot_mlp(x, *w, block=8)
    with pytest.raises(ValueError, match="takes d <= 14 inputs"):
        dot_mlp(jnp.zeros((4, 15)), jnp.zeros((15, 8)), *w[1:])
    with pytest.raises(ValueError, match="blocks must be a positive integer, got 0"):
        dot_mlp(x, *w, blocks=0)


@flax.struct.dataclass
class _Obs:
    """The attributes of the env's Obs that the network reads."""

    self: jax.Array
    entities: jax.Array
    adjacency: jax.Array
    team: jax.Array


def _obs(seed: int, n: int = 6, m: int = 9) -> _Obs:
    rng = np.random.default_rng(seed)
    return _Obs(
        self=jnp.asarray(rng.standard_normal((n, 4)), jnp.float32),
        entities=jnp.asarray(rng.standard_normal((n, m, 2)), jnp.float32),
        adjacency=jnp.asarray((rng.random((n, n)) < 0.6) | np.eye(n, dtype=bool)),
        team=jnp.asarray(rng.permutation(np.arange(n) % 2), jnp.int32),
    )


@pytest.mark.parametrize("kernel", ["pallas-dot", "pallas-acc", "pallas-acc-hidden"])
def test_pallas_dot_network_is_the_xla_network(kernel: str) -> None:
    """``normaliser_kernel="pallas-dot"`` and "pallas-acc": the parameters of "xla" (a checkpoint loads in
    either) and, up to float rounding, its outputs and loss gradient, over a batch of observations (the kernels
    under ``vmap``); the config keeps the name and the label. The adaptive normaliser in the agent graph only (a
    dense entity attention) and one hop: each interpreted call site costs XLA compile time on this CPU."""
    kw = dict(hidden=32, qkv_dim=32, num_hops=1, entity_attention="dense")
    fast, ref = make_network("sparse", normaliser_kernel=kernel, **kw), make_network("sparse", **kw)
    obs = jax.tree.map(lambda *a: jnp.stack(a), *(_obs(40 + i) for i in range(2)))
    one = jax.tree.map(lambda a: a[0], obs)
    params = jax.jit(ref.init)(jax.random.key(41), one)
    jax.tree.map(np.testing.assert_array_equal, jax.jit(fast.init)(jax.random.key(41), one), params)

    def loss_and_grad(net):
        def loss(p):
            logits, value, _ = jax.vmap(net.apply, in_axes=(None, 0))(p, obs)
            return jnp.mean(jax.nn.log_softmax(logits)[..., 0]) + jnp.mean(value**2), (logits, value)

        return jax.jit(jax.value_and_grad(loss, has_aux=True))(params)

    (_, out), grads = loss_and_grad(fast)
    (_, out_ref), grads_ref = loss_and_grad(ref)
    _assert_close(out, out_ref)
    # Some normaliser gradients are 0 in exact arithmetic (sparsemax ignores a shift of all scores), rounding noise
    # in float32: every leaf at the scale of the largest gradient.
    scale = max(float(jnp.abs(g).max()) for g in jax.tree.leaves(grads_ref))
    for a, b in zip(jax.tree.leaves(grads), jax.tree.leaves(grads_ref), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5 * scale)
    from swarm_mjx.learners.ppo import GNNConfig

    assert GNNConfig(normaliser_kernel=kernel).kernel() == kernel
    assert GNNConfig(normaliser_kernel=kernel).label == GNNConfig().label == "sparse"
