"""The run driver behind ``train/ppo_mjx.py`` and ``train/maac_mjx.py``, for every learner.

``run(cfg)`` validates the whole config tree and builds the env before it writes anything, trains
``num_seeds`` seeds together with ``vmap`` in jitted chunks of updates, checkpoints after every chunk (the
exact orbax checkpoint and the small ``portable.npz`` without env state), evaluates the greedy policy every
``run.eval_interval`` training episodes (``eval.jsonl``), stops cleanly on SIGINT/SIGTERM or at a deadline
(saving first), then evaluates the greedy policy and writes the learning curve, the attention heatmap and an
MP4 with the communication graph. A learner plugs in through
``swarm_mjx.learners.Learner``; the driver knows nothing of any one learner.

``main(algo)`` is the command line: ``--preset NAME`` picks a whole config, tyro's flags override its
fields, and ``--resume RUN`` continues a run folder from its newest readable checkpoint (bitwise exact), or,
where it holds only a portable one, from that one with fresh episodes; ``--init-from RUN`` starts a new run
from another's parameters (``warm_start``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
import tyro

from swarm_mjx import acting, config, evaluate, pretrained, render, restore, runs, sharding
from swarm_mjx.config import Config
from swarm_mjx.learners import Learner

RESUMABLE = (
    "learner.total_steps",
    "run.video",
    "run.video_policy",
    "run.eval_episodes",
    "run.updates_per_call",
    "run.exact_checkpoint",
    "run.devices",
    "run.eval_interval",
    "run.eval_interval_episodes",
    "run.init_from",
    "network.normaliser_kernel",
    "network.entity_kernel",
)
"""The fields a resumed run may change: how long it trains, how it logs and what it writes at the end (and
where its first parameters came from, which a resumed run no longer reads, and how the adaptive normaliser's
MLPs and the entity path run: the same network either way)."""


class Outcome(NamedTuple):
    run_dir: Path
    signal: int | None
    """The signal that stopped the run early (after saving), or None."""
    finished: bool = True
    """Whether it trained to the end; False: a signal or the deadline stopped it, its checkpoints saved."""


def updates_per_call(cfg: Config, learner: Learner) -> int:
    """Updates per jitted call: ``run.updates_per_call``, else about a twentieth of the run (at most the
    learner's cap), lowered until it divides the run so that every call has the same length."""
    if cfg.run.updates_per_call is not None:
        return cfg.run.updates_per_call
    total = learner.num_updates
    per_call = max(1, min(learner.max_updates_per_call or total, total // 20))
    while total % per_call:
        per_call -= 1
    return per_call


class _StopFlag:
    """SIGINT/SIGTERM set a flag (and remember the signal); the loop saves and exits between jitted calls."""

    def __init__(self):
        self.signum: int | None = None
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.signum = signum
        print(f"\nreceived signal {signum}: saving a checkpoint and stopping after this chunk", flush=True)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
"""``jax.monitoring`` duration events whose seconds ``compile_seconds`` sums: tracing, lowering and the
backend's compile (a persistent-cache hit records none of the last)."""
_compiled: dict[str, Any] = {"seconds": defaultdict(float), "listening": False}


def _on_duration(event: str, duration: float, **_) -> None:
    if event in COMPILE_EVENTS:  # called in the thread that compiles
        _compiled["seconds"][threading.get_ident()] += duration


def compile_seconds() -> float:
    """Seconds the calling thread has spent tracing, lowering and compiling jitted programs since the first call
    (which starts the count: ``jax.monitoring`` has no way to remove a listener, so it is registered once). Per
    thread: a run's count leaves out what a campaign compiles ahead for the next run meanwhile (``prepare``)."""
    if not _compiled["listening"]:
        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _compiled["listening"] = True
    return _compiled["seconds"][threading.get_ident()]


class Programs(NamedTuple):
    """A run's env, learner and jitted programs, compiled ahead by ``prepare``: ``run(cfg, programs=...)`` calls
    these same jitted functions, whose caches then hold the compiled code for the shapes a fresh run passes (a
    run that passes others, e.g. resumed from a checkpoint with other dtypes, compiles them as usual)."""

    key: Config
    """The config the programs are for (``program_key``)."""
    env: Any
    learner: Learner
    init: Callable
    """``init_seeds(learner.init)``."""
    updates: dict[int, Callable]
    """Chunk length -> the jitted update over seeds (``update_program``), for the run's chunk length."""
    periodic: Callable | None
    """The periodic evaluation's scores (``evaluate.make_periodic``), None where it is off."""
    compile_s: float
    """Seconds of wall clock ``prepare`` spent tracing, lowering and compiling them (its programs compile side by
    side, so this is less than the sum of their compile times)."""


def program_key(cfg: Config) -> Config:
    """The part of a config the programs depend on: all of it but where the run is written and what its first
    parameters are (data, not code)."""
    return dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, out=None, init_from=None))


def update_program(learner: Learner, k: int):
    """The jitted call of ``k`` updates over the seed axis."""
    return jax.jit(jax.vmap(learner.make_update(k)))


def prepare(cfg: Config, side_by_side: bool = True) -> Programs:
    """Build a run's env and learner and compile its programs for the shapes of a fresh run on one device: the
    init, the update chunk, the periodic and the final evaluation (the film, off in a campaign, is left out).
    ``side_by_side``: each program is traced, lowered and compiled in a thread of its own, so the backend's
    compiles (C++, outside the GIL) overlap: on an H200 the update and the two evaluations took 67, 60 and
    about 25 s one after the other (formation-10 sparse, 2026-12-24). The programs are the same either way.
    Safe to call in a background thread while another run trains (what ``campaign.train`` does): compiling is
    host work, and on a GPU the run in the foreground keeps the device busy meanwhile."""
    started = time.perf_counter()
    cfg.validate()
    env, learner = restore.build(cfg)
    init = init_seeds(learner.init)
    seeds = cfg.run.num_seeds
    keys = jax.eval_shape(lambda: jax.random.split(jax.random.PRNGKey(0), seeds))
    state = jax.eval_shape(init, keys)
    k = updates_per_call(cfg, learner)
    update = update_program(learner, k)
    periodic = None
    if cfg.run.eval_interval:
        periodic = evaluate.make_periodic(env, learner.network, cfg.run.eval_interval_episodes)
    one = jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape[1:], s.dtype, weak_type=s.weak_type), state.params)
    jobs = [  # the longest first
        lambda: update.lower(state).compile(),
        *([lambda: periodic.lower(state.params, keys).compile()] if periodic is not None else []),
        lambda: evaluate.compile_evaluate(env, learner.network, one, cfg.run.eval_episodes),
        lambda: init.lower(keys).compile(),
    ]
    if side_by_side:
        with ThreadPoolExecutor(len(jobs), thread_name_prefix="compile") as pool:
            for done in [pool.submit(job) for job in jobs]:
                done.result()  # raises what the job raised
    else:
        for job in jobs:
            job()
    return Programs(program_key(cfg), env, learner, init, {k: update}, periodic, time.perf_counter() - started)


