"""PPO: GAE by hand, an update that moves and stays finite, NaN gradients rejected, exact resume, learning floor."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import full_optimisation

import swarm_mjx
from swarm_mjx import acting, config, driver, evaluate, ppo, restore, runs
from swarm_mjx.learners import ppo as learners_ppo
from swarm_mjx.nn import make_network

CFG = ppo.PPOConfig(num_envs=4, num_steps=8, num_minibatches=2, update_epochs=2, total_steps=4 * 8 * 4)


def test_gae_matches_hand_computation():
    g, lam = 0.9, 0.8
    # One env, one agent, 4 steps; step 1 truncates (bootstrap from next_value), step 3 terminates.
    r = jnp.array([1.0, 2.0, 0.5, -1.0])[:, None, None]
    v = jnp.array([0.5, 1.0, 0.2, 0.3])[:, None, None]
    nv = jnp.array([1.0, 4.0, 0.3, 9.0])[:, None, None]  # value of each step's final observation
    term = jnp.array([False, False, False, True])[:, None]
    done = jnp.array([False, True, False, True])[:, None]
    adv, ret = ppo.compute_gae(r, v, nv, term, done, g, lam)
    d = [1 + g * 1.0 - 0.5, 2 + g * 4.0 - 1.0, 0.5 + g * 0.3 - 0.2, -1 - 0.3]
    a3 = d[3]
    a2 = d[2] + g * lam * a3
    a1 = d[1]  # episode ended at step 1: nothing flows back across it
    a0 = d[0] + g * lam * a1
    np.testing.assert_allclose(adv[:, 0, 0], [a0, a1, a2, a3], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + v, rtol=1e-6)


@pytest.fixture(scope="module")
def trainer():
    env = swarm_mjx.make("coverage", n_agents=3)
    return ppo.make_train(CFG, env, make_network("sparse", hidden=32))


def test_one_update_changes_params_and_stays_finite(trainer):
    state = trainer.init(jax.random.PRNGKey(0))
    new, metrics = trainer.update(state)
    before, after = jax.tree.leaves(state.params), jax.tree.leaves(new.params)
    assert any(not np.array_equal(a, b) for a, b in zip(before, after, strict=True))
    assert all(np.all(np.isfinite(x)) for x in after)
    assert int(new.update) == 1 and metrics["skipped_updates"][0] == 0
    for k in ("loss/policy", "loss/value", "loss/entropy", "reward_per_step", "attention_sparsity"):
        assert np.isfinite(metrics[k]).all(), k


def test_nan_gradients_never_reach_the_params(trainer):
    params = trainer.init(jax.random.PRNGKey(0)).params
    opt_state = trainer.optimizer.init(params)
    nan_grads = jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), params)
    updates, opt_state = trainer.optimizer.update(nan_grads, opt_state, params)
    new = optax.apply_updates(params, updates)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(new), strict=True):
        np.testing.assert_array_equal(a, b)
    assert int(opt_state.notfinite_count) == 1


@pytest.mark.parametrize(
    ("learning_rate", "param", "grad"),
    [(float("nan"), 0.5, 1.0), (float("inf"), 0.5, 1.0), (1e38, 3e38, -1.0)],
    ids=["nan-lr", "inf-lr", "params-overflow"],
)
def test_non_finite_updates_never_reach_the_params(learning_rate, param, grad):
    """Finite gradients, but updates (a NaN or inf learning rate) or updated params (overflow) that are not:
    the step is skipped and counted, and the optimizer's state is left as it was."""
    tx = ppo.make_optimizer(ppo.PPOConfig(learning_rate=learning_rate))
    params = {"w": jnp.full(3, param, jnp.float32), "b": jnp.zeros(2, jnp.float32)}
    grads = {"w": jnp.full(3, grad, jnp.float32), "b": jnp.ones(2, jnp.float32)}
    state = tx.init(params)
    for step in (1, 2):
        updates, new_state = tx.update(grads, state, params)
        new = optax.apply_updates(params, updates)
        for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(new), strict=True):
            np.testing.assert_array_equal(a, b)
        assert int(new_state.notfinite_count) == step and int(new_state.total_notfinite) == step
        for a, b in zip(jax.tree.leaves(state.inner_state), jax.tree.leaves(new_state.inner_state), strict=True):
            np.testing.assert_array_equal(a, b)  # Adam's moments and step count untouched
        state = new_state
    # A finite step afterwards is applied and resets the consecutive count (not the total).
    good = ppo.make_optimizer(ppo.PPOConfig(learning_rate=1e-3))
    updates, good_state = good.update(grads, state, params)
    assert any(np.any(np.asarray(u) != 0) for u in jax.tree.leaves(updates))
    assert int(good_state.notfinite_count) == 0 and int(good_state.total_notfinite) == 2


