"""PPO in JAX for the swarm scenes: ``make_train(config, env, network) -> Trainer``.

The rollout-and-update loop is jitted whole: ``Trainer.update(state)`` runs ``updates_per_call``
updates (``lax.scan`` over updates, rollout steps, epochs and minibatches) with no Python inside, and
``jax.vmap`` over a leading seed axis trains several seeds in one call. The CLI calls it in chunks only
to log, checkpoint and handle signals between them.

Shapes: T rollout steps, B environments, N agents, A actions. Every agent of a team shares the network's
parameters; in soccer the two teams share them too (self-play), which the mirrored observations allow.
Minibatches are drawn over (step, env) pairs, so each sample carries one environment's whole agent graph.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from swarm_mjx import wrappers
from swarm_mjx.env import Obs
from swarm_mjx.nn import attention_sparsity


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (the SPEC's learner); sizes of the batch are static."""

    num_envs: int = 2048
    """Environments stepped in parallel (B)."""
    num_steps: int = 32
    """Rollout steps per environment per update (T)."""
    total_steps: int = 20_000_000
    """Environment steps (B x T x updates) to train for."""
    update_epochs: int = 4
    num_minibatches: int = 8
    learning_rate: float = 3e-4
    anneal_lr: bool = False
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    max_grad_norm: float = 0.5
    normaliser_lr_scale: float = 1.0
    """The adaptive normalisers' parameters (every ``AdaptiveSparsemax``: phi_1, phi_2, psi, gamma) learn at
    this fraction of ``learning_rate``; 1.0 (the paper): one learning rate for all. Below 1 slows how fast
    the normaliser can sharpen a row to one-hot, where sparsemax passes no gradient to the attention's
    scores (docs/RESULTS.md); 0 freezes it at its initialisation."""
    reward_scale: float = 0.1
    """Rewards are multiplied by this for learning (logged rewards stay raw): returns of O(1) keep the
    value loss from swamping the shared trunk's clipped gradient."""
    final_value_fraction: float = 0.125
    """Per rollout step, the values of the final observations of the envs whose episode ended are computed
    in chunks of this fraction of the envs (``final_values``; one chunk unless more ended). 1.0: the
    network runs on every env's final observation, a second forward per step."""

    stagger_episodes: bool = True
    """Start each env's first episode at a random step of its time limit (a shorter first episode), so
    that rollouts see every phase of an episode from the first update on. False: all envs start together
    (every ``episode_length`` steps they all reset at once, and a rollout's rewards depend on its phase)."""

    @property
    def final_value_capacity(self) -> int:
        return max(1, math.ceil(self.final_value_fraction * self.num_envs))

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // self.steps_per_update)

    def validate(self) -> None:
        if not (self.normaliser_lr_scale >= 0 and math.isfinite(self.normaliser_lr_scale)):
            raise ValueError(f"normaliser_lr_scale must be a finite number >= 0, got {self.normaliser_lr_scale}")
        if not 0 < self.final_value_fraction <= 1:
            raise ValueError(f"final_value_fraction must be in (0, 1], got {self.final_value_fraction}")
        if self.num_envs * self.num_steps % self.num_minibatches:
            raise ValueError(
                f"num_envs * num_steps ({self.num_envs * self.num_steps}) must be divisible by "
                f"num_minibatches ({self.num_minibatches})"
            )


class Transition(NamedTuple):
    obs: Obs  # leaves [T, B, N, ...]
    action: jax.Array  # [T, B, N]
    log_prob: jax.Array  # [T, B, N]
    value: jax.Array  # [T, B, N]
    next_value: jax.Array  # [T, B, N] value of the step's last observation (bootstraps truncation)
    reward: jax.Array  # [T, B, N]
    terminated: jax.Array  # [T, B]
    done: jax.Array  # [T, B] terminated or truncated
    sparsity: jax.Array  # [T] fraction of exact zeros in the allowed attention weights


class RunnerState(NamedTuple):
    params: Any
    opt_state: Any
    env_state: Any
    key: jax.Array
    update: jax.Array  # int32 updates done


class Batch(NamedTuple):
    obs: Obs
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    advantage: jax.Array
    target: jax.Array