def _rows(
    metrics,
    first_update: int,
    steps_per_update: int,
    wall: float,
    call_s: float,
    compile_s: float = 0.0,
    ahead_s: float = 0.0,
) -> list[dict]:
    """Per-update rows from chunk metrics {name: [S, K]}: each value a list over seeds. ``update_time``: the
    chunk's jitted call (``call_s`` seconds, compilation included in a run's first) per update, so that
    ``wall_time``'s steps less it are what the loop spends outside training (checkpoints, evaluation, logs);
    ``compile_time``: the seconds this run has spent compiling so far in this process (``compile_s``: its
    training, evaluation and set-up programs; a resumed run counts from its resumption);
    ``compile_ahead_time``: the seconds ``prepare`` compiled its programs before the run started (``ahead_s``;
    in a campaign in the background while another run trained, or for a call's first run in the foreground,
    side by side; 0 where they were not)."""
    m = jax.device_get(metrics)
    k = next(iter(m.values())).shape[1]
    rows = []
    for i in range(k):
        u = first_update + i + 1
        row = {
            "update": u,
            "env_steps": u * steps_per_update,
            "wall_time": wall,
            "update_time": call_s / k,
            "compile_time": compile_s,
            "compile_ahead_time": ahead_s,
        }
        row.update({name: np.asarray(v[:, i], np.float64).tolist() for name, v in m.items()})
        rows.append(row)
    return rows


def _has_checkpoint(run_dir: Path) -> bool:
    return runs.Checkpoints.has_any(run_dir) or (run_dir / runs.PORTABLE).is_file()


