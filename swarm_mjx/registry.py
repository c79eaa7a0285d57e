"""One door to the scenes: ``make(name, **overrides)``."""

from __future__ import annotations

import dataclasses

from swarm_mjx.env import SwarmEnv
from swarm_mjx.scenes.coverage import Coverage
from swarm_mjx.scenes.formation import Formation
from swarm_mjx.scenes.soccer import Soccer

_REGISTRY: dict[str, type[SwarmEnv]] = {"coverage": Coverage, "formation": Formation, "soccer": Soccer}
SCENES: tuple[str, ...] = tuple(_REGISTRY)


def config_for(scene: str, **overrides):
    """The scene's frozen config with ``overrides`` applied; unknown names raise ValueError."""
    if scene not in _REGISTRY:
        raise ValueError(f"unknown scene {scene!r}; valid scenes: {', '.join(SCENES)}")
    cls = _REGISTRY[scene].Config
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for scene {scene!r}; valid options: {sorted(fields)}")
    return cls(**overrides)


def make(scene: str, **overrides) -> SwarmEnv:
    """Build a scene: ``make("coverage", n_agents=30)``. Invalid names or sizes raise ValueError."""
    config = config_for(scene, **overrides)  # validates the name first
    return _REGISTRY[scene](config)
