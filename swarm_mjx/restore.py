"""Trained run folders read back: the state template of a config, and ``load_run`` for evaluation and video."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from swarm_mjx import config, runs
from swarm_mjx.learners import LEARNERS, Learner


def build(cfg: config.Config):
    """(env, learner) of a config tree; ValueError naming a field the env or the learner cannot take."""
    env = cfg.env.make()
    return env, LEARNERS[cfg.algo].make(cfg.learner, cfg.network, env)


def template(learner: Learner, num_seeds: int):
    """Zeros shaped like the saved part of a ``num_seeds``-seed state: what a checkpoint restores into."""
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    shapes = learner.checkpointable(jax.eval_shape(jax.vmap(learner.init), keys))
    return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)


def load_run(run_dir: Path):
    """(env, network, params of seed 0, config) of a run folder's newest readable checkpoint, or of its
    portable one or its parameters alone where it holds only that (a campaign's ``results/<run>``)."""
    env, network, params, cfg = load_seeds(run_dir)
    return env, network, jax.tree.map(lambda x: x[0], params), cfg


def load_seeds(run_dir: Path):
    """As ``load_run``, with every seed's params (leading axis ``cfg.run.num_seeds``): from the newest readable
    checkpoint, else the portable one, else the parameters alone (``params.npz``, what a campaign commits of a
    finished curriculum source). FileNotFoundError naming the folder if it holds none of them."""
    run_dir = Path(run_dir)
    cfg = config.read(run_dir / "config.json")
    env, learner = build(cfg)
    zeros = template(learner, cfg.run.num_seeds)
    if runs.Checkpoints.has_any(run_dir):
        with runs.Checkpoints(run_dir) as ckpt:
            params = ckpt.restore_newest(zeros)[0].params
    elif (run_dir / runs.PORTABLE).is_file():
        params = runs.load_portable(run_dir / runs.PORTABLE, learner.portable(zeros))[0].params
    elif (run_dir / runs.PARAMS).is_file():
        params = runs.load_params(run_dir / runs.PARAMS, zeros.params)[0]
    else:
        raise FileNotFoundError(
            f"{run_dir} holds no checkpoint, no {runs.PORTABLE} and no {runs.PARAMS}: nothing to load parameters from"
        )
    return env, learner.network, params, cfg
