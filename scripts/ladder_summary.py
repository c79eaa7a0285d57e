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
    """One entry per (variant, n), seeds pooled; a seed given twice (two files of one run) is a ValueError."""
    cells: dict[tuple[str, int], list[dict]] = collections.defaultdict(list)
    seen: dict[tuple[str, int, int], Path] = {}
    for path in paths:
        record = json.loads(path.read_text())
        if not isinstance(record, dict) or "rows" not in record:
            raise ValueError(f"{path}: expected a scripts/ladder_cpu.py JSON (a dict with 'rows')")
        for row in record["rows"]:
            key = variant(record["args"], row["attention"]), row["n_agents"]
            first = seen.setdefault((*key, row["seed"]), path)
            if first != path:
                raise ValueError(f"{key[0]} n={key[1]} seed {row['seed']} is in both {first} and {path}")
            cells[key].append(row)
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
    p.add_argument("--n", type=int, help="with --compare: the size to compare at (default: the largest)")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), help="two variants: tests of their seeds at --n")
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
    if args.compare:
        print(compare(table, *args.compare, n=args.n))


def compare(table: list[dict], a: str, b: str, n: int | None = None) -> str:
    """Two-sided tests between two variants' seeds at size n: Fisher's exact test on how many reached 80% and
    the Mann-Whitney U test on the last greedy success (scipy)."""
    from scipy import stats

    n = max(t["n"] for t in table) if n is None else n
    cells = {t["variant"]: t for t in table if t["n"] == n}
    for name in (a, b):
        if name not in cells:
            raise ValueError(f"no variant {name!r} at n={n}; have: {', '.join(sorted(cells))}")
    ta, tb = cells[a], cells[b]
    ka, kb = len(ta["seeds"]), len(tb["seeds"])
    fisher = stats.fisher_exact([[ta["reached_80"], ka - ta["reached_80"]], [tb["reached_80"], kb - tb["reached_80"]]])
    mwu = stats.mannwhitneyu(ta["last_success"], tb["last_success"], alternative="two-sided")
    return (
        f"n={n}: {a} reached 80% in {ta['reached_80']} of {ka}, {b} in {tb['reached_80']} of {kb}: Fisher p = "
        f"{fisher.pvalue:.2f}; last greedy success mean {ta['mean_last_success']:.2f} against "
        f"{tb['mean_last_success']:.2f}: Mann-Whitney p = {mwu.pvalue:.2f}"
    )


if __name__ == "__main__":
    main()
