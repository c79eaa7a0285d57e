"""The campaign report's soccer games: every seed scored by a loop of ``evaluate.versus`` calls (four games
each, the two reference games replayed per seed) against ``evaluate.versus_seeds`` (one program, the
reference games played once), in one process, after a call that compiles each.

Seeds' parameters are independent initialisations (the scores are the report's arithmetic, not a trained
team's). Prints a line per (function, opponent) and writes JSON. Example (2-core CPU, soccer 2 v 2 of the
``cpu`` preset, 50-step episodes):

    python bench/versus_seeds.py --seeds 3 --episodes 32 --repeat 3
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np
from benchlib import Rows, time_call

from swarm_mjx import config, evaluate, restore


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="cpu", help="the ppo preset whose soccer scene and network play")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=32, help="episodes per colour")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("bench/results/versus_seeds.json"))
    args = ap.parse_args()
    cfg = config.preset("ppo", args.preset)
    if cfg.env.scene != "soccer":
        raise SystemExit(f"--preset {args.preset}: its scene is {cfg.env.scene}; the report's games are soccer's")
    env, learner = restore.build(cfg)
    init = jax.jit(learner.init)
    params = jax.tree.map(lambda *x: np.stack(x), *(init(jax.random.PRNGKey(s)).params for s in range(args.seeds)))
    key, rows = jax.random.PRNGKey(7), Rows(args)

    def loop(opponent):
        seeds = [jax.tree.map(lambda x, i=i: x[i], params) for i in range(args.seeds)]
        return [evaluate.versus(env, learner.network, p, key, opponent, args.episodes) for p in seeds]

    def together(opponent):
        return evaluate.versus_seeds(env, learner.network, params, key, opponent, args.episodes)

    def measure(fn, opponent):
        return {"seconds": time_call(fn, opponent, repeat=args.repeat)}  # after a call that compiles

    for opponent in evaluate.OPPONENTS:
        for name, fn in (("versus per seed", loop), ("versus_seeds", together)):
            label = {"function": name, "opponent": opponent, "seeds": args.seeds, "episodes": args.episodes}
            rows.add(label, f"{name:>16} vs {opponent:<8}", lambda r: f"{r['seconds']:.2f} s", measure, fn, opponent)


if __name__ == "__main__":
    main()
