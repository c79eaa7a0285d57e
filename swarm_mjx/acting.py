"""Acting: the policy step, the one rollout loop, and the flat observation.

    step = acting.policy_step(network.apply, params, obs, key)    # one env: action [N], log_prob, value [N]
    roll = acting.rollout(env, acting.greedy_policy(network, params), key, steps=50, num_envs=4)

``policy_step`` is what evaluation, rendering and cross-play act with: any network whose
``apply(params, obs)`` returns ``(logits [N, A], value [N], aux)`` with ``aux["comm_graph"]`` [N, N] (the
PPO GNN and MAAC's module both do). ``rollout`` is the one loop that steps a batch of envs with a
policy and records what evaluation and the video need. ``flat_obs`` is the per-agent flat observation of
MAAC's networks and the PettingZoo wrapper.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from swarm_mjx import wrappers
from swarm_mjx.env import Obs

Policy = Callable[[Any, jax.Array], Any]
"""``policy(obs, key) -> actions`` or ``-> (actions, attention)``: obs batched [B, ...]; actions [B, N]
(int32) or [B, N, 2] (float32); attention [B, N, N], row i the weights agent i puts on each agent (or any
pytree of arrays, recorded as it is: ``evaluate`` adds one env's per-head weights)."""


def flat_obs(obs: Obs) -> jax.Array:
    """[..., N, 4 + M * F] float32: ``self`` [..., N, 4] then ``entities`` [..., N, M, F] row-major."""
    ent = jnp.asarray(obs.entities, jnp.float32)
    return jnp.concatenate([jnp.asarray(obs.self, jnp.float32), ent.reshape(*ent.shape[:-2], -1)], axis=-1)


class Step(NamedTuple):
    """One policy step of one env's N agents."""

    action: jax.Array  # [N] int32
    log_prob: jax.Array  # [N] log pi(action | o_i)
    value: jax.Array  # [N]
    attention: jax.Array  # [N, N] the communication graph, row i agent i's weights


def policy_step(apply_fn, params, obs: Obs, key: jax.Array | None = None) -> Step:
    """Act in one env (``obs`` leaves [N, ...]): sample with ``key``, or the greedy action without one."""
    logits, value, aux = apply_fn(params, obs)
    if key is None:
        action = jnp.argmax(logits, axis=-1).astype(jnp.int32)
    else:
        action = jax.random.categorical(key, logits).astype(jnp.int32)
    log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[..., None], axis=-1)[..., 0]
    return Step(action, log_prob, value, aux["comm_graph"])


def greedy_policy(network, params) -> Policy:
    """``policy(obs, key) -> (actions [..., N], comm_graph [..., N, N])``, greedy, for any batch axes."""

    def policy(obs, key):
        del key
        fn = lambda o: policy_step(network.apply, params, o)
        for _ in range(obs.self.ndim - 2):
            fn = jax.vmap(fn)
        step = fn(obs)
        return step.action, step.attention

    return policy


def sampled_policy(network, params) -> Policy:
    """``greedy_policy``'s signature, the actions sampled from the policy (what training acts with)."""

    def policy(obs, key):
        fn = lambda o, k: policy_step(network.apply, params, o, k)
        batch = obs.self.shape[:-2]
        keys = jax.random.split(key, math.prod(batch)).reshape(*batch, *key.shape)
        for _ in batch:
            fn = jax.vmap(fn)
        step = fn(obs, keys)
        return step.action, step.attention

    return policy


def make_policy(network, params, sampled: bool = False) -> Policy:
    """``greedy_policy``, or with ``sampled`` ``sampled_policy``."""
    return (sampled_policy if sampled else greedy_policy)(network, params)


class Rollout(NamedTuple):
    """A batched rollout as host arrays, one entry per control step t (frame t shows the state that
    action t was taken in; ``reward`` etc. are that action's outcome)."""

    qpos: np.ndarray  # [T, B, nq]
    mocap_pos: np.ndarray  # [T, B, nmocap, 3]
    episode_step: np.ndarray  # [T, B] int32, steps already taken in the episode at frame t
    reward: np.ndarray  # [T, B, N]
    terminated: np.ndarray  # [T, B] bool
    truncated: np.ndarray  # [T, B] bool
    metrics: dict[str, np.ndarray]  # each [T, B]
    attention: Any  # [T, B, N, N] (or the policy's pytree, each leaf with a leading T), when the policy returns it
    alive: np.ndarray  # [T, B] bool: frame t is in each env's first episode (it had not ended before t)
    pos: np.ndarray  # [T, B, N, 2] agent positions as observed (soccer: in each team's own frame)


def rollout(env, policy: Policy, key: jax.Array, steps: int, num_envs: int = 1, auto_reset: bool = True) -> Rollout:
    """Run ``policy`` for ``steps`` control steps in ``num_envs`` copies of ``env``.

    With ``auto_reset`` an ended episode starts the next one (what a video shows); without, each env plays
    one episode and ``alive`` marks its steps (what evaluation counts). The loop is one jitted
    ``lax.scan``, so ``policy`` must be traceable. Returns host arrays [T, B, ...].
    """
    run = jax.jit(lambda k: records(env, policy, k, steps, num_envs, auto_reset))
    return Rollout(**jax.device_get(run(key)))  # numpy arrays; attention stays None without one


def records(env, policy: Policy, key: jax.Array, steps: int, num_envs: int = 1, auto_reset: bool = True) -> dict:
    """``rollout``'s loop, traceable (inside a caller's ``jit``/``vmap``): ``Rollout``'s fields as a dict of
    device arrays [T, B, ...]."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    batched = wrappers.batch(env, num_envs, auto_reset=auto_reset)

    def one(carry, key):
        state, alive = carry
        out = policy(state.obs, key)
        actions, attention = out if isinstance(out, tuple) else (out, None)
        nxt = batched.step(state, actions)
        rec = {
            "qpos": state.data.qpos,
            "mocap_pos": state.data.mocap_pos,
            "episode_step": state.info["step"],
            "reward": nxt.reward,
            "terminated": nxt.terminated,
            "truncated": nxt.truncated,
            "metrics": nxt.metrics,
            "attention": attention,
            "alive": alive,
            "pos": state.obs.self[..., :2],
        }
        return (nxt, alive & ~(nxt.terminated | nxt.truncated)), rec

    k_reset, k_steps = jax.random.split(key)
    state = batched.reset(k_reset)
    _, recs = jax.lax.scan(one, (state, jnp.ones(num_envs, bool)), jax.random.split(k_steps, steps))
    return recs
