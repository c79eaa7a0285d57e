"""Where one PPO update's time goes on the device: a profiler trace, its kernels grouped by the JAX operation.

``bench/train_throughput.py`` times an update and its phases; ``bench/hlo_bytes.py`` ranks what XLA's model says
the instructions move. Neither says which kernels take the time: on the H100 (2026-12-21) the adaptive
normaliser cost 2.5x dense attention's time at the same FLOP and 1.37x the bytes. This script compiles one row of
the training benchmark, runs its update once under ``jax.profiler.trace`` and adds up the trace's device events
per HLO instruction, then per JAX operation (XLA's ``op_name`` metadata of that instruction, as ``hlo_bytes``
groups it; ``bwd:`` marks the backward pass), and prints the largest shares.

    python bench/kernel_profile.py --scene coverage --attention sparse --setting fast-pallas --num-envs 4096

XLA's GPU command buffers are turned off (``--xla_gpu_enable_command_buffer=``, unless ``--command-buffers`` or
``XLA_FLAGS`` names them): with them on, the trace shows one ``command_buffer`` kernel per captured graph and no
instruction names (on an H200, 2026-12-21: 90% of an update in one of them, 0% matched), and off they cost
nothing measurable (6086 against 6072 ms of device time). The report ends with a roll-up of every group by the
part of the network it belongs to (``block``).

Which events count: on a GPU the trace's "XLA Ops" line of the device (one event per HLO instruction run,
kernels of a fusion or a custom call such as a Pallas kernel together), else its streams' kernel events by
their ``hlo_op``; on a CPU the XLA client threads' instruction events. Time is summed over events, so a loop
body's instructions count once per trip, as they run. The trace is kept under ``--trace-dir`` for Perfetto.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import sys
import time
from collections import defaultdict
from datetime import date
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # bench/ is not a package
import hlo_bytes  # noqa: E402

SKIP_CPU = ("end: ", "ThreadpoolListener", "ThunkExecutor")
"""CPU trace events that are bookkeeping, not an instruction's run."""


def trace_events(trace_dir: Path) -> list[dict]:
    """The events of the newest ``perfetto_trace.json.gz`` under ``trace_dir``. FileNotFoundError if none."""
    files = sorted(trace_dir.glob("**/perfetto_trace.json.gz"), key=lambda p: p.stat().st_mtime)
    if not files:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {trace_dir}")
    with gzip.open(files[-1], "rt") as f:
        data = json.load(f)
    return data["traceEvents"] if isinstance(data, dict) else data


def instruction_times(events: list[dict]) -> tuple[dict[str, dict], str]:
    """``{instruction or kernel name: {"us": total, "count": n}}`` of the device's events, and which events
    those were ("xla-ops", "streams" or "cpu-threads"; see the module docstring)."""
    meta = [e for e in events if e.get("ph") == "M"]
    procs = {e["pid"]: e.get("args", {}).get("name", "") for e in meta if e.get("name") == "process_name"}
    threads = {(e["pid"], e["tid"]): e.get("args", {}).get("name", "") for e in meta if e.get("name") == "thread_name"}
    spans = [e for e in events if e.get("ph") == "X"]
    device = {pid for pid, name in procs.items() if "GPU" in name or name.startswith("/device:")}
    xla_ops = {key for key, name in threads.items() if key[0] in device and name == "XLA Ops"}
    if xla_ops:
        source, chosen = "xla-ops", [(e, e["name"]) for e in spans if (e["pid"], e["tid"]) in xla_ops]
    elif device:
        source = "streams"
        chosen = [
            (e, e.get("args", {}).get("hlo_op") or e["name"])
            for e in spans
            if e["pid"] in device and threads.get((e["pid"], e["tid"]), "").startswith("Stream")
        ]
    else:
        source = "cpu-threads"
        chosen = [
            (e, e["name"])
            for e in spans
            if threads.get((e["pid"], e["tid"]), "").startswith("tf_XLA") and not e["name"].startswith(SKIP_CPU)
        ]
    out: dict[str, dict] = defaultdict(lambda: {"us": 0.0, "count": 0})
    for e, name in chosen:
        out[name]["us"] += float(e.get("dur", 0.0))
        out[name]["count"] += 1
    return dict(out), source


def where(op_name: str) -> str:
    """``hlo_bytes._where`` of ``op_name`` from the network's own name on: the update's loops
    (``update/while/body/closed_call/...``) dropped, ``bwd:`` kept."""
    parts = op_name.split("/")
    for i, part in enumerate(parts):
        if "SwarmGNN" in part or "MLPPolicy" in part:
            return hlo_bytes._where("/".join(parts[i:]))
    return hlo_bytes._where(op_name)


def block(where_: str) -> str:
    """The part of the network a ``where`` group belongs to, for the report's roll-up: the adaptive normaliser's
    ``psi``, its ``phi`` MLPs or the rest of it, else the network's first module (``entity_encoder``,
    ``message_attention``, ...), else "outside the network" (env, loss, optimiser); ``bwd:`` kept."""
    bwd, path = where_.startswith("bwd: "), where_.removeprefix("bwd: ")
    parts = path.split("/")
    if "normaliser" in path:
        name = "normaliser: psi" if "/psi/" in path else "normaliser: phi" if "/phi" in path else "normaliser: rest"
    elif parts[0] in ("SwarmGNN", "MLPPolicy"):
        name = parts[1] if len(parts) > 2 else f"{parts[0]} (its own operations)"
    else:
        name = "outside the network"
    return f"{name} (backward)" if bwd else name


