"""Trained policies shipped inside the package: parameters only (``runs.ParamsOnly``, one seed), each with
the config it was trained under and a note of where it came from (machine, env steps, what it does).

    python -m swarm_mjx.render --pretrained soccer-2v2-1m-cpu       # film it (--n-agents: another team size)
    python -m swarm_mjx.render --pretrained soccer                  # soccer's best shipped one (BY_SCENE)
    python train/ppo_mjx.py --scene soccer --init-from pretrained:soccer-2v2-1m-cpu   # fine-tune from it
    python train/ppo_mjx.py --scene soccer --hidden 128 --init-from pretrained:soccer  # a GPU one: its network flags
    python scripts/ship_policy.py runs/soccer-... soccer-10v10-gpu --note "..."   # add or replace one

The network does not depend on n, so a policy films and fine-tunes at any size of its scene.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
from pathlib import Path
from typing import Any

import jax
import numpy as np

from swarm_mjx import config, restore, runs

PREFIX = "pretrained:"
"""``--init-from pretrained:NAME`` names a shipped policy rather than a path."""

BY_SCENE = {
    "coverage": "coverage-10-sparse-cur-gpu",
    "formation": "formation-6-sparsemax-gpu",
    "soccer": "soccer-10v10-sparse-cur-partial-gpu",
}
"""A scene's name in place of a policy's: the shipped policy of that scene with the best measured result at the
largest size (docs/RESULTS.md, 64 greedy episodes, one program per scene: coverage-10-sparse-cur-gpu 0.91 at
coverage-10, where coverage-5-sparse-cur-gpu makes 0.45 without retraining; coverage-10-sparsemax-cur-gpu's 0.94
there is within one standard error, about 0.04, so the paper's network stays; formation-6-sparsemax-gpu 0.92 at
formation-6, where formation-4-sparsemax-cpu, 0.98 at formation-4, makes 0.00; soccer at 10 v 10, 64 greedy
games a colour: soccer-10v10-sparse-cur-partial-gpu wins 0.40 / loses 0.02 against the scripted team and 0.59 /
0.00 against random actions, where soccer-2v2-1m-cpu made 0.32 / 0.04 and 0.58 / 0.01; one seed each). Change an
entry when a better policy of its scene is shipped."""


def folder() -> Path:
    return Path(str(importlib.resources.files("swarm_mjx") / "policies"))


def names() -> list[str]:
    return sorted(p.stem for p in folder().glob("*.npz"))


def resolve(name: str) -> str:
    """A shipped policy's name: ``name`` itself, or for a scene's name the policy ``BY_SCENE`` names."""
    return name if (folder() / f"{name}.npz").is_file() else BY_SCENE.get(name, name)


def path(name: str) -> Path:
    """The file of a shipped policy (or of a scene's, ``BY_SCENE``); ValueError naming the ones there are."""
    file = folder() / f"{resolve(name)}.npz"
    if not file.is_file():
        shipped = ", ".join(names()) or "none"
        raise ValueError(f"no shipped policy {name!r}; shipped: {shipped} (or a scene's name: {', '.join(BY_SCENE)})")
    return file


def info(name: str) -> dict[str, Any]:
    """The policy's meta: ``config`` (the tree it was trained under), ``note``, ``env_steps``, ``source``."""
    return runs.portable_meta(path(name))


def load(name: str, n_agents: int | None = None):
    """(env, network, params, config) of a shipped policy, its env at ``n_agents`` (default: as trained)."""
    cfg = config.from_dict(info(name)["config"])
    if n_agents is not None:
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, n_agents=n_agents))
    env, learner = restore.build(cfg)
    params, _ = runs.load_params(path(name), restore.template(learner, 1).params)
    return env, learner.network, jax.tree.map(lambda x: x[0], params), cfg


def ship(run_dir: Path, name: str, note: str) -> Path:
    """Write seed 0's parameters of a trained run folder as the shipped policy ``name`` (atomically)."""
    run_dir = Path(run_dir)
    _, _, params, cfg = restore.load_run(run_dir)
    meta: dict[str, Any] = {"config": config.to_dict(cfg), "note": note, "source": run_dir.name}
    if (run_dir / runs.PORTABLE).is_file():
        meta["env_steps"] = runs.portable_meta(run_dir / runs.PORTABLE)["env_steps"]
    if (run_dir / "eval.json").is_file():
        meta["eval"] = runs.read_json(run_dir / "eval.json")
    meta["config"]["run"]["out"] = None  # a path of the machine it was trained on
    folder().mkdir(parents=True, exist_ok=True)
    out = folder() / f"{name}.npz"
    runs.save_portable(out, runs.ParamsOnly(jax.tree.map(lambda x: np.asarray(x)[None], params)), meta)
    return out


def describe(name: str) -> str:
    """One line: the policy's scene, size, network and note."""
    meta = info(name)
    cfg = config.from_dict(meta["config"])
    steps = f"{meta['env_steps']:,} env steps" if "env_steps" in meta else "env steps not recorded"
    size = f"{cfg.env.n_agents or 'default'} agents"
    return f"{name}: {cfg.env.scene}, {size}, {cfg.network.label}, {steps}; {meta['note']}"


def main() -> None:
    """``python -m swarm_mjx.pretrained``: the shipped policies, one line each, then what a scene's name picks."""
    shipped = names()
    for name in shipped:
        print(describe(name))
    if not shipped:
        print(f"no shipped policies in {folder()}")
    for scene, name in BY_SCENE.items():
        if name in shipped:
            print(f"--pretrained {scene} (or pretrained:{scene}): {name}")


if __name__ == "__main__":
    main()
