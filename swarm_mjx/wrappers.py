"""Batching and auto-reset around a ``SwarmEnv``: the env's own ``step`` never resets by itself.

    env = wrappers.batch(swarm_mjx.make("coverage"), num_envs=4096)   # AutoReset, then vmap
    state = env.reset(key)            # every leaf gains a leading [B] axis
    state = env.step(state, actions)  # actions [B, N] or [B, N, 2]

After a step that ends an episode (``terminated`` or ``truncated``), ``AutoReset`` returns the finished
step's reward, flags and metrics with the *next* episode's first observation, and keeps the finished
episode's last observation in ``info["final_obs"]`` so that a learner can bootstrap a truncated episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from swarm_mjx.env import State


class Wrapper:
    """Forwards attributes (``n_agents``, ``num_actions``, ``mj_model``, ...) to the wrapped env."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        return getattr(self.env, name)

    @property
    def unwrapped(self):
        return getattr(self.env, "unwrapped", self.env)


class AutoReset(Wrapper):
    """Starts a fresh episode, from a key carried in ``info["rng"]``, on the step after ``done``.

    ``info`` gains ``rng``, ``final_obs`` (the last observation of the episode a step ended, else the
    current one), ``episode_return`` [N] (running) and ``final_return`` [N], ``final_length`` (of the
    episode the step ended; zeros on other steps).
    """

    def reset(self, key: jax.Array) -> State:
        key, sub = jax.random.split(key)
        state = self.env.reset(sub)
        zeros = jnp.zeros(self.env.n_agents, jnp.float32)
        info = {
            **state.info,
            "rng": key,
            "final_obs": state.obs,
            "episode_return": zeros,
            "final_return": zeros,
            "final_length": jnp.zeros((), jnp.int32),
        }
        return state.replace(info=info)

    def step(self, state: State, action: jax.Array) -> State:
        own = self.env.initial_info().keys()  # the env's own info ("step", the task's carry)
        inner = state.replace(info={k: state.info[k] for k in own})
        nxt = self.env.step(inner, action)
        done = nxt.terminated | nxt.truncated
        rng, sub = jax.random.split(state.info["rng"])
        fresh = self.env.reset(sub)
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(done, x, y), a, b)
        ret = state.info["episode_return"] + nxt.reward
        info = {
            **pick({k: fresh.info[k] for k in own}, {k: nxt.info[k] for k in own}),
            "rng": rng,
            "final_obs": nxt.obs,
            "episode_return": jnp.where(done, 0.0, ret),
            "final_return": jnp.where(done, ret, 0.0),
            "final_length": jnp.where(done, nxt.info["step"], 0),
        }
        return nxt.replace(data=pick(fresh.data, nxt.data), obs=pick(fresh.obs, nxt.obs), info=info)


class Vmap(Wrapper):
    """``num_envs`` copies stepped with ``jax.vmap``; ``reset(key)`` splits the key per env."""

    def __init__(self, env, num_envs: int):
        super().__init__(env)
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = num_envs

    def reset(self, key: jax.Array) -> State:
        return jax.vmap(self.env.reset)(jax.random.split(key, self.num_envs))

    def step(self, state: State, action: jax.Array) -> State:
        return jax.vmap(self.env.step)(state, action)


def batch(env, num_envs: int, auto_reset: bool = True):
    """``Vmap(AutoReset(env), num_envs)`` (or without the auto-reset)."""
    return Vmap(AutoReset(env) if auto_reset else env, num_envs)
