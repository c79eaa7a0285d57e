"""ParticleSoccer: red and blue teams push a ball into the other's goal on a walled pitch.

Red defends x = -half_x and attacks +x; blue the reverse. Each team observes, and acts in, a frame
mirrored so that it attacks +x (blue's x and vx are negated, and its +-x actions swap), so one network
can play either colour. Rewards are zero-sum per team: +1 for scoring, -1 for conceding, plus
potential-based shaping (the ball's progress toward the opponent's goal; the team's nearest agent's
approach to the ball, relative to the opponent's) whose weights may be zero.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from swarm_mjx import contact
from swarm_mjx.env import (
    DISCRETE_CONTROLS,
    EnvConfig,
    Init,
    Snapshot,
    SwarmEnv,
    check_bool,
    check_number,
    grid_shape,
    sample_grid,
)
from swarm_mjx.scenes import compose

RED_RGBA = (0.9, 0.2, 0.2, 1.0)
BLUE_RGBA = (0.2, 0.35, 0.9, 1.0)


@dataclasses.dataclass(frozen=True)
class SoccerConfig(EnvConfig):
    n_agents: int = 20
    """Both teams together (even): 20 is 10 v 10."""
    episode_length: int = 100
    half_x: float = 1.2
    half_y: float = 0.8
    mouth_width: float = 0.5
    ball_radius: float = 0.08
    ball_mass: float = 0.5
    ball_damping: float = 0.5
    kickoff_gap: float = 0.15
    """Agents start at |x| >= this, clear of the ball at the centre."""
    goal_weight: float = 1.0
    ball_progress_weight: float = 0.5
    """Shaping: weight of the ball's progress (m) toward the opponent's goal."""
    approach_weight: float = 1.0
    """Shaping: weight of the nearest teammate's approach (m) to the ball, minus the opponent's. Potential-based,
    so an episode's sum is the change in that distance (at most the pitch's diagonal). 0.1 until 2026-12-18:
    too weak for a 2 v 2 on the CPU to learn to go for the ball in 98k env steps (docs/RESULTS.md)."""
    entity_types: bool = True
    """Append each entity's type as a one-hot (ball, own goal, opponent goal) to its relative position:
    entities [N, 3, 5]. The entity encoder is shared and the attention is order-blind, so without it
    (False: [N, 3, 2], the observation before this option) the network cannot tell the three apart."""

    def validate(self) -> None:
        super().validate()
        for name in ("half_x", "half_y", "ball_radius", "ball_mass"):
            check_number(self, name, (">", 0))
        check_number(self, "mouth_width", (">", 0), ("<=", 2 * self.half_y), note="2 * half_y: the end wall's length")
        check_number(self, "ball_damping", (">=", 0))
        check_number(self, "kickoff_gap", (">=", 0), ("<", self.half_x), note="half_x: inside each team's half")
        for name in ("goal_weight", "ball_progress_weight", "approach_weight"):
            check_number(self, name)
        check_bool(self, "entity_types")


class Soccer(SwarmEnv):
    name = "soccer"
    Config = SoccerConfig
    outcomes = {"goal_red": "goal_red", "goal_blue": "goal_blue"}
    no_outcome = "draw"
    has_ball = True

    def _validate_scene(self) -> None:
        cfg = self.config
        if cfg.n_agents < 2 or cfg.n_agents % 2:
            raise ValueError(f"soccer needs an even n_agents >= 2 (the total of two equal teams), got {cfg.n_agents}")
        self.ball_radius = cfg.ball_radius
        self.walls = contact.Walls(cfg.half_x, cfg.half_y, cfg.mouth_width / 2)
        width = cfg.half_x - cfg.kickoff_gap
        self._grid = grid_shape(cfg.n_agents // 2, width, 2 * cfg.half_y, cfg.agent_radius)

    @property
    def arena_extent(self) -> float:
        return max(self.config.half_x, self.config.half_y)

    @property
    def n_per_team(self) -> int:
        return self.config.n_agents // 2

    @property
    def agent_names(self) -> list[str]:
        k = self.n_per_team
        return [f"red_{i}" for i in range(k)] + [f"blue_{i}" for i in range(k)]

    @property
    def team(self) -> np.ndarray:
        return np.repeat(np.arange(2, dtype=np.int32), self.n_per_team)

    def _frame_sign(self) -> jax.Array:
        x_sign = jnp.where(jnp.asarray(self.team) == 0, 1.0, -1.0)
        return jnp.stack([x_sign, jnp.ones_like(x_sign)], axis=-1)

    def _compose(self):
        cfg = self.config
        spec = compose.load_part("pitch", self.name)
        spec.modelname = self.name
        rgba = [RED_RGBA] * self.n_per_team + [BLUE_RGBA] * self.n_per_team
        compose.add_agents(spec, self.agent_names, cfg, rgba, self.name)
        compose.attach_body(spec, compose.load_part("ball", self.name), "ball/", z=cfg.ball_radius)
        ball = spec.geom("ball/body")
        ball.size[0], ball.mass = cfg.ball_radius, cfg.ball_mass
        for axis in ("x", "y"):
            spec.joint(f"ball/{axis}").damping[0] = cfg.ball_damping
        return spec

    def _sample(self, key) -> Init:
        cfg = self.config
        k_red, k_blue = jax.random.split(key)
        lo, hi = (-cfg.half_x, -cfg.half_y), (-cfg.kickoff_gap, cfg.half_y)
        red = sample_grid(k_red, self.n_per_team, lo, hi, cfg.agent_radius, self._grid)
        blue = sample_grid(k_blue, self.n_per_team, lo, hi, cfg.agent_radius, self._grid) * jnp.array([-1.0, 1.0])
        return Init(pos=jnp.concatenate([red, blue]), landmarks=jnp.zeros((0, 2)), ball_pos=jnp.zeros(2))

    def _entities(self, snap: Snapshot) -> jax.Array:
        sign = self._frame_sign()
        own = snap.pos * sign  # each agent in its own frame, where it attacks +x
        ball = snap.ball_pos[None, :] * sign
        x = self.config.half_x
        own_goal, opp_goal = jnp.array([-x, 0.0]), jnp.array([x, 0.0])
        rel = jnp.stack([ball - own, own_goal - own, opp_goal - own], axis=1)  # [N, 3, 2]
        if not self.config.entity_types:
            return rel
        types = jnp.broadcast_to(jnp.eye(3, dtype=rel.dtype), (self.n_agents, 3, 3))  # the same in either frame
        return jnp.concatenate([rel, types], axis=-1)  # [N, 3, 5]

    def scripted_actions(self, obs, behind: float = 0.15) -> jax.Array:
        """A scripted team's discrete actions [..., N] from observations [..., N, ...]: every agent goes for
        the ball from behind. It heads for the point ``behind`` m beyond the ball on the line from the
        opponent's goal through the ball and, once it stands on that line's far side within ``behind`` of
        it, pushes through the ball toward the goal. Read from the entity observation (ball, opponent's goal,
        in the agent's own frame, in which it also acts), so it plays either colour."""
        ball, goal = obs.entities[..., 0, :2], obs.entities[..., 2, :2]  # relative to the agent
        shot = goal - ball
        shot = shot / (jnp.linalg.norm(shot, axis=-1, keepdims=True) + 1e-6)
        along = (ball * shot).sum(-1)  # > 0: the agent is behind the ball (the ball lies between it and the goal)
        across = jnp.abs(ball[..., 0] * shot[..., 1] - ball[..., 1] * shot[..., 0])
        lined_up = (along > 0) & (across < behind)
        target = jnp.where(lined_up[..., None], ball + behind * shot, ball - behind * shot)
        moves = jnp.asarray(DISCRETE_CONTROLS[1:])  # the four moves; "stay" is never best while chasing
        return (jnp.argmax(target @ moves.T, axis=-1) + 1).astype(jnp.int32)

    def goals(self, snap: Snapshot) -> tuple[jax.Array, jax.Array]:
        """(red scored, blue scored): the ball's centre past a goal line inside the mouth."""
        cfg = self.config
        in_mouth = jnp.abs(snap.ball_pos[1]) < cfg.mouth_width / 2
        return (snap.ball_pos[0] > cfg.half_x) & in_mouth, (snap.ball_pos[0] < -cfg.half_x) & in_mouth

    def _nearest(self, snap: Snapshot) -> jax.Array:
        """[2] each team's smallest agent-ball distance."""
        d = jnp.linalg.norm(snap.pos - snap.ball_pos, axis=-1).reshape(2, self.n_per_team)
        return jnp.min(d, axis=-1)

    def _task(self, prev: Snapshot, cur: Snapshot, carry: dict):
        cfg = self.config
        red_goal, blue_goal = self.goals(cur)
        goal = red_goal.astype(jnp.float32) - blue_goal.astype(jnp.float32)
        progress = cur.ball_pos[0] - prev.ball_pos[0]
        closer = self._nearest(prev) - self._nearest(cur)  # [2], > 0: that team got closer
        approach = closer[0] - closer[1]
        red = {
            "goal": cfg.goal_weight * goal,
            "ball_progress": cfg.ball_progress_weight * progress,
            "approach": cfg.approach_weight * approach,
        }
        # Zero-sum: blue's terms are red's negated; team 0 is red.
        side = jnp.where(jnp.asarray(self.team) == 0, 1.0, -1.0)
        terms = {k: side * v for k, v in red.items()}
        metrics = {"goal_red": red_goal.astype(jnp.float32), "goal_blue": blue_goal.astype(jnp.float32)}
        return terms, red_goal | blue_goal, metrics, carry
