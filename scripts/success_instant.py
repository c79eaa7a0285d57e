"""How a shipped policy makes coverage or formation: are its agents standing or moving when the episode succeeds?

    python scripts/success_instant.py coverage-10-sparse-cur-gpu formation-6-sparsemax-gpu --episodes 64

An episode ends in success the first instant every assigned distance is under 0.1, moving or not. Per policy
(``swarm_mjx.pretrained``, at the size it was trained at unless ``--n``), greedy, ``--episodes`` episodes: the
success rate, the step it comes at, and the agents' mean speed over the control step before it beside their
mean speed over the whole episode (from the observed positions, 0.1 s apart). A policy that parks its agents
on the 0.2 m lattice of its resting points (scripts/formation_oracle.py) and waits shows speeds near 0
there; one that times its agents' passes, above 0.
Printed and written to ``--out`` as JSON after each row.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

import swarm_mjx
from swarm_mjx import acting, pretrained


def measure(name: str, n: int | None, episodes: int, seed: int) -> dict:
    name = pretrained.resolve(name)
    _, network, params, cfg = pretrained.load(name)
    env = swarm_mjx.make(cfg.env.scene, n_agents=n or cfg.env.n_agents)
    if "success" not in env.outcomes:
        raise ValueError(f"{name} plays {cfg.env.scene}, which has no success to time; expected coverage or formation")
    roll = acting.rollout(
        env,
        acting.greedy_policy(network, params),
        jax.random.PRNGKey(seed),
        env.config.episode_length,
        episodes,
        auto_reset=False,
    )
    success = roll.metrics["success"] * roll.alive  # [T, E]: the step's outcome, while the episode lived
    speed = np.linalg.norm(np.diff(roll.pos, axis=0), axis=-1).mean(-1) / env.config.control_dt  # [T-1, E]
    ok, at = success.max(0) > 0, success.argmax(0)
    before = [speed[at[e] - 1, e] for e in range(episodes) if ok[e] and at[e] > 0]
    alive = roll.alive[1:]
    return {
        "policy": name,
        "n": env.n_agents,
        "episodes": episodes,
        "success_rate": round(float(ok.mean()), 3),
        "success_step_median": float(np.median(at[ok])) if ok.any() else None,
        "speed_before_success_m_s": round(float(np.mean(before)), 3) if before else None,
        "speed_while_alive_m_s": round(float((speed * alive).sum() / alive.sum()), 3),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policies", nargs="+", help="shipped policies (or scenes' names)")
    p.add_argument("--n", type=int, help="team size to play at (default: each policy's own)")
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--out", type=Path, default=Path("success_instant.json"))
    args = p.parse_args()
    if args.episodes < 1 or (args.n is not None and args.n < 1):
        p.error("--episodes and --n must be >= 1")
    rows = []
    for name in args.policies:
        rows.append(measure(name, args.n, args.episodes, args.seed))
        print(rows[-1], flush=True)
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
