"""Loop trips of the exact assignment along coverage rollouts: cold solves against warm starts.

    python bench/assign_trips.py                      # n = 30, 256 envs, one 50-step episode
    python bench/assign_trips.py --n 100 --envs 128
    python bench/assign_trips.py --n 300 --envs 32 --steps 20 --substeps 1   # the env bench's "1 substep" row

On a GPU each ``while_loop`` trip costs a fixed latency and a batch runs as many trips as its slowest
member, so the trip counts (per-step mean over the batch, per-step maximum) are what the reward's
assignment costs there. The agents follow random actions in the real env (MJX physics); each step's
agent-landmark distances are solved cold (column reduction) and warm (from the previous step's duals, as
the env does with ``assignment_warm_start``), and both are checked to reach the same optimum. The
"warm, out of step" column makes a random 1 in 50 of the envs solve cold each step, as where episodes
end at different times (each env's first step is cold). Prints a table, writes JSON.
"""

from __future__ import annotations

import argparse
import json
from datetime import date
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import swarm_mjx
from swarm_mjx import assign, wrappers


def positions(n: int, envs: int, steps: int, seed: int, substeps: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Agent positions [steps, envs, n, 2] under random actions, and the landmarks [envs, n, 2]."""
    env = swarm_mjx.make("coverage", n_agents=n, episode_length=steps, substeps=substeps)
    benv = wrappers.batch(env, envs, auto_reset=False)
    key = jax.random.PRNGKey(seed)
    state = benv.reset(key)
    step = jax.jit(benv.step)
    out = []
    for k in jax.random.split(key, steps):
        state = step(state, jax.random.randint(k, (envs, n), 0, env.num_actions))
        out.append(np.asarray(state.data.qpos[:, env._agent_qpos]))
    return np.stack(out), np.asarray(state.data.mocap_pos[:, env._landmark_mocap, :2])


def _solver(warm: bool):
    def solve(c, v):
        c = assign._sanitize(c)
        col, v_new, trips = assign._solve(c, 1, v if warm else None)
        return jnp.take_along_axis(c, col[:, None], axis=1).sum(), v_new, trips

    return jax.jit(jax.vmap(solve))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=30)
    p.add_argument("--envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--substeps", type=int, default=10, help="physics substeps per control step (the env's 10)")
    p.add_argument("--out", type=Path, default=Path("bench/results/assign_trips.json"))
    args = p.parse_args()
    pos, marks = positions(args.n, args.envs, args.steps, args.seed, args.substeps)
    cold, warm = _solver(False), _solver(True)
    duals = jnp.full((args.envs, args.n), jnp.nan, jnp.float32)  # the first step is cold in both
    duals_mixed = duals
    rng = np.random.default_rng(args.seed)
    rows = []
    for t in range(args.steps):
        cost = jnp.asarray(np.linalg.norm(pos[t][:, :, None] - marks[:, None], axis=-1), jnp.float32)
        total_c, _, trips_c = cold(cost, duals)
        total_w, duals, trips_w = warm(cost, duals)
        first_step = jnp.asarray(rng.uniform(size=(args.envs, 1)) < 1 / 50)
        total_m, duals_mixed, trips_m = warm(cost, jnp.where(first_step, jnp.nan, duals_mixed))
        for total in (total_w, total_m):
            np.testing.assert_allclose(np.asarray(total), np.asarray(total_c), rtol=1e-5)  # the same optimum
        trips_c, trips_w, trips_m = np.asarray(trips_c), np.asarray(trips_w), np.asarray(trips_m)
        rows.append(
            {"step": t, "cold_mean": float(trips_c.mean()), "cold_max": int(trips_c.max()),
             "warm_mean": float(trips_w.mean()), "warm_max": int(trips_w.max()),
             "mixed_mean": float(trips_m.mean()), "mixed_max": int(trips_m.max())}
        )  # fmt: skip
    later = rows[1:]  # step 0 is cold for both
    keys = ("cold_mean", "cold_max", "warm_mean", "warm_max", "mixed_mean", "mixed_max")
    summary = {k: float(np.mean([r[k] for r in later])) for k in keys}
    meta = {"date": date.today().isoformat(), "device": jax.devices()[0].device_kind, "jax": jax.__version__}
    meta.update(n=args.n, envs=args.envs, steps=args.steps, seed=args.seed, substeps=args.substeps)
    meta["max_abs_position"] = float(np.abs(pos).max())
    print(
        f"coverage-{args.n}, {args.substeps} substeps, {args.envs} envs, steps 1-{args.steps - 1} (averaged over"
        f" steps); largest |agent coordinate| {meta['max_abs_position']:.2f}"
    )
    print("| solve | trips, batch mean | trips, batch max |\n|---|---|---|")
    print(f"| cold | {summary['cold_mean']:.1f} | {summary['cold_max']:.1f} |")
    print(f"| warm | {summary['warm_mean']:.1f} | {summary['warm_max']:.1f} |")
    print(f"| warm, out of step (1 in 50 cold) | {summary['mixed_mean']:.1f} | {summary['mixed_max']:.1f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "summary": summary, "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