def _run_dir(cfg: Config, resume: Path | None) -> Path:
    """The run folder; refuses a new run in a folder that holds one, naming what to do instead."""
    if resume is not None:
        if not _has_checkpoint(resume):
            raise FileNotFoundError(f"{resume} holds no checkpoint to resume from; start a new run instead")
        return resume
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = cfg.run.out or Path("runs") / f"{cfg.env.scene}-{cfg.network.label}-{stamp}"
    if _has_checkpoint(run_dir):
        raise FileExistsError(f"{run_dir} already holds a run; pass --resume {run_dir} to continue it")
    stale = [name for name in ("config.json", "metrics.jsonl") if (run_dir / name).exists()]
    if stale:
        raise FileExistsError(
            f"{run_dir} holds {' and '.join(stale)} of a run that saved no checkpoint: there is nothing to resume; "
            "remove them or choose another --out"
        )
    return run_dir


def init_seeds(init):
    """``jit`` of ``init`` over a leading axis of keys, one seed after another (``lax.map``), not ``vmap``:
    XLA's CPU runtime deadlocks in a vmapped init of 3 seeds (jax 0.10.2, a 2-core CPU: no progress, every
    thread waiting, two of them in a batched LAPACK QR, i.e. the orthogonal initialisers, inside
    ``ParallelBatchMap``). Training stays vmapped over seeds; only the init runs once per seed."""
    return jax.jit(lambda keys: jax.lax.map(init, keys))


def run(
    cfg: Config, resume: Path | None = None, deadline: float | None = None, programs: Programs | None = None
) -> Outcome:
    """Train, evaluate and film (``resume``: continue that run folder, whose config ``cfg`` must be;
    ``deadline``, a ``time.monotonic()`` value: after its first chunk, stop cleanly, saved, before a chunk
    would end past it; ``programs``: the env, learner and programs ``prepare(cfg)`` compiled ahead)."""
    compile0 = compile_seconds()
    cfg.validate()
    if programs is not None and programs.key != program_key(cfg):
        changed = ", ".join(config.differences(programs.key, program_key(cfg)))
        raise ValueError(f"the programs passed were prepared for another config (it differs in {changed})")
    # The env and the learner check what the tree alone cannot.
    env, learner = (programs.env, programs.learner) if programs is not None else restore.build(cfg)
    run_dir = _run_dir(cfg, resume)
    init = programs.init if programs is not None else init_seeds(learner.init)
    state = init(jax.random.split(jax.random.PRNGKey(cfg.run.seed), cfg.run.num_seeds))
    done, said = 0, ""
    if resume is not None:
        state, done, said = _restore(run_dir, cfg, learner, init, state)
    elif cfg.run.init_from is not None:
        state, said = warm_start(cfg, learner, state)
    # Nothing is written before this line: a config or a folder that cannot run has raised above.
    run_dir.mkdir(parents=True, exist_ok=True)
    config.write(run_dir / "config.json", dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, out=run_dir)))
    kept = _keep_rows(run_dir / "metrics.jsonl", done)
    progress = _Progress(kept, _keep_rows(run_dir / "eval.jsonl", done), cfg.run.num_seeds)
    if said:
        print(said, flush=True)
    if cfg.preset == "cpu":
        print(
            f"no GPU found: this is a small CPU run ({cfg.learner.total_steps:,} env steps); on a GPU the default "
            "preset trains the full scene at the GPU's width",
            flush=True,
        )
    state = _shard(cfg, learner, state)
    ckpt = runs.Checkpoints(run_dir) if cfg.run.exact_checkpoint else None
    state, done, signum = train_loop(
        run_dir, cfg, env, learner, state, ckpt, done, progress, deadline, compile0, programs
    )
    if done < learner.num_updates:
        why = "" if signum is not None else "out of time: "
        print(
            f"{why}stopped at update {done}/{learner.num_updates} (checkpoint saved); resume with --resume {run_dir}",
            flush=True,
        )
        return Outcome(run_dir, signum, finished=False)
    finish(run_dir, cfg, env, learner.network, state)
    return Outcome(run_dir, None)


