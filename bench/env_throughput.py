"""Env throughput of the swarm_mjx scenes beside JaxMARL's MPE, in one process on one device.

    python bench/env_throughput.py                       # all suites, writes bench/results/env_throughput.json
    python bench/env_throughput.py --suites main --batches 1024 4096

Suites:
  main     each scene at its default size, batches 1024 / 4096 / 16384, beside JaxMARL simple_spread with
           the same number of agents and landmarks; ratio ours / theirs.
  scaling  coverage n = 10, 30, 100, 300 at batch 4096, beside simple_spread n = n.
  profile  a scene (coverage-30 unless --profile-scene / --profile-n) at batch 4096 with one stage changed at a
           time (substeps, contact model, task, reset).
  levers   coverage-30 at batch 4096 with each speed setting on its own and together (MJX pipeline per
           substep, substep unrolling, assignment unrolling), a hand-written point-mass integrator as a
           floor for the physics, and the assignment alone per unroll factor, as the Pallas kernel
           (``swarm_mjx.assign_pallas``) and warm-started.
Random actions are drawn inside the scan; observations and rewards are folded into a checksum so XLA
cannot drop them. Compile time is reported apart; memory is XLA's own accounting of the compiled step
loop (arguments + temporaries), per environment.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import os
import platform
import time
from datetime import date
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import swarm_mjx
from swarm_mjx import assign, assign_pallas, wrappers

STEPS = 100
# Env settings applied to every row (``--env-set``), under each row's own overrides; recorded in the JSON.
ENV_SETTINGS: dict = {}


def _memory(compiled, batch: int) -> dict:
    try:
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.temp_size_in_bytes + m.output_size_in_bytes
        return {"bytes_per_env": total / batch, "total_gb": total / 1e9}
    except Exception:
        return {"bytes_per_env": None, "total_gb": None}


def _time(run, init, batch: int, n_agents: int, steps: int) -> dict:
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(init).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(init))  # warm-up
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(init))
    dt = time.perf_counter() - t0
    return {
        "env_steps_per_s": batch * steps / dt,
        "agent_steps_per_s": batch * steps * n_agents / dt,
        "compile_s": compile_s,
        "checksum_finite": bool(jnp.isfinite(out)),
        **_memory(compiled, batch),
    }


def ours(
    scene: str, batch: int, steps: int = STEPS, auto_reset: bool = True, env=None, stagger: bool = True, **overrides
) -> dict:
    """Our scene under random actions. ``stagger``: the envs start at random points of their episodes, so
    about ``batch / episode_length`` of them start a new episode each step, as in a long run (the
    assignment's warm start is cold on an episode's first step); False: all in step, resetting together."""
    env = env or swarm_mjx.make(scene, **{**ENV_SETTINGS, **overrides})
    benv = wrappers.batch(env, batch, auto_reset=auto_reset)
    n, k = env.n_agents, env.num_actions

    def run(key):
        def body(carry, _):
            state, key, acc = carry
            key, sub = jax.random.split(key)
            state = benv.step(state, jax.random.randint(sub, (batch, n), 0, k, jnp.int32))
            acc = acc + state.obs.self.sum() + state.obs.entities.sum() + state.reward.sum()
            return (state, key, acc), None

        key, sub, k_step = jax.random.split(key, 3)
        state = benv.reset(sub)
        if stagger:
            step0 = jax.random.randint(k_step, (batch,), 0, env.config.episode_length, jnp.int32)
            state = state.replace(info={**state.info, "step": step0})
        return jax.lax.scan(body, (state, key, jnp.zeros(())), None, length=steps)[0][2]

    return _time(run, jax.random.PRNGKey(0), batch, n, steps)


_JAXMARL_CACHE: dict = {}


def jaxmarl_spread(n: int, batch: int, steps: int = STEPS) -> dict:
    """JaxMARL simple_spread with n agents and n landmarks (measured once per (n, batch, steps))."""
    if (n, batch, steps) not in _JAXMARL_CACHE:
        _JAXMARL_CACHE[(n, batch, steps)] = _jaxmarl_spread(n, batch, steps)
    return _JAXMARL_CACHE[(n, batch, steps)]


def _jaxmarl_spread(n: int, batch: int, steps: int) -> dict:
    try:
        import jaxmarl
    except ImportError:
        return {"error": "jaxmarl not installed (pip install -e '.[bench]')"}
    env = jaxmarl.make("MPE_simple_spread_v3", num_agents=n, num_landmarks=n)

    def run(key):
        def body(carry, _):
            state, key, acc = carry
            key, k_act, k_step = jax.random.split(key, 3)
            acts = jax.random.randint(k_act, (n, batch), 0, 5)
            actions = {a: acts[i] for i, a in enumerate(env.agents)}
            obs, state, rew, _, _ = jax.vmap(env.step)(jax.random.split(k_step, batch), state, actions)
            acc = acc + sum(o.sum() for o in obs.values()) + sum(r.sum() for r in rew.values())
            return (state, key, acc), None

        key, sub = jax.random.split(key)
        _, state = jax.vmap(env.reset)(jax.random.split(sub, batch))
        return jax.lax.scan(body, (state, key, jnp.zeros(())), None, length=steps)[0][2]

    return _time(run, jax.random.PRNGKey(0), batch, n, steps)


class _NearestCoverage(swarm_mjx.registry.Coverage):
    """Profile variant: the reward's optimal assignment replaced by each landmark's nearest agent."""

    def _task(self, prev, cur, carry):
        dist = jnp.linalg.norm(cur.pos[:, None] - cur.landmarks[None], axis=-1)
        nearest = dist.min(axis=0)
        return {"coverage": jnp.full(self.n_agents, -nearest.mean())}, jnp.all(nearest < 0.1), {}, carry


class _PointMassCoverage(swarm_mjx.registry.Coverage):
    """Levers reference, not MJX: the same Euler equations written out for point masses on slide joints."""

    def __init__(self, config):
        super().__init__(config)
        import mujoco

        m, d = self.mj_model, mujoco.MjData(self.mj_model)
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        self._inv_mass = jnp.asarray(1.0 / np.diag(full), jnp.float32)
        self._damping = jnp.asarray(m.dof_damping, jnp.float32)
        self._gear = jnp.asarray(m.actuator_gear[self._agent_act, 0], jnp.float32)  # [N, 2]

    def physics(self, data):
        dt = self.config.timestep
        force = jnp.zeros(self.mj_model.nv).at[self._agent_dof].set(self._gear * data.ctrl[self._agent_act])

        def substep(_, d):
            f = force - self._damping * d.qvel + self.contact_qfrc(d.qpos, d.qvel, jnp)
            qvel = d.qvel + dt * f * self._inv_mass
            return d.replace(qvel=qvel, qpos=d.qpos + dt * qvel)

        return jax.lax.fori_loop(0, self.config.substeps, substep, data)


def _side_by_side(suite: str, scene: str, n: int, batch: int, steps: int, **overrides) -> dict:
    """One row: our scene and JaxMARL simple_spread with n agents and landmarks, and their ratio."""
    mine, theirs = ours(scene, batch, steps, **overrides), jaxmarl_spread(n, batch, steps)
    ratio = mine["env_steps_per_s"] / theirs["env_steps_per_s"] if "env_steps_per_s" in theirs else None
    return {
        "suite": suite,
        "scene": scene,
        "n_agents": n,
        "batch": batch,
        "ours": mine,
        "jaxmarl_spread": theirs,
        "ratio": ratio,
    }


def suite_main(batches, steps, all_batches_for=("coverage",)):
    """Each scene at its default size; the full batch sweep for ``all_batches_for``, 4096 for the rest."""
    rows = []
    for scene in swarm_mjx.SCENES:
        n = swarm_mjx.config_for(scene).n_agents
        for b in batches if scene in all_batches_for else [x for x in batches if x == 4096] or batches[:1]:
            rows.append(_side_by_side("main", scene, n, b, steps))
            _print(rows[-1])
    return rows


def suite_scaling(steps, batch=4096, sizes=(10, 30, 100, 300)):
    rows = []
    for n in sizes:
        rows.append(_side_by_side("scaling", "coverage", n, batch, steps, n_agents=n))
        _print(rows[-1])
    return rows


def _assignment_alone(suite: str, variant: str, costs: jax.Array, unroll: int = 1, solve=None, duals=None) -> dict:
    """Solves per second of one n x n assignment per env (``costs`` [B, n, n]), compile timed apart.
    ``solve(costs, duals) -> assigned [B, n]``: a batched solver (default: the JAX one, cold, ``unroll``)."""
    solve = solve or jax.vmap(lambda c, _: assign.assignment_cost(c, unroll)[1])
    f = jax.jit(lambda c, v: solve(c, v).sum(axis=-1))
    t0 = time.perf_counter()
    jax.block_until_ready(f(costs, duals))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(f(costs, duals))
    rate = costs.shape[0] / (time.perf_counter() - t0)
    figures = {"env_steps_per_s": rate, "compile_s": compile_s}
    return {"suite": suite, "variant": variant, "batch": costs.shape[0], "ours": figures}


def _unsafe_fraction(batch: int, steps: int, **overrides) -> float:
    """The fraction of env steps whose contact neighbour list was flagged unsafe, under random actions."""
    env = swarm_mjx.make("coverage", **overrides)
    benv = wrappers.batch(env, batch)

    def run(key):
        def body(state, k):
            state = benv.step(state, jax.random.randint(k, (batch, env.n_agents), 0, env.num_actions, jnp.int32))
            return state, state.metrics["contact_list_unsafe"]

        return jax.lax.scan(body, benv.reset(key), jax.random.split(key, steps))[1].mean()

    return float(jax.jit(run)(jax.random.PRNGKey(0)))


REWARDS = {"coverage": "assignment reward", "formation": "assignment reward (two rings)", "soccer": "goal reward"}


def suite_profile(steps, batch=4096, n=None, scene="coverage", only=None):
    """``scene`` at ``n`` agents (its default size where None), one stage changed at a time (what each stage
    costs at this n); for coverage also the contact variants, the nearest-agent reward and the assignment
    alone. ``only``: the variants whose name contains one of these strings (the assignment alone as
    "assignment")."""
    base = swarm_mjx.config_for(scene, **({} if n is None else {"n_agents": n}))
    n = base.n_agents
    variants = {
        f"default (10 substeps, spring contacts, {REWARDS.get(scene, 'its reward')}, auto-reset)": {},
        "pipeline='full' (mjx.step every substep)": {"pipeline": "full"},
        "1 substep": {"substeps": 1},
        "5 substeps": {"substeps": 5},
        "no contacts": {"contact": "none"},
        "dense Jacobian / mass matrix instead of sparse": {"jacobian": "dense"},
        "no auto-reset": {"auto_reset": False},
    }
    if scene == "coverage":
        variants.update(_coverage_variants(base))
    if only:
        variants = {name: kw for name, kw in variants.items() if any(o in name for o in only)}
    rows = []
    for name, kw in variants.items():
        rows.append(
            {
                "suite": "profile",
                "variant": name,
                "scene": scene,
                "n_agents": n,
                "batch": batch,
                "ours": ours(scene, batch, steps, **{"n_agents": n, **kw}),
            }
        )
        if kw.get("contact_pairs") == "neighbours":  # a speed figure counts only where the list was exact
            rows[-1]["unsafe_steps"] = _unsafe_fraction(batch, steps, n_agents=n, **kw)
            print(f"  steps with the neighbour list flagged unsafe: {rows[-1]['unsafe_steps']:.3f}", flush=True)
        _print(rows[-1])
    if scene == "coverage" and (not only or any(o in "assignment alone" for o in only)):
        # the assignment alone, batch x one n x n solve, as the reward computes it per step
        costs = jax.random.uniform(jax.random.PRNGKey(0), (batch, n, n))
        rows.append(_assignment_alone("profile", "assignment alone (one solve per env)", costs))
        _print(rows[-1])
        if n > assign_pallas.MAX_N:  # the same solves by the search kernel
            name, solve = "assignment alone, pallas (the search kernel)", assign_pallas.assignment_cost_pallas
            rows.append(_assignment_alone("profile", name, costs, solve=lambda c, v: solve(c, v)[1]))
            _print(rows[-1])
    return rows


def _coverage_variants(base) -> dict:
    cap = 16 if base.n_agents <= 30 else 96
    return {
        # Capacity for the scene's density: the arena stays 2 m x 2 m at every n (65 agents within 0.6 m of one
        # at n = 300), and a list that cannot hold them is flagged unsafe every step (checked below).
        f"contacts over a neighbour list ({cap} per body, once per control step)": {
            "contact_pairs": "neighbours",
            "contact_neighbours": cap,
            "contact_margin": 0.45,
        },
        "MJX contacts, max_geom_pairs 60, condim 1": {"contact": "mjx", "max_geom_pairs": 60},
        "nearest-agent reward instead of assignment": {"env": _NearestCoverage(base)},
        # since 2026-12-22 'auto' picks the Pallas kernels on one GPU up to n = 512: the while loop beside them
        **(
            {"assignment_impl='jax' (the portable while loop)": {"assignment_impl": "jax"}}
            if base.n_agents <= assign_pallas.MAX_N_SEARCH
            else {}
        ),
    }


def suite_levers(steps, batch=4096, only=None):
    base = swarm_mjx.config_for("coverage")
    # The while-loop solver named in every row (the default, 'auto', is the Pallas kernel on one GPU), so that
    # each row is what its name says; the kernel's row names it.
    plain = {
        "pipeline": "full",
        "substep_unroll": 1,
        "assignment_unroll": 1,
        "assignment_warm_start": False,
        "assignment_impl": "jax",
    }
    fast = {"pipeline": "velocity", "substep_unroll": base.substeps, "assignment_unroll": 8, "assignment_impl": "jax"}
    variants = {
        "baseline: pipeline='full', no unrolling": plain,
        "pipeline='velocity' (position stage once per control step)": {**plain, "pipeline": "velocity"},
        "substep_unroll=10": {**plain, "substep_unroll": base.substeps},
        "pipeline='velocity', substep_unroll=10": {**plain, "pipeline": "velocity", "substep_unroll": base.substeps},
        "assignment_unroll=4": {**plain, "assignment_unroll": 4},
        "assignment_unroll=8": {**plain, "assignment_unroll": 8},
        "assignment_unroll=16": {**plain, "assignment_unroll": 16},
        "assignment_warm_start (last step's duals; episodes staggered)": {**plain, "assignment_warm_start": True},
        "assignment_warm_start, all episodes in step (one cold step in 50)": {
            **plain,
            "assignment_warm_start": True,
            "stagger": False,
        },
        "velocity + substep_unroll=10 + assignment_unroll=8": {**fast, "assignment_warm_start": False},
        "velocity + substep_unroll=10 + assignment_unroll=8 + warm start": {**fast, "assignment_warm_start": True},
        "  velocity + unrolls, nearest-agent reward instead of assignment": {
            "env": _NearestCoverage(dataclasses.replace(base, **fast))
        },
        "  velocity + unrolls + warm start, dense Jacobian": {**fast, "jacobian": "dense"},
        "  velocity + unrolls + warm start, assignment_impl='pallas'": {**fast, "assignment_impl": "pallas"},
        "reference (not MJX): hand-written point-mass Euler, assignment_unroll=8, warm start": {
            "env": _PointMassCoverage(dataclasses.replace(base, assignment_unroll=8))
        },
    }
    rows = []
    for name, kw in variants.items():
        if only and not any(o in name for o in only):
            continue
        rows.append(
            {
                "suite": "levers",
                "variant": name,
                "scene": "coverage",
                "n_agents": base.n_agents,
                "batch": batch,
                "settings": {k: v for k, v in kw.items() if k != "env"},
                "ours": ours("coverage", batch, steps, **kw),
            }
        )
        _print(rows[-1])
    # The assignment alone, batch x one n = 30 solve (distances between uniform points, as in coverage).
    pts = jax.random.uniform(jax.random.PRNGKey(0), (2, batch, 30, 2), minval=-1.0, maxval=1.0)
    costs = jnp.linalg.norm(pts[0][:, :, None] - pts[1][:, None, :], axis=-1)
    for unroll in (1, 4, 8, 16):
        name = f"assignment alone, unroll {unroll}"
        if not only or name in only:
            rows.append(_assignment_alone("levers", name, costs, unroll))
            _print(rows[-1])
    # The same solves as one Pallas kernel (one program per env; interpret mode on a CPU), and both solvers
    # warm-started from the duals of the matrices before every point moved by up to 0.1 m (as the env does).
    moved = pts + jax.random.uniform(jax.random.PRNGKey(1), pts.shape, minval=-0.1, maxval=0.1)
    before = jnp.linalg.norm(moved[0][:, :, None] - moved[1][:, None, :], axis=-1)
    jax_warm = jax.vmap(lambda c, v: assign.assignment_cost_warm(c, v)[1:])
    pallas = {g: partial(assign_pallas.assignment_cost_pallas, row_gather=g) for g in assign_pallas.ROW_GATHERS}
    alone = {
        "assignment alone, pallas": (lambda c, v: pallas["mask"](c, v)[1], None),
        "assignment alone, pallas, row_gather='load'": (lambda c, v: pallas["load"](c, v)[1], None),
        "assignment alone, pallas, warm start": (lambda c, v: pallas["mask"](c, v)[1], pallas["mask"](before)[2]),
        "assignment alone, unroll 1, warm start": (lambda c, v: jax_warm(c, v)[0], jax_warm(before, None)[1]),
    }
    for name, (solve, duals) in alone.items():
        if not only or name in only:
            rows.append(_assignment_alone("levers", name, costs, solve=solve, duals=duals))
            _print(rows[-1])
    return rows


def _fmt(x):
    if x is None:
        return "-"
    return f"{x / 1e6:.3f}M" if x >= 1e5 else f"{x / 1e3:.2f}k"


_RUN: dict = {"meta": {}, "rows": [], "out": None}  # every row printed so far, saved after each one


def _print(r):
    _RUN["rows"].append(r)
    if _RUN["out"] is not None:  # a row at a time: a time limit or a crash keeps what was measured
        _RUN["out"].write_text(json.dumps({"meta": _RUN["meta"], "rows": _RUN["rows"]}, indent=1))
    label = r.get("variant") or f"{r['scene']}-{r['n_agents']}"
    o = r["ours"]
    line = f"{r['suite']:8s} {label:60s} B={r['batch']:6d} ours {_fmt(o['env_steps_per_s'])} env/s"
    if "bytes_per_env" in o:
        line += f" (compile {o['compile_s']:.1f}s, {o['bytes_per_env'] or 0:,.0f} B/env)"
    if "jaxmarl_spread" in r:
        t = r["jaxmarl_spread"]
        line += f" | jaxmarl {_fmt(t.get('env_steps_per_s'))} (compile {t.get('compile_s', 0):.1f}s)"
        line += f" | ratio {r['ratio']:.2f}" if r["ratio"] else ""
    print(line, flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suites", nargs="+", default=["main", "scaling", "profile"])
    p.add_argument("--batches", nargs="+", type=int, default=[1024, 4096, 16384])
    p.add_argument("--steps", type=int, default=STEPS)
    p.add_argument("--profile-batch", type=int, default=4096, help="batch of the profile and scaling suites")
    p.add_argument("--sizes", nargs="+", type=int, default=[10, 30, 100, 300], help="scaling suite's n")
    p.add_argument("--profile-n", type=int, help="profile suite: this many agents (default: the scene's)")
    p.add_argument("--profile-scene", default="coverage", choices=swarm_mjx.SCENES, help="profile suite's scene")
    p.add_argument("--all-batches-for", nargs="+", default=list(swarm_mjx.SCENES), help="main suite")
    only = "levers and profile suites: only the variants whose name contains one of these"
    p.add_argument("--only", nargs="+", help=only)
    p.add_argument(
        "--env-set",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="env settings for every row, e.g. pipeline=velocity substep_unroll=10 (values as Python literals)",
    )
    p.add_argument("--out", type=Path, default=Path("bench/results/env_throughput.json"))
    args = p.parse_args()
    for item in args.env_set:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--env-set expects KEY=VALUE, got {item!r}")
        try:
            ENV_SETTINGS[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            ENV_SETTINGS[key] = value  # a bare word: a string setting such as pipeline=velocity
    dev = jax.devices()[0]
    meta = {
        "date": date.today().isoformat(),
        "device": dev.device_kind,
        "platform": dev.platform,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "steps": args.steps,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "env_settings": ENV_SETTINGS,
    }
    print(meta, flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    _RUN.update(meta=meta, out=args.out)
    for s in args.suites:
        if s == "main":
            suite_main(args.batches, args.steps, args.all_batches_for)
        elif s == "scaling":
            suite_scaling(args.steps, batch=args.profile_batch, sizes=args.sizes)
        elif s == "profile":
            suite_profile(args.steps, args.profile_batch, args.profile_n, args.profile_scene, args.only)
        elif s == "levers":
            suite_levers(args.steps, batch=args.profile_batch, only=args.only)
        else:
            raise ValueError(f"unknown suite {s!r}; valid: main, scaling, profile, levers")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
