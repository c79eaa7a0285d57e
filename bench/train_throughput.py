"""PPO training throughput (rollout and update together) per scene and attention type, one process.

    python bench/train_throughput.py                               # coverage-30 and soccer-20, sparse and dense
    python bench/train_throughput.py --scenes coverage --attentions sparse --num-envs 512

Times ``--updates`` jitted updates after a compiling warm-up call; prints a table, writes JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import date
from pathlib import Path

import jax

import swarm_mjx
from swarm_mjx import ppo
from swarm_mjx.nn import make_network


def measure(scene: str, attention: str, num_envs: int, num_steps: int, updates: int, minibatches: int) -> dict:
    env = swarm_mjx.make(scene)
    cfg = ppo.PPOConfig(
        num_envs=num_envs, num_steps=num_steps, num_minibatches=minibatches, total_steps=num_envs * num_steps * updates
    )
    net = make_network(attention, multi_relational=scene == "soccer")
    tr = ppo.make_train(cfg, env, net, updates_per_call=updates)
    t0 = time.perf_counter()
    state = jax.block_until_ready(tr.init(jax.random.PRNGKey(0)))
    state, _ = jax.block_until_ready(tr.update(state))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, m = jax.block_until_ready(tr.update(state))
    dt = time.perf_counter() - t0
    steps = cfg.steps_per_update * updates
    return {
        "scene": scene,
        "attention": attention,
        "n_agents": env.n_agents,
        "num_envs": num_envs,
        "num_steps": num_steps,
        "updates": updates,
        "env_steps_per_s": steps / dt,
        "agent_steps_per_s": steps * env.n_agents / dt,
        "compile_and_first_call_s": compile_s,
        "seconds_per_update": dt / updates,
        "finite": bool(jax.numpy.isfinite(m["loss/value"]).all()),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", nargs="+", default=["coverage", "soccer"])
    p.add_argument("--attentions", nargs="+", default=["sparse", "dense"])
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--num-steps", type=int, default=32)
    p.add_argument("--num-minibatches", type=int, default=32)
    p.add_argument("--updates", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("bench/results/train_throughput.json"))
    args = p.parse_args()
    meta = {"date": date.today().isoformat(), "device": jax.devices()[0].device_kind, "jax": jax.__version__}
    print(meta, flush=True)
    rows = []
    for scene in args.scenes:
        for att in args.attentions:
            r = measure(scene, att, args.num_envs, args.num_steps, args.updates, args.num_minibatches)
            rows.append(r)
            print(
                f"{scene:9s} {att:9s} B={r['num_envs']} T={r['num_steps']}: {r['env_steps_per_s'] / 1e3:8.1f}k env "
                f"steps/s, {r['agent_steps_per_s'] / 1e6:6.2f}M agent steps/s, {r['seconds_per_update']:.2f} s/update "
                f"(compile+first {r['compile_and_first_call_s']:.0f}s)",
                flush=True,
            )
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