def _restore(run_dir: Path, cfg: Config, learner: Learner, init, state):
    """(state, updates done, the line that says so) from the exact checkpoint where the folder holds one the
    learner can resume exactly from and ``run.exact_checkpoint`` is on, else from ``portable.npz`` with fresh
    (staggered) episodes. The exact one is passed over where the portable one is newer: the run went on with
    ``run.exact_checkpoint`` off, and its exact checkpoints are of an earlier update; so is an older exact one
    restored where the newest was unreadable."""
    unsaved = [name for name, v in learner.checkpointable(state)._asdict().items() if v is None]
    portable = run_dir / runs.PORTABLE
    portable_at = int(runs.portable_meta(portable).get("update", 0)) if portable.is_file() else None
    exact = None
    if cfg.run.exact_checkpoint and runs.Checkpoints.has_any(run_dir) and not unsaved:
        with runs.Checkpoints(run_dir) as ckpt:
            newest = ckpt.latest()
            if portable_at is None or (newest is not None and newest >= portable_at):
                try:
                    exact = ckpt.restore_newest(learner.checkpointable(state))
                except ValueError as err:  # none fits (written by an older version, say): name the way on
                    if portable_at is None:
                        raise
                    raise ValueError(
                        f"{err}. {run_dir} also holds {runs.PORTABLE} (update {portable_at}): resume from it "
                        "with --no-exact-checkpoint (fresh episodes; not bitwise exact)"
                    ) from err
        # The newest exact one may have been unreadable and an older one restored: the portable one is newer then.
        if exact is not None and portable_at is not None and exact[1] < portable_at:
            print(
                f"the newest readable exact checkpoint, {exact[1]}, is older than {runs.PORTABLE} (update "
                f"{portable_at}): resuming from {runs.PORTABLE}",
                flush=True,
            )
            exact = None
    if exact is not None:
        state, done = exact
        how = f"resumed {run_dir} at update {done}"
    elif portable_at is not None:
        saved, meta = runs.load_portable(portable, learner.portable(state))
        done = int(meta["update"])
        # Keys of this update, not of the start: the fresh episodes are not the run's first ones again.
        fresh = init(jax.random.split(jax.random.fold_in(jax.random.PRNGKey(cfg.run.seed), done), cfg.run.num_seeds))
        restarted = [k for k, v in learner.portable(fresh)._asdict().items() if v is None]
        state = fresh._replace(**{k: v for k, v in saved._asdict().items() if v is not None})
        how = (
            f"resumed {run_dir} at update {done} from its portable checkpoint (parameters, optimiser state, key, "
            f"counters); fresh: {', '.join(restarted)} (new episodes, staggered)"
        )
    elif unsaved:
        raise ValueError(
            f"{cfg.algo} checkpoints leave out the {', '.join(unsaved)} and {run_dir} holds no {runs.PORTABLE}: "
            "a resumed run would not continue the same run; start a new one"
        )
    else:  # _run_dir has seen a checkpoint: exact ones, not read
        raise ValueError(
            f"{run_dir} holds no {runs.PORTABLE}, and its exact checkpoints are not read with "
            "--no-exact-checkpoint: resume without --no-exact-checkpoint"
        )
    if done > learner.num_updates:
        raise ValueError(
            f"{run_dir} is at update {done}, past the {learner.num_updates} updates of --total-steps "
            f"{cfg.learner.total_steps}; pass a larger --total-steps"
        )
    return state, done, how


def warm_start(cfg: Config, learner: Learner, state):
    """(the fresh state acting with the parameters of ``run.init_from``, the line that says so); ValueError
    where they were trained by another learner or network config (as far as the source records it) or do not
    fit this network's shapes."""
    source = Path(cfg.run.init_from)
    if str(source).startswith(pretrained.PREFIX):
        path = pretrained.path(str(source).removeprefix(pretrained.PREFIX))
    else:
        path = (runs.params_file(source) or source / runs.PORTABLE) if source.is_dir() else source
    if not path.is_file():
        raise FileNotFoundError(
            f"--init-from {source}: expected a run folder holding {runs.PORTABLE} or {runs.PARAMS}, or a portable "
            "checkpoint (.npz)"
        )
    meta = runs.portable_meta(path)  # the config check first: a differing flag is named, not a missing array
    recorded = path.parent / "config.json"
    saved = meta.get("config") or (runs.read_json(recorded) if recorded.is_file() else None)
    if saved is not None:
        src = config.from_dict(saved)
        if src.algo != cfg.algo:
            raise ValueError(f"--init-from {source} holds {src.algo} parameters; this is a {cfg.algo} run")
        # The network's flags, and the action set its policy head is shaped by.
        changed = [p for p in config.differences(src, cfg) if p.startswith("network.") or p == "env.push_levels"]
        if changed:
            named = ", ".join(f"{config.flag(p)} {_value(src, p)!r} (this run: {_value(cfg, p)!r})" for p in changed)
            raise ValueError(f"--init-from {source} was trained with {named}; pass the same network flags")
    params, _ = runs.load_params(path, state.params)
    state = jax.vmap(learner.warm_start)(state, params)
    where = f"{src.env.scene}, {src.env.n_agents or 'default'} agents, " if saved is not None else ""
    return state, (
        f"initialised from the parameters of {path} ({where}{meta.get('env_steps', 0):,} env steps); "
        "fresh optimiser state, counters and episodes"
    )