@pytest.mark.parametrize("scale", [0.0, 0.1])
def test_normaliser_lr_scale_scales_only_the_normalisers_steps(scale):
    """The adaptive normalisers' parameters step at ``scale`` times the rest's rate (Adam's step from the
    same gradients), every other parameter as with one learning rate; a negative scale is refused."""
    net = make_network("sparse", hidden=16)
    env = swarm_mjx.make("coverage", n_agents=3)
    params = net.init(jax.random.PRNGKey(0), env.reset(jax.random.PRNGKey(1)).obs)
    grads = jax.tree.map(lambda x: jnp.full_like(x, 1e-3), params)
    base = ppo.PPOConfig(learning_rate=1e-3, max_grad_norm=1e9)
    steps = {}
    for s in (1.0, scale):
        tx = ppo.make_optimizer(dataclasses.replace(base, normaliser_lr_scale=s))
        steps[s] = tx.update(grads, tx.init(params), params)[0]
    flat = jax.tree_util.tree_flatten_with_path
    seen = set()
    for (path, one), (_, scaled) in zip(flat(steps[1.0])[0], flat(steps[scale])[0], strict=True):
        inside = "normaliser" in jax.tree_util.keystr(path)
        seen.add(inside)
        np.testing.assert_allclose(scaled, one * (scale if inside else 1.0), rtol=1e-6)
    assert seen == {True, False}  # the sparse network has both kinds
    with pytest.raises(ValueError, match="normaliser_lr_scale"):
        dataclasses.replace(base, normaliser_lr_scale=-1.0).validate()
    # A network without an adaptive normaliser would ignore the setting: refused, not silently unused.
    gnn = learners_ppo.GNNConfig(attention="dense", hidden=16)
    with pytest.raises(ValueError, match="'dense' has none"):
        learners_ppo.make_learner(dataclasses.replace(base, normaliser_lr_scale=scale), gnn, env)
    learners_ppo.make_learner(base, gnn, env)  # the default scale is fine with any network


def test_checkpoint_refuses_nan_params(tmp_path, trainer):
    state = trainer.init(jax.random.PRNGKey(0))
    bad = state._replace(params=jax.tree.map(lambda x: x * jnp.nan, state.params))
    with runs.Checkpoints(tmp_path) as ck, pytest.raises(AssertionError):
        ck.save(1, bad)


def test_resume_is_bitwise_exact(tmp_path, trainer):
    straight = trainer.init(jax.random.PRNGKey(1))
    for _ in range(4):
        straight, _ = trainer.update(straight)
    state = trainer.init(jax.random.PRNGKey(1))
    for _ in range(2):
        state, _ = trainer.update(state)
    with runs.Checkpoints(tmp_path) as ck:
        ck.save(2, state)
    template = trainer.init(jax.random.PRNGKey(99))  # any state of the right structure
    with runs.Checkpoints(tmp_path) as ck:
        state = ck.restore(template)
    # Placed as the run's own arrays (orbax's sharding made the update compile again at every call).
    for a, b in zip(jax.tree.leaves(template), jax.tree.leaves(state), strict=True):
        assert b.sharding == a.sharding and b.committed == a.committed
    compiled = trainer.update._cache_size()
    for _ in range(2):
        state, _ = trainer.update(state)
    assert trainer.update._cache_size() == compiled  # the restored state ran the program already compiled
    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)


def test_mismatched_checkpoint_is_a_clear_error(tmp_path, trainer):
    with runs.Checkpoints(tmp_path) as ck:
        ck.save(1, trainer.init(jax.random.PRNGKey(0)))
    other = ppo.make_train(CFG, swarm_mjx.make("coverage", n_agents=5), make_network("sparse", hidden=32))
    # Found in the step's metadata before any array is read, naming the first array that differs.
    match = r"checkpoints/1 does not match this run's configuration: \S+ is shaped \[.*\], this run's is shaped"
    with runs.Checkpoints(tmp_path) as ck, pytest.raises(ValueError, match=match):
        ck.restore(other.init(jax.random.PRNGKey(0)))


