"""What the micro-benchmarks share: timing a jitted call, XLA's cost analysis, and a table of rows saved as
they come (a row that raises, say a setting Triton refuses, is saved as an error and the rest still run).

Imported by the scripts beside it (``python bench/<script>.py`` puts this folder on ``sys.path``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from datetime import date
from pathlib import Path

import jax


def time_call(fn, *args, repeat: int) -> float:
    """Seconds per call of ``fn(*args)``, after one call that compiles and warms."""
    jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(repeat):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / repeat


def cost(fn, *args) -> tuple[float, float]:
    """(FLOPs, bytes accessed) of ``fn`` compiled for this backend, from XLA's cost analysis."""
    analysis = jax.jit(fn).lower(*args).compile().cost_analysis()
    analysis = analysis[0] if isinstance(analysis, list) else analysis  # older JAX: one dict per device
    return float(analysis.get("flops", float("nan"))), float(analysis.get("bytes accessed", float("nan")))


class Rows:
    """The rows of one run and the JSON file they are written to after every row, with the run's ``meta``
    (date, device, JAX version, arguments), which is printed on creation."""

    def __init__(self, args):
        self.out: Path = args.out
        self.meta = {"date": date.today().isoformat(), "device": jax.devices()[0].device_kind, "jax": jax.__version__}
        self.meta["argv"] = vars(args) | {"out": str(args.out)}
        self.rows: list[dict] = []
        print(self.meta, flush=True)

    def add(self, label: dict, prefix: str, line: Callable[[dict], str], measure: Callable[..., dict], *args) -> dict:
        """Run ``measure(*args)`` and save its row, ``label``'s keys first; print ``prefix`` and ``line(row)``, or
        the error (then the row is ``label`` and the error)."""
        try:
            row = {**label, **measure(*args)}
        except Exception as err:  # noqa: BLE001 -- a failing row (a setting Triton refuses) must not lose the rest
            row = {**label, "error": repr(err)[:400]}
            print(f"{prefix} ERROR {row['error'][:150]}", flush=True)
        else:
            print(f"{prefix} {line(row)}", flush=True)
        self.rows.append(row)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.out.write_text(json.dumps({"meta": self.meta, "rows": self.rows}, indent=1))
        return row
