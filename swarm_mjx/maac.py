"""MAAC, actor-attention-critic (Iqbal & Sha, 2019), in JAX: ``make_train(config, env) -> Trainer``.

Off-policy soft actor-critic with one centralised attention critic and decentralised categorical
policies. Every agent shares the actor's and the critic's parameters (soccer: both teams too, by
self-play over the mirrored observations). The replay buffer lives on the device as fixed-size arrays, and
``Trainer.update(state)`` runs ``updates_per_call`` rounds of collect-then-learn with no Python inside:
each round steps the B environments ``rollout_steps`` times with the stochastic policy, inserts the
B x rollout_steps transitions, then takes ``gradient_steps`` (critic, policy, soft target) steps on
uniformly sampled minibatches. ``jax.vmap`` over a leading seed axis trains several seeds at once.

Shapes: B environments (or a minibatch), N agents, D = 4 + M * F flat observation (``obs.self`` then
``obs.entities``, the PettingZoo layout), A actions, H heads of d = critic_hidden / H dimensions.

Critic, for agent i with observation o_i and action a_i (one-hot)::

    e_i = lrelu(W_sa [o_i || a_i]),   s_i = lrelu(W_s o_i)                      encoders
    logit^h_ij = (S^h s_i) . (K^h e_j),   j != i and adjacency[i, j]            selectors, keys: no bias
    w^h_ij = softmax_j(logit^h_ij / sqrt(d)),   x^h_i = sum_j w^h_ij lrelu(V^h e_j + b^h)
    Q_i(o, (., a_-i)) = W_2 lrelu(W_1 [s_i || x^1_i .. x^H_i])                  [A]: every own action

Because agent i's own action enters only through the row of Q_i it picks, one critic call gives
Q_i(o, (a', a_-i)) for all a', and with it MAAC's counterfactual baseline.

The module ``MAAC`` also serves evaluation: ``apply(params, obs) -> (logits [N, A], value [N], aux)``
with ``value_i = sum_a pi(a | o_i) Q_i(o, (a, greedy a_-i))`` and ``aux["comm_graph"]`` [N, N] the
critic's attention under the greedy joint action, averaged over heads (zero on the diagonal and on
pairs the adjacency forbids), so ``evaluate``, cross-play and the video treat it like PPO's network.
"""

from __future__ import annotations

import dataclasses
from datetime import datetime
from pathlib import Path
from typing import Any, Literal, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

import swarm_mjx
from swarm_mjx import wrappers
from swarm_mjx.env import Obs
from swarm_mjx.nn import masked_softmax
from swarm_mjx.ppo import episode_metrics


