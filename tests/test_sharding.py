"""One sharded update over 4 forced host devices equals the single-device update on the same batch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import subprocess_env

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import jax, numpy as np
import swarm_mjx
from swarm_mjx import ppo, sharding
from swarm_mjx.nn import make_network
assert len(jax.devices()) == 4, jax.devices()
env = swarm_mjx.make("coverage", n_agents=3)
cfg = ppo.PPOConfig(num_envs=8, num_steps=4, num_minibatches=2, update_epochs=1, total_steps=32)
tr = ppo.make_train(cfg, env, make_network("sparse", hidden=32))
state = tr.init(jax.random.PRNGKey(0))
single, m1 = tr.update(state)
sharded_in = sharding.shard_runner(state, sharding.data_mesh(4), cfg.num_envs)
assert len(sharded_in.env_state.data.qpos.sharding.device_set) == 4
multi, m4 = tr.update(sharded_in)
for a, b in zip(jax.tree.leaves(single.params), jax.tree.leaves(multi.params)):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-5)
np.testing.assert_allclose(m1["loss/value"], m4["loss/value"], rtol=1e-4)
np.testing.assert_array_equal(np.asarray(single.env_state.data.qpos), np.asarray(multi.env_state.data.qpos))
print("SHARDED-OK")
"""


def test_sharded_update_matches_single_device():
    env = subprocess_env(XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert "SHARDED-OK" in proc.stdout, proc.stdout[-2000:] + proc.stderr[-4000:]