def _keep_rows(path: Path, done: int) -> list[dict]:
    """Drop the rows of a jsonl log past the restored update (they will be trained again); the rows kept."""
    kept = [r for r in runs.read_rows(path) if r["update"] <= done] if path.exists() else []
    path.write_text("".join(json.dumps(r) + "\n" for r in kept))
    return kept


class _Progress:
    """What a resume carries on from the logs kept: wall time, training episodes ended per seed, the evaluations."""

    def __init__(self, rows: list[dict], eval_rows: list[dict], seeds: int):
        last = rows[-1] if rows else {}
        self.wall0 = last.get("wall_time", 0.0)
        self.episodes = np.asarray(last.get("episodes_total", np.zeros(seeds)), np.float64)
        self.eval_rows = eval_rows


class _PeriodicEval:
    """Greedy evaluation of every seed each ``run.eval_interval`` training episodes (mean over seeds), one
    ``eval.jsonl`` row with both counters and its seconds (``eval_time``); the same evaluation episodes each
    time, so curves compare like with like."""

    def __init__(self, run_dir: Path, cfg: Config, env, network, progress: _Progress, scores=None):
        self.path, self.every = run_dir / "eval.jsonl", cfg.run.eval_interval
        self.keys = jax.random.split(jax.random.PRNGKey(cfg.run.seed + 2), cfg.run.num_seeds)
        if scores is None and self.every:
            scores = evaluate.make_periodic(env, network, cfg.run.eval_interval_episodes)
        self.scores = scores if self.every else None
        last = progress.eval_rows[-1]["episodes"] if progress.eval_rows and self.every else None
        self.next = 0.0 if last is None else self._after(float(np.mean(last)))

    def _after(self, episodes: float) -> float:
        return (math.floor(episodes / self.every) + 1) * self.every

    def __call__(self, state, done: int, steps_per_update: int, episodes: np.ndarray) -> None:
        if not self.every or float(np.mean(episodes)) < self.next:
            return
        started = time.perf_counter()
        scores = jax.device_get(self.scores(state.params, self.keys))
        row = {"update": done, "env_steps": done * steps_per_update, "episodes": episodes, **scores}
        row["eval_time"] = time.perf_counter() - started
        runs.append_row(self.path, row)
        self.next = self._after(float(np.mean(episodes)))


def _shard(cfg: Config, learner: Learner, state):
    mesh = sharding.data_mesh(cfg.run.devices)
    if mesh.devices.size == 1:
        return state
    if learner.shard is None:
        if cfg.run.devices is not None:
            raise ValueError(f"devices: the {cfg.algo} learner runs on one device, got --devices {cfg.run.devices}")
        print(f"{cfg.algo} runs on one device of the {mesh.devices.size}", flush=True)
        return state
    print(f"environments sharded over {mesh.devices.size} devices", flush=True)
    return learner.shard(state, mesh)


