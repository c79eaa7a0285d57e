"""The learned graph's block structure: how much of its attention each agent gives its own group and the others.

    python scripts/block_structure.py results/formation-6-sparsemax results/soccer-4-sparse --episodes 16
    python scripts/block_structure.py --pretrained formation-4-sparse-cpu soccer-2v2-gpu --out blocks.json

The paper reads its figures of the learned graph as blocks: formation's two sub-teams talk little to each other,
and soccer's agents attend densely within their team and to few opponents. Here, per run, hop and side
(``self``, the other agents ``within`` an agent's group, those ``across`` groups; the groups are the scene's
``agent_groups``: formation's inner and outer sub-teams at the episode's end, soccer's teams, coverage one
group): the weight a row gives that side, the weight per entry and the fraction of exact zeros
(``evaluate.block_structure``, ``swarm_mjx.blocks``), step by step over ``--episodes`` greedy episodes a seed
(one episode a program, env 0's weights), then mean and spread over seeds. Soccer's network has one relation per
side (teammates with the agent itself, opponents), each normalised to 1, so its mass across is 1 by
construction: the zeros tell its blocks apart. Written to ``--out`` as JSON after each run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

from swarm_mjx import blocks, pretrained, restore


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", type=Path, nargs="*", help="run folders (a campaign's results/<run> or --out folders)")
    p.add_argument("--pretrained", nargs="+", default=[], metavar="NAME", help="shipped policies (or scenes' names)")
    p.add_argument("--episodes", type=int, default=16, help="greedy episodes per seed")
    p.add_argument("--seed", type=int, default=11, help="the evaluation's PRNG seed (the same keys for every run)")
    p.add_argument("--out", type=Path, default=Path("blocks.json"))
    args = p.parse_args()
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    if not args.runs and not args.pretrained:
        p.error("name run folders, --pretrained policies, or both")
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.episodes)
    rows = []
    for run in [*args.runs, *args.pretrained]:
        t0 = time.perf_counter()
        if isinstance(run, Path):
            name, (env, network, params, cfg) = run.name, restore.load_seeds(run)
            seeds = blocks.seed_params(params, cfg.run.num_seeds)
        else:  # a shipped policy: one seed's parameters
            name = pretrained.resolve(run)
            env, network, one, cfg = pretrained.load(name)
            seeds = [one]
        per_seed = blocks.measure(env, network, seeds, keys)
        if per_seed is None:
            raise SystemExit(f"{name}: its network has no per-head attention weights (MAAC?)")
        row = {"run": name, "scene": cfg.env.scene, "n": env.n_agents, "network": cfg.network.label,
               "seeds": len(seeds), "episodes": args.episodes, **blocks.summarise(per_seed),
               "seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip
        rows.append(row)
        print("\n".join(blocks.markdown([row]).splitlines()[2:]), flush=True)
        args.out.write_text(json.dumps(rows, indent=1))
    print(blocks.markdown(rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