def test_half_written_checkpoint_is_ignored(tmp_path, trainer):
    with runs.Checkpoints(tmp_path) as ck:
        ck.save(1, trainer.init(jax.random.PRNGKey(0)))
    # What a kill mid-save leaves: orbax's temporary folder, never renamed to a step.
    (tmp_path / "checkpoints" / "2.orbax-checkpoint-tmp-123").mkdir()
    with runs.Checkpoints(tmp_path) as ck:
        assert ck.latest() == 1


def test_versus_random_plays_both_colours_beside_two_random_teams():
    cfg = config.preset("ppo", "smoke")  # soccer 2 v 2, 10-step episodes
    env, learner = restore.build(cfg)
    params = learner.init(jax.random.PRNGKey(0)).params
    diagonal = float(np.hypot(2 * env.config.half_x, 2 * env.config.half_y))
    for greedy in (True, False):
        out = evaluate.versus_random(env, learner.network, params, jax.random.PRNGKey(1), episodes=4, greedy=greedy)
        for prefix in ("", "random/"):
            rates = [out[prefix + k] for k in ("win", "loss", "draw")]
            assert all(0 <= r <= 1 for r in rates) and sum(rates) == pytest.approx(1.0)
            assert 0 < out[prefix + "ball_distance"] < diagonal and np.isfinite(out[prefix + "reward_per_step"])
    # Other parameters: the same compiled program (params are data), the random teams' games unchanged.
    other = learner.init(jax.random.PRNGKey(5)).params
    again = evaluate.versus_random(env, learner.network, other, jax.random.PRNGKey(1), episodes=4, greedy=False)
    assert evaluate._versus_program(env, learner.network, 4, False)._cache_size() == 1
    assert {k: v for k, v in again.items() if k.startswith("random/")} == {
        k: v for k, v in out.items() if k.startswith("random/")
    }
    with pytest.raises(ValueError, match="two teams"):
        evaluate.versus_random(swarm_mjx.make("coverage", n_agents=3), learner.network, params, jax.random.PRNGKey(1))
    # The scripted opponent: the team against it, and beside that the scripted team against a random one. It
    # goes for the ball, so its nearest agent keeps closer to the ball than a random team's does.
    scripted = evaluate.versus(env, learner.network, params, jax.random.PRNGKey(1), "scripted", episodes=4)
    for prefix in ("", "scripted/"):
        assert sum(scripted[prefix + k] for k in ("win", "loss", "draw")) == pytest.approx(1.0)
    assert scripted["scripted/ball_distance"] < out["random/ball_distance"], (scripted, out)
    # One compiled program plays both opponents (the opponent is data): greedy, it served random and scripted.
    assert evaluate._versus_program(env, learner.network, 4, True)._cache_size() == 1
    with pytest.raises(ValueError, match="opponent must be one of"):
        evaluate.versus(env, learner.network, params, jax.random.PRNGKey(1), "heuristic")


def test_evaluation_and_cross_play_compile_once_per_network_kind():
    cfg = config.preset("ppo", "smoke")  # soccer 2 v 2, 10-step episodes
    env, learner = restore.build(cfg)
    a, b = (learner.init(jax.random.PRNGKey(s)).params for s in (0, 5))
    first = evaluate.evaluate(env, learner.network, a, jax.random.PRNGKey(1), 3)
    evaluate.evaluate(env, learner.network, b, jax.random.PRNGKey(1), 3)
    assert evaluate._evaluate_program(env, learner.network, 3)._cache_size() == 1
    assert first["episodes"] == 3 and first["attention"].shape == (env.n_agents, env.n_agents)
    rates = [first[k] for k in ("goal_red", "goal_blue", "draw")]
    assert all(0 <= r <= 1 for r in rates) and sum(rates) == pytest.approx(1.0)
    # Three teams of one network kind: nine games, one compiled program; each game's outcomes add up.
    result = evaluate.cross_play(
        env,
        {"a": (learner.network, a), "b": (learner.network, b), "c": (learner.network, a)},
        jax.random.PRNGKey(2),
        episodes=3,
    )
    assert evaluate._match_program(env, learner.network, learner.network, 3)._cache_size() == 1
    assert all(sum(g) == 3 and min(g) >= 0 for row in result["table"].values() for g in row.values())
    assert set(result["scores"]) == {"a", "b", "c"}


class _FixedLogits:
    """A stand-in network: every agent's logits are its params."""

    @staticmethod
    def apply(logits, obs):
        n = obs.self.shape[0]
        return jnp.broadcast_to(logits, (n, logits.shape[0])), jnp.zeros(n), {"comm_graph": jnp.zeros((n, n))}


