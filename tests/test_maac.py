"""MAAC: the critic's attention mask, soft targets, the policy loss by hand, the buffer, a learning floor, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import full_optimisation, subprocess_env
from test_ppo import _random_episodes

import swarm_mjx
from swarm_mjx import evaluate, restore
from swarm_mjx.env import Obs
from swarm_mjx.learners import maac

ROOT = Path(__file__).resolve().parents[1]


def _obs(key, n=4, m=3, f=2, adjacency=None, team=None) -> Obs:
    k1, k2 = jax.random.split(key)
    return Obs(
        self=jax.random.normal(k1, (n, 4)),
        entities=jax.random.normal(k2, (n, m, f)),
        adjacency=jnp.ones((n, n), bool) if adjacency is None else jnp.asarray(adjacency),
        team=jnp.zeros(n, jnp.int32) if team is None else jnp.asarray(team, jnp.int32),
    )


# Agent 0 may hear 1 and 3; agent 1 only itself (no one else); 2 hears everyone; 3 hears 0.
ADJ = np.array([[1, 1, 0, 1], [0, 1, 0, 0], [1, 1, 1, 1], [1, 0, 0, 1]], bool)


@pytest.mark.parametrize("team_relation", [False, True])
def test_critic_attention_excludes_self_and_respects_adjacency(team_relation):
    net = maac.MAAC(num_actions=5, policy_hidden=16, critic_hidden=32, heads=4, team_relation=team_relation)
    team = [0, 0, 1, 1]
    obs = _obs(jax.random.PRNGKey(0), adjacency=ADJ, team=team)
    params = net.init(jax.random.PRNGKey(1), obs)
    if team_relation:  # the zero-initialised opponent offsets would hide a wrong mask
        crit = params["params"]["critic"]
        crit = {**crit, "opponent_key": jnp.ones_like(crit["opponent_key"])}
        crit = {**crit, "opponent_value": jnp.ones_like(crit["opponent_value"])}
        params = {"params": {**params["params"], "critic": crit}}
    action = jnp.array([0, 1, 2, 3])
    out = net.apply(params, obs, action, method="q")
    out = jax.tree.map(np.asarray, out)
    w = out.weights  # [H, N, N]
    allowed = ADJ & ~np.eye(4, dtype=bool)
    assert w.shape == (4, 4, 4) and out.q.shape == (4, 5)
    assert np.all(w[:, ~allowed] == 0.0)  # exactly: self and forbidden pairs
    assert np.all(w[:, allowed] > 0.0)
    np.testing.assert_allclose(w.sum(-1)[:, [0, 2, 3]], 1.0, rtol=1e-6)
    assert np.all(w[:, 1] == 0.0)  # agent 1 hears no one: no message, not NaN
    assert np.all(np.isfinite(out.q))

    # Q_i must not move when a masked agent (or agent i itself) changes its observation or action:
    # agent 0 ignores 2; agent 1 ignores everyone but its own observation; agent 3 ignores 1 and 2.
    bumped = Obs(obs.self.at[2].add(3.0), obs.entities, obs.adjacency, obs.team)
    q2 = np.asarray(net.apply(params, bumped, action.at[2].set(4), method="q").q)
    np.testing.assert_array_equal(q2[[0, 1, 3]], out.q[[0, 1, 3]])
    assert not np.allclose(q2[2], out.q[2])
    q_own = np.asarray(net.apply(params, obs, action.at[0].set(4), method="q").q)  # Q_0 covers all own actions
    np.testing.assert_array_equal(q_own[0], out.q[0])
    assert not np.allclose(q_own[[2, 3]], out.q[[2, 3]])  # they do hear agent 0's action


def test_evaluation_interface_matches_ppo_network():
    net = maac.MAAC(num_actions=5, policy_hidden=16, critic_hidden=32)
    obs = _obs(jax.random.PRNGKey(2), adjacency=ADJ)
    params = net.init(jax.random.PRNGKey(3), obs)
    logits, value, aux = net.apply(params, obs)
    assert logits.shape == (4, 5) and value.shape == (4,) and aux["comm_graph"].shape == (4, 4)
    graph = np.asarray(aux["comm_graph"])
    assert np.all(np.diag(graph) == 0) and np.all(graph[~ADJ] == 0)
    greedy = jnp.argmax(logits, -1)
    q = net.apply(params, obs, greedy, method="q").q
    np.testing.assert_allclose(value, (jax.nn.softmax(logits) * q).sum(-1), rtol=1e-6)


def test_soccer_gets_the_team_relation():
    net = maac.MAACNetwork()
    assert net.build(swarm_mjx.make("soccer", n_agents=4)).team_relation
    assert not net.build(swarm_mjx.make("coverage", n_agents=3)).team_relation


def test_soft_target_update():
    target = {"a": jnp.array([1.0, 2.0]), "b": {"c": jnp.array(-4.0)}}
    online = {"a": jnp.array([3.0, 0.0]), "b": {"c": jnp.array(6.0)}}
    new = maac.soft_update(target, online, 0.1)
    np.testing.assert_allclose(new["a"], [0.1 * 3 + 0.9 * 1, 0.1 * 0 + 0.9 * 2], rtol=1e-6)
    np.testing.assert_allclose(new["b"]["c"], 0.1 * 6 + 0.9 * -4, rtol=1e-6)
    same = maac.soft_update(target, online, 0.0)
    np.testing.assert_array_equal(same["a"], target["a"])


def test_policy_loss_by_hand():
    # Two agents, three actions: pi_0 = (0.5, 0.25, 0.25), pi_1 = (0.2, 0.2, 0.6).
    pi = np.array([[0.5, 0.25, 0.25], [0.2, 0.2, 0.6]])
    logits = jnp.log(jnp.asarray(pi))
    q_all = jnp.array([[1.0, 2.0, 4.0], [0.0, 10.0, 5.0]])
    action = jnp.array([2, 1])
    alpha = 0.1
    # Baselines sum_a pi(a) Q(a): 0.5*1 + 0.25*2 + 0.25*4 = 2 and 0.2*0 + 0.2*10 + 0.6*5 = 5,
    # so A_0 = Q_0(2) - 2 = 2 and A_1 = Q_1(1) - 5 = 5. With log pi = (log 0.25, log 0.2):
    #   agent 0: log 0.25 * (0.1 log 0.25 - 2) = -1.386294 * -2.138629 = 2.964770
    #   agent 1: log 0.2  * (0.1 log 0.2  - 5) = -1.609438 * -5.160944 = 8.306219
    loss, advantage = maac.policy_loss(logits, action, q_all, alpha)
    np.testing.assert_allclose(advantage, [2.0, 5.0], rtol=1e-6)
    np.testing.assert_allclose(loss, (2.964770 + 8.306219) / 2, rtol=1e-6)
    # The logit penalty adds 0.01 * mean(logits^2) = 0.0162760.
    loss_reg, _ = maac.policy_loss(logits, action, q_all, alpha, logit_reg=0.01)
    np.testing.assert_allclose(loss_reg - loss, 0.0162760, rtol=1e-4)

    # The gradient flows through log pi only: d loss / d logits_i = target_i * (onehot(a_i) - pi_i) / 2,
    # with the targets alpha log pi - A held fixed.
    grad = jax.grad(lambda x: maac.policy_loss(x, action, q_all, alpha)[0])(logits)
    target = np.array([0.1 * np.log(0.25) - 2.0, 0.1 * np.log(0.2) - 5.0])
    onehot = np.eye(3)[[2, 1]]
    np.testing.assert_allclose(grad, target[:, None] * (onehot - pi) / 2, rtol=1e-5, atol=1e-7)


def test_nan_gradients_never_reach_the_params():
    net = maac.MAAC(num_actions=5, policy_hidden=16, critic_hidden=32)
    params = net.init(jax.random.PRNGKey(0), _obs(jax.random.PRNGKey(1)))["params"]
    for tx, part in zip(maac.make_optimizers(maac.MAACConfig()), ("actor", "critic"), strict=True):
        p = params[part]
        state = tx.init(p)
        updates, state = tx.update(jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), p), state, p)
        for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(optax.apply_updates(p, updates)), strict=True):
            np.testing.assert_array_equal(a, b)
        assert int(state.notfinite_count) == 1


def _items(start: int, k: int) -> maac.Transition:
    """k transitions of 2 agents tagged start, start + 1, ... in every leaf."""
    tag = jnp.arange(start, start + k)
    obs = Obs(
        self=jnp.broadcast_to(tag[:, None, None], (k, 2, 4)).astype(jnp.float32),
        entities=jnp.zeros((k, 2, 1, 2)),
        adjacency=jnp.ones((k, 2, 2), bool),
        team=jnp.zeros((k, 2), jnp.int32),
    )
    return maac.Transition(
        obs, jnp.stack([tag, tag], 1).astype(jnp.int32), jnp.stack([tag, -tag], 1) * 1.0, obs, tag % 2 == 0
    )


def test_buffer_circular_insert_and_uniform_sample():
    example = jax.tree.map(lambda x: x[0], _items(0, 1))
    buf = maac.buffer_init(example, capacity=5)
    assert buf.data.obs.entities.shape == (5, 2, 1, 2) and int(buf.size) == 0
    buf = maac.buffer_add(buf, _items(0, 3))
    assert int(buf.size) == 3 and int(buf.insert) == 3
    # Before the buffer is full only filled slots are drawn.
    drawn = maac.buffer_sample(buf, jax.random.PRNGKey(0), 500).action[:, 0]
    assert set(np.unique(drawn)) == {0, 1, 2}
    buf = maac.buffer_add(buf, _items(3, 4))  # wraps: 3, 4 fill slots 3-4, then 5, 6 overwrite 0, 1
    assert int(buf.size) == 5 and int(buf.insert) == 2
    np.testing.assert_array_equal(buf.data.action[:, 0], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.data.obs.self[:, 0, 0], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.data.terminated, [False, True, True, False, True])
    sample = maac.buffer_sample(buf, jax.random.PRNGKey(1), 5000)
    counts = np.bincount(np.asarray(sample.action[:, 0]) - 2, minlength=5)
    assert np.all(np.abs(counts / 5000 - 0.2) < 0.03), counts  # uniform over the five live slots
    # Each sampled transition is one slot's, whole: the leaves stay aligned.
    np.testing.assert_array_equal(sample.obs.self[:, 1, 3], sample.action[:, 1])
    mean, std = maac.reward_stats(buf)
    live = np.array([[t, -t] for t in (5, 6, 2, 3, 4)], float)
    np.testing.assert_allclose([mean, std], [live.mean(), live.std()], rtol=1e-6)
    with pytest.raises(ValueError, match="cannot add 6"):
        maac.buffer_add(buf, _items(0, 6))


@full_optimisation
def test_learning_floor_coverage_3():
    """A short fixed-seed run's greedy policy beats the random policy's reward per step by a clear margin."""
    env = swarm_mjx.make("coverage", n_agents=3, episode_length=25)
    # The original's architecture and learning rates at a CPU test's scale: a 5x faster target (tau) and a
    # 2.5x higher update-to-data ratio (8 steps per 80 transitions) make 32k env steps enough.
    cfg = maac.MAACConfig(
        num_envs=16,
        rollout_steps=5,
        gradient_steps=8,
        total_steps=16 * 5 * 400,
        buffer_size=20_000,
        batch_size=256,
        learning_starts=256,
        tau=5e-3,
    )
    tr = maac.make_train(cfg, env, maac.MAACNetwork(policy_hidden=64, critic_hidden=64), updates_per_call=100)
    state = tr.init(jax.random.PRNGKey(0))
    for _ in range(cfg.num_updates // 100):
        state, metrics = tr.update(state)
    assert float(metrics["skipped_updates"][-1]) == 0
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(state.params))
    ev = evaluate.evaluate(env, tr.network, state.params, jax.random.PRNGKey(5), 32)
    assert np.all(np.diag(ev["attention"]) == 0)
    random_rps = float(evaluate._scores(env, _random_episodes(env, 32))["reward_per_step"])
    # Rewards are negative distances. Seen: -0.58 to -0.59 over seeds 0-2 against the random policy's -0.76
    # (and -0.68 for standing still, -0.56 for every agent heading to the landmarks' centroid); a 15% cut
    # demands more than standing still does.
    assert ev["reward_per_step"] > 0.85 * random_rps, (ev["reward_per_step"], random_rps)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("maac") / "coverage"
    env = subprocess_env()
    args = ["--preset", "smoke", "--scene", "coverage", "--num-seeds", "2", "--no-video", "--out", str(out)]
    proc = subprocess.run(
        [sys.executable, "train/maac_mjx.py", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return out


def test_smoke_cli_writes_the_run_folder(smoke_run):
    out = smoke_run
    for name in ("config.json", "metrics.jsonl", "learning_curve.png", "eval.json", "attention.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "maac" and config["learner"]["buffer_size"] == 1000
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [1, 2, 3, 4]
    assert [r["env_steps"] for r in rows] == [20, 40, 60, 80]
    for key in ("reward_per_step", "episode/success", "loss/critic", "loss/policy", "buffer_size"):
        assert len(rows[-1][key]) == 2, key  # a list over the two seeds
    assert rows[-1]["buffer_size"] == [80, 80] and rows[-1]["loss/critic"][0] is not None
    assert "wall_time" in rows[0]
    ev = json.loads((out / "eval.json").read_text())
    assert 0.0 <= ev["success_rate"] <= 1.0 and ev["episode_length"] > 0
    assert (out / "checkpoints" / "4").is_dir()


def test_checkpoint_loads_for_evaluation(smoke_run):
    env, net, params, cfg = restore.load_run(smoke_run)
    assert cfg.algo == "maac" and env.n_agents == 4
    ev = evaluate.evaluate(env, net, params, jax.random.PRNGKey(0), 2)
    assert np.isfinite(ev["reward_per_step"])
