"""The learned graph's block structure over episodes and seeds: ``evaluate.block_structure`` (one episode's weights
split into self, the agent's own group and the other groups) played over greedy episodes, then mean and spread
over seeds; for ``scripts/block_structure.py`` and ``train/campaign.py --report --blocks``."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from swarm_mjx import evaluate

STATS = ("mass", "mean_weight", "zeros")
SIDES = ("self", "within", "across")


def measure(env, network, seeds: list, keys) -> list[list[dict]] | None:
    """``block_structure`` of each seed's parameters (``seeds``, one pytree each) over one greedy episode per key
    (env 0's weights, step by step): ``[seed][episode]``; None for a network without per-head weights (MAAC)."""
    per_seed = []
    for params in seeds:
        episodes = [evaluate.evaluate(env, network, params, key, 1).get("blocks") for key in keys]
        if episodes[0] is None:
            return None
        per_seed.append(episodes)
    return per_seed


def sides(blocks: dict) -> list[dict]:
    """Per hop ``{side: {"entries", *STATS}}`` from ``block_structure``'s answer: each side from the relation that
    has entries on it (one relation holds all three in a cooperative scene; a team game's teammates' relation
    holds self and within, its opponents' across); None for a side no relation has."""
    out = []
    for relations in blocks["hops"]:
        hop = {}
        for side in SIDES:
            held = [r[side] for r in relations if r[side]["entries"]]
            hop[side] = {k: held[0][k] for k in ("entries", *STATS)} if held else None
        out.append(hop)
    return out


def _spread(values) -> dict[str, Any]:
    return {"mean": float(np.mean(values)), "std": float(np.std(values)), "seeds": np.round(values, 4).tolist()}


def _merge(trees: list, reduce):
    """``trees`` of one structure (dicts, lists, None) merged leaf by leaf with ``reduce`` over the list of leaves;
    an ``entries`` count is the same in every tree and kept as it is."""
    first = trees[0]
    if first is None:
        return None
    if isinstance(first, dict):
        return {k: first[k] if k == "entries" else _merge([t[k] for t in trees], reduce) for k in first}
    if isinstance(first, list):
        return [_merge([t[i] for t in trees], reduce) for i in range(len(first))]
    return reduce(trees)


def summarise(per_seed: list[list[dict]]) -> dict[str, Any]:
    """Mean and std over seeds of each seed's mean over its episodes; ``per_seed[s][e]`` a ``block_structure``.
    ``{"zeros": spread, "hops": [{side: {"entries", stat: spread} or None}]}``."""
    means = [_merge([{"zeros": b["zeros"], "hops": sides(b)} for b in episodes], np.mean) for episodes in per_seed]
    return _merge(means, _spread)


def markdown(rows: list[dict]) -> str:
    """A table, one line per run and hop (rows: ``{"run", "seeds", **summarise(...)}``): self / within / across for
    each statistic, mean ± std over seeds."""

    def cell(got, stat):
        return "–" if got is None else f"{got[stat]['mean']:.2f} ± {got[stat]['std']:.2f}"

    lines = [
        "| run | seeds | hop | row mass self / within / across | weight per entry within / across "
        "| zeros self / within / across | zeros in all |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        for hop, got in enumerate(row["hops"]):
            mass = " / ".join(cell(got[s], "mass") for s in SIDES)
            weight = " / ".join(cell(got[s], "mean_weight") for s in SIDES[1:])
            zeros = " / ".join(cell(got[s], "zeros") for s in SIDES)
            lines.append(
                f"| {row['run']} | {row['seeds']} | {hop + 1} | {mass} | {weight} | {zeros} | {cell(row, 'zeros')} |"
            )
    return "\n".join(lines) + "\n"


def seed_params(params, num_seeds: int) -> list:
    """Each seed's parameters of a tree with a leading seed axis."""
    return [jax.tree.map(lambda x, s=s: x[s], params) for s in range(num_seeds)]