def train_loop(
    run_dir: Path,
    cfg: Config,
    env,
    learner: Learner,
    state,
    ckpt,
    done: int = 0,
    progress: _Progress | None = None,
    deadline: float | None = None,
    compile0: float | None = None,
    programs: Programs | None = None,
):
    """Jitted calls of ``updates_per_call`` updates (the last one shortened to end at the total), a metrics
    row per update, both checkpoints, the periodic evaluation and a progress line per call, a clean stop on
    SIGINT/SIGTERM or before a call (timed as the last one) would end past ``deadline``; then the learning
    curve. Closes ``ckpt`` (None: no exact checkpoints). Returns (state, updates done, the stopping signal or
    None). ``compile0``: the ``compile_seconds()`` the rows' ``compile_time`` counts from (default: now);
    ``programs``: the update and periodic evaluation compiled ahead (``prepare``; their seconds are the rows'
    ``compile_ahead_time``)."""
    compile0 = compile_seconds() if compile0 is None else compile0
    per_call, total, spu = updates_per_call(cfg, learner), learner.num_updates, learner.steps_per_update
    progress = progress or _Progress([], [], cfg.run.num_seeds)
    calls = dict(programs.updates) if programs is not None else {}  # chunk length -> jitted update over seeds
    ahead = programs.compile_s if programs is not None else 0.0
    log = runs.MetricsLog(run_dir)
    scores = programs.periodic if programs is not None else None
    periodic = _PeriodicEval(run_dir, cfg, env, learner.network, progress, scores)
    periodic(state, done, spu, progress.episodes)
    t0, t_chunk0, steps0, last = time.perf_counter(), None, done, 0.0
    with _StopFlag() as flag:
        while done < total and flag.signum is None:
            if deadline is not None and last and time.monotonic() + last > deadline:
                break  # a run started trains one chunk at least: a call that starts it always moves it on
            started = time.monotonic()
            k = min(per_call, total - done)
            if k not in calls:
                calls[k] = update_program(learner, k)
            state, metrics = calls[k](state)
            jax.block_until_ready(state.update)
            call_s = time.monotonic() - started
            if t_chunk0 is None:  # the first call includes compilation: time from its end
                t_chunk0, steps0 = time.perf_counter(), done + k
            wall = progress.wall0 + time.perf_counter() - t0
            rows = _rows(metrics, done, spu, wall, call_s, compile_seconds() - compile0, ahead)
            for row in rows:
                progress.episodes = progress.episodes + np.asarray(row["episodes"])
                row["episodes_total"] = progress.episodes
                log.write(row)
            done += k
            if ckpt is not None:
                ckpt.save(done, learner.checkpointable(state))
            meta = {"update": done, "env_steps": done * spu, "episodes": progress.episodes}
            runs.save_portable(run_dir / runs.PORTABLE, learner.portable(state), meta)
            periodic(state, done, spu, progress.episodes)
            _progress(done, total, spu, rows[-1], t_chunk0, steps0, cfg.run.num_seeds)
            last = time.monotonic() - started
    if ckpt is not None:
        ckpt.close()
    log.close()
    rows = runs.read_metrics(run_dir)
    if rows:
        keys = ("reward_per_step", *(f"episode/{k}" for k in list(env.outcomes)[:1]), "attention_sparsity")
        runs.plot_learning_curve(rows, run_dir / "learning_curve.png", f"{cfg.env.scene} {cfg.network.label}", keys)
    return state, done, flag.signum


def _progress(done, total, steps_per_update, row, t_start, steps0, seeds) -> None:
    rate = (done - steps0) * steps_per_update * seeds / max(time.perf_counter() - t_start, 1e-9)
    eta = (total - done) * steps_per_update * seeds / rate if rate > 0 else math.nan
    bar = "#" * int(30 * done / total)
    score = np.nanmean([np.nan if v is None else v for v in row["reward_per_step"]])
    eta_s = f"{eta:6.0f}s" if math.isfinite(eta) else "   ...s"
    print(
        f"[{bar:30s}] {done}/{total} updates  {rate:,.0f} env steps/s  ETA {eta_s}  reward/step {score:.3f}", flush=True
    )


def finish(run_dir: Path, cfg: Config, env, network, state) -> None:
    """Greedy evaluation, attention heatmap and the MP4, from seed 0's parameters."""
    params = jax.tree.map(lambda x: x[0], state.params)
    key = jax.random.PRNGKey(cfg.run.seed + 1)
    ev = evaluate.evaluate(env, network, params, key, cfg.run.eval_episodes)
    attention, heads, final = ev.pop("attention"), ev.pop("head_attention"), ev.pop("final")
    runs.write_json(run_dir / "eval.json", ev)
    plot_attention(run_dir, cfg, env, attention, heads, final)
    print("eval:", {k: round(v, 4) if isinstance(v, float) else v for k, v in ev.items()}, flush=True)
    if cfg.run.video:
        try:
            sampled = cfg.run.video_policy == "sampled"
            path = film(env, network, params, run_dir / "rollout.mp4", key, sampled=sampled)
            print(f"wrote {path} ({cfg.run.video_policy} actions)", flush=True)
        except RuntimeError as err:  # no GL backend: the run itself is safe; say how to fix it
            print(f"video skipped: {err}", flush=True)
    print(f"run folder: {run_dir}", flush=True)


