"""The same scenes stepped by CPU MuJoCo (``mujoco.mj_step``), for debugging and the PettingZoo wrapper.

Physics runs in MuJoCo's C engine in float64 on the scene's own ``MjModel``; the initial state, the
action mapping, the contact forces and the whole task (observation, reward, termination, metrics) are the
MJX env's own functions, so the two backends differ only in the integrator's arithmetic.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from swarm_mjx.env import Obs, SwarmEnv

# MuJoCo warnings that mean the state is no longer trustworthy.
_FAULTS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)


class CpuStep(NamedTuple):
    obs: Obs  # numpy leaves
    reward: np.ndarray  # [N] float32
    terminated: bool
    truncated: bool
    metrics: dict[str, float]


class CpuEnv:
    """One environment on CPU MuJoCo. ``reset(key)`` then ``step(action)``; holds its own ``MjData``."""

    def __init__(self, env: SwarmEnv):
        self.env = env
        self.model = env.mj_model
        self.data = mujoco.MjData(self.model)
        self._cpu = jax.devices("cpu")[0]
        self._initial = self._on_cpu(env.initial)
        self._observe = self._on_cpu(env.observe)
        self._evaluate = self._on_cpu(env.evaluate)
        self._ctrl = self._on_cpu(env.action_to_ctrl)
        self._info: dict | None = None

    def _on_cpu(self, fn):
        """``jit(fn)`` run on the host even where a GPU is the default device."""
        jitted = jax.jit(fn)

        def call(*args):
            with jax.default_device(self._cpu):
                return jitted(*args)

        return call

    @property
    def needs_reset(self) -> bool:
        return self._info is None

    def reset(self, key: jax.Array) -> CpuStep:
        qpos, mocap = (np.asarray(x, np.float64) for x in self._initial(key))
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        self.data.mocap_pos[:] = mocap
        mujoco.mj_forward(self.model, self.data)
        self._info = jax.tree.map(np.asarray, self.env.initial_info())
        obs = jax.tree.map(np.asarray, self._observe(self.snapshot()))
        zeros = {k: 0.0 for k in self.env.zero_metrics()}
        return CpuStep(obs, np.zeros(self.env.n_agents, np.float32), False, False, zeros)

    def snapshot(self):
        d = self.data
        with jax.default_device(self._cpu):
            return self.env.snapshot(
                d.qpos.astype(np.float32), d.qvel.astype(np.float32), d.mocap_pos.astype(np.float32)
            )

    def set_state(self, qpos, qvel, mocap_pos=None) -> None:
        """Overwrite the physics state (used to re-sync with MJX in the parity tests)."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        if mocap_pos is not None:
            self.data.mocap_pos[:] = mocap_pos
        mujoco.mj_forward(self.model, self.data)

    def physics_step(self, ctrl: np.ndarray) -> bool:
        """Run the substeps with unit controls ``ctrl`` [N, 2]; True if MuJoCo raised a fault warning."""
        m, d, env = self.model, self.data, self.env
        d.ctrl[:] = 0.0
        d.ctrl[env._agent_act] = ctrl
        before = [d.warning[w].number for w in _FAULTS]
        for _ in range(env.config.substeps):
            d.qfrc_applied[:] = env.contact_qfrc(d.qpos, d.qvel, np)
            mujoco.mj_step(m, d)
        return any(d.warning[w].number > b for w, b in zip(_FAULTS, before, strict=True))

    def step(self, action) -> CpuStep:
        """One control step; invalid actions (shape, dtype, NaN, range) raise ValueError."""
        if self._info is None:
            raise RuntimeError(f"{self.env.name}: step() called before reset()")
        self.env.check_action(np.asarray(action))  # concrete, so NaN and range are checked too
        ctrl, invalid = self._ctrl(jnp.asarray(action))
        prev = self.snapshot()
        fault = self.physics_step(np.asarray(ctrl, np.float64))
        out = self._evaluate(prev, self.snapshot(), self._info, invalid, fault)
        self._info = jax.tree.map(np.asarray, out.info)
        return CpuStep(
            obs=jax.tree.map(np.asarray, out.obs),
            reward=np.asarray(out.reward, np.float32),
            terminated=bool(out.terminated),
            truncated=bool(out.truncated),
            metrics={k: float(v) for k, v in out.metrics.items()},
        )
