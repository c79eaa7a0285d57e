"""``python -m swarm_mjx``: build each scene, step a batch with random actions, print what happened.

python -m swarm_mjx                          # all scenes, 16 envs, 20 steps
python -m swarm_mjx --write-xml scenes/      # also write each composed scene as MJCF for
                                             # python -m mujoco.viewer --mjcf=scenes/coverage.xml
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco

import swarm_mjx
from swarm_mjx import wrappers


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", nargs="+", default=list(swarm_mjx.SCENES), choices=swarm_mjx.SCENES)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--n-agents", type=int, default=None, help="default: each scene's own")
    p.add_argument("--write-xml", type=Path, default=None, help="folder for the composed MJCF files")
    args = p.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; mujoco {mujoco.__version__}")
    for scene in args.scenes:
        overrides = {} if args.n_agents is None else {"n_agents": args.n_agents}
        env = swarm_mjx.make(scene, **overrides)
        if args.write_xml is not None:
            args.write_xml.mkdir(parents=True, exist_ok=True)
            path = args.write_xml / f"{scene}.xml"
            path.write_text(env.mj_spec.to_xml())
            print(f"wrote {path}")
        batch = wrappers.batch(env, args.num_envs)
        reset, step = jax.jit(batch.reset), jax.jit(batch.step)

        def act(key, n=env.n_agents, k=env.num_actions):
            return jax.random.randint(key, (args.num_envs, n), 0, k, jnp.int32)

        t0 = time.perf_counter()
        state = jax.block_until_ready(reset(jax.random.PRNGKey(0)))
        key = jax.random.PRNGKey(1)
        state = jax.block_until_ready(step(state, act(key)))
        compile_s = time.perf_counter() - t0
        total, ends = 0.0, 0
        t0 = time.perf_counter()
        for _ in range(args.steps - 1):
            key, sub = jax.random.split(key)
            state = step(state, act(sub))
            total += float(state.reward.mean())
            ends += int((state.terminated | state.truncated).sum())
        jax.block_until_ready(state)
        rate = args.num_envs * (args.steps - 1) / (time.perf_counter() - t0)
        m = {k: round(float(v.mean()), 4) for k, v in state.metrics.items()}
        print(
            f"{scene:9s} n={env.n_agents} obs self {tuple(state.obs.self.shape)} entities "
            f"{tuple(state.obs.entities.shape)}; compile {compile_s:.1f}s; {rate:,.0f} env steps/s; "
            f"mean reward/step {total / max(1, args.steps - 1):.3f}; episodes ended {ends}; metrics {m}"
        )


if __name__ == "__main__":
    main()
