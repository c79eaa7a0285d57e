"""How well can formation be done at all? A scripted controller that knows the answer, at several team sizes.

    python scripts/formation_oracle.py --sizes 4 6 10 20 --episodes 64 --out formation_oracle.json

At the episode's start each agent is given its target as the reward will score it once the formation stands:
the n/2 agents nearest the landmark take the inner pentagon, the rest the outer one, each ring by an optimal
assignment (scipy). Then every control step each agent steers its *resting point* (where it would stop if it
pushed no more: position + velocity x mass / damping, the scene's linear damping) to its target:

- ``discrete`` (the scene's default actions): the action whose push moves the resting point nearest the
  target: from rest a push moves it by force x control_dt / damping = 0.2 m along its axis (times its push
  level with ``--push-levels``), so with the default actions the agent pushes along the axis whose error is the
  larger when that error exceeds 0.1 m, else waits. From rest an agent's resting points lie on a 0.2 m lattice
  through its start: it can stand within 0.1 of a point only where that lattice passes within 0.1 of it, about
  pi x 0.1^2 / 0.2^2 = 0.79 of the time. Standing still, n agents all do by chance about 0.79^n (0.09 at
  n = 10, 0.008 at n = 20); the episode also ends in success the first instant every agent is within 0.1 at
  once, moving or not, which this controller does not aim for. ``--push-levels 1.0 0.25`` (Discrete(9)) makes
  the lattice 0.05 m.
- ``continuous`` (``continuous_actions=True``): a saturated proportional push on the resting-point error.

``--explore P`` (discrete): each agent, each step, takes a uniformly random action instead with probability P,
as a sampling policy does. Its resting point stays on the lattice, but the agents keep moving, and the episode
ends in success the first instant they all pass within 0.1 at once: what sampled play can score that greedy
play cannot.

``--scene coverage`` runs the same controller on coverage (each agent's target its landmark under an optimal
assignment of agents to landmarks), whose success is defined alike: what learned coverage policies score
there beside it says how much the lattice bounds a learner that times its agents' passes.

Per size and mode: the success rate (the scene's own metric, any step of the episode) and the mean assigned
distance at the episode's last step, over ``--episodes`` episodes; printed and written to ``--out`` after each row.
The learned policies' rates are in docs/RESULTS.md. This bounds a controller that parks its agents, not the
task: learned coverage-10 policies make 0.94 where this controller makes 0.16 (the same lattice), succeeding
while their agents still move (scripts/success_instant.py; docs/RESULTS.md, "The lattice bounds a standing
controller, not a learner").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linear_sum_assignment

import swarm_mjx
from swarm_mjx.env import discrete_controls

MODES = ("discrete", "continuous")


def assign_targets(env, pos: np.ndarray, landmark: np.ndarray) -> np.ndarray:
    """[N, 2] each agent's target: nearest n/2 to the landmark on the inner ring, each ring assigned optimally."""
    m = env.n_agents // 2
    order = np.argsort(np.linalg.norm(pos - landmark, axis=-1), kind="stable")
    inner, outer = (np.asarray(t) for t in env.targets(jnp.asarray(landmark)))
    out = np.zeros_like(pos)
    for agents, points in ((order[:m], inner), (order[m:], outer)):
        cost = np.linalg.norm(pos[agents][:, None, :] - points[None, :, :], axis=-1)
        rows, cols = linear_sum_assignment(cost)
        out[agents[rows]] = points[cols]
    return out