@dataclasses.dataclass(frozen=True)
class MAACConfig:
    """MAAC hyperparameters; defaults are the original's (its 12 rollout threads, 100 steps per update)."""

    num_envs: int = 12
    """Environments stepped in parallel (B); the original's rollout threads."""
    rollout_steps: int = 8
    """Steps per environment between update rounds: B x 8 = 96 transitions, the original's 100."""
    gradient_steps: int = 4
    """Critic + policy + target updates per round (the original: 4 every 100 transitions)."""
    total_steps: int = 1_250_000
    """Environment steps (transitions, summed over envs) to train for; the original: 50k episodes x 25."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions; each holds every agent's (o, a, r, o') and the adjacency."""
    batch_size: int = 1024
    """Transitions per gradient step (each with all N agents)."""
    learning_starts: int = 1024
    """No gradient step until the buffer holds this many transitions (the original: one batch)."""
    pi_lr: float = 1e-3
    q_lr: float = 1e-3
    tau: float = 1e-3
    """Soft target update: theta' <- tau theta + (1 - tau) theta', after every gradient step."""
    gamma: float = 0.99
    reward_scale: float = 100.0
    """The entropy temperature is alpha = 1 / reward_scale, against rewards standardised over the buffer."""
    normalize_rewards: bool = True
    """Standardise sampled rewards with the mean and std of every reward in the buffer (the original's)."""
    policy_hidden: int = 128
    critic_hidden: int = 128
    attend_heads: int = 4
    """Attention heads; each has critic_hidden / attend_heads dimensions (128 / 4 = 32)."""
    attention_reg: float = 1e-3
    """L2 penalty on the critic's (unscaled) attention logits, summed over heads."""
    policy_reg: float = 1e-3
    """L2 penalty on the policy logits (the original's policy regulariser)."""
    critic_weight_decay: float = 1e-3
    """L2 weight decay added to the critic's gradients before Adam, as the original's critic optimiser."""
    q_max_grad_norm: float = 10.0
    pi_max_grad_norm: float = 0.5

    @property
    def alpha(self) -> float:
        return 1.0 / self.reward_scale

    @property
    def steps_per_update(self) -> int:
        """Transitions collected per round (one row of metrics)."""
        return self.num_envs * self.rollout_steps

    @property
    def num_updates(self) -> int:
        """Rounds to train for."""
        return max(1, self.total_steps // self.steps_per_update)

    def validate(self) -> None:
        if self.steps_per_update > self.buffer_size:
            raise ValueError(
                f"a round's num_envs * rollout_steps ({self.steps_per_update}) must fit the buffer ({self.buffer_size})"
            )
        if self.critic_hidden % self.attend_heads:
            raise ValueError(f"critic_hidden ({self.critic_hidden}) must divide by attend_heads ({self.attend_heads})")
        if min(self.num_envs, self.rollout_steps, self.gradient_steps, self.batch_size) < 1:
            raise ValueError("num_envs, rollout_steps, gradient_steps and batch_size must be >= 1")


# ----- replay buffer --------------------------------------------------------------------------------
class Transition(NamedTuple):
    """One environment step of every agent (leaves gain leading axes in a buffer or a batch)."""

    obs: Obs  # self [N, 4], entities [N, M, F], adjacency [N, N], team [N]
    action: jax.Array  # [N] int32
    reward: jax.Array  # [N] float32, raw
    next_obs: Obs  # the step's last observation: the episode's final one when the step ended it
    terminated: jax.Array  # [] bool: no bootstrap (truncation bootstraps from next_obs)


class Buffer(NamedTuple):
    data: Transition  # leaves [C, ...]
    insert: jax.Array  # [] int32, the next slot written
    size: jax.Array  # [] int32, slots filled (<= C)


def buffer_init(example: Transition, capacity: int) -> Buffer:
    """An empty buffer of ``capacity`` transitions shaped like ``example`` (leaves without a leading axis)."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example)
    return Buffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def buffer_add(buffer: Buffer, items: Transition) -> Buffer:
    """Write ``items`` (leaves [K, ...], K <= C) at the insert slot, wrapping around over the oldest."""
    capacity = buffer.data.action.shape[0]
    k = items.action.shape[0]
    if k > capacity:
        raise ValueError(f"cannot add {k} transitions to a buffer of {capacity}")
    idx = (buffer.insert + jnp.arange(k)) % capacity
    data = jax.tree.map(lambda d, x: d.at[idx].set(x), buffer.data, items)
    return Buffer(data, (buffer.insert + k) % capacity, jnp.minimum(buffer.size + k, capacity))


def buffer_sample(buffer: Buffer, key: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` transitions drawn uniformly, with replacement, from the filled slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)


def reward_stats(buffer: Buffer) -> tuple[jax.Array, jax.Array]:
    """Mean and standard deviation of every agent's reward in the filled slots (std 1 if they are all equal)."""
    r = buffer.data.reward  # [C, N]
    live = (jnp.arange(r.shape[0]) < buffer.size)[:, None]
    count = jnp.maximum(buffer.size, 1) * r.shape[1]
    mean = jnp.where(live, r, 0.0).sum() / count
    std = jnp.sqrt(jnp.where(live, (r - mean) ** 2, 0.0).sum() / count)
    return mean, jnp.where(std > 1e-8, std, 1.0)


# ----- networks -------------------------------------------------------------------------------------
def flat_obs(obs: Obs) -> jax.Array:
    """[..., N, 4 + M * F]: ``self`` then ``entities`` row-major, the PettingZoo layout."""
    ent = obs.entities
    return jnp.concatenate([obs.self, ent.reshape(*ent.shape[:-2], -1)], axis=-1)


class Actor(nn.Module):
    """The decentralised policy: a 128-128 leaky-ReLU MLP, ``[..., D] -> logits [..., A]``."""

    num_actions: int
    hidden: int = 128

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for _ in range(2):
            x = nn.leaky_relu(nn.Dense(self.hidden)(x))
        return nn.Dense(self.num_actions)(x)


class CriticOut(NamedTuple):
    q: jax.Array  # [N, A] Q_i(o, (a', a_-i)) for every own action a'
    weights: jax.Array  # [H, N, N] attention of i (row) over j (column); 0 off the mask
    logits: jax.Array  # [H, N, N] selector . key, unscaled (what the L2 penalty acts on)
    mask: jax.Array  # [N, N] bool: adjacency without self


class AttentionCritic(nn.Module):
    """MAAC's centralised critic over one environment's agents (module docstring for the equations).

    ``team_relation`` (soccer) adds a learned, zero-initialised key and value offset per head for pairs
    in different teams: with shared parameters and per-team mirrored frames nothing else tells agent i
    whether j is a teammate (the original's per-agent encoders knew it from the agent's identity).
    """

    num_actions: int
    hidden: int = 128
    heads: int = 4
    team_relation: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, action: jax.Array, adjacency: jax.Array, team: jax.Array) -> CriticOut:
        """x [N, D], action [N] int, adjacency [N, N] bool, team [N] int."""
        n, h = x.shape[0], self.heads
        d = self.hidden // h
        sa = nn.leaky_relu(
            nn.Dense(self.hidden, name="sa_encoder")(jnp.concatenate([x, jax.nn.one_hot(action, self.num_actions)], -1))
        )
        s = nn.leaky_relu(nn.Dense(self.hidden, name="s_encoder")(x))
        # One Dense of width H*d is the H per-head linear maps side by side.
        keys = nn.Dense(h * d, use_bias=False, name="keys")(sa).reshape(n, h, d)
        selectors = nn.Dense(h * d, use_bias=False, name="selectors")(s).reshape(n, h, d)
        values = nn.leaky_relu(nn.Dense(h * d, name="values")(sa)).reshape(n, h, d)
        logits = jnp.einsum("ihd,jhd->hij", selectors, keys)
        mask = adjacency & ~jnp.eye(n, dtype=bool)
        if self.team_relation:
            other = (team[:, None] != team[None, :]).astype(x.dtype)  # [N, N]
            key_off = self.param("opponent_key", nn.initializers.zeros, (h, d))
            value_off = self.param("opponent_value", nn.initializers.zeros, (h, d))
            logits = logits + jnp.einsum("ihd,hd->hi", selectors, key_off)[:, :, None] * other
        weights = masked_softmax(logits / jnp.sqrt(float(d)), mask)
        heads = jnp.einsum("hij,jhd->ihd", weights, values)
        if self.team_relation:
            heads = heads + jnp.einsum("hij,ij->ih", weights, other)[..., None] * value_off
        z = jnp.concatenate([s, heads.reshape(n, h * d)], -1)
        q = nn.Dense(self.num_actions, name="q_out")(nn.leaky_relu(nn.Dense(self.hidden, name="q_hidden")(z)))
        return CriticOut(q, weights, logits, mask)


