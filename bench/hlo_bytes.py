"""Where a compiled program's memory traffic goes: its instructions ranked by the bytes they read and write.

XLA's cost analysis gives one "bytes accessed" figure per program (``bench/train_throughput.py`` reports it per
env step). On the H200 (2026-12-20) coverage-30 sparse PPO moved 77 MB per env step at 1.6 TB/s, so the next
lever is whichever tensors make up those bytes. This script compiles, for one row of the training benchmark,
the two programs that figure is built from, a vmapped forward over a batch of envs and the PPO loss's gradient
over one minibatch, and ranks the top-level instructions of each (fusions, custom calls such as the Pallas
kernels, copies, dots) by operand + output bytes, grouped by the JAX operation that made them (XLA's
``op_name`` metadata). The figures are the backend's own: run it on the GPU for the GPU's fusion.

    python bench/hlo_bytes.py --scene coverage --attention sparse --setting fast-pallas --num-envs 4096

The count follows XLA's model: each instruction reads its operands and writes its output once; a loop
body's instructions count once (the forward and the loss gradient here hold no loop); bitcasts, tuples,
parameters and constants move nothing. It is an attribution of the cost analysis, not a trace.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from datetime import date
from pathlib import Path

_DTYPE_BYTES = {
    "pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2,
    "s32": 4, "u32": 4, "f32": 4, "s64": 8, "u64": 8, "f64": 8, "c64": 8, "c128": 16,
}  # fmt: skip
_ARRAY = re.compile(r"\b(" + "|".join(_DTYPE_BYTES) + r")\[([0-9,]*)\]")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%(\S+)\s*=\s*(.*?)\s+([a-z][a-z0-9_-]*)\((.*)$")
_HEADER = re.compile(r"^(ENTRY\s+)?%(\S+)\s*\(.*\{\s*$")
_CALLED = re.compile(r"\b(?:body|condition|to_apply|true_computation|false_computation)=%([\w.-]+)")
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
FREE = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all", "partition-id", "replica-id"}
"""Opcodes that move no data in XLA's model."""
LEAF_CALLERS = {"fusion", "reduce", "reduce-window", "scatter", "select-and-scatter", "sort", "map", "all-reduce"}
"""Opcodes whose called computation runs inside the instruction (its bytes are the instruction's own)."""


def shape_bytes(shape: str) -> int:
    """Bytes of an HLO shape string, a tuple's elements summed: ``f32[16,30]{1,0}`` is 1920."""
    total = 0
    for dtype, dims in _ARRAY.findall(shape):
        n = 1
        for d in filter(None, dims.split(",")):
            n *= int(d)
        total += n * _DTYPE_BYTES[dtype]
    return total


def _computations(text: str) -> tuple[dict[str, list[str]], str]:
    """{computation name: its instruction lines} of an HLO module's text, and the entry computation's name."""
    comps: dict[str, list[str]] = {}
    entry, current = "", None
    for line in text.splitlines():
        head = _HEADER.match(line)
        if head:
            current = head.group(2)
            comps[current] = []
            entry = current if head.group(1) else entry
        elif line.strip() == "}":
            current = None
        elif current is not None and _INSTR.match(line):
            comps[current].append(line)
    if not entry:
        raise ValueError("no ENTRY computation in this HLO text: pass a compiled module's as_text()")
    return comps, entry


def instructions(text: str) -> list[dict]:
    """The instructions that run at the top level of a compiled HLO module (the entry computation and what it
    calls through while loops, conditionals and calls, each once), each with its operand + output bytes."""
    comps, entry = _computations(text)
    shapes = {}
    for lines in comps.values():
        for line in lines:
            name, shape = _INSTR.match(line).group(1, 2)
            shapes[name] = shape
    out, todo, seen = [], [entry], set()
    while todo:
        comp = todo.pop()
        if comp in seen or comp not in comps:
            continue
        seen.add(comp)
        for line in comps[comp]:
            name, shape, opcode, rest = _INSTR.match(line).groups()
            if opcode not in LEAF_CALLERS:
                todo += _CALLED.findall(rest)
                for branches in _BRANCHES.findall(rest):
                    todo += [b.strip().lstrip("%") for b in branches.split(",")]
            if opcode in FREE or opcode in ("while", "conditional", "call"):
                continue
            args = rest.split(")", 1)[0]
            operands = re.findall(r"%([\w.-]+)", args)
            op_name = _OP_NAME.search(rest)
            read = sum(shape_bytes(shapes.get(o, "")) for o in operands)
            out.append(
                {
                    "name": name,
                    "opcode": opcode,
                    "shape": shape.split("{")[0] if "(" not in shape else shape,
                    "bytes": read + shape_bytes(shape),
                    "op_name": op_name.group(1) if op_name else "",
                }
            )
    return out