def compute_gae(reward, value, next_value, terminated, done, gamma: float, lam: float):
    """Generalised advantage estimation with bootstrapping on truncation.

    Args:
      reward, value, next_value: [T, B, N]. ``next_value[t]`` is V of the observation that ended step
        t: the next step's observation, or the episode's final observation when step t ended it.
      terminated, done: [T, B] bool. A terminated step bootstraps from nothing; a truncated one
        (done but not terminated) bootstraps from ``next_value``; neither carries the advantage over
        into the next episode.
    Returns:
      (advantages, returns), each [T, B, N].
    """
    term = terminated[..., None].astype(reward.dtype)
    cont = 1.0 - done[..., None].astype(reward.dtype)
    delta = reward + gamma * (1.0 - term) * next_value - value

    def back(adv_next, x):
        d, c = x
        adv = d + gamma * lam * c * adv_next
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros_like(delta[0]), (delta, cont), reverse=True)
    return adv, adv + value


def ppo_loss(params, apply_fn, batch: Batch, cfg: PPOConfig):
    """Clipped policy and value losses and the entropy bonus over a minibatch [M, N, ...]."""
    logits, value, _ = jax.vmap(lambda o: apply_fn(params, o))(batch.obs)
    log_p = jax.nn.log_softmax(logits)
    log_prob = jnp.take_along_axis(log_p, batch.action[..., None], axis=-1)[..., 0]
    ratio = jnp.exp(log_prob - batch.log_prob)
    adv = (batch.advantage - batch.advantage.mean()) / (batch.advantage.std() + 1e-8)
    policy_loss = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - cfg.clip_eps, 1 + cfg.clip_eps) * adv).mean()
    v_clipped = batch.value + jnp.clip(value - batch.value, -cfg.clip_eps, cfg.clip_eps)
    value_loss = 0.5 * jnp.maximum((value - batch.target) ** 2, (v_clipped - batch.target) ** 2).mean()
    entropy = -(jnp.exp(log_p) * log_p).sum(-1).mean()
    total = policy_loss + cfg.vf_coef * value_loss - cfg.ent_coef * entropy
    stats = {
        "loss/policy": policy_loss,
        "loss/value": value_loss,
        "loss/entropy": entropy,
        "loss/approx_kl": ((ratio - 1) - jnp.log(ratio)).mean(),
        "loss/clip_frac": (jnp.abs(ratio - 1) > cfg.clip_eps).mean(),
    }
    return total, stats


def skip_if_not_finite(inner: optax.GradientTransformation) -> optax.GradientTransformationExtraArgs:
    """``inner``, but a step whose gradients, updates or resulting params hold a NaN or inf is skipped.

    A skipped step returns zero updates and keeps ``inner``'s state. ``optax.apply_if_finite`` checks the
    gradients only, so a NaN learning rate (finite gradients, NaN updates) or an update that overflows the
    params would still reach them. The state is optax's ``ApplyIfFiniteState``: ``notfinite_count``
    (consecutive skips), ``last_finite``, ``total_notfinite``, ``inner_state``.
    """

    def init(params):
        zero = jnp.zeros([], jnp.int32)
        return optax.ApplyIfFiniteState(zero, jnp.array(True), zero, inner.init(params))

    def update(grads, state, params=None, **extra_args):
        updates, inner_state = inner.update(grads, state.inner_state, params, **extra_args)
        checked = (grads, updates) if params is None else (grads, updates, optax.apply_updates(params, updates))
        ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(checked)]))
        updates = jax.tree.map(lambda u: jnp.where(ok, u, jnp.zeros_like(u)), updates)
        inner_state = jax.tree.map(lambda new, old: jnp.where(ok, new, old), inner_state, state.inner_state)
        skipped = (~ok).astype(jnp.int32)
        return updates, optax.ApplyIfFiniteState(
            notfinite_count=(state.notfinite_count + 1) * skipped,
            last_finite=ok,
            total_notfinite=state.total_notfinite + skipped,
            inner_state=inner_state,
        )

    return optax.GradientTransformationExtraArgs(init, update)


def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
    """Adam after global-norm clipping; a step with non-finite gradients, updates or params is skipped."""
    lr = cfg.learning_rate
    if cfg.anneal_lr:
        total = cfg.num_updates * cfg.update_epochs * cfg.num_minibatches
        lr = optax.linear_schedule(cfg.learning_rate, 0.0, total)
    steps = [optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr, eps=1e-5)]
    if cfg.normaliser_lr_scale != 1.0:  # Adam's step is invariant to the gradient's scale: scale the step
        steps.append(optax.masked(optax.scale(cfg.normaliser_lr_scale), _normaliser_leaves))
    return skip_if_not_finite(optax.chain(*steps))