class MAAC(nn.Module):
    """Actor and critic in one module: variables ``{"params": {"actor": ..., "critic": ...}}``.

    ``apply(v, obs)`` is the evaluation interface (module docstring); ``method="policy"`` gives logits
    [N, A] and ``method="q"`` (with actions [N]) a ``CriticOut``. One environment per call; vmap for more.
    """

    num_actions: int = 5
    policy_hidden: int = 128
    critic_hidden: int = 128
    heads: int = 4
    team_relation: bool = False

    def setup(self):
        self.actor = Actor(self.num_actions, self.policy_hidden)
        self.critic = AttentionCritic(self.num_actions, self.critic_hidden, self.heads, self.team_relation)

    def policy(self, obs: Obs) -> jax.Array:
        return self.actor(flat_obs(obs))

    def q(self, obs: Obs, action: jax.Array) -> CriticOut:
        return self.critic(flat_obs(obs), action, obs.adjacency, obs.team)

    def __call__(self, obs: Obs):
        logits = self.policy(obs)
        out = self.q(obs, jnp.argmax(logits, -1))
        value = (jax.nn.softmax(logits) * out.q).sum(-1)
        return logits, value, {"comm_graph": out.weights.mean(0), "agent_mask": out.mask}


def make_network(env, config: MAACConfig) -> MAAC:
    """The MAAC module for ``env``'s action count and team structure."""
    return MAAC(
        num_actions=env.num_actions,
        policy_hidden=config.policy_hidden,
        critic_hidden=config.critic_hidden,
        heads=config.attend_heads,
        team_relation=len(np.unique(np.asarray(env.team))) > 1,
    )


