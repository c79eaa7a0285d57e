"""The training run behind ``train/ppo_mjx.py``: presets, the run folder, the loop, evaluation, video.

``run(args)`` resolves the preset against the machine (GPU: the full scene at the GPU's width; CPU: a
small run that finishes in minutes), trains ``num_seeds`` seeds together with ``vmap``, checkpoints after
every jitted chunk of updates, stops cleanly on SIGINT/SIGTERM (saving first), then evaluates the greedy
policy and writes the learning curve, the attention heatmap and an MP4 with the communication graph.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import time
from datetime import datetime
from pathlib import Path
from typing import Literal

import jax
import numpy as np

import swarm_mjx
from swarm_mjx import evaluate, ppo, runs, sharding
from swarm_mjx.nn import make_network


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train a swarm policy with PPO on MuJoCo MJX. Unset values come from --preset and the machine."""

    scene: Literal["coverage", "formation", "soccer"] = "soccer"
    """Which scene to train on."""
    attention: Literal["sparse", "dense", "sparsemax"] = "sparse"
    """Attention normaliser: the paper's adaptive sparse one, softmax (dense-Att) or plain sparsemax."""
    preset: Literal["default", "paper", "smoke"] = "default"
    """default: the GPU's width (a small run on a CPU); paper: 4096 steps per update, 4 epochs; smoke: seconds."""
    n_agents: int | None = None
    """Agents in the scene (soccer: both teams); default: the scene's own (30, 20, 20)."""
    num_envs: int | None = None
    """Environments stepped in parallel."""
    num_steps: int | None = None
    """Rollout steps per environment per update."""
    total_steps: int | None = None
    """Environment steps to train for (on --resume: the new total)."""
    update_epochs: int | None = None
    num_minibatches: int | None = None
    learning_rate: float | None = None
    ent_coef: float | None = None
    hidden: int | None = None
    """Width of the network's MLPs (the paper: 128)."""
    episode_length: int | None = None
    """Control steps per episode; default: the scene's own."""
    seed: int = 0
    num_seeds: int = 1
    """Seeds trained together in one vmapped program."""
    out: Path | None = None
    """Run folder; default runs/<scene>-<attention>-<time>."""
    resume: Path | None = None
    """Continue the run in this folder from its latest checkpoint (its config is reused)."""
    eval_episodes: int | None = None
    """Greedy evaluation episodes at the end."""
    video: bool = True
    """Write rollout.mp4 of a greedy episode at the end."""
    updates_per_call: int | None = None
    """Updates per jitted call (logging and checkpoints happen between calls)."""
    devices: int | None = None
    """Devices to shard the environments over (data parallel); default: all local devices."""


PRESETS = {
    # num_envs, num_steps, total_steps, epochs, minibatches, hidden, eval episodes
    "gpu": dict(
        num_envs=2048,
        num_steps=32,
        total_steps=20_000_000,
        update_epochs=4,
        num_minibatches=32,
        hidden=128,
        eval_episodes=256,
    ),
    "cpu": dict(
        num_envs=8,
        num_steps=32,
        total_steps=8 * 32 * 8,
        update_epochs=4,
        num_minibatches=4,
        hidden=64,
        eval_episodes=16,
        learning_rate=1e-3,  # a few updates only: the faster rate of the learning-floor test
    ),
    "paper": dict(
        num_envs=32,
        num_steps=128,
        total_steps=2_000_000,
        update_epochs=4,
        num_minibatches=4,
        hidden=128,
        eval_episodes=64,
    ),
    "smoke": dict(
        num_envs=4,
        num_steps=8,
        total_steps=64,
        update_epochs=1,
        num_minibatches=2,
        hidden=32,
        eval_episodes=4,
        n_agents=4,
        episode_length=10,
    ),
}
PPO_FIELDS = ("num_envs", "num_steps", "total_steps", "update_epochs", "num_minibatches", "learning_rate", "ent_coef")


def on_gpu() -> bool:
    return jax.default_backend() == "gpu"


