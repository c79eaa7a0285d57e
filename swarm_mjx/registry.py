"""One door to the scenes: ``make(name, **overrides)``."""

from __future__ import annotations

import dataclasses

from swarm_mjx.env import SwarmEnv
from swarm_mjx.scenes.coverage import Coverage
from swarm_mjx.scenes.formation import Formation
from swarm_mjx.scenes.soccer import Soccer

_REGISTRY: dict[str, type[SwarmEnv]] = {"coverage": Coverage, "formation": Formation, "soccer": Soccer}
SCENES: tuple[str, ...] = tuple(_REGISTRY)
"""The built-in scenes (``scene_names()`` adds those registered since)."""


def register(cls: type[SwarmEnv]) -> type[SwarmEnv]:
    """Add a scene under ``cls.name`` (usable as a class decorator); a name already taken raises ValueError."""
    if cls.name in _REGISTRY:
        raise ValueError(f"scene {cls.name!r} is already registered (as {_REGISTRY[cls.name].__qualname__})")
    _REGISTRY[cls.name] = cls
    return cls


def unregister(name: str) -> None:
    """Remove a scene added with ``register`` (the built-in ones stay)."""
    if name in SCENES or name not in _REGISTRY:
        raise ValueError(f"{name!r} is not a registered added scene; added: {sorted(set(_REGISTRY) - set(SCENES))}")
    del _REGISTRY[name]


def scene_names() -> tuple[str, ...]:
    """Every scene ``make`` builds: the built-in ones, then those registered since."""
    return tuple(_REGISTRY)


def config_for(scene: str, **overrides):
    """The scene's frozen config with ``overrides`` applied; unknown names raise ValueError."""
    if scene not in _REGISTRY:
        raise ValueError(f"unknown scene {scene!r}; valid scenes: {', '.join(_REGISTRY)}")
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
