"""bench/hlo_bytes.py: its byte count of a compiled module is XLA's own cost model, attributed per instruction."""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

_PATH = Path(__file__).resolve().parents[1] / "bench" / "hlo_bytes.py"
_SPEC = importlib.util.spec_from_file_location("hlo_bytes", _PATH)
hlo_bytes = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(hlo_bytes)


def _compiled(fn, *args):
    c = jax.jit(fn).lower(*args).compile()
    cost = c.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return c.as_text(), cost["bytes accessed"]


def test_shape_bytes():
    assert hlo_bytes.shape_bytes("f32[16,30]{1,0}") == 16 * 30 * 4
    assert hlo_bytes.shape_bytes("(bf16[8]{0}, pred[3,2]{1,0}, s32[])") == 16 + 6 + 4


def test_elementwise_reads_and_writes_once():
    x = jnp.ones((1000,), jnp.float32)
    text, xla = _compiled(lambda a: a * 2.0 + 1.0, x)
    report = hlo_bytes.ranked(text)
    assert report["total_mb"] * 1e6 == pytest.approx(8000)  # one fusion: read 4 kB, write 4 kB
    assert report["total_mb"] * 1e6 == pytest.approx(xla)


def test_mlp_matches_cost_analysis_and_names_its_layers():
    """A two-layer MLP's gradient: the attribution sums to XLA's bytes accessed, and the largest group is
    named after the JAX operation that made it (the loss's own op names, not an anonymous bucket)."""
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    w1 = jax.random.normal(k1, (64, 256))
    w2 = jax.random.normal(k2, (256, 8))
    x = jax.random.normal(k3, (512, 64))

    def loss(w, x):
        return jnp.sum(jnp.tanh(jnp.tanh(x @ w[0]) @ w[1]) ** 2)

    text, xla = _compiled(jax.grad(loss), (w1, w2), x)
    report = hlo_bytes.ranked(text, per=512.0, top=50)
    assert report["total_mb"] * 512e6 == pytest.approx(xla, rel=0.05)
    assert sum(r["mb"] for r in report["top"]) == pytest.approx(report["total_mb"])
    assert any("tanh" in r["where"] or "dot_general" in r["where"] for r in report["top"][:3])
    assert all(0 <= r["share"] <= 1 for r in report["top"])


def test_not_hlo_text_is_a_clear_error():
    with pytest.raises(ValueError, match="ENTRY"):
        hlo_bytes.ranked("module foo")
