"""bench/kernel_profile.py: the device events of a trace summed per HLO instruction, then per JAX operation."""

import gzip
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

_BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(_BENCH))  # kernel_profile imports hlo_bytes from there, as it does when run as a script
import kernel_profile  # noqa: E402 -- bench/ is not a package


def _meta(pid, name, tid=None, thread=None):
    if tid is None:
        return {"ph": "M", "pid": pid, "name": "process_name", "args": {"name": name}}
    return {"ph": "M", "pid": pid, "tid": tid, "name": "thread_name", "args": {"name": thread}}


def _span(pid, tid, name, dur, **args):
    return {"ph": "X", "pid": pid, "tid": tid, "ts": 0.0, "dur": dur, "name": name, "args": args}


def test_gpu_trace_counts_the_xla_ops_line_only():
    """On a GPU the device's "XLA Ops" line is used, one event per instruction run; the host's events and the
    streams' kernels (the same time again) are not added."""
    events = [
        _meta(1, "/host:CPU"), _meta(2, "/device:GPU:0 (NVIDIA H100)"),
        _meta(2, "/device:GPU:0", tid=7, thread="XLA Ops"), _meta(2, "/device:GPU:0", tid=8, thread="Stream #13"),
        _span(1, 1, "fusion.1", 500.0),
        _span(2, 7, "fusion.1", 10.0), _span(2, 7, "fusion.1", 5.0), _span(2, 7, "custom-call.3", 2.0),
        _span(2, 8, "loop_fusion_kernel", 15.0, hlo_op="fusion.1"),
    ]  # fmt: skip
    times, source = kernel_profile.instruction_times(events)
    assert source == "xla-ops"
    assert times == {"fusion.1": {"us": 15.0, "count": 2}, "custom-call.3": {"us": 2.0, "count": 1}}


def test_gpu_trace_without_an_ops_line_uses_the_streams_hlo_op():
    events = [
        _meta(2, "/device:GPU:0"), _meta(2, "/device:GPU:0", tid=8, thread="Stream #13"),
        _span(2, 8, "loop_fusion_kernel", 15.0, hlo_op="fusion.1"), _span(2, 8, "_fwd_kernel", 3.0),
    ]  # fmt: skip
    times, source = kernel_profile.instruction_times(events)
    assert source == "streams"
    assert times == {"fusion.1": {"us": 15.0, "count": 1}, "_fwd_kernel": {"us": 3.0, "count": 1}}


def test_cpu_trace_of_a_real_program_groups_by_jax_operation(tmp_path):
    """A traced CPU program: its instruction events match the compiled module's instructions, and the
    groups' time adds up to the trace's."""
    x = jnp.ones((128, 128), jnp.float32)
    compiled = jax.jit(lambda a: jnp.tanh(a @ a).sum()).lower(x).compile()
    jax.block_until_ready(compiled(x))
    with jax.profiler.trace(str(tmp_path), create_perfetto_trace=True):
        for _ in range(3):
            jax.block_until_ready(compiled(x))
    times, source = kernel_profile.instruction_times(kernel_profile.trace_events(tmp_path))
    assert source == "cpu-threads" and times
    report = kernel_profile.grouped(times, kernel_profile.hlo_bytes.instructions(compiled.as_text()), top=50)
    assert report["matched_share"] > 0.5
    assert abs(sum(r["ms"] for r in report["top"]) - report["total_ms"]) < 1e-6


def test_where_drops_the_update_loops_and_keeps_the_backward_mark():
    op = "update/while/body/closed_call/transpose(jvp(vmap(SwarmGNN)))/entity_encoder/select_n"
    assert kernel_profile.where(op) == "bwd: SwarmGNN/entity_encoder/select_n"
    assert kernel_profile.where("update/while/body/closed_call/vmap(SwarmGNN)/f_mp/dot") == "SwarmGNN/f_mp/dot"


def test_blocks_roll_every_group_up_by_the_part_of_the_network():
    """The roll-up names the normaliser's MLPs apart, takes the network's first module otherwise, keeps the
    backward mark, and adds up to the total, groups beyond ``top`` included."""
    norm = "SwarmGNN/entity_attention/entity_attention._normalise/normaliser/normaliser.scores"
    assert kernel_profile.block(f"bwd: {norm}/psi/pallas_call") == "normaliser: psi (backward)"
    assert kernel_profile.block(f"{norm}/phi1/pallas_call") == "normaliser: phi"
    assert kernel_profile.block("SwarmGNN/message_attention/relation_0/relation_0._normalise/normaliser/and") == (
        "normaliser: rest"
    )
    assert kernel_profile.block("bwd: SwarmGNN/entity_encoder/Dense_1/dot_general") == "entity_encoder (backward)"
    assert kernel_profile.block("SwarmGNN/concatenate") == "SwarmGNN (its own operations)"
    assert kernel_profile.block("[kernel] loop_fusion.3") == "outside the network"
    instrs = [
        {"name": "a", "op_name": f"update/while/body/vmap(SwarmGNN)/entity_attention/{norm.split('/', 2)[2]}/psi/x",
         "opcode": "custom-call", "shape": "f32[8]"},
        {"name": "b", "op_name": "update/while/body/vmap(SwarmGNN)/entity_encoder/Dense_0/dot_general",
         "opcode": "fusion", "shape": "f32[8]"},
    ]  # fmt: skip
    times = {"a": {"us": 3000.0, "count": 1}, "b": {"us": 1000.0, "count": 2}, "c": {"us": 500.0, "count": 1}}
    report = kernel_profile.grouped(times, instrs, top=1)
    assert len(report["top"]) == 1
    got = {r["block"]: r["ms"] for r in report["blocks"]}
    assert got == {"normaliser: psi": 3.0, "entity_encoder": 1.0, "outside the network": 0.5}
    assert abs(sum(r["share"] for r in report["blocks"]) - 1) < 1e-9


def test_trace_events_reads_the_newest_perfetto_file(tmp_path):
    d = tmp_path / "plugins" / "profile" / "run"
    d.mkdir(parents=True)
    with gzip.open(d / "perfetto_trace.json.gz", "wt") as f:
        json.dump({"traceEvents": [_meta(1, "/host:CPU")]}, f)
    assert kernel_profile.trace_events(tmp_path) == [_meta(1, "/host:CPU")]
    try:
        kernel_profile.trace_events(tmp_path / "none")
    except FileNotFoundError as err:
        assert "perfetto_trace.json.gz" in str(err)
    else:
        raise AssertionError("no FileNotFoundError")