def _normaliser_leaves(params):
    """True on the leaves inside an adaptive normaliser (``AdaptiveSparsemax`` submodules named ``normaliser``)."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: any(getattr(k, "key", None) == "normaliser" for k in path), params
    )


class Trainer(NamedTuple):
    """What ``make_train`` returns. All functions are pure; ``init`` and ``update`` are jitted."""

    config: PPOConfig
    env: Any  # the batched, auto-resetting env
    network: nn.Module
    optimizer: optax.GradientTransformation
    init: Any  # key -> RunnerState
    update: Any  # RunnerState -> (RunnerState, metrics); ``updates_per_call`` updates
    updates_per_call: int
    phases: Any  # Phases: one update's parts, each jitted on its own (for profiling)


class Phases(NamedTuple):
    """One update split into its parts, each its own jitted function: ``update`` is their composition."""

    collect: Any  # runner -> (runner, Transition, states)
    advantages: Any  # Transition -> Batch
    learn: Any  # (runner, Batch) -> (runner, stats)


def final_values(apply_fn, params, final_obs, done, capacity: int) -> jax.Array:
    """Values ``[B, N]`` of ``final_obs`` where ``done`` [B] (0 elsewhere), at the cost of ``capacity`` envs
    per chunk rather than B: the done envs are gathered in chunks of that size, evaluated and scattered back,
    as many chunks as there are done envs (usually one). No ``lax.cond``: under ``vmap`` (seeds) a cond
    becomes a select that would run both branches; a ``while_loop`` runs the largest member's chunk count."""
    num_envs = done.shape[0]

    def value_of(obs):
        return jax.vmap(lambda o: apply_fn(params, o))(obs)[1]

    if capacity >= num_envs:
        return value_of(final_obs)
    rank = jnp.cumsum(done) - 1  # each done env's position among the done ones

    def chunk(carry):
        start, out = carry
        (idx,) = jnp.nonzero(done & (rank >= start), size=capacity, fill_value=num_envs)  # padding: out of range
        values = value_of(jax.tree.map(lambda x: x[jnp.minimum(idx, num_envs - 1)], final_obs))
        return start + capacity, out.at[idx].set(values, mode="drop")

    out = jnp.zeros((num_envs, final_obs.self.shape[1]), jnp.float32)
    return jax.lax.while_loop(lambda c: c[0] < done.sum(), chunk, (jnp.zeros((), rank.dtype), out))[1]


def rollout(runner: RunnerState, env, apply_fn, num_steps: int, final_value_capacity: int | None = None):
    """Collect ``num_steps`` steps from every env with the current policy. Returns (runner, Transition, states).

    One network call per step on the B observations; ``next_value`` of step t is the value of step t+1's
    observation (the same observation where the episode goes on) and, where step t ended an episode, the
    value of its final observation, evaluated for the done envs only (``final_values``; ``None``: all B).
    """
    num_envs = runner.env_state.obs.self.shape[0]
    capacity = num_envs if final_value_capacity is None else final_value_capacity

    def policy(obs):
        return jax.vmap(lambda o: apply_fn(runner.params, o))(obs)

    def one(carry, _):
        env_state, key = carry
        key, k_act = jax.random.split(key)
        logits, value, aux = policy(env_state.obs)
        action = jax.random.categorical(k_act, logits).astype(jnp.int32)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[..., None], axis=-1)[..., 0]
        nxt = env.step(env_state, action)
        done = nxt.terminated | nxt.truncated
        final_value = final_values(apply_fn, runner.params, nxt.info["final_obs"], done, capacity)
        sparsity = attention_sparsity(aux["agent_attention"], aux["agent_mask"]) if "agent_attention" in aux else 0.0
        tr = Transition(env_state.obs, action, log_prob, value, final_value, nxt.reward, nxt.terminated, done, sparsity)
        return (nxt, key), (tr, nxt)

    (env_state, key), (traj, states) = jax.lax.scan(one, (runner.env_state, runner.key), None, num_steps)
    _, last_value, _ = policy(env_state.obs)
    following = jnp.concatenate([traj.value[1:], last_value[None]])
    traj = traj._replace(next_value=jnp.where(traj.done[..., None], traj.next_value, following))
    return runner._replace(env_state=env_state, key=key), traj, states


def update_epoch(params, opt_state, key, batch: Batch, apply_fn, optimizer, cfg: PPOConfig):
    """One pass over ``batch`` (leaves [S, N, ...], S = T*B samples) in shuffled minibatches."""
    perm = jax.random.permutation(key, batch.action.shape[0])
    shaped = jax.tree.map(lambda x: x[perm].reshape(cfg.num_minibatches, -1, *x.shape[1:]), batch)

    def one(carry, mb):
        params, opt_state = carry
        (_, stats), grads = jax.value_and_grad(ppo_loss, has_aux=True)(params, apply_fn, mb, cfg)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        stats["grad_norm"] = optax.tree.norm(grads)
        return (params, opt_state), stats

    (params, opt_state), stats = jax.lax.scan(one, (params, opt_state), shaped)
    return params, opt_state, jax.tree.map(jnp.mean, stats)


