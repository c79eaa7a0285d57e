"""A campaign call of two runs with and without compiling ahead (``campaign.train(compile_ahead=...)``): the
call's wall, and each run's compile seconds, in the foreground (``compile_time``) and ahead
(``compile_ahead_time``). Each setting runs in a fresh process with no persistent compilation cache, so
neither reuses what the other compiled; they run one after the other on the same machine.

    python bench/compile_ahead.py                       # CPU: coverage-2 then coverage-3 from it, smoke preset
    python3 bench/compile_ahead.py --manifest train/campaign-ladder.json \\
        --runs coverage-3-sparse coverage-5-sparse-cur --set learner.total_steps=131072   # GPU: a ladder pair

The runs train in the order given, the second from the first's parameters where it is a curriculum run; a run
trains ``learner.total_steps`` (one update chunk at least), so keep them short: the compile is what is timed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import Rows

SMOKE = {
    "defaults": {
        "preset": "smoke",
        "seeds": 1,
        "total_steps": 64,
        "set": {
            "run.updates_per_call": 2,
            "run.eval_episodes": 2,
            "run.eval_interval": 8,
            "run.eval_interval_episodes": 2,
        },
    },
    "grid": [{"scene": "coverage", "n_agents": [2, 3], "attention": "sparse", "curriculum": True}],
}
"""The default pair: what tests/test_campaign.py's curriculum test trains."""


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _entries(args):
    from swarm_mjx import campaign

    entries = campaign.load_manifest(args.manifest) if args.manifest else campaign.expand(SMOKE)
    by_name = {e.name: e for e in entries}
    names = args.runs or [e.name for e in entries]
    missing = [n for n in names if n not in by_name]
    if missing:
        raise SystemExit(f"error: {', '.join(missing)} not in the manifest (it has {', '.join(by_name)})")
    picked = [by_name[n] for n in names]
    for pair in args.set:
        path, sep, text = pair.partition("=")
        if not sep:
            raise SystemExit(f"error: --set wants PATH=VALUE (e.g. learner.total_steps=131072), got {pair!r}")
        try:
            picked = [e._replace(cfg=campaign._set(e.cfg, path, _value(text))) for e in picked]
        except ValueError as err:
            raise SystemExit(f"error: --set {pair}: {err}") from None
    return picked


def _one(args) -> dict:
    """This process's setting: one campaign call over the runs, and what their metrics say."""
    from swarm_mjx import campaign, runs

    entries = _entries(args)
    work = Path(tempfile.mkdtemp(prefix="compile-ahead-"))
    started = time.monotonic()
    bundles = campaign.train(entries, args.budget, work / "results", work / "lease", compile_ahead=args.one == "ahead")
    row = {"call_s": round(time.monotonic() - started, 1)}
    for bundle in bundles:
        campaign.unpack(bundle, work / "results")
    for e in entries:
        metrics = runs.read_metrics(work / "results" / e.name)
        if not metrics:
            row[e.name] = None
            continue
        first, last = metrics[0], metrics[-1]
        chunk = sum(1 for r in metrics if r["wall_time"] == first["wall_time"])  # a chunk's rows share its wall
        row[e.name] = {
            "updates": last["update"],
            "compile_s": round(last["compile_time"], 1),
            "compile_ahead_s": round(last["compile_ahead_time"], 1),
            "first_chunk_s": round(first["update_time"] * chunk, 1),  # its jitted call, compile included
        }
    return row


def _run_cell(name: str, r: dict | None) -> str:
    if r is None:
        return f"{name}: not trained"
    return f"{name}: compile {r['compile_s']} s, ahead {r['compile_ahead_s']} s, first chunk {r['first_chunk_s']} s"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--manifest", type=Path, help="a campaign manifest (default: the built-in smoke pair)")
    p.add_argument("--runs", nargs="+", help="run names from it, in the order to train (default: all)")
    p.add_argument("--set", nargs="*", default=[], help="PATH=VALUE config overrides for every run")
    p.add_argument("--budget", type=float, default=540, help="the call's budget in seconds (default: %(default)g)")
    p.add_argument("--settings", nargs="+", choices=("off", "ahead"), default=["off", "ahead"])
    p.add_argument("--out", type=Path, help="JSON (default: bench/results/compile_ahead_<backend>.json)")
    p.add_argument("--one", choices=("off", "ahead"), help=argparse.SUPPRESS)  # a child process's setting
    args = p.parse_args()
    if args.one:
        print("ROW " + json.dumps(_one(args)), flush=True)
        return
    import jax

    args.out = args.out or Path(__file__).parent / "results" / f"compile_ahead_{jax.default_backend()}.json"
    names = [e.name for e in _entries(args)]  # checked here, before any child starts
    rows = Rows(args)
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    for setting in args.settings:

        def measure(setting=setting) -> dict:
            child = [sys.executable, __file__, "--one", setting, "--budget", str(args.budget)]
            child += ["--manifest", str(args.manifest)] if args.manifest else []
            child += ["--runs", *names, "--set", *args.set]
            proc = subprocess.run(child, env=env, capture_output=True, text=True)
            lines = [x for x in proc.stdout.splitlines() if x.startswith("ROW ")]
            if proc.returncode or not lines:
                raise RuntimeError(f"exit {proc.returncode}: {(proc.stderr or proc.stdout)[-300:]}")
            return json.loads(lines[-1][4:])

        def line(row: dict) -> str:
            return f"call {row['call_s']:7.1f} s  " + "  ".join(_run_cell(n, row.get(n)) for n in names)

        rows.add({"setting": setting}, f"{setting:>6}", line, measure)
    done = {r["setting"]: r for r in rows.rows if "error" not in r}
    if {"off", "ahead"} <= set(done):
        print(f"call wall, ahead / off: {done['ahead']['call_s'] / done['off']['call_s']:.2f}", flush=True)
    print(f"wrote {args.out}", flush=True)


if __name__ == "__main__":
    main()
