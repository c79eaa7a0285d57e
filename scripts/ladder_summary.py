"""Summarise ``scripts/ladder_cpu.py`` JSON files: per variant and n, steps to 80% and last greedy success.

The tables in docs/RESULTS.md's curriculum sections come from this, e.g.::

    python scripts/ladder_summary.py docs/results/cpu-2026-12-18/curriculum/*curriculum_diagnose*.json

A variant is a row's network label with the normalisers' learning-rate scale and whether it ran as a
curriculum; seeds of one variant are pooled. ``--json`` writes the table as JSON as well. "Last greedy
success" is the last evaluation's (30 greedy episodes), not the training success.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path


def variant(args: dict, label: str) -> str:
    """The name of the setting a row ran: its network label (which names pool, entity attention and init) and
    what the label does not name, from the file's recorded arguments (older files lack the newer flags)."""
    name = label
    if float(args.get("normaliser_lr_scale", 1.0)) != 1.0:
        name += f" nlr={float(args['normaliser_lr_scale']):g}"
    return name + (" curriculum" if args.get("curriculum") == "True" else "")


def summarise(paths: list[Path]) -> list[dict]:
    cells: dict[tuple[str, int], list[dict]] = collections.defaultdict(list)
    for path in paths:
        record = json.loads(path.read_text())
        if not isinstance(record, dict) or "rows" not in record:
            raise ValueError(f"{path}: expected a scripts/ladder_cpu.py JSON (a dict with 'rows')")
        for row in record["rows"]:
            cells[variant(record["args"], row["attention"]), row["n_agents"]].append(row)
    table = []
    for (name, n), rows in sorted(cells.items()):
        rows.sort(key=lambda r: r["seed"])
        last = [r["curve"][-1]["success_rate"] for r in rows]
        table.append(
            {
                "variant": name,
                "n": n,
                "seeds": [r["seed"] for r in rows],
                "to_80": [r["to_80"] for r in rows],
                "reached_80": sum(r["to_80"] is not None for r in rows),
                "last_success": last,
                "mean_last_success": sum(last) / len(last),
            }
        )
    return table


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("paths", type=Path, nargs="+")
    p.add_argument("--json", type=Path, help="also write the table here")
    args = p.parse_args()
    table = summarise(args.paths)
    print("| variant | n | seeds | to 80% | reached 80% | last greedy success (mean) |")
    print("|---|---|---|---|---|---|")
    for t in table:
        to80 = ", ".join("never" if s is None else f"{round(s / 1000)}k" for s in t["to_80"])
        last = ", ".join(f"{s:.2f}" for s in t["last_success"])
        seeds = ",".join(map(str, t["seeds"]))
        k = len(t["seeds"])
        print(
            f"| {t['variant']} | {t['n']} | {seeds} | {to80} | {t['reached_80']} of {k} "
            f"| {last} ({t['mean_last_success']:.2f}) |"
        )
    if args.json:
        args.json.write_text(json.dumps(table, indent=1))


if __name__ == "__main__":
    main()