def episode_metrics(done, info: dict, metrics: dict) -> dict:
    """Means over the episodes that ended in a rollout (NaN where none did).

    ``done`` [T, B]; ``info`` and ``metrics`` the auto-reset env's, stacked over the rollout. A metric is its
    value at the episode's last step: ``episode/in_place`` is the fraction of agents in place as it ended.
    """
    done = done.astype(jnp.float32)
    count = done.sum()
    per = lambda x: jnp.where(count > 0, (x * done).sum() / jnp.maximum(count, 1), jnp.nan)  # noqa: E731
    out = {
        "episodes": count,
        "episode/return": per(info["final_return"].mean(-1)),
        "episode/length": per(info["final_length"].astype(jnp.float32)),
    }
    for k in ("success", "in_place", "goal_red", "goal_blue", "unstable"):
        if k in metrics:
            out[f"episode/{k}"] = per(metrics[k])
    return out


def make_train(config: PPOConfig, env, network: nn.Module, updates_per_call: int = 1) -> Trainer:
    """Build the trainer for ``env`` (an unbatched SwarmEnv) and ``network`` (a flax module).

    ``trainer.init(key)`` makes a RunnerState; ``trainer.update(state)`` runs ``updates_per_call``
    updates and returns per-update metrics [updates_per_call]. Both vmap over a leading seed axis.
    """
    config.validate()
    benv = wrappers.batch(env, config.num_envs)
    optimizer = make_optimizer(config)
    apply_fn = network.apply
    first_team = np.asarray(env.team) == 0

    def init(key) -> RunnerState:
        k_env, k_net, key = jax.random.split(key, 3)
        env_state = benv.reset(k_env)
        if config.stagger_episodes:
            # Each env's first episode starts at a random step of the time limit, so that episode phases
            # are spread out from the first update on (not all envs resetting together every 50 steps).
            k_env, k_step = jax.random.split(k_env)
            step0 = jax.random.randint(k_step, (config.num_envs,), 0, env.config.episode_length, jnp.int32)
            env_state = env_state.replace(info={**env_state.info, "step": step0})
        one_obs = jax.tree.map(lambda x: x[0], env_state.obs)
        params = network.init(k_net, one_obs)
        return RunnerState(params, optimizer.init(params), env_state, key, jnp.zeros((), jnp.int32))

    def collect(runner: RunnerState):
        return rollout(runner, benv, apply_fn, config.num_steps, config.final_value_capacity)

    def advantages(traj: Transition) -> Batch:
        adv, target = compute_gae(
            traj.reward * config.reward_scale,
            traj.value,
            traj.next_value,
            traj.terminated,
            traj.done,
            config.gamma,
            config.gae_lambda,
        )
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731  [T, B, ...] -> [T*B, ...]
        return Batch(
            jax.tree.map(flat, traj.obs),
            flat(traj.action),
            flat(traj.log_prob),
            flat(traj.value),
            flat(adv),
            flat(target),
        )

    def learn(runner: RunnerState, batch: Batch):
        def epoch(carry, key):
            params, opt_state = carry
            params, opt_state, stats = update_epoch(params, opt_state, key, batch, apply_fn, optimizer, config)
            return (params, opt_state), stats

        key, sub = jax.random.split(runner.key)
        (params, opt_state), stats = jax.lax.scan(
            epoch, (runner.params, runner.opt_state), jax.random.split(sub, config.update_epochs)
        )
        return RunnerState(params, opt_state, runner.env_state, key, runner.update + 1), stats

    def one_update(runner: RunnerState, _):
        runner, traj, states = collect(runner)
        runner, stats = learn(runner, advantages(traj))
        metrics = {
            **jax.tree.map(jnp.mean, stats),
            **episode_metrics(traj.done, states.info, states.metrics),
            # Team 0's side: soccer's rewards are zero-sum, so a mean over both teams is always 0.
            "reward_per_step": traj.reward[..., first_team].mean(),
            "attention_sparsity": traj.sparsity.mean(),
            "skipped_updates": runner.opt_state.notfinite_count.astype(jnp.float32),
        }
        return runner, metrics

    def update(runner: RunnerState):
        return jax.lax.scan(one_update, runner, None, updates_per_call)

    phases = Phases(jax.jit(collect), jax.jit(advantages), jax.jit(learn))
    return Trainer(config, benv, network, optimizer, jax.jit(init), jax.jit(update), updates_per_call, phases)