def _where(op_name: str) -> str:
    """The JAX operation's path without the jit/transform wrappers: ``jvp(vmap(SwarmGNN))/entity_attention/dot``
    becomes ``SwarmGNN/entity_attention/dot`` (a transpose(jvp(...)) prefix marks the backward pass)."""
    if not op_name:
        return "(no metadata)"
    parts = op_name.split("/")[1:] if op_name.startswith("jit(") else op_name.split("/")
    head = parts[0]
    backward = head.startswith("transpose(")
    core = re.sub(r"^(?:[a-z_]+\()+", "", head).rstrip(")")
    path = "/".join([core, *parts[1:]])
    return ("bwd: " if backward else "") + path


def ranked(text: str, per: float = 1.0, top: int = 25) -> dict:
    """Instructions grouped by ``_where(op_name)`` and ranked by bytes, each divided by ``per`` (e.g. per env)."""
    rows = instructions(text)
    total = sum(r["bytes"] for r in rows)
    groups: dict[str, dict] = defaultdict(lambda: {"bytes": 0, "count": 0, "largest": ""})
    for r in sorted(rows, key=lambda r: -r["bytes"]):
        g = groups[_where(r["op_name"])]
        g["bytes"] += r["bytes"]
        g["count"] += 1
        g["largest"] = g["largest"] or f"{r['opcode']} {r['shape']}"
    order = sorted(groups.items(), key=lambda kv: -kv[1]["bytes"])
    return {
        "total_mb": total / per / 1e6,
        "instructions": len(rows),
        "top": [
            {"where": k, "mb": g["bytes"] / per / 1e6, "share": g["bytes"] / max(total, 1), "count": g["count"],
             "largest": g["largest"]}
            for k, g in order[:top]
        ],
    }  # fmt: skip


def _print(title: str, report: dict) -> None:
    print(f"\n{title}: {report['total_mb']:.2f} MB over {report['instructions']} instructions")
    print(f"{'MB':>8s} {'share':>6s} {'n':>4s}  where  [largest instruction]")
    for r in report["top"]:
        print(f"{r['mb']:8.3f} {r['share']:6.1%} {r['count']:4d}  {r['where']}  [{r['largest']}]")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", default="coverage")
    p.add_argument("--attention", default="sparse")
    p.add_argument("--setting", default="fast-pallas", help="a setting of bench/train_throughput.py")
    p.add_argument("--num-envs", type=int, default=4096, help="sets the minibatch: num_envs * 32 steps / 32")
    p.add_argument("--forward-envs", type=int, default=256, help="envs in the vmapped forward")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--out", type=Path, default=Path("bench/results/hlo_bytes.json"))
    args = p.parse_args()

    import jax

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import train_throughput as tt

    from swarm_mjx import ppo

    targs = argparse.Namespace(num_steps=32, num_minibatches=32, update_epochs=4, updates=1)
    if args.setting not in tt.SETTINGS:
        p.error(f"--setting: {args.setting!r} is not one of {', '.join(tt.SETTINGS)}")
    env, cfg, net, sort = tt._build(args.scene, args.attention, args.setting, args.num_envs, targs)
    meta = {"date": date.today().isoformat(), "device": jax.devices()[0].device_kind, "jax": jax.__version__,
            "argv": vars(args) | {"out": str(args.out)}}  # fmt: skip
    print(meta, flush=True)
    report = {"meta": meta}
    # Compiled from shapes alone: nothing runs, so the row costs two compiles and no rollout.
    with tt.sparsemax_sorted(sort):
        tr = ppo.make_train(cfg, env, net, updates_per_call=1)
        state = jax.eval_shape(tr.init, jax.random.PRNGKey(0))
        fb = min(args.forward_envs, args.num_envs)
        obs = jax.tree.map(lambda x: jax.ShapeDtypeStruct((fb, *x.shape[1:]), x.dtype), state.env_state.obs)
        fwd = jax.jit(jax.vmap(lambda q, o: net.apply(q, o)[:2], (None, 0))).lower(state.params, obs).compile()
        report["forward_per_env"] = ranked(fwd.as_text(), per=fb, top=args.top)
        _print(f"forward over {fb} envs, per env", report["forward_per_env"])
        mb = cfg.steps_per_update // cfg.num_minibatches
        batch = jax.eval_shape(lambda s: tr.phases.advantages(tr.phases.collect(s)[1]), state)
        minibatch = jax.tree.map(lambda x: jax.ShapeDtypeStruct((mb, *x.shape[1:]), x.dtype), batch)
        grad = jax.jit(lambda q, b: jax.grad(lambda w: ppo.ppo_loss(w, net.apply, b, cfg)[0])(q))
        text = grad.lower(state.params, minibatch).compile().as_text()
        report["loss_grad_per_sample"] = ranked(text, per=mb, top=args.top)
        _print(f"loss gradient over a minibatch of {mb}, per sample", report["loss_grad_per_sample"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