def resolve(args: TrainArgs) -> dict:
    """Every setting of the run, explicit flags over the preset over the defaults; JSON-able."""
    name = args.preset if args.preset != "default" else ("gpu" if on_gpu() else "cpu")
    preset = PRESETS[name]
    pick = lambda k, default=None: getattr(args, k) if getattr(args, k, None) is not None else preset.get(k, default)  # noqa: E731
    ppo_kw = {k: pick(k) for k in PPO_FIELDS if pick(k) is not None}
    env_kw = {k: pick(k) for k in ("n_agents", "episode_length") if pick(k) is not None}
    swarm_mjx.config_for(args.scene, **env_kw)  # fail early on a bad size
    cfg = ppo.PPOConfig(**ppo_kw)
    cfg.validate()
    per_call = args.updates_per_call or max(1, min(10, cfg.num_updates // 20))
    while cfg.num_updates % per_call:
        per_call -= 1
    return {
        "scene": args.scene,
        "attention": args.attention,
        "preset": name,
        "env": env_kw,
        "ppo": dataclasses.asdict(cfg),
        "network": {"hidden": pick("hidden"), "multi_relational": args.scene == "soccer"},
        "seed": args.seed,
        "num_seeds": args.num_seeds,
        "eval_episodes": pick("eval_episodes"),
        "video": args.video,
        "updates_per_call": per_call,
        "devices": args.devices,
        "small_run": name == "cpu",
    }


def build(settings: dict):
    env = swarm_mjx.make(settings["scene"], **settings["env"])
    net = make_network(settings["attention"], num_actions=env.num_actions, **settings["network"])
    cfg = ppo.PPOConfig(**settings["ppo"])
    return env, net, cfg, ppo.make_train(cfg, env, net, settings["updates_per_call"])


class _StopFlag:
    """SIGINT/SIGTERM set a flag; the loop saves and exits between jitted calls."""

    def __init__(self):
        self.stop = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.stop = True
        print(f"\nreceived signal {signum}: saving a checkpoint and stopping after this chunk", flush=True)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _rows(metrics, first_update: int, cfg: ppo.PPOConfig, wall: float) -> list[dict]:
    """Per-update rows from chunk metrics {name: [S, K]}: each value a list over seeds."""
    m = jax.device_get(metrics)
    k = next(iter(m.values())).shape[1]
    rows = []
    for i in range(k):
        u = first_update + i + 1
        row = {"update": u, "env_steps": u * cfg.steps_per_update, "wall_time": wall}
        row.update({name: np.asarray(v[:, i], np.float64).tolist() for name, v in m.items()})
        rows.append(row)
    return rows


def run(args: TrainArgs) -> Path:
    """Train, evaluate and film; returns the run folder."""
    if args.resume is not None:
        run_dir = args.resume
        settings = runs.read_json(run_dir / "config.json")
        if args.total_steps is not None:
            settings["ppo"]["total_steps"] = args.total_steps
    else:
        settings = resolve(args)
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        run_dir = args.out or Path("runs") / f"{args.scene}-{args.attention}-{stamp}"
        if (run_dir / "checkpoints").exists() and any((run_dir / "checkpoints").iterdir()):
            raise FileExistsError(f"{run_dir} already holds a run; pass --resume {run_dir} to continue it")
    run_dir.mkdir(parents=True, exist_ok=True)
    runs.write_json(run_dir / "config.json", settings)
    env, net, cfg, trainer = build(settings)
    if settings["small_run"]:
        print(
            f"no GPU found: this is a small CPU run ({cfg.total_steps:,} env steps); on a GPU the default "
            "preset trains the full scene at the GPU's width",
            flush=True,
        )

    init = jax.jit(jax.vmap(trainer.init))
    update = jax.jit(jax.vmap(trainer.update))
    keys = jax.random.split(jax.random.PRNGKey(settings["seed"]), settings["num_seeds"])
    runner = init(keys)
    ckpt = runs.Checkpoints(run_dir)
    wall0 = 0.0
    if ckpt.latest() is not None:
        runner = ckpt.restore(runner)
        done = int(np.asarray(runner.update)[0])
        kept = (
            [r for r in runs.read_metrics(run_dir) if r["update"] <= done]
            if (run_dir / "metrics.jsonl").exists()
            else []
        )
        (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in kept))
        wall0 = kept[-1]["wall_time"] if kept else 0.0
        print(f"resumed {run_dir} at update {done}", flush=True)
    mesh = sharding.data_mesh(settings.get("devices"))
    if mesh.devices.size > 1:
        runner = sharding.shard_runner(runner, mesh, cfg.num_envs, batch_axis=1)  # axis 0: seeds
        print(f"environments sharded over {mesh.devices.size} devices", flush=True)
    runner, done, stopped = train_loop(
        run_dir, settings, cfg, update, runner, ckpt, int(np.asarray(runner.update)[0]), wall0
    )
    if stopped:
        print(f"stopped at update {done}/{cfg.num_updates}; resume with --resume {run_dir}", flush=True)
        return run_dir
    finish(run_dir, settings, env, net, runner)
    return run_dir


def train_loop(run_dir, settings, cfg, update, runner, ckpt, done=0, wall0=0.0, checkpointable=lambda r: r):
    """The chunked loop shared by the learners: ``update`` (a jitted call of ``updates_per_call`` updates,
    vmapped over seeds) until ``cfg.num_updates``, a metrics row per update, a checkpoint and a progress
    line per call, a clean stop on SIGINT/SIGTERM; then the learning curve. Returns (runner, done, stopped).
    """
    log = runs.MetricsLog(run_dir)
    per_call, total = settings["updates_per_call"], cfg.num_updates
    t0, t_chunk0, steps0 = time.perf_counter(), None, done
    with _StopFlag() as flag:
        while done < total and not flag.stop:
            runner, metrics = update(runner)
            jax.block_until_ready(runner.update)
            if t_chunk0 is None:  # the first call includes compilation: time from its end
                t_chunk0, steps0 = time.perf_counter(), done + per_call
            rows = _rows(metrics, done, cfg, wall0 + time.perf_counter() - t0)
            for row in rows:
                log.write(row)
            done += per_call
            ckpt.save(done, checkpointable(runner))
            _progress(done, total, cfg, rows[-1], t_chunk0, steps0, settings["num_seeds"])
    ckpt.close()
    log.close()
    rows = runs.read_metrics(run_dir)
    if rows:
        runs.plot_learning_curve(rows, run_dir / "learning_curve.png", f"{settings['scene']} {settings['attention']}")
    return runner, done, flag.stop


def _progress(done, total, cfg, row, t_start, steps0, seeds) -> None:
    rate = (done - steps0) * cfg.steps_per_update * seeds / max(time.perf_counter() - t_start, 1e-9)
    eta = (total - done) * cfg.steps_per_update * seeds / rate if rate > 0 else math.nan
    bar = "#" * int(30 * done / total)
    score = np.nanmean([np.nan if v is None else v for v in row["reward_per_step"]])
    eta_s = f"{eta:6.0f}s" if math.isfinite(eta) else "   ...s"
    print(
        f"[{bar:30s}] {done}/{total} updates  {rate:,.0f} env steps/s  ETA {eta_s}  reward/step {score:.3f}", flush=True
    )


def finish(run_dir: Path, settings: dict, env, net, runner) -> None:
    """Greedy evaluation, attention heatmap and the MP4, from seed 0's parameters."""
    params = jax.tree.map(lambda x: x[0], runner.params)
    key = jax.random.PRNGKey(settings["seed"] + 1)
    ev = evaluate.evaluate(env, net, params, key, settings["eval_episodes"])
    attention, final_pos = ev.pop("attention"), ev.pop("final_pos")
    runs.write_json(run_dir / "eval.json", ev)
    np.save(run_dir / "attention.npy", attention)
    order, bounds = agent_order(env, final_pos)
    sparsity = float((attention[np.ix_(order, order)] == 0).mean())
    runs.plot_attention(
        attention,
        order,
        bounds,
        run_dir / "attention.png",
        f"{settings['scene']} {settings['attention']}: mean last-hop attention (zeros {sparsity:.0%})",
    )
    print("eval:", {k: round(v, 4) if isinstance(v, float) else v for k, v in ev.items()}, flush=True)
    if settings["video"]:
        try:
            path = film(env, net, params, run_dir / "rollout.mp4", key)
            print(f"wrote {path}", flush=True)
        except RuntimeError as err:  # no GL backend: the run itself is safe; say how to fix it
            print(f"video skipped: {err}", flush=True)
    print(f"run folder: {run_dir}", flush=True)


def agent_order(env, final_pos) -> tuple[np.ndarray, list[int]]:
    """Agents grouped by team for the heatmap: soccer red then blue; formation inner then outer team."""
    n = env.n_agents
    if env.name == "soccer":
        return np.arange(n), [n // 2]
    if env.name == "formation":
        return np.argsort(np.linalg.norm(np.asarray(final_pos), axis=-1), kind="stable"), [n // 2]
    return np.arange(n), []


def film(env, net, params, path: Path, key, steps: int | None = None) -> Path:
    """A greedy episode of one env to MP4 with the learned communication graph drawn in."""
    from swarm_mjx import render

    roll = render.rollout(env, evaluate.greedy_policy(net, params), key, steps or env.config.episode_length, 1)
    qpos, mocap = render.select_env((roll.qpos, roll.mocap_pos), 0)
    attention = render.select_env(roll.attention, 0)
    return render.render_rollout(env, qpos, mocap, path, attention=attention, captions=render.captions_for(env, roll))


def load_run(run_dir: Path):
    """(env, network, params of seed 0, settings) of a run folder's latest checkpoint."""
    settings = runs.read_json(Path(run_dir) / "config.json")
    if settings.get("algo") == "maac":
        from swarm_mjx import maac  # MAAC's runs carry their own network and checkpoint layout

        return maac.load_run(run_dir)
    env, net, _, trainer = build(settings)
    template = jax.eval_shape(jax.vmap(trainer.init), jax.random.split(jax.random.PRNGKey(0), settings["num_seeds"]))
    template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template)
    runner = runs.Checkpoints(Path(run_dir)).restore(template)
    return env, net, jax.tree.map(lambda x: x[0], runner.params), settings
