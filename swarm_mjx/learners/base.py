"""What the run driver asks of a learner: ``Learner``, and ``LearnerSpec``, a learner's entry in the registry."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple


class Learner(NamedTuple):
    """A learner built for one env. Its state is a pytree with ``params`` (what acting and evaluation use)
    and ``update`` (int32, updates done); the driver adds a leading seed axis with ``jax.vmap``."""

    network: Any
    """A flax module: ``apply(params, obs) -> (logits [N, A], value [N], aux)`` with ``aux["comm_graph"]``."""
    init: Callable[[Any], Any]
    """key -> state (one seed)."""
    make_update: Callable[[int], Callable[[Any], tuple[Any, dict]]]
    """k -> ``update(state) -> (state, metrics {name: [k]})``, k updates in one traceable call."""
    checkpointable: Callable[[Any], Any]
    """state -> the part of it the run folder saves (and restores into)."""
    portable: Callable[[Any], Any]
    """state -> the part a portable checkpoint keeps: parameters, optimiser state, key and counters, with None
    for what a fresh ``init`` restarts (the env state; a replay buffer). Small enough to move between machines."""
    shard: Callable[[Any, Any], Any] | None
    """(state with a leading seed axis, mesh) -> the state placed on the mesh; None: one device only."""
    steps_per_update: int
    """Environment steps (summed over envs) per update: one row of metrics."""
    num_updates: int
    """Updates the config asks for."""
    max_updates_per_call: int | None
    """Cap on the default number of updates per jitted call (None: no cap)."""
    warm_start: Callable[[Any, Any], Any]
    """(fresh state of one seed, params) -> that state acting with ``params`` (``--init-from``); its optimiser
    state, counters and episodes stay as ``init`` made them. A learner with target networks sets them too."""


class LearnerSpec(NamedTuple):
    """A learner's registry entry: its config types and its builder."""

    name: str
    config: type
    """The learner's hyperparameter dataclass (the config tree's ``learner``)."""
    network: type
    """Its network dataclass (the config tree's ``network``), with ``build(env)`` and ``label``."""
    make: Callable[[Any, Any, Any], Learner]
    """(learner config, network config, env) -> Learner; ValueError naming a bad field."""


def check_positive(config, names: tuple[str, ...]) -> None:
    """ValueError naming the first of ``names`` (integer fields of ``config``) that is below 1."""
    for name in names:
        value = getattr(config, name)
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
