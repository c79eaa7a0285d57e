"""Soccer with and without the entity-type one-hot: the same PPO run (the CPU preset, one seed), then the
greedy team against a uniformly random one, as red and as blue (``evaluate.versus_random``). Prints a table
and writes JSON.

    python scripts/soccer_entity_types.py                         # both arms, the CPU preset's budget
    python scripts/soccer_entity_types.py --types on --total-steps 32768 --out runs/types-on.json

One seed is suggestive only: report it as such.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

import swarm_mjx
from swarm_mjx import config, evaluate
from swarm_mjx.learners import LEARNERS


def train(env, cfg: config.Config, per_call: int):
    """(network, params, curve rows) of one PPO run of ``cfg`` on ``env``, ``per_call`` updates per jitted call."""
    learner = LEARNERS["ppo"].make(cfg.learner, cfg.network, env)
    state = jax.jit(learner.init)(jax.random.PRNGKey(cfg.run.seed))
    update = jax.jit(learner.make_update(per_call))
    rows, t0 = [], time.perf_counter()
    for call in range(learner.num_updates // per_call):
        state, m = update(state)
        m = jax.device_get(m)
        goals = m["episode/goal_red"] + m["episode/goal_blue"]  # [K] per update: goals per ended episode
        row = {"env_steps": (call + 1) * per_call * learner.steps_per_update, "wall_s": time.perf_counter() - t0}
        row["goals_per_episode"] = float(np.mean(goals))
        row["episode_length"] = float(np.mean(m["episode/length"]))
        rows.append(row)
        print(json.dumps(row), flush=True)
    return learner.network, state.params, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--types", choices=("on", "off", "both"), default="both")
    parser.add_argument("--total-steps", type=int, default=None, help="default: the CPU preset's")
    parser.add_argument("--updates-per-call", type=int, default=4)
    parser.add_argument(
        "--num-minibatches", type=int, default=2, help="default: 2, the CPU preset's until 2026-12-22 (now 4)"
    )
    parser.add_argument("--episodes", type=int, default=64, help="evaluation episodes per colour")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/soccer_entity_types.json"))
    args = parser.parse_args()
    cfg = config.preset("ppo", "cpu")
    steps = args.total_steps or cfg.learner.total_steps
    learner = dataclasses.replace(cfg.learner, total_steps=steps, num_minibatches=args.num_minibatches)
    cfg = dataclasses.replace(cfg, learner=learner, run=dataclasses.replace(cfg.run, seed=args.seed))
    arms = {"on": True, "off": False} if args.types == "both" else {args.types: args.types == "on"}
    results = {}
    for name, types in arms.items():
        env = swarm_mjx.make("soccer", **cfg.env.overrides(), entity_types=types)
        t0 = time.perf_counter()
        network, params, curve = train(env, cfg, args.updates_per_call)
        wall = time.perf_counter() - t0
        key = jax.random.PRNGKey(args.seed + 1)
        selfplay = evaluate.evaluate(env, network, params, key, args.episodes)
        results[name] = {
            "entity_types": types,
            "entity_shape": list(jax.eval_shape(env.reset, key).obs.entities.shape),
            "train_wall_s": wall,
            "env_steps": curve[-1]["env_steps"],
            "vs_random": evaluate.versus_random(env, network, params, key, args.episodes),
            "selfplay_goals_per_episode": selfplay["goal_red"] + selfplay["goal_blue"],
            "curve": curve,
        }
    print(
        "\n| entity types | env steps | train s | win vs random | loss | draw | reward/step vs random | "
        "self-play goals/episode |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        v = r["vs_random"]
        print(
            f"| {name} | {r['env_steps']:,} | {r['train_wall_s']:.0f} | {v['win']:.2f} | {v['loss']:.2f} | "
            f"{v['draw']:.2f} | {v['reward_per_step']:.4f} | {r['selfplay_goals_per_episode']:.2f} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"seed": args.seed, "config": config.to_dict(cfg), "results": results}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
