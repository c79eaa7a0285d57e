"""Tests for swarm_mjx.nn.entity_pallas (the entity encoder fused with its two contractions; Pallas interpret mode
on the CPU, and the compiled path's lowering through Pallas's Triton backend).

Test data comes from numpy's RNG (no sampler to compile per shape); every check is one jitted program.
"""

from __future__ import annotations

import re
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from swarm_mjx.nn.entity_pallas import (
    encoded_logits,
    encoded_logits_reference,
    encoded_pool,
    encoded_pool_reference,
)

OPS = {"logits": (encoded_logits, encoded_logits_reference), "pool": (encoded_pool, encoded_pool_reference)}
TOL = 1e-5  # relative, elementwise and to the array's largest magnitude (sums of hundreds of terms)


def _weights(rng, f: int, d: int):
    w1 = rng.standard_normal((f, d)).astype(np.float32)
    b1 = (0.5 * rng.standard_normal(d)).astype(np.float32)
    b1[:2] = 0.0  # with the zero entities below: first-layer units exactly at their kink
    w2 = (rng.standard_normal((d, d)) / np.sqrt(d)).astype(np.float32)
    b2 = (0.5 * rng.standard_normal(d)).astype(np.float32)
    return w1, b1, w2, b2


def _case(rng, lead: tuple, n: int, m: int, f: int, d: int, h: int):
    """Entities ``[*lead, n, m, f]`` (each agent's first one all zeros), queries ``[*lead, n, h, d]`` and
    attention weights ``[*lead, n, h, m]`` (a row sums to 1)."""
    e = rng.standard_normal((*lead, n, m, f)).astype(np.float32)
    e[..., 0, :] = 0.0
    qk = rng.standard_normal((*lead, n, h, d)).astype(np.float32)
    w = rng.uniform(size=(*lead, n, h, m)).astype(np.float32)
    return e, qk, w / w.sum(-1, keepdims=True)


def _functional(rng, lead: tuple, n: int, m: int, d: int, h: int):
    """Random cotangents of the two outputs: the linear functionals whose gradients are checked."""
    return {
        "logits": rng.standard_normal((*lead, n, h, m)).astype(np.float32),
        "pool": rng.standard_normal((*lead, n, h, d)).astype(np.float32),
    }


def _value_and_grads(fn, c):
    """``(out, grads of sum(c * out) w.r.t. e, w1, b1, w2, b2, y)`` of ``fn(e, w1, b1, w2, b2, y)``, jitted."""

    def f(e, w1, b1, w2, b2, y):
        out = fn(e, w1, b1, w2, b2, y)
        return jnp.sum(c * out), out

    return jax.jit(jax.grad(f, argnums=tuple(range(6)), has_aux=True))


def _assert_close(got, want, tol: float = TOL):
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol * max(1.0, float(np.abs(b).max())))


@pytest.mark.parametrize(
    ("n", "m", "f", "d", "h"),
    [(5, 3, 2, 16, 4), (7, 30, 5, 128, 4), (3, 5, 2, 16, 1), (9, 5, 5, 128, 3)],
)
def test_values_and_gradients_match_the_reference(n, m, f, d, h):
    """Both ops in interpret mode against the jnp spec: values and the gradients of a random linear functional
    of the output w.r.t. every input (e included), with M not a power of two (3, 5, 30: padded entities,
    whose encodings are not zero), agent counts that fill no whole block, F in {2, 5}, D in {16, 128}, H in
    {1, 3, 4} and first-layer units at their kink."""
    rng = np.random.default_rng(10 * n + m + f + d + h)
    e, qk, w = _case(rng, (), n, m, f, d, h)
    weights = _weights(rng, f, d)
    c = _functional(rng, (), n, m, d, h)
    for op, y in (("logits", qk), ("pool", w)):
        fn, ref = OPS[op]
        (grads, out) = _value_and_grads(fn, c[op])(e, *weights, y)
        (grads_ref, out_ref) = _value_and_grads(ref, c[op])(e, *weights, y)
        assert out.shape == ((n, h, m) if op == "logits" else (n, h, d)) and out.dtype == jnp.float32
        _assert_close((out, grads), (out_ref, grads_ref))
        assert np.abs(grads[0]).max() > 0  # the entities' gradient is not lost


def _attention(logits, pool):
    """The network's pattern, ``pool(softmax(logits(qk)))``, as ``f(e, w1, b1, w2, b2, qk) -> [..., N, H, D]``:
    both ops in one program (each checked alone above)."""

    def f(e, w1, b1, w2, b2, qk):
        return pool(e, w1, b1, w2, b2, jax.nn.softmax(logits(e, w1, b1, w2, b2, qk), axis=-1))

    return f


def _env_loss(fn, batched: bool, c):
    """The gradient, w.r.t. ``(w1, b1, w2, b2, e, qk)``, of ``sum(c * out)`` over a batch of envs: ``fn``
    vmapped over the envs (weights shared), or given them as leading axes (``batched``)."""

    def f(w1, b1, w2, b2, e, qk):
        if batched:
            out = fn(e, w1, b1, w2, b2, qk)
        else:
            out = jax.vmap(lambda e_, qk_: fn(e_, w1, b1, w2, b2, qk_))(e, qk)
        return jnp.sum(c * out)

    return jax.grad(f, argnums=tuple(range(6)))


