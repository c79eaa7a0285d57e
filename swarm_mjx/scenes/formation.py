"""Formation: two sub-teams build concentric regular pentagons around a landmark.

The n/2 agents closest to the landmark form the inner pentagon (circumradius 0.5), the rest the outer one
(1.0); both are centred on the landmark with a vertex pointing +y. Each team's n/2 target points lie evenly
along its pentagon's perimeter starting at that vertex, counter-clockwise (for 10: the 5 vertices and the 5
edge midpoints). Reward: minus the mean over agents of min(2, assigned distance), the assignment optimal
within each team.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from swarm_mjx.env import EnvConfig, Init, Snapshot, SwarmEnv, check_number, grid_shape, sample_grid, uniform
from swarm_mjx.scenes.common import assignment_carry0, assignment_outcome, compose_arena, solve_assignment

INNER_RGBA = (0.25, 0.45, 0.9, 1.0)


def pentagon_points(radius: float, m: int) -> np.ndarray:
    """[m, 2] points evenly spaced along a regular pentagon's perimeter, starting at the +y vertex."""
    angles = np.pi / 2 + 2 * np.pi * np.arange(6) / 5
    vertices = radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # [6, 2], last = first
    s = 5.0 * np.arange(m) / m
    k = np.floor(s).astype(int)
    frac = (s - k)[:, None]
    return (vertices[k] + frac * (vertices[k + 1] - vertices[k])).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class FormationConfig(EnvConfig):
    n_agents: int = 20
    episode_length: int = 50
    arena_half: float = 1.0
    """Agents start uniform in [-arena_half, arena_half]^2."""
    landmark_half: float = 0.5
    """The landmark starts uniform in [-landmark_half, landmark_half]^2."""
    inner_radius: float = 0.5
    outer_radius: float = 1.0
    distance_clip: float = 2.0
    success_radius: float = 0.1
    formation_weight: float = 1.0

    def validate(self) -> None:
        super().validate()
        check_number(self, "arena_half", (">", 0))
        check_number(self, "landmark_half", (">=", 0))
        check_number(self, "inner_radius", (">", 0))
        check_number(self, "outer_radius", (">", self.inner_radius), note="inner_radius: the outer ring lies outside")
        for name in ("distance_clip", "success_radius"):
            check_number(self, name, (">", 0))
        check_number(self, "formation_weight")


class Formation(SwarmEnv):
    name = "formation"
    Config = FormationConfig

    @property
    def n_landmarks(self) -> int:
        return 1

    @property
    def arena_extent(self) -> float:
        return max(self.config.arena_half, self.config.landmark_half)

    def _validate_scene(self) -> None:
        n = self.config.n_agents
        if n < 2 or n % 2:
            raise ValueError(f"formation needs an even n_agents >= 2 (two equal sub-teams), got {n}")
        side = 2 * self.config.arena_half
        self._grid = grid_shape(n, side, side, self.config.agent_radius)
        m = n // 2
        self._inner = pentagon_points(self.config.inner_radius, m)
        self._outer = pentagon_points(self.config.outer_radius, m)

    def _compose(self):
        return compose_arena(self, [INNER_RGBA] * self.n_agents)

    def targets(self, landmark: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The inner and outer teams' target points, each [n/2, 2], for a landmark at ``landmark`` [2]."""
        return landmark + jnp.asarray(self._inner), landmark + jnp.asarray(self._outer)

    def _sample(self, key) -> Init:
        k_agents, k_land = jax.random.split(key)
        h = self.config.arena_half
        pos = sample_grid(k_agents, self.n_agents, (-h, -h), (h, h), self.config.agent_radius, self._grid)
        lh = self.config.landmark_half
        return Init(pos=pos, landmarks=uniform(k_land, (1, 2), -lh, lh), ball_pos=jnp.zeros(2))

    def _entities(self, snap: Snapshot) -> jax.Array:
        return snap.landmarks[None, :, :] - snap.pos[:, None, :]  # [N, 1, 2]

    def ring_order(self, snap: Snapshot) -> jax.Array:
        """[N] the agents by their distance to the landmark: the first n/2 are the inner team, the rest the outer."""
        return jnp.argsort(jnp.linalg.norm(snap.pos - snap.landmarks[0], axis=-1), stable=True)

    def ring_costs(self, snap: Snapshot) -> jax.Array:
        """[2, n/2, n/2] agent-target distances per ring, agents ordered by their distance to the landmark."""
        m = self.n_agents // 2
        order = self.ring_order(snap)
        inner_t, outer_t = self.targets(snap.landmarks[0])
        teams = jnp.stack([snap.pos[order[:m]], snap.pos[order[m:]]])  # [2, m, 2]
        return jnp.linalg.norm(teams[:, :, None, :] - jnp.stack([inner_t, outer_t])[:, None, :, :], axis=-1)

    def agent_groups(self, final: Snapshot) -> tuple[np.ndarray, list[int]]:
        """Inner then outer team as the reward splits them at ``final``: the n/2 agents nearest the landmark first."""
        return np.asarray(self.ring_order(final)), [self.n_agents // 2]

    def _task_carry0(self):
        return assignment_carry0(self.config, (2, self.n_agents // 2))

    def _task(self, prev: Snapshot, cur: Snapshot, carry: dict):
        assigned, carry = solve_assignment(self.ring_costs(cur), carry, self.config)
        assigned = assigned.reshape(-1)
        success, metrics = assignment_outcome(assigned, self.config.success_radius)
        value = -jnp.mean(jnp.minimum(assigned, self.config.distance_clip)) * self.config.formation_weight
        terms = {"formation": jnp.full(self.n_agents, value)}
        return terms, success, metrics, carry