def plot_attention(run_dir: Path, cfg: Config, env, attention, heads, final) -> None:
    """attention.npy and attention.png (the mean last-hop graph [N, N]); where the network has them,
    attention_heads.npy and attention_heads.png (every hop, relation and head [L, R, H, N, N]); agents
    grouped by the scene's ``agent_groups`` at the episode's last frame ``final``."""
    np.save(run_dir / "attention.npy", attention)
    order, bounds = env.agent_groups(final)
    sparsity = float((attention[np.ix_(order, order)] == 0).mean())
    label = f"{cfg.env.scene} {cfg.network.label}"
    title = f"{label}: mean last-hop attention (zeros {sparsity:.0%})"
    runs.plot_attention(attention, order, bounds, run_dir / "attention.png", title)
    if heads is not None:
        np.save(run_dir / "attention_heads.npy", heads)
        title = f"{label}: attention per hop, relation and head (episode mean)"
        runs.plot_attention_heads(heads, order, bounds, run_dir / "attention_heads.png", title)


def film(env, network, params, path: Path, key, steps: int | None = None, sampled: bool = False) -> Path:
    """An episode of one env to MP4 with the learned communication graph drawn in: greedy actions, or
    (``sampled``) actions drawn from the policy."""
    policy = acting.make_policy(network, params, sampled)
    roll = render.rollout(env, policy, key, steps or env.config.episode_length, 1)
    qpos, mocap = render.select_env((roll.qpos, roll.mocap_pos), 0)
    attention = render.select_env(roll.attention, 0)
    return render.render_rollout(env, qpos, mocap, path, attention=attention, captions=render.captions_for(env, roll))


# ----- the command line -------------------------------------------------------------------------------
def resumed_config(saved: Config, asked: Config) -> Config:
    """``asked`` (the flags over ``saved``) if it changes only ``RESUMABLE`` fields; else ValueError
    naming the flags that conflict with the run's config."""
    conflicts = [path for path in config.differences(saved, asked) if path not in RESUMABLE]
    if conflicts:
        named = ", ".join(f"{config.flag(p)} (the run has {_value(saved, p)!r})" for p in conflicts)
        raise ValueError(
            f"--resume continues the run as it was configured; these flags would change it: {named}. "
            f"A resumed run may change only {', '.join(config.flag(p) for p in RESUMABLE)}"
        )
    return asked


def _value(cfg: Config, path: str):
    node = cfg
    for part in path.split("."):
        node = getattr(node, part)
    return node


def parse(algo: str, argv: Sequence[str] | None, description: str) -> tuple[Config, Path | None]:
    """(config, run folder to resume or None) from the command line."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", choices=config.preset_names(algo), default=None)
    pre.add_argument("--resume", type=Path, default=None)
    known, rest = pre.parse_known_args(argv)
    markers = (tyro.conf.OmitArgPrefixes, tyro.conf.AvoidSubcommands)
    description += (
        f"\n\n--preset {{{','.join(config.preset_names(algo))}}}: the whole config to start from (default: the "
        "GPU's width on a GPU, a small run on a CPU).\n--resume RUN: continue the run in this folder from its "
        f"newest readable checkpoint; only {', '.join(config.flag(p) for p in RESUMABLE)} may change."
    )
    if known.resume is None:
        base = config.preset(algo, known.preset or "default")
        return tyro.cli(Config, default=base, args=rest, config=markers, description=description), None
    if known.preset is not None:
        raise ValueError("--preset conflicts with --resume: a resumed run keeps its own config")
    saved = config.read(known.resume / "config.json")
    if saved.algo != algo:
        raise ValueError(f"{known.resume} is a {saved.algo} run; resume it with train/{saved.algo}_mjx.py")
    asked = tyro.cli(Config, default=saved, args=rest, config=markers, description=description)
    return resumed_config(saved, asked), known.resume


def main(algo: str, argv: Sequence[str] | None = None, description: str = "") -> int:
    """The entry points' body: parse, run; the exit status (128 + the signal of a run stopped early)."""
    try:
        cfg, resume = parse(algo, argv, description)
        outcome = run(cfg, resume)
    except (ValueError, FileExistsError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr, flush=True)
        return 2
    return 0 if outcome.signal is None else 128 + outcome.signal