def test_sampled_policy_draws_each_agent_of_each_env_from_the_policy():
    env = swarm_mjx.make("coverage", n_agents=3)
    obs = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 400)).obs  # [400 envs, 3 agents, ...]
    probs = np.array([0.1, 0.2, 0.3, 0.4, 0.0])
    logits = jnp.log(jnp.asarray(probs) + 1e-12)
    actions, graph = acting.sampled_policy(_FixedLogits, logits)(obs, jax.random.PRNGKey(1))
    assert actions.shape == (400, 3) and graph.shape == (400, 3, 3)
    freq = np.bincount(np.asarray(actions).ravel(), minlength=5) / actions.size
    np.testing.assert_allclose(freq, probs, atol=4 * np.sqrt(0.25 / actions.size))  # 4 sigma of 1,200 draws
    assert len({tuple(a) for a in np.asarray(actions)}) > 30  # envs and agents draw apart, not one shared draw
    again, _ = acting.sampled_policy(_FixedLogits, logits)(obs, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(actions, again)
    greedy, _ = acting.greedy_policy(_FixedLogits, logits)(obs, jax.random.PRNGKey(1))
    assert (np.asarray(greedy) == 3).all()


def test_periodic_evaluation_samples_only_when_asked():
    """``make_periodic(sampled=True)`` (``scripts/transfer_eval.py --sampled``) draws the actions from the
    policy; by default it plays the argmax, here the no-op, so it scores as a team that never pushes."""
    env = swarm_mjx.make("coverage", n_agents=3, episode_length=6)
    logits = jnp.log(jnp.asarray([0.6, 0.1, 0.1, 0.1, 0.1]))
    params, keys = logits[None], jax.random.split(jax.random.PRNGKey(3), 1)  # one seed
    greedy = evaluate.make_periodic(env, _FixedLogits, 8)(params, keys)
    sampled = evaluate.make_periodic(env, _FixedLogits, 8, sampled=True)(params, keys)
    again = evaluate.make_periodic(env, _FixedLogits, 8, sampled=True)(params, keys)

    def one(key):  # the same episodes with a hand-written policy that never pushes
        still = lambda obs, k: jnp.zeros(obs.self.shape[:-1], jnp.int32)  # noqa: E731
        rec = acting.records(env, still, key, env.config.episode_length, 8, auto_reset=False)
        return evaluate._scores(env, evaluate._team0(env, rec))

    still = jax.vmap(one)(keys)
    np.testing.assert_allclose(greedy["reward_per_step"], still["reward_per_step"], rtol=1e-6)
    assert abs(float(sampled["reward_per_step"][0]) - float(still["reward_per_step"][0])) > 1e-3
    np.testing.assert_array_equal(sampled["reward_per_step"], again["reward_per_step"])


def test_cross_play_scores_reproduce_the_paper():
    table = {
        "sparse": {"sparse": (48, 0, 2), "dense": (15, 0, 35), "MAAC": (26, 0, 24)},
        "dense": {"sparse": (9, 1, 40), "dense": (5, 0, 45), "MAAC": (3, 0, 47)},
        "MAAC": {"sparse": (7, 0, 43), "dense": (2, 0, 48), "MAAC": (3, 0, 47)},
    }
    scores = evaluate.scores_from_table(table)
    # The paper's Table II, every margin: win_red 41 / 11 / 9, win_blue -15 / -17 / -29, overall 26 / -6 / -20.
    assert {k: (v["win_red"], v["win_blue"], v["overall"]) for k, v in scores.items()} == {
        "sparse": (41, -15, 26),
        "dense": (11, -17, -6),
        "MAAC": (9, -29, -20),
    }


def _random_episodes(env, num_episodes: int) -> dict:
    """Evaluation's records (one episode per env) of the uniform random policy (key 5, as the trained policies')."""
    act = lambda obs, k: jax.random.randint(k, obs.self.shape[:-1], 0, 5, jnp.int32)  # noqa: E731
    roll = acting.rollout(env, act, jax.random.PRNGKey(5), env.config.episode_length, num_episodes, auto_reset=False)
    return evaluate._team0(env, roll._asdict())


@full_optimisation
def test_success_rate_coverage_2_over_three_seeds():
    """A success rate, not only a reward: three seeds of coverage-2 (50-step episodes, the sparse GNN), trained
    together (vmapped, initialised by the driver's ``init_seeds``), then 30 greedy episodes each, as the
    paper evaluates. The random policy covers both landmarks in no episode."""
    env = swarm_mjx.make("coverage", n_agents=2)
    cfg = ppo.PPOConfig(
        num_envs=16, num_steps=25, num_minibatches=4, update_epochs=4, total_steps=16 * 25 * 80, learning_rate=1e-3
    )
    net = make_network("sparse", hidden=64)
    tr = ppo.make_train(cfg, env, net, updates_per_call=40)
    state = driver.init_seeds(tr.init)(jax.random.split(jax.random.PRNGKey(0), 3))
    update = jax.jit(jax.vmap(tr.update))
    for _ in range(cfg.num_updates // 40):
        state, _ = update(state)
    scores = evaluate.make_periodic(env, net, 30)(state.params, jax.random.split(jax.random.PRNGKey(5), 3))

    random = evaluate._scores(env, _random_episodes(env, 30))
    assert float(random["success_rate"]) == 0.0
    # Seen after these 80 updates (32k env steps per seed), 2-core CPU: 0.57, 0.20, 0.40 (mean 0.39); on 2026-12-21
    # 0.37, 0.57, 0.00 (mean 0.31) with the suite's flags (fusion emitters off) and 0.17, 0.40, 0.03 with XLA's
    # defaults. A seed's score moves with XLA's code generation, hence a mean and two seeds, not every seed.
    success = np.asarray(scores["success_rate"])
    assert success.mean() >= 0.15 and (success > 0).sum() >= 2, success
    # The float32 learning floor: every seed's reward per step (negative distances) cuts the random policy's
    # by at least 25% (seen: -0.45, -0.47, -0.46 against -1.03).
    rps = np.asarray(scores["reward_per_step"])
    assert (rps > 0.75 * float(random["reward_per_step"])).all(), (rps, float(random["reward_per_step"]))


@pytest.mark.parametrize("capacity", [1, 3, 8], ids=["chunks-of-1", "chunks-of-3", "all"])
def test_rollout_next_value_is_the_value_of_the_final_observation(capacity):
    """One forward per step: ``next_value`` is V(final_obs) at every step, whether it comes from the next
    step's forward (episode goes on) or the chunked evaluation of the done envs (one chunk, several, all)."""
    env = swarm_mjx.make("coverage", n_agents=3, episode_length=3)  # episodes end inside the rollout
    cfg = ppo.PPOConfig(num_envs=8, num_steps=7, num_minibatches=2, total_steps=8 * 7, stagger_episodes=False)
    net = make_network("sparse", hidden=32)
    tr = ppo.make_train(cfg, env, net)
    runner = tr.init(jax.random.PRNGKey(0))
    # Stagger the episodes so that only some envs end at a step: 3 of 8 envs one step ahead.
    ahead = jnp.arange(cfg.num_envs) < 3
    runner = runner._replace(
        env_state=runner.env_state.replace(
            info={**runner.env_state.info, "step": runner.env_state.info["step"] + ahead.astype(jnp.int32)}
        )
    )
    _, traj, states = jax.jit(lambda r: ppo.rollout(r, tr.env, net.apply, cfg.num_steps, capacity))(runner)
    done = np.asarray(traj.done)
    assert done.any() and not done.all(axis=1).all()  # some steps end some episodes
    if capacity == 3:  # steps where 3 envs end (one chunk) and where 5 do (two chunks)
        assert set(done.sum(1)) == {0, 3, 5}
    final_obs = states.info["final_obs"]
    expected = jax.jit(jax.vmap(jax.vmap(lambda o: net.apply(runner.params, o)[1])))(final_obs)
    np.testing.assert_allclose(traj.next_value, expected, rtol=1e-5, atol=1e-6)


def test_training_starts_with_episode_phases_spread():
    env = swarm_mjx.make("coverage", n_agents=3)
    cfg = ppo.PPOConfig(num_envs=64, num_steps=8, num_minibatches=2, total_steps=64 * 8)
    steps = {
        stagger: np.asarray(
            ppo.make_train(dataclasses.replace(cfg, stagger_episodes=stagger), env, make_network("dense", hidden=16))
            .init(jax.random.PRNGKey(0))
            .env_state.info["step"]
        )
        for stagger in (True, False)
    }
    assert (steps[False] == 0).all()
    assert len(set(steps[True])) > 20 and 0 <= steps[True].min() and steps[True].max() < env.config.episode_length