def assign_landmarks(pos: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """[N, 2] coverage: each agent's landmark under an optimal one-to-one assignment (scipy)."""
    rows, cols = linear_sum_assignment(np.linalg.norm(pos[:, None, :] - landmarks[None, :, :], axis=-1))
    out = np.zeros_like(pos)
    out[rows] = landmarks[cols]
    return out


def act(error: np.ndarray, mode: str, gain: float, moves: np.ndarray) -> np.ndarray:
    """Actions [E, N] (discrete) or [E, N, 2] (continuous) from resting-point errors [E, N, 2]; ``moves`` [K, 2]
    is how far each discrete action moves a resting point (the first, the no-op, not at all)."""
    if mode == "continuous":
        return np.clip(gain * error, -1.0, 1.0).astype(np.float32)
    miss = np.linalg.norm(error[..., None, :] - moves, axis=-1)  # [E, N, K]
    return np.argmin(miss, axis=-1).astype(np.int32)  # ties: the lower action, so the no-op first


def run(
    n: int,
    mode: str,
    episodes: int,
    seed: int,
    gain: float,
    push_levels: tuple[float, ...] = (1.0,),
    explore: float = 0.0,
    scene: str = "formation",
) -> dict:
    env = swarm_mjx.make(scene, n_agents=n, continuous_actions=mode == "continuous", push_levels=push_levels)
    cfg = env.config
    tau = cfg.agent_mass / cfg.agent_damping  # velocity x tau: the distance an agent coasts to rest
    moves = discrete_controls(push_levels) * cfg.force * cfg.control_dt / cfg.agent_damping
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(seed), episodes))
    obs = jax.device_get(state.obs)
    pos, landmarks = obs.self[..., :2], obs.self[:, 0, None, :2] + obs.entities[:, 0, :, :2]  # [E, M, 2]
    if scene == "coverage":
        targets = np.stack([assign_landmarks(pos[e], landmarks[e]) for e in range(episodes)])
    else:
        targets = np.stack([assign_targets(env, pos[e], landmarks[e, 0]) for e in range(episodes)])
    rng = np.random.default_rng(seed)
    alive = np.ones(episodes, bool)
    success = np.zeros(episodes, bool)
    last_distance = np.zeros(episodes)
    for _ in range(cfg.episode_length):
        obs = jax.device_get(state.obs)
        rest = obs.self[..., :2] + tau * obs.self[..., 2:4]
        actions = act(targets - rest, mode, gain, moves)
        if mode == "discrete" and explore > 0:
            wander = rng.random(actions.shape) < explore
            actions = np.where(wander, rng.integers(0, len(moves), actions.shape), actions).astype(np.int32)
        state = step(state, jnp.asarray(actions))
        metrics = jax.device_get(state.metrics)
        done = np.asarray(jax.device_get(state.terminated | state.truncated))
        success |= alive & (np.asarray(metrics["success"]) > 0)
        last_distance = np.where(alive, np.asarray(metrics["mean_assigned_distance"]), last_distance)
        alive &= ~done
        if not alive.any():
            break
    return {
        "scene": scene,
        "n": n,
        "mode": mode,
        "push_levels": list(push_levels) if mode == "discrete" else None,
        "explore": explore if mode == "discrete" else None,
        "episodes": episodes,
        "success_rate": round(float(success.mean()), 3),
        "mean_assigned_distance_at_end": round(float(last_distance.mean()), 3),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", choices=("formation", "coverage"), default="formation")
    p.add_argument("--sizes", type=int, nargs="+", default=[4, 6, 10, 20])
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--push-levels", type=float, nargs="+", default=[1.0], help="discrete: EnvConfig.push_levels")
    p.add_argument("--gain", type=float, default=5.0, help="continuous: action per metre of error")
    p.add_argument("--explore", type=float, nargs="+", default=[0.0], help="discrete: random-action probabilities")
    p.add_argument("--out", type=Path, default=Path("formation_oracle.json"))
    args = p.parse_args()
    if args.episodes < 1 or any(n < 1 or (args.scene == "formation" and (n < 2 or n % 2)) for n in args.sizes):
        p.error("--episodes must be >= 1 and --sizes >= 1 (formation: even numbers >= 2)")
    if any(not 0.0 <= e <= 1.0 for e in args.explore):
        p.error(f"--explore takes probabilities in [0, 1], got {args.explore}")
    rows = []
    for n in args.sizes:
        for mode in args.modes:
            for explore in args.explore if mode == "discrete" else [0.0]:
                t0 = time.perf_counter()
                row = run(n, mode, args.episodes, args.seed, args.gain, tuple(args.push_levels), explore, args.scene)
                row["seconds"] = round(time.perf_counter() - t0, 1)
                print(row, flush=True)
                rows.append(row)
                args.out.write_text(
                    json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}, indent=1)
                )


if __name__ == "__main__":
    main()