# ----- losses and updates ---------------------------------------------------------------------------
def soft_update(target, online, tau: float):
    """theta' <- tau theta + (1 - tau) theta', leaf by leaf."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def _pick(x: jax.Array, action: jax.Array) -> jax.Array:
    """x [..., A] at action [...] -> [...]."""
    return jnp.take_along_axis(x, action[..., None], axis=-1)[..., 0]


def policy_loss(logits, action, q_all, alpha: float, logit_reg: float = 0.0):
    """MAAC's entropy-regularised policy gradient with the counterfactual baseline.

    Args:
      logits: [..., A] policy logits (the only input that carries a gradient).
      action: [...] int, actions sampled from the policy.
      q_all: [..., A] Q_i(o, (a', a_-i)) for every own action a' (others at their sampled actions).
    Returns:
      (loss, advantage [...]), where advantage A = Q(a) - sum_a' pi(a') Q(a') and
      loss = mean(log pi(a) * sg(alpha log pi(a) - A)) + logit_reg * mean(logits^2).
    """
    log_p = jax.nn.log_softmax(logits)
    log_pi = _pick(log_p, action)
    baseline = (jnp.exp(log_p) * q_all).sum(-1)
    advantage = _pick(q_all, action) - baseline
    target = jax.lax.stop_gradient(alpha * log_pi - advantage)
    return (log_pi * target).mean() + logit_reg * (logits**2).mean(), advantage


def attention_penalty(logits: jax.Array, mask: jax.Array) -> jax.Array:
    """Sum over heads of the mean squared logit over the allowed pairs; logits [B, H, N, N], mask [B, N, N]."""
    m = mask[:, None]
    per_head = jnp.where(m, logits**2, 0.0).sum((-2, -1)) / jnp.maximum(m.sum((-2, -1)), 1)
    return per_head.sum(-1).mean()


def _with_part(params, part: str, sub):
    return {"params": {**params["params"], part: sub}}


class Learner(NamedTuple):
    params: Any
    target_params: Any
    actor_opt: Any
    critic_opt: Any


def critic_loss(critic_params, learner: Learner, batch: Transition, key, apply_fn, cfg: MAACConfig, r_stats):
    """Soft TD loss of the critic on a minibatch (leaves [B, ...]) plus the attention-logit penalty.

    y_i = r_i + gamma (1 - terminated) (Q'_i(o', a') - alpha log pi'(a'_i | o'_i)), a' ~ pi' (targets).
    """
    pol = jax.vmap(lambda p, o: apply_fn(p, o, method="policy"), (None, 0))
    crit = jax.vmap(lambda p, o, a: apply_fn(p, o, a, method="q"), (None, 0, 0))
    next_logits = pol(learner.target_params, batch.next_obs)
    next_a = jax.random.categorical(key, next_logits).astype(jnp.int32)
    next_q = _pick(crit(learner.target_params, batch.next_obs, next_a).q, next_a)
    soft_next = next_q - cfg.alpha * _pick(jax.nn.log_softmax(next_logits), next_a)
    reward = (batch.reward - r_stats[0]) / r_stats[1] if cfg.normalize_rewards else batch.reward
    cont = 1.0 - batch.terminated.astype(reward.dtype)[:, None]
    y = jax.lax.stop_gradient(reward + cfg.gamma * cont * soft_next)
    out = crit(_with_part(learner.params, "critic", critic_params), batch.obs, batch.action)
    q = _pick(out.q, batch.action)
    td = jnp.mean((q - y) ** 2)
    reg = attention_penalty(out.logits, out.mask)
    stats = {"loss/critic": td, "loss/attention_reg": reg, "q_mean": q.mean(), "target_mean": y.mean()}
    return td + cfg.attention_reg * reg, stats


def make_optimizers(cfg: MAACConfig) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    """(actor, critic) Adam after global-norm clipping; a non-finite gradient skips the step."""
    finite = lambda tx: optax.apply_if_finite(tx, max_consecutive_errors=1_000_000)  # noqa: E731
    actor = optax.chain(optax.clip_by_global_norm(cfg.pi_max_grad_norm), optax.adam(cfg.pi_lr))
    critic = optax.chain(
        optax.clip_by_global_norm(cfg.q_max_grad_norm),
        optax.add_decayed_weights(cfg.critic_weight_decay),
        optax.adam(cfg.q_lr),
    )
    return finite(actor), finite(critic)


def gradient_step(learner: Learner, key, buffer: Buffer, r_stats, apply_fn, optimizers, cfg: MAACConfig):
    """One MAAC step on a fresh minibatch: critic, then the policy against the updated critic, then targets."""
    actor_tx, critic_tx = optimizers
    k_batch, k_next, k_act = jax.random.split(key, 3)
    batch = buffer_sample(buffer, k_batch, cfg.batch_size)
    critic_p = learner.params["params"]["critic"]
    (_, stats), grads = jax.value_and_grad(critic_loss, has_aux=True)(
        critic_p, learner, batch, k_next, apply_fn, cfg, r_stats
    )
    updates, critic_opt = critic_tx.update(grads, learner.critic_opt, critic_p)
    params = _with_part(learner.params, "critic", optax.apply_updates(critic_p, updates))
    stats["grad_norm/critic"] = optax.tree.norm(grads)

    # Every agent's action is sampled from the current policy; the critic then scores each agent's
    # alternatives with the others' sampled actions held fixed.
    pol = jax.vmap(lambda p, o: apply_fn(p, o, method="policy"), (None, 0))
    action = jax.random.categorical(k_act, pol(params, batch.obs)).astype(jnp.int32)
    q_all = jax.vmap(lambda o, a: apply_fn(params, o, a, method="q").q)(batch.obs, action)

    def actor_loss(actor_p):
        logits = pol(_with_part(params, "actor", actor_p), batch.obs)
        loss, adv = policy_loss(logits, action, q_all, cfg.alpha, cfg.policy_reg)
        log_p = jax.nn.log_softmax(logits)
        return loss, {
            "loss/policy": loss,
            "advantage_abs": jnp.abs(adv).mean(),
            "loss/entropy": -(jnp.exp(log_p) * log_p).sum(-1).mean(),
        }

    actor_p = params["params"]["actor"]
    (_, p_stats), grads = jax.value_and_grad(actor_loss, has_aux=True)(actor_p)
    updates, actor_opt = actor_tx.update(grads, learner.actor_opt, actor_p)
    params = _with_part(params, "actor", optax.apply_updates(actor_p, updates))
    stats = {**stats, **p_stats, "grad_norm/policy": optax.tree.norm(grads)}
    target = soft_update(learner.target_params, params, cfg.tau)
    return Learner(params, target, actor_opt, critic_opt), stats


# ----- the jitted loop ------------------------------------------------------------------------------
class RunnerState(NamedTuple):
    params: Any  # MAAC variables: what evaluation and checkpoints load
    target_params: Any
    actor_opt: Any
    critic_opt: Any
    buffer: Buffer  # left out of checkpoints (``checkpointable``)
    env_state: Any
    key: jax.Array
    update: jax.Array  # int32 rounds done


class Trainer(NamedTuple):
    """What ``make_train`` returns. All functions are pure; ``init`` and ``update`` are jitted."""

    config: MAACConfig
    env: Any  # the batched, auto-resetting env
    network: MAAC
    optimizers: tuple  # (actor, critic)
    init: Any  # key -> RunnerState
    update: Any  # RunnerState -> (RunnerState, metrics [updates_per_call])
    updates_per_call: int


def collect(runner: RunnerState, env, apply_fn, num_steps: int):
    """Step every env ``num_steps`` times with actions sampled from the policy.

    Returns (runner, Transition leaves [T, B, ...], done [T, B], per-step ``info`` and ``metrics``).
    """
    policy = jax.vmap(lambda o: apply_fn(runner.params, o, method="policy"))

    def one(carry, _):
        env_state, key = carry
        key, k_act = jax.random.split(key)
        action = jax.random.categorical(k_act, policy(env_state.obs)).astype(jnp.int32)
        nxt = env.step(env_state, action)
        tr = Transition(env_state.obs, action, nxt.reward, nxt.info["final_obs"], nxt.terminated)
        return (nxt, key), (tr, nxt.terminated | nxt.truncated, nxt.info, nxt.metrics)

    (env_state, key), (traj, done, info, metrics) = jax.lax.scan(one, (runner.env_state, runner.key), None, num_steps)
    return runner._replace(env_state=env_state, key=key), traj, done, info, metrics


def make_train(config: MAACConfig, env, updates_per_call: int = 1) -> Trainer:
    """Build the MAAC trainer for ``env`` (an unbatched SwarmEnv).

    ``trainer.init(key)`` makes a RunnerState (empty buffer); ``trainer.update(state)`` runs
    ``updates_per_call`` rounds and returns per-round metrics [updates_per_call] (loss statistics are
    NaN until the buffer holds ``learning_starts`` transitions). Both vmap over a leading seed axis.
    """
    config.validate()
    benv = wrappers.batch(env, config.num_envs)
    network = make_network(env, config)
    optimizers = make_optimizers(config)
    apply_fn = network.apply

    def init(key) -> RunnerState:
        k_env, k_net, key = jax.random.split(key, 3)
        env_state = benv.reset(k_env)
        one_obs = jax.tree.map(lambda x: x[0], env_state.obs)
        params = network.init(k_net, one_obs)
        n = env.n_agents
        example = Transition(one_obs, jnp.zeros(n, jnp.int32), jnp.zeros(n), one_obs, jnp.zeros((), bool))
        opts = [tx.init(params["params"][part]) for tx, part in zip(optimizers, ("actor", "critic"), strict=True)]
        buffer = buffer_init(example, config.buffer_size)
        return RunnerState(params, params, *opts, buffer, env_state, key, jnp.zeros((), jnp.int32))

    def one_round(runner: RunnerState, _):
        runner, traj, done, info, env_metrics = collect(runner, benv, apply_fn, config.rollout_steps)
        flat = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), traj)  # [T, B, ...] -> [T*B, ...]
        buffer = buffer_add(runner.buffer, flat)
        r_stats = reward_stats(buffer)
        key, sub = jax.random.split(runner.key)
        before = Learner(runner.params, runner.target_params, runner.actor_opt, runner.critic_opt)

        def step(learner, k):
            return gradient_step(learner, k, buffer, r_stats, apply_fn, optimizers, config)

        after, stats = jax.lax.scan(step, before, jax.random.split(sub, config.gradient_steps))
        # Before learning starts the round only collects (computed and discarded: vmap-friendly, and cheap).
        ready = buffer.size >= config.learning_starts
        learner = jax.tree.map(lambda a, b: jnp.where(ready, a, b), after, before)
        ends = episode_metrics(done, info, env_metrics)
        metrics = {
            **{k: jnp.where(ready, v.mean(), jnp.nan) for k, v in stats.items()},
            **ends,
            "reward_per_step": traj.reward[..., np.asarray(env.team) == 0].mean(),  # team 0 (zero-sum soccer)
            "buffer_size": buffer.size.astype(jnp.float32),
            "reward_std": r_stats[1],
            "skipped_updates": (learner.actor_opt.notfinite_count + learner.critic_opt.notfinite_count).astype(
                jnp.float32
            ),
        }
        runner = RunnerState(*learner, buffer, runner.env_state, key, runner.update + 1)
        return runner, metrics

    def update(runner: RunnerState):
        return jax.lax.scan(one_round, runner, None, updates_per_call)

    return Trainer(config, benv, network, optimizers, jax.jit(init), jax.jit(update), updates_per_call)


def checkpointable(runner: RunnerState) -> RunnerState:
    """The runner without its replay buffer (up to ~1e6 x N observations): what the run folder saves."""
    return runner._replace(buffer=None)


# ----- the run folder (train/maac_mjx.py) -----------------------------------------------------------
# ``swarm_mjx.train`` and ``runs`` sit above the learners (train imports ppo), so they load on first use.
@dataclasses.dataclass(frozen=True)
class MAACArgs:
    """Train swarm policies with MAAC on MuJoCo MJX. Unset values come from --preset and the machine."""

    scene: Literal["coverage", "formation", "soccer"] = "soccer"
    preset: Literal["default", "smoke"] = "default"
    """default: a long run on a GPU, a few minutes on a CPU; smoke: seconds."""
    n_agents: int | None = None
    """Agents in the scene (soccer: both teams); default: the scene's own."""
    num_envs: int | None = None
    rollout_steps: int | None = None
    gradient_steps: int | None = None
    total_steps: int | None = None
    buffer_size: int | None = None
    batch_size: int | None = None
    hidden: int | None = None
    """Width of the policy and the critic (the original: 128)."""
    episode_length: int | None = None
    """Control steps per episode; default: the scene's own (the original MAAC used 25)."""
    seed: int = 0
    num_seeds: int = 1
    out: Path | None = None
    """Run folder; default runs/<scene>-maac-<time>."""
    eval_episodes: int | None = None
    video: bool = True
    updates_per_call: int | None = None
    """Rounds per jitted call (logging and checkpoints happen between calls)."""


PRESETS = {
    "gpu": dict(
        num_envs=64,
        rollout_steps=25,
        gradient_steps=64,
        total_steps=5_000_000,
        buffer_size=1_000_000,
        batch_size=1024,
        hidden=128,
        eval_episodes=256,
    ),
    "cpu": dict(
        num_envs=12,
        rollout_steps=8,
        gradient_steps=4,
        total_steps=12 * 8 * 200,
        buffer_size=20_000,
        batch_size=256,
        hidden=128,
        eval_episodes=16,
    ),
    "smoke": dict(
        num_envs=4,
        rollout_steps=5,
        gradient_steps=2,
        total_steps=4 * 5 * 4,
        buffer_size=1_000,
        batch_size=32,
        learning_starts=20,
        hidden=32,
        eval_episodes=4,
        n_agents=4,
        episode_length=10,
    ),
}
_CONFIG_FLAGS = ("num_envs", "rollout_steps", "gradient_steps", "total_steps", "buffer_size", "batch_size")


def resolve(args: MAACArgs) -> dict:
    """Every setting of the run, explicit flags over the preset over the defaults; JSON-able."""
    from swarm_mjx import train

    name = args.preset if args.preset != "default" else ("gpu" if train.on_gpu() else "cpu")
    preset = PRESETS[name]
    pick = lambda k: getattr(args, k, None) if getattr(args, k, None) is not None else preset.get(k)  # noqa: E731
    env_kw = {k: pick(k) for k in ("n_agents", "episode_length") if pick(k) is not None}
    swarm_mjx.config_for(args.scene, **env_kw)  # fail early on a bad size
    kw = {k: pick(k) for k in _CONFIG_FLAGS if pick(k) is not None}
    kw["learning_starts"] = min(preset.get("learning_starts", kw.get("batch_size", 1024)), kw.get("buffer_size", 10**9))
    cfg = MAACConfig(**kw, policy_hidden=pick("hidden"), critic_hidden=pick("hidden"))
    cfg.validate()
    per_call = args.updates_per_call or max(1, cfg.num_updates // 20)
    while cfg.num_updates % per_call:
        per_call -= 1
    return {
        "algo": "maac",
        "scene": args.scene,
        "attention": "maac",  # the name train.finish and train/crossplay.py give this run
        "preset": name,
        "env": env_kw,
        "maac": dataclasses.asdict(cfg),
        "seed": args.seed,
        "num_seeds": args.num_seeds,
        "eval_episodes": pick("eval_episodes"),
        "video": args.video,
        "updates_per_call": per_call,
        "small_run": name == "cpu",
    }


def build(settings: dict):
    """(env, network, config, trainer) of a run's settings."""
    env = swarm_mjx.make(settings["scene"], **settings["env"])
    cfg = MAACConfig(**settings["maac"])
    trainer = make_train(cfg, env, settings["updates_per_call"])
    return env, trainer.network, cfg, trainer


def run(args: MAACArgs) -> Path:
    """Train, checkpoint after every jitted chunk, stop cleanly on a signal; then evaluate and film."""
    from swarm_mjx import runs, train

    settings = resolve(args)
    run_dir = args.out or Path("runs") / f"{args.scene}-maac-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    if (run_dir / "checkpoints").exists() and any((run_dir / "checkpoints").iterdir()):
        raise FileExistsError(f"{run_dir} already holds a run; choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    runs.write_json(run_dir / "config.json", settings)
    env, net, cfg, trainer = build(settings)
    if settings["small_run"]:
        print(f"no GPU found: this is a small CPU run ({cfg.total_steps:,} env steps)", flush=True)
    keys = jax.random.split(jax.random.PRNGKey(settings["seed"]), settings["num_seeds"])
    runner = jax.jit(jax.vmap(trainer.init))(keys)
    update = jax.jit(jax.vmap(trainer.update))
    runner, done, stopped = train.train_loop(
        run_dir, settings, cfg, update, runner, runs.Checkpoints(run_dir), checkpointable=checkpointable
    )
    if stopped:
        print(f"stopped at round {done}/{cfg.num_updates} (checkpoint saved; MAAC runs do not resume)", flush=True)
        return run_dir
    train.finish(run_dir, settings, env, net, runner)
    return run_dir


def load_run(run_dir: Path):
    """(env, network, params of seed 0, settings) of a MAAC run folder's latest checkpoint."""
    from swarm_mjx import runs

    settings = runs.read_json(Path(run_dir) / "config.json")
    env, net, _, trainer = build(settings)
    keys = jax.random.split(jax.random.PRNGKey(0), settings["num_seeds"])
    template = checkpointable(jax.eval_shape(jax.vmap(trainer.init), keys))
    template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template)
    runner = runs.Checkpoints(Path(run_dir)).restore(template)
    return env, net, jax.tree.map(lambda x: x[0], runner.params), settings