def _one_env(w1, b1, w2, b2, e, qk, c, fn):
    """The gradient of ``sum(c * fn(...))`` for one env, w.r.t. ``(e, w1, b1, w2, b2, qk)``."""
    return jax.grad(lambda *a: jnp.sum(c * fn(*a)), argnums=tuple(range(6)))(e, w1, b1, w2, b2, qk)


def test_under_vmap_over_envs_and_over_seeds():
    """Logits, a softmax and the pool: under a vmap over envs (weights shared: their gradients summed over the
    envs), with the envs as leading axes of ``e`` and ``qk`` instead, per env (``vmap`` of ``grad``: each
    env's own weight gradients), and under a vmap over seeds of the env-vmapped gradient (every weight
    batched: gradients per seed)."""
    rng = np.random.default_rng(3)
    n, m, f, d, h = 5, 5, 2, 16, 2
    envs, seeds = 3, 2
    e, qk, _ = _case(rng, (seeds, envs), n, m, f, d, h)
    c = _functional(rng, (envs,), n, m, d, h)["pool"]
    weights = _weights(rng, f, d)
    seeded = [np.stack([x, 0.5 * x - 0.1]) for x in weights]
    fn, ref = _attention(encoded_logits, encoded_pool), _attention(encoded_logits_reference, encoded_pool_reference)

    want = jax.jit(_env_loss(ref, True, c))(*weights, e[0], qk[0])
    _assert_close(jax.jit(_env_loss(fn, False, c))(*weights, e[0], qk[0]), want)
    _assert_close(jax.jit(_env_loss(fn, True, c))(*weights, e[0], qk[0]), want)

    per_env = [jax.jit(jax.vmap(partial(_one_env, fn=g), in_axes=(None,) * 4 + (0, 0, 0))) for g in (fn, ref)]
    _assert_close(per_env[0](*weights, e[0], qk[0], c), per_env[1](*weights, e[0], qk[0], c))

    got = jax.jit(jax.vmap(_env_loss(fn, False, c)))(*seeded, e, qk)
    _assert_close(got, jax.jit(jax.vmap(_env_loss(ref, False, c)))(*seeded, e, qk))
    assert not np.allclose(got[2][0], got[2][1])  # w2's gradient per seed


def test_tunables_give_the_same_values():
    """Other block sizes, blocks per program (several programs' partial weight gradients summed), warp counts
    and precisions: the same values and gradients up to float rounding."""
    rng = np.random.default_rng(5)
    n, m, f, d, h = 6, 5, 2, 16, 2
    e, qk, w = _case(rng, (), n, m, f, d, h)
    weights = _weights(rng, f, d)
    c = _functional(rng, (), n, m, d, h)
    for op, y in (("logits", qk), ("pool", w)):
        fn = OPS[op][0]
        base = _value_and_grads(fn, c[op])(e, *weights, y)
        # 2 agents a block, 2 blocks a program, 2 programs a group; 8 (all) agents a block
        for kw in ({"pairs": 16, "blocks": 2}, {"pairs": 64, "num_warps": 8, "precision": "tf32"}):
            other = _value_and_grads(lambda *a, kw=kw, fn=fn: fn(*a, **kw), c[op])(e, *weights, y)
            _assert_close(other, base, 1e-6)  # interpret mode: float32 whatever the precision


