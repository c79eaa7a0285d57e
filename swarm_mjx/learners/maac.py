"""MAAC, actor-attention-critic (Iqbal & Sha, 2019), in JAX: ``make_train(config, env, network) -> Trainer``.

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
import functools
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from swarm_mjx import wrappers
from swarm_mjx.acting import flat_obs
from swarm_mjx.env import Obs
from swarm_mjx.learners import base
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
    learning_starts: int | None = None
    """No gradient step until the buffer holds this many transitions; None: one batch (the original's),
    at most the buffer."""
    pi_lr: float = 1e-3
    q_lr: float = 1e-3
    tau: float = 1e-3
    """Soft target update: theta' <- tau theta + (1 - tau) theta', after every gradient step."""
    gamma: float = 0.99
    reward_scale: float = 100.0
    """The entropy temperature is alpha = 1 / reward_scale, against rewards standardised over the buffer."""
    normalize_rewards: bool = True
    """Standardise sampled rewards with the mean and std of every reward in the buffer (the original's)."""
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
    def warmup(self) -> int:
        """Transitions in the buffer before the first gradient step (``learning_starts`` resolved)."""
        if self.learning_starts is not None:
            return self.learning_starts
        return min(self.batch_size, self.buffer_size)

    @property
    def steps_per_update(self) -> int:
        """Transitions collected per round (one row of metrics)."""
        return self.num_envs * self.rollout_steps

    @property
    def num_updates(self) -> int:
        """Rounds to train for."""
        return max(1, self.total_steps // self.steps_per_update)

    def validate(self) -> None:
        for name in ("num_envs", "rollout_steps", "gradient_steps", "total_steps", "buffer_size", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.learning_starts is not None and self.learning_starts < 0:
            raise ValueError(f"learning_starts must be >= 0 or None, got {self.learning_starts}")
        if self.steps_per_update > self.buffer_size:
            raise ValueError(
                f"a round's num_envs * rollout_steps ({self.steps_per_update}) must fit the buffer ({self.buffer_size})"
            )


@dataclasses.dataclass(frozen=True)
class MAACNetwork:
    """MAAC's actor and critic sizes (the original's: 128 wide, 4 heads)."""

    label = "maac"
    """The run's name for this network (run folders, plots, cross-play)."""

    policy_hidden: int = 128
    """Width of the policy MLP."""
    critic_hidden: int = 128
    """Width of the critic's encoders and attention."""
    attend_heads: int = 4
    """Attention heads; each has critic_hidden / attend_heads dimensions (128 / 4 = 32)."""

    def validate(self) -> None:
        for name in ("policy_hidden", "critic_hidden", "attend_heads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.critic_hidden % self.attend_heads:
            raise ValueError(f"critic_hidden ({self.critic_hidden}) must divide by attend_heads ({self.attend_heads})")

    def build(self, env) -> MAAC:
        """The MAAC module for ``env``'s action count; with a team relation where the scene has teams."""
        self.validate()
        return MAAC(
            num_actions=env.num_actions,
            policy_hidden=self.policy_hidden,
            critic_hidden=self.critic_hidden,
            heads=self.attend_heads,
            team_relation=env.num_teams > 1,
        )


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


# ----- losses and updates ---------------------------------------------------------------------------
def soft_update(target, online, tau: float):
    """theta' <- tau theta + (1 - tau) theta', leaf by leaf."""
    return optax.incremental_update(online, target, tau)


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
    finite = lambda tx: optax.apply_if_finite(tx, max_consecutive_errors=1_000_000)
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


def make_train(config: MAACConfig, env, network: MAACNetwork, updates_per_call: int = 1) -> Trainer:
    """Build the MAAC trainer for ``env`` (an unbatched SwarmEnv) with the networks ``network`` sizes.

    ``trainer.init(key)`` makes a RunnerState (empty buffer); ``trainer.update(state)`` runs
    ``updates_per_call`` rounds and returns per-round metrics [updates_per_call] (loss statistics are
    NaN until the buffer holds ``learning_starts`` transitions). Both vmap over a leading seed axis.
    """
    config.validate()
    benv = wrappers.batch(env, config.num_envs)
    network = network.build(env)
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
        ready = buffer.size >= config.warmup
        learner = jax.tree.map(lambda a, b: jnp.where(ready, a, b), after, before)
        ends = episode_metrics(done, info, env_metrics)
        metrics = {
            **{k: jnp.where(ready, v.mean(), jnp.nan) for k, v in stats.items()},
            **ends,
            "reward_per_step": traj.reward[..., env.first_team].mean(),  # team 0 (soccer's rewards are zero-sum)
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


def make_learner(config: MAACConfig, network: MAACNetwork, env) -> base.Learner:
    config.validate()

    @functools.cache
    def make_update(k: int):
        return make_train(config, env, network, k).update

    trainer = make_train(config, env, network)
    spu, n = config.steps_per_update, config.num_updates

    def portable(runner: RunnerState) -> RunnerState:
        return checkpointable(runner)._replace(env_state=None)

    def warm_start(runner: RunnerState, params) -> RunnerState:
        return runner._replace(params=params, target_params=params)

    return base.Learner(
        trainer.network, trainer.init, make_update, checkpointable, portable, None, spu, n, None, warm_start
    )


SPEC = base.LearnerSpec("maac", MAACConfig, MAACNetwork, make_learner)
