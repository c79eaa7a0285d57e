"""How a policy makes coverage or formation: are its agents standing or moving when the episode succeeds, and
where it does not succeed, how many are in place?

    python scripts/success_instant.py coverage-10-sparse-cur-gpu formation-6-sparsemax-gpu --episodes 64
    python scripts/success_instant.py results/formation-6-dense --seed-index 1

An episode ends in success the first instant every assigned distance is under 0.1, moving or not. Per policy
(a shipped one, ``swarm_mjx.pretrained``, or a run folder, one seed of it: ``--seed-index``), at the size it
was trained at unless ``--n``, greedy, ``--episodes`` episodes: the success rate, the step it comes at, and the
agents' mean speed over the control step before it beside their mean speed over the whole episode (from the
observed positions, 0.1 s apart). A policy that parks its agents on the 0.2 m lattice of its resting points
(scripts/formation_oracle.py) and waits shows speeds near 0 there; one that times its agents' passes, above 0.
Also the most agents in place at once (the scene's ``in_place`` metric, its maximum over each episode; mean over
the episodes, and over the unsuccessful ones alone): how near a policy that never succeeds comes.
Printed and written to ``--out`` as JSON after each row.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from swarm_mjx import acting, pretrained, restore


def load(policy: str, seed_index: int = 0):
    """(name, network, params, cfg): a run folder's seed ``seed_index``, else a shipped policy."""
    if Path(policy).is_dir():
        _, network, params, cfg = restore.load_seeds(Path(policy))
        seeds = len(jax.tree.leaves(params)[0])
        if not 0 <= seed_index < seeds:
            raise ValueError(f"{policy} has seeds 0..{seeds - 1}; got --seed-index {seed_index}")
        return f"{Path(policy).name}[{seed_index}]", network, jax.tree.map(lambda x: x[seed_index], params), cfg
    name = pretrained.resolve(policy)
    _, network, params, cfg = pretrained.load(name)
    return name, network, params, cfg


def measure(policy: str, n: int | None, episodes: int, seed: int, seed_index: int = 0) -> dict:
    name, network, params, cfg = load(policy, seed_index)
    env = cfg.env.at_size(n).make()  # the env it trained in, at n agents where given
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
    most = (roll.metrics["in_place"] * roll.alive).max(0)  # [E]
    return {
        "policy": name,
        "n": env.n_agents,
        "episodes": episodes,
        "success_rate": round(float(ok.mean()), 3),
        "success_step_median": float(np.median(at[ok])) if ok.any() else None,
        "speed_before_success_m_s": round(float(np.mean(before)), 3) if before else None,
        "speed_while_alive_m_s": round(float((speed * alive).sum() / alive.sum()), 3),
        "most_in_place": round(float(most.mean()), 3),
        "most_in_place_unsuccessful": round(float(most[~ok].mean()), 3) if (~ok).any() else None,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policies", nargs="+", help="shipped policies (or scenes' names), or run folders")
    p.add_argument("--n", type=int, help="team size to play at (default: each policy's own)")
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--seed-index", type=int, default=0, help="which seed of a run folder")
    p.add_argument("--out", type=Path, default=Path("success_instant.json"))
    args = p.parse_args()
    if args.episodes < 1 or (args.n is not None and args.n < 1):
        p.error("--episodes and --n must be >= 1")
    rows = []
    for name in args.policies:
        rows.append(measure(name, args.n, args.episodes, args.seed, args.seed_index))
        print(rows[-1], flush=True)
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
