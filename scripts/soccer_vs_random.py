"""A trained soccer run folder's greedy team against a team of uniformly random actions, as red and as blue,
beside the same network's untrained initialisation and two random teams (``evaluate.versus_random``):
win, loss and draw rates, the team's shaped reward per step and its nearest agent's mean distance to the
ball; each with the team's greedy actions and with actions sampled from its policy (as training acts). Writes
``vs_random.json`` into the run folder.

    python train/ppo_mjx.py --scene soccer --out runs/cpu-soccer --no-video
    python scripts/soccer_vs_random.py runs/cpu-soccer
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax

from swarm_mjx import evaluate, restore, runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a soccer run folder (train/ppo_mjx.py --out)")
    parser.add_argument("--episodes", type=int, default=64, help="episodes per colour")
    args = parser.parse_args()
    env, network, params, cfg = restore.load_run(args.run)
    _, learner = restore.build(cfg)
    untrained = jax.jit(learner.init)(jax.random.PRNGKey(cfg.run.seed)).params
    key = jax.random.PRNGKey(7)
    out = {"episodes_per_colour": args.episodes}
    for name, p in (("trained", params), ("untrained", untrained)):
        out[name] = evaluate.versus_random(env, network, p, key, args.episodes)
        out[f"{name}_sampled"] = evaluate.versus_random(env, network, p, key, args.episodes, greedy=False)
        for kind in (name, f"{name}_sampled"):
            print(kind, {k: round(v, 4) for k, v in out[kind].items()})
    runs.write_json(args.run / "vs_random.json", out)
    print(f"wrote {args.run / 'vs_random.json'}")


if __name__ == "__main__":
    main()
