"""bfloat16 activations learn: the coverage-3 learning floor with a bfloat16 network. A file of its own so
that ``--dist loadfile`` runs it beside test_ppo.py's three-seed success-rate test (float32), not after it:
each runs about 3 minutes of compiled code in a fresh process (``conftest.full_optimisation``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from conftest import full_optimisation
from test_ppo import _random_episodes

import swarm_mjx
from swarm_mjx import evaluate, ppo
from swarm_mjx.nn import make_network


@full_optimisation
def test_learning_floor_coverage_3_bfloat16():
    """A short fixed-seed run's greedy policy beats the random policy's reward per step by a clear margin with
    bfloat16 activations (float32 parameters, optimizer state and losses); float32's floor, over three seeds,
    is in ``test_ppo.py::test_success_rate_coverage_2_over_three_seeds``."""
    env = swarm_mjx.make("coverage", n_agents=3, episode_length=25)
    cfg = ppo.PPOConfig(
        num_envs=16, num_steps=25, num_minibatches=4, update_epochs=4, total_steps=16 * 25 * 80, learning_rate=1e-3
    )
    net = make_network("sparse", hidden=64, dtype=jnp.bfloat16)
    tr = ppo.make_train(cfg, env, net, updates_per_call=20)
    state = tr.init(jax.random.PRNGKey(0))
    for _ in range(cfg.num_updates // 20):
        state, _ = tr.update(state)
    trained = evaluate.evaluate(env, net, state.params, jax.random.PRNGKey(5), 32)["reward_per_step"]
    random_rps = float(evaluate._scores(env, _random_episodes(env, 32))["reward_per_step"])
    # Rewards are negative distances: the trained policy should cut the random one's by at least 25%
    # (seen with float32: -0.41 against -0.76 after these 80 updates).
    assert trained > 0.75 * random_rps, (trained, random_rps)