def grouped(times: dict[str, dict], instrs: list[dict], top: int) -> dict:
    """``times`` added up per JAX operation (``where`` of each instruction's ``op_name``); a name that is no
    instruction of ``instrs`` is its own group, marked ``[kernel]``."""
    by_name = {r["name"]: r for r in instrs}
    total = sum(t["us"] for t in times.values())
    groups: dict[str, dict] = defaultdict(lambda: {"us": 0.0, "count": 0, "largest": "", "largest_us": 0.0})
    for name, t in times.items():
        r = by_name.get(name)
        key = where(r["op_name"]) if r else f"[kernel] {name}"
        g = groups[key]
        g["us"] += t["us"]
        g["count"] += t["count"]
        if t["us"] > g["largest_us"]:
            g["largest"], g["largest_us"] = (f"{name}: {r['opcode']} {r['shape']}" if r else name), t["us"]
    order = sorted(groups.items(), key=lambda kv: -kv[1]["us"])
    blocks: dict[str, float] = defaultdict(float)
    for k, g in groups.items():
        blocks[block(k)] += g["us"]
    return {
        "total_ms": total / 1e3,
        "blocks": [
            {"block": k, "ms": us / 1e3, "share": us / max(total, 1e-9)}
            for k, us in sorted(blocks.items(), key=lambda kv: -kv[1])
        ],
        "matched_share": sum(t["us"] for n, t in times.items() if n in by_name) / max(total, 1e-9),
        "top": [
            {"where": k, "ms": g["us"] / 1e3, "share": g["us"] / max(total, 1e-9), "runs": g["count"],
             "largest": g["largest"]}
            for k, g in order[:top]
        ],
    }  # fmt: skip


def _print(report: dict) -> None:
    print(
        f"\ndevice time of one update: {report['total_ms']:.1f} ms in the trace ({report['source']}), wall "
        f"{report['wall_ms']:.1f} ms; {report['matched_share']:.0%} of it matched to HLO instructions"
    )
    print(f"{'ms':>9s} {'share':>6s} {'runs':>6s}  where  [largest instruction]")
    for r in report["top"]:
        print(f"{r['ms']:9.2f} {r['share']:6.1%} {r['runs']:6d}  {r['where']}  [{r['largest']}]")
    print(f"\n{'ms':>9s} {'share':>6s}  part of the network (every group)")
    for r in report["blocks"]:
        print(f"{r['ms']:9.2f} {r['share']:6.1%}  {r['block']}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", default="coverage")
    p.add_argument("--attention", default="sparse")
    p.add_argument("--setting", default="fast-pallas", help="a setting of bench/train_throughput.py")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--num-steps", type=int, default=32)
    p.add_argument("--num-minibatches", type=int, default=32)
    p.add_argument("--update-epochs", type=int, default=4)
    p.add_argument("--top", type=int, default=30)
    p.add_argument("--trace-dir", type=Path, default=Path("bench/results/kernel_trace"))
    p.add_argument("--out", type=Path, default=Path("bench/results/kernel_profile.json"))
    p.add_argument(
        "--command-buffers",
        action="store_true",
        help="keep XLA's GPU command buffers on (its default): the trace then shows one kernel per captured graph "
        "and no instruction names; off by default here (on an H200 the update took the same time either way)",
    )
    args = p.parse_args()
    if not args.command_buffers and "xla_gpu_enable_command_buffer" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_gpu_enable_command_buffer=").strip()

    import jax
    import train_throughput as tt

    from swarm_mjx import ppo

    if args.setting not in tt.SETTINGS:
        p.error(f"--setting: {args.setting!r} is not one of {', '.join(tt.SETTINGS)}")
    targs = argparse.Namespace(
        num_steps=args.num_steps, num_minibatches=args.num_minibatches, update_epochs=args.update_epochs, updates=1
    )
    env, cfg, net, sort = tt._build(args.scene, args.attention, args.setting, args.num_envs, targs)
    meta = {"date": date.today().isoformat(), "device": jax.devices()[0].device_kind, "jax": jax.__version__,
            "argv": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}}  # fmt: skip
    print(meta, flush=True)
    with tt.sparsemax_sorted(sort):
        tr = ppo.make_train(cfg, env, net, updates_per_call=1)
        state = jax.block_until_ready(tr.init(jax.random.PRNGKey(0)))
        update = jax.jit(tr.update)
        t0 = time.perf_counter()
        compiled = update.lower(state).compile()
        print(f"update compiled in {time.perf_counter() - t0:.0f} s", flush=True)
        state, _ = jax.block_until_ready(compiled(state))  # warm
        with jax.profiler.trace(str(args.trace_dir), create_perfetto_trace=True):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(state))
            wall = time.perf_counter() - t0
    times, source = instruction_times(trace_events(args.trace_dir))
    report = {
        "meta": meta,
        "source": source,
        "wall_ms": wall * 1e3,
        "env_steps_per_s": cfg.steps_per_update / wall,
        **grouped(times, hlo_bytes.instructions(compiled.as_text()), args.top),
    }
    _print(report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