def test_bad_arguments_raise():
    e, qk, w = jnp.zeros((4, 3, 2)), jnp.zeros((4, 2, 16)), jnp.zeros((4, 2, 3))
    w1, b1, w2, b2 = jnp.zeros((2, 16)), jnp.zeros(16), jnp.zeros((16, 16)), jnp.zeros(16)
    shapes = r"expects e \[..., N, M, F\], w1 \[F, D\], b1 \[D\], w2 \[D, D\], b2 \[D\]"
    with pytest.raises(ValueError, match=f"encoded_logits {shapes}, qk " + r"\[..., N, H, D\]; got .*qk \(4, 2, 8\)"):
        encoded_logits(e, w1, b1, w2, b2, qk[..., :8])
    with pytest.raises(ValueError, match=f"encoded_pool {shapes}, w " + r"\[..., N, H, M\]; got .*w1 \(3, 16\)"):
        encoded_pool(e, jnp.zeros((3, 16)), b1, w2, b2, w)
    with pytest.raises(ValueError, match=r"encoded_pool expects .*; got .*w \(5, 2, 3\)"):
        encoded_pool(e, w1, b1, w2, b2, jnp.zeros((5, 2, 3)))
    with pytest.raises(ValueError, match="D must be a power of two >= 16, got D = 24"):
        encoded_logits(e, jnp.zeros((2, 24)), jnp.zeros(24), jnp.zeros((24, 24)), jnp.zeros(24), jnp.zeros((4, 2, 24)))
    with pytest.raises(ValueError, match="D must be a power of two >= 16, got D = 8"):
        encoded_pool(e, jnp.zeros((2, 8)), jnp.zeros(8), jnp.zeros((8, 8)), jnp.zeros(8), w)
    with pytest.raises(ValueError, match=r"float32 inputs only \(cast them before the call\); got w2 bfloat16"):
        encoded_logits(e, w1, b1, w2.astype(jnp.bfloat16), b2, qk)
    with pytest.raises(ValueError, match="pairs must be a power of two >= 16, got 96"):
        encoded_logits(e, w1, b1, w2, b2, qk, pairs=96)
    with pytest.raises(ValueError, match="pairs must be a power of two >= 16, got 8"):
        encoded_logits(e, w1, b1, w2, b2, qk, pairs=8)
    with pytest.raises(ValueError, match="blocks must be a power of two >= 1, got 3"):
        encoded_pool(e, w1, b1, w2, b2, w, blocks=3)
    with pytest.raises(ValueError, match="num_warps must be a power of two, got 6"):
        encoded_pool(e, w1, b1, w2, b2, w, num_warps=6)
    with pytest.raises(ValueError, match=r"num_stages must be None \(Pallas's default\) or >= 1, got 0"):
        encoded_pool(e, w1, b1, w2, b2, w, num_stages=0)
    with pytest.raises(ValueError, match="precision must be one of highest, tf32x3, tf32; got 'bf16'"):
        encoded_logits(e, w1, b1, w2, b2, qk, precision="bf16")


def _largest_f32(text: str) -> int:
    """Elements of the largest float32 tensor in a StableHLO module's text."""
    sizes = [np.prod([int(s) for s in dims.split("x")]) for dims in re.findall(r"tensor<([0-9x]+)xf32>", text)]
    return int(max(sizes))


def _triton_operands(text: str) -> list[str]:
    """The operand types of each Triton kernel call in a StableHLO module's text."""
    calls = [line for line in text.splitlines() if "__gpu$xla.gpu.triton" in line]
    return [re.search(r"\} : \((.*)\) -> ", line).group(1) for line in calls]


@pytest.mark.parametrize(("precision", "stages"), [("highest", None), ("tf32x3", 1)])
def test_lowers_to_triton_with_one_grid_axis_and_no_encodings_in_memory(precision, stages):
    """The compiled path of the attention's pattern (logits, a softmax, the pool; the gradient of every weight)
    lowers through Pallas's Triton backend, its env and seed batches folded into one grid axis, and no tensor
    outside the kernels is anywhere near ``[N, M, D]`` per env (the XLA form has several). No GPU needed."""
    envs, seeds, n, m, f, d, h = 16, 2, 30, 30, 2, 128, 4

    def loss(w1, b1, w2, b2, e, qk):
        def one(e, qk):
            kw = {"interpret": False, "precision": precision, "num_stages": stages, "num_warps": 8}
            logits = encoded_logits(e, w1, b1, w2, b2, qk, **kw)
            return encoded_pool(e, w1, b1, w2, b2, jax.nn.softmax(logits, axis=-1), **kw)

        return jnp.sum(jax.vmap(one)(e, qk) ** 2)

    grad = jax.grad(loss, argnums=(0, 1, 2, 3, 4, 5))
    w = (jnp.zeros((f, d)), jnp.zeros(d), jnp.zeros((d, d)), jnp.zeros(d))
    e, qk = jnp.zeros((envs, n, m, f)), jnp.zeros((envs, n, h, d))
    text = jax.jit(grad).trace(*w, e, qk).lower(lowering_platforms=("cuda",)).as_text()
    # 8 blocks of 4 agents per env forward (logits, pool), one program of 8 blocks per env backward
    assert text.count("__gpu$xla.gpu.triton") == 4
    assert text.count(f"num_stages = {stages or 3} : i32") == text.count("num_warps = 8 : i32") == 4
    assert text.count(f"grid_x = {envs * 8} : i32, grid_y = 1") == 2
    assert text.count(f"grid_x = {envs} : i32, grid_y = 1") == 2
    assert _largest_f32(text) <= envs * d * d  # w2's per-env partial gradient; an [N, M, D] is 7x that
    assert all("tensor<1x128x128xf32>" in ops for ops in _triton_operands(text))  # w2 read as one set

    seeded = [jnp.zeros((seeds, *x.shape)) for x in w]
    text = jax.jit(jax.vmap(grad, in_axes=(0, 0, 0, 0, None, None))).trace(*seeded, e, qk)
    text = text.lower(lowering_platforms=("cuda",)).as_text()
    assert text.count(f"grid_x = {seeds * envs * 8} : i32, grid_y = 1") == 2
    assert text.count(f"grid_x = {seeds * envs} : i32, grid_y = 1") == 2
    assert _largest_f32(text) <= seeds * envs * d * d
    assert all(f"tensor<{seeds}x128x128xf32>" in ops for ops in _triton_operands(text))  # a w2 per seed
