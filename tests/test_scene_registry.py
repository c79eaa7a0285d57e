"""A fourth scene is one module plus one registry line: one defined here runs in the env, PettingZoo and PPO."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import swarm_mjx
from swarm_mjx import config, evaluate, pettingzoo
from swarm_mjx.env import EnvConfig, Init, Snapshot, SwarmEnv, grid_shape, sample_grid, uniform
from swarm_mjx.learners import LEARNERS
from swarm_mjx.ppo import PPOConfig
from swarm_mjx.scenes.common import AGENT_RGBA, compose_arena


@dataclasses.dataclass(frozen=True)
class GatherConfig(EnvConfig):
    n_agents: int = 4
    episode_length: int = 8
    arena_half: float = 1.0
    gather_radius: float = 0.3


class Gather(SwarmEnv):
    """Two teams (alternate agents) gather at one landmark; each team's reward is its own mean distance."""

    name = "gather"
    Config = GatherConfig
    outcomes = {"gathered": "gather_rate"}

    @property
    def n_landmarks(self) -> int:
        return 1

    @property
    def team(self) -> np.ndarray:
        return (np.arange(self.config.n_agents) % 2).astype(np.int32)

    @property
    def arena_extent(self) -> float:  # every scene's bound on initial positions (the base raises without it)
        return self.config.arena_half

    def agent_groups(self, final):
        return np.argsort(self.team, kind="stable"), [(self.n_agents + 1) // 2]

    def _validate_scene(self) -> None:
        side = 2 * self.config.arena_half
        self._grid = grid_shape(self.config.n_agents, side, side, self.config.agent_radius)

    def _compose(self):
        return compose_arena(self, [AGENT_RGBA] * self.n_agents)

    def _sample(self, key) -> Init:
        k_agents, k_land = jax.random.split(key)
        h = self.config.arena_half
        pos = sample_grid(k_agents, self.n_agents, (-h, -h), (h, h), self.config.agent_radius, self._grid)
        return Init(pos=pos, landmarks=uniform(k_land, (1, 2), -h, h), ball_pos=jnp.zeros(2))

    def _entities(self, snap: Snapshot) -> jax.Array:
        return snap.landmarks[None, :, :] - snap.pos[:, None, :]  # [N, 1, 2]

    def _task(self, prev: Snapshot, cur: Snapshot, carry: dict):
        dist = jnp.linalg.norm(cur.pos - cur.landmarks[0], axis=-1)  # [N]
        team = jnp.asarray(self.team)
        per_team = jnp.stack([jnp.mean(dist, where=team == t) for t in (0, 1)])
        gathered = jnp.all(dist < self.config.gather_radius)
        return {"distance": -per_team[team]}, gathered, {"gathered": gathered.astype(jnp.float32)}, carry


@pytest.fixture
def gather():
    swarm_mjx.register(Gather)  # the one registry line a new scene needs
    yield
    swarm_mjx.unregister("gather")


def test_registered_scene_runs_in_the_env(gather):
    env = swarm_mjx.make("gather", n_agents=4)
    assert "gather" in swarm_mjx.scene_names() and env.num_teams == 2
    np.testing.assert_array_equal(env.first_team, [True, False, True, False])
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jnp.zeros(4, jnp.int32))
    assert state.obs.entities.shape == (4, 1, 2) and state.reward.shape == (4,)
    assert {"gathered", "reward/distance", "unstable"} <= set(state.metrics)
    with pytest.raises(ValueError, match="already registered"):
        swarm_mjx.register(Gather)


def test_registered_scene_runs_in_pettingzoo(gather):
    env = pettingzoo.parallel_env("gather", n_agents=4)
    obs, infos = env.reset(seed=0)
    assert list(obs) == [f"agent_{i}" for i in range(4)] and obs["agent_0"].shape == (6,)
    obs, rewards, term, trunc, infos = env.step(dict.fromkeys(env.agents, 0))
    assert set(rewards) == set(obs) and "gathered" in infos["agent_3"]
    env.close()


def test_registered_scene_trains_and_evaluates_with_ppo(gather):
    cfg = dataclasses.replace(config.preset("ppo", "smoke"), env=config.EnvSpec("gather", n_agents=4))
    cfg.validate()  # the config tree takes the scene by name, from the registry
    env = cfg.env.make()
    ppo_cfg = PPOConfig(num_envs=2, num_steps=4, total_steps=8, update_epochs=1, num_minibatches=2)
    learner = LEARNERS["ppo"].make(ppo_cfg, cfg.network, env)
    assert learner.network.multi_relational  # the scene's two teams
    state = learner.init(jax.random.PRNGKey(0))
    state, metrics = learner.make_update(1)(state)
    assert int(state.update) == 1 and np.isfinite(metrics["loss/policy"]).all()
    ev = evaluate.evaluate(env, learner.network, state.params, jax.random.PRNGKey(1), 2)
    assert 0.0 <= ev["gather_rate"] <= 1.0 and ev["attention"].shape == (4, 4)
