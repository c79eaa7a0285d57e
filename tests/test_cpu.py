"""MJX and CPU MuJoCo agree; CPU MuJoCo's faults surface instead of resetting silently; no tunnelling."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import jitted, small_env
from mujoco import mjx

import swarm_mjx
from swarm_mjx.cpu import CpuEnv


def test_same_initial_state(scene):
    env, reset, _ = jitted(scene)
    cpu = CpuEnv(env)
    for seed in (0, 5):
        out = cpu.reset(jax.random.PRNGKey(seed))
        state = reset(jax.random.PRNGKey(seed))
        np.testing.assert_allclose(cpu.data.qpos, state.data.qpos, atol=1e-7)
        np.testing.assert_allclose(cpu.data.mocap_pos, state.data.mocap_pos, atol=1e-7)
        np.testing.assert_allclose(out.obs.self, state.obs.self, atol=1e-6)


def test_one_physics_step_matches(scene):
    env = small_env(scene)
    cpu = CpuEnv(env)
    cpu.reset(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    d = cpu.data
    d.qvel[:] = rng.uniform(-2, 2, d.qvel.shape)
    d.ctrl[:] = rng.uniform(-1, 1, d.ctrl.shape)
    d.qfrc_applied[:] = env.contact_qfrc(d.qpos, d.qvel, np)
    mujoco.mj_forward(env.mj_model, d)
    mx = mjx.put_data(env.mj_model, d)
    mx = jax.jit(mjx.step)(env.mjx_model, mx)
    mujoco.mj_step(env.mj_model, d)
    np.testing.assert_allclose(mx.qpos, d.qpos, atol=1e-4)
    np.testing.assert_allclose(mx.qvel, d.qvel, atol=5e-3)


def test_rollouts_agree_step_by_step(scene):
    env, reset, step = jitted(scene)
    cpu = CpuEnv(env)
    key = jax.random.PRNGKey(2)
    state, out = reset(key), cpu.reset(key)
    rng = np.random.default_rng(1)
    for t in range(25):
        a = rng.integers(0, 5, env.n_agents).astype(np.int32)
        state, out = step(state, jnp.asarray(a)), cpu.step(a)
        np.testing.assert_allclose(cpu.data.qpos, state.data.qpos, atol=1e-4, err_msg=f"step {t}")
        np.testing.assert_allclose(cpu.data.qvel, state.data.qvel, atol=5e-3, err_msg=f"step {t}")
        np.testing.assert_allclose(out.reward, state.reward, atol=1e-4)
        assert out.terminated == bool(state.terminated) and out.truncated == bool(state.truncated)
        cpu.set_state(np.asarray(state.data.qpos), np.asarray(state.data.qvel))  # re-sync
    assert t == 24


def test_cpu_errors_and_faults():
    env = small_env("coverage")
    cpu = CpuEnv(env)
    with pytest.raises(RuntimeError, match="before reset"):
        cpu.step(np.zeros(4, np.int32))
    cpu.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="shape"):
        cpu.step(np.zeros(3, np.int32))
    cpu.data.qvel[0] = np.nan  # CPU MuJoCo would reset silently; we surface it
    out = cpu.step(np.zeros(4, np.int32))
    assert out.terminated and out.metrics["unstable"] == 1.0
    np.testing.assert_array_equal(out.reward, 0.0)
    assert np.all(np.isfinite(out.obs.self))


def test_nan_continuous_action_rejected_on_cpu():
    env = swarm_mjx.make("coverage", n_agents=2, continuous_actions=True)
    cpu = CpuEnv(env)
    cpu.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="finite"):
        cpu.step(np.array([[np.nan, 0.0], [0.0, 0.0]], np.float32))


@pytest.mark.parametrize("backend", ["mjx", "cpu"])
def test_head_on_agents_do_not_pass_through(backend):
    """Two agents driven at each other from terminal speed: they stop apart and never swap sides."""
    env = swarm_mjx.make("coverage", n_agents=2, continuous_actions=True)
    qpos = np.zeros(env.mj_model.nq)
    qvel = np.zeros(env.mj_model.nv)
    qpos[env._agent_qpos[:, 0]] = [-0.3, 0.3]
    qvel[env._agent_dof[:, 0]] = [2.0, -2.0]
    push = np.array([[1.0, 0.0], [-1.0, 0.0]], np.float32)
    gaps = []
    if backend == "cpu":
        cpu = CpuEnv(env)
        cpu.reset(jax.random.PRNGKey(0))
        cpu.set_state(qpos, qvel)
        for _ in range(20):
            cpu.step(push)
            x = cpu.data.qpos[env._agent_qpos[:, 0]]
            gaps.append(x[1] - x[0])
    else:
        state = env.reset(jax.random.PRNGKey(0))
        state = state.replace(data=state.data.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel)))
        step = jax.jit(env.step)
        for _ in range(20):
            state = step(state, jnp.asarray(push))
            x = np.asarray(state.data.qpos)[env._agent_qpos[:, 0]]
            gaps.append(x[1] - x[0])
    diameter = 2 * env.config.agent_radius
    assert min(gaps) > 0.5 * diameter  # at most half a diameter of overlap at the worst instant
    assert gaps[-1] > 0.9 * diameter  # at rest under a steady push, nearly touching
