"""Coverage: n agents cover n landmarks; the shared reward is minus the mean optimally assigned distance."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from swarm_mjx.env import EnvConfig, Init, Snapshot, SwarmEnv, check_number, grid_shape, sample_grid, uniform
from swarm_mjx.scenes.common import (
    AGENT_RGBA,
    assignment_carry0,
    assignment_outcome,
    compose_arena,
    solve_assignment,
)


@dataclasses.dataclass(frozen=True)
class CoverageConfig(EnvConfig):
    n_agents: int = 30
    episode_length: int = 50
    arena_half: float = 1.0
    """Agents and landmarks start uniform in [-arena_half, arena_half]^2."""
    success_radius: float = 0.1
    """Success: every assigned agent-landmark distance below this."""
    coverage_weight: float = 1.0
    """Weight of the reward term ``coverage`` = -mean assigned distance."""

    def validate(self) -> None:
        super().validate()
        check_number(self, "arena_half", (">", 0))
        check_number(self, "success_radius", (">", 0))
        check_number(self, "coverage_weight")


class Coverage(SwarmEnv):
    name = "coverage"
    Config = CoverageConfig

    @property
    def n_landmarks(self) -> int:
        return self.config.n_agents

    @property
    def arena_extent(self) -> float:
        return self.config.arena_half

    def _validate_scene(self) -> None:
        side = 2 * self.config.arena_half
        self._grid = grid_shape(self.config.n_agents, side, side, self.config.agent_radius)

    def _compose(self):
        return compose_arena(self, [AGENT_RGBA] * self.n_agents)

    def _sample(self, key) -> Init:
        k_agents, k_land = jax.random.split(key)
        h = self.config.arena_half
        pos = sample_grid(k_agents, self.n_agents, (-h, -h), (h, h), self.config.agent_radius, self._grid)
        return Init(pos=pos, landmarks=uniform(k_land, (self.n_landmarks, 2), -h, h), ball_pos=jnp.zeros(2))

    def _entities(self, snap: Snapshot) -> jax.Array:
        return snap.landmarks[None, :, :] - snap.pos[:, None, :]  # [N, L, 2]

    def _task_carry0(self):
        return assignment_carry0(self.config, (self.n_landmarks,))

    def _task(self, prev: Snapshot, cur: Snapshot, carry: dict):
        dist = jnp.linalg.norm(cur.pos[:, None, :] - cur.landmarks[None, :, :], axis=-1)
        assigned, carry = solve_assignment(dist, carry, self.config)
        success, metrics = assignment_outcome(assigned, self.config.success_radius)
        coverage = -jnp.mean(assigned) * self.config.coverage_weight
        terms = {"coverage": jnp.full(self.n_agents, coverage)}
        return terms, success, metrics, carry
