"""PettingZoo ``ParallelEnv`` (and AEC) over the CPU MuJoCo backend, for debugging and the PettingZoo ecosystem.

    from swarm_mjx import pettingzoo as spz
    env = spz.parallel_env("coverage", n_agents=8, render_mode="rgb_array")
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
    frame = env.render()  # uint8 [H, W, 3] from the scene's "top" camera
    env.close()

The physics is ``mujoco.mj_step`` on the scene's own ``MjModel`` (``swarm_mjx.cpu.CpuEnv``); the initial
state, the action mapping and the task (observation, reward, termination, metrics) are the MJX env's own
functions, so ``reset(seed=s)`` starts the same episode as ``swarm_mjx.make(scene).reset(PRNGKey(s))``.

Agents: ``possible_agents`` are the scene's ``agent_names``, fixed for the env's lifetime: ``agent_0 ...
agent_{N-1}`` (coverage, formation), ``red_0 ... red_{K-1}, blue_0 ... blue_{K-1}`` (soccer, K = N / 2).
Every scene ends all agents' episodes together, so ``agents`` is either all of them or empty.

Observation of each agent: a flat float32 vector ``Box(-inf, inf, (D,))``, D = 4 + M * F:

    [0:4]      self:     own x, y, vx, vy (soccer: in the team's mirrored frame, where it attacks +x)
    [4:4+M*F]  entities: the M entities' features, row-major [M, F] (entity 0 first)
               coverage:  M = N landmarks,  F = 2: landmark position minus own position
               formation: M = 1 landmark,   F = 2: landmark position minus own position
               soccer:    M = 3 (ball, own goal, opponent goal), F = 5: position minus own (mirrored frame),
                          then the entity's type as a one-hot (ball, own goal, opponent goal); with
                          ``entity_types=False`` F = 2, the position alone

That is ``concat(obs.self[i], obs.entities[i].ravel())`` of the MJX env's ``Obs`` (see ``flatten_obs``).
No team one-hot: coverage and formation have one team, and soccer's mirrored frame exists so that one
policy plays either colour (the colour is in the agent's name). The communication graph is not a
per-agent feature: ``adjacency()`` returns the current [N, N] bool matrix (rows and columns in
``possible_agents`` order).

Actions: ``Discrete(5)`` (no-op, -x, +x, -y, +y; soccer: in the team's mirrored frame; four more per extra
``push_levels`` entry), or with
``continuous_actions=True`` ``Box(-1, 1, (2,), float32)`` scaling the same force; values outside [-1, 1]
act exactly like clipped ones.

Rewards are Python floats, terminations and truncations Python bools, and ``infos[agent]`` the scene's
metrics as Python floats ("success" or "goal_red"/"goal_blue", "reward/<term>" averaged over all agents,
"unstable", "invalid_action").

Seeding: ``reset(seed=s)`` (0 <= s < 2**32) starts the episode of ``PRNGKey(s)`` and reseeds the env's
numpy Generator with ``s``; ``reset()`` draws the episode's seed from that Generator (seeded from OS
entropy at construction), so a run seeded once is reproducible. ``episode_seed`` is the current seed.

Errors: ``step()`` before ``reset()`` or after the episode ended raises RuntimeError; actions for
unknown or missing agents, of the wrong type or shape, out of range (discrete) or not finite raise
ValueError naming the agent. A numerical fault (MuJoCo's bad-qacc/qpos/qvel warnings, a non-finite or
exploding state) terminates the episode with zero reward and ``infos[agent]["unstable"] == 1.0``, and
warns.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium
import jax
import mujoco
import numpy as np
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from swarm_mjx.acting import flat_obs
from swarm_mjx.cpu import CpuEnv
from swarm_mjx.env import Obs
from swarm_mjx.registry import make

RENDER_MODES = ("rgb_array",)
_SEED_LIMIT = 2**32  # jax.random.PRNGKey keeps 32 bits without x64: larger seeds would collide.


def flatten_obs(obs: Obs) -> np.ndarray:
    """The per-agent flat observations [N, 4 + M * F] float32 (``swarm_mjx.acting.flat_obs``) on the host."""
    return np.asarray(flat_obs(obs))


class SwarmParallelEnv(ParallelEnv):
    """One swarm_mjx scene as a PettingZoo ``ParallelEnv``, stepped by CPU MuJoCo.

    Args:
        scene: "coverage", "formation" or "soccer".
        render_mode: None or "rgb_array".
        render_width, render_height: frame size in pixels (at most the scene's offscreen buffer, 1280).
        **config: scene config overrides, as for ``swarm_mjx.make`` (e.g. ``n_agents``, ``episode_length``,
            ``continuous_actions``).
    """

    def __init__(
        self,
        scene: str,
        render_mode: str | None = None,
        render_width: int = 480,
        render_height: int = 480,
        **config: Any,
    ):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")
        self.swarm_env = make(scene, **config)
        self.cpu_env = CpuEnv(self.swarm_env)
        model = self.swarm_env.mj_model
        cfg = self.swarm_env.config
        max_w, max_h = model.vis.global_.offwidth, model.vis.global_.offheight
        for name, value, limit in (("render_width", render_width, max_w), ("render_height", render_height, max_h)):
            if not isinstance(value, int | np.integer) or not 1 <= value <= limit:
                raise ValueError(
                    f"{name} must be an integer in [1, {limit}] (the scene's offscreen buffer), got {value!r}"
                )

        self.scene = scene
        self.render_mode = render_mode
        self.render_width, self.render_height = int(render_width), int(render_height)
        self.metadata = {
            "render_modes": list(RENDER_MODES),
            "render_fps": round(1 / cfg.control_dt),
            "name": f"swarm_mjx_{scene}_v0",
            "is_parallelizable": True,
        }
        self.possible_agents: list[str] = list(self.swarm_env.agent_names)
        self.agents: list[str] = []
        self._continuous = bool(cfg.continuous_actions)
        shapes = jax.eval_shape(self.swarm_env.observe, self._dummy_snapshot())
        dim = shapes.self.shape[-1] + int(np.prod(shapes.entities.shape[1:]))
        # One space object per agent, built once: PettingZoo requires the same object on every call.
        self.observation_spaces = {
            a: gymnasium.spaces.Box(-np.inf, np.inf, (dim,), np.float32) for a in self.possible_agents
        }
        self.action_spaces = {a: self._make_action_space() for a in self.possible_agents}
        self._np_random = np.random.default_rng()
        self.episode_seed: int | None = None
        self._step = 0  # control steps taken in the current episode
        self._obs: np.ndarray | None = None  # [N, D] of the current step
        self._adjacency: np.ndarray | None = None  # [N, N] bool
        self._renderer: mujoco.Renderer | None = None

    def _dummy_snapshot(self):
        m = self.swarm_env.mj_model
        return self.swarm_env.snapshot(np.zeros(m.nq, np.float32), np.zeros(m.nv, np.float32), np.zeros((m.nmocap, 3)))

    def _make_action_space(self) -> gymnasium.spaces.Space:
        if self._continuous:
            return gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
        return gymnasium.spaces.Discrete(self.swarm_env.num_actions)

    # ----- PettingZoo API -------------------------------------------------------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Space:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, float]]]:
        """Start an episode: that of ``jax.random.PRNGKey(seed)``, or of a seed drawn from the env's Generator.

        ``options`` is accepted for the API and ignored. Returns ``(observations, infos)``.
        """
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < _SEED_LIMIT:
                raise ValueError(f"{self}: seed must be None or an integer in [0, 2**32), got {seed!r}")
            seed = int(seed)
            self._np_random = np.random.default_rng(seed)
        else:
            seed = int(self._np_random.integers(_SEED_LIMIT))
        self.episode_seed = seed
        self._step = 0
        out = self.cpu_env.reset(jax.random.PRNGKey(seed))
        self.agents = list(self.possible_agents)
        self._record(out.obs)
        return self._split_obs(), self._infos(out.metrics)

    def step(self, actions: Mapping[str, Any]):
        """One control step for all agents: ``actions`` maps every live agent to its action.

        Returns ``(observations, rewards, terminations, truncations, infos)``, each a dict over the agents
        that were live before the step; afterwards ``agents`` is empty if the episode ended.
        """
        if self.cpu_env.needs_reset:
            raise RuntimeError(f"{self}: step() called before reset()")
        if not self.agents:
            raise RuntimeError(f"{self}: step() called after the episode ended (all agents are done); call reset()")
        action = self._stack(actions)
        out = self.cpu_env.step(action)
        self._step += 1
        self._record(out.obs)
        infos = self._infos(out.metrics)
        if out.metrics["unstable"]:
            warnings.warn(
                f"{self}: the physics became unstable (MuJoCo warning or non-finite/exploding state) at step "
                f"{self._step} of the episode with seed {self.episode_seed}; episode terminated",
                RuntimeWarning,
                stacklevel=2,
            )
        agents = self.agents
        rewards = {a: float(r) for a, r in zip(agents, out.reward.tolist(), strict=True)}
        terminations = dict.fromkeys(agents, bool(out.terminated))
        truncations = dict.fromkeys(agents, bool(out.truncated))
        observations = self._split_obs()
        if out.terminated or out.truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        """The current frame, uint8 [render_height, render_width, 3], from the scene's "top" camera."""
        if self.render_mode is None:
            gymnasium.logger.warn(f"{self}: render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.swarm_env.mj_model, self.render_height, self.render_width)
            except Exception as err:  # no usable OpenGL backend: say which one to pick
                backend = os.environ.get("MUJOCO_GL")
                raise RuntimeError(
                    f"{self}: cannot create a MuJoCo renderer with MUJOCO_GL={backend!r} ({err}); set "
                    "MUJOCO_GL=egl on a GPU machine or MUJOCO_GL=osmesa on a CPU one before importing mujoco"
                ) from err
        m, d = self.swarm_env.mj_model, self.cpu_env.data
        # mj_step leaves body poses one substep behind qpos; refresh them (kinematics only: the physics,
        # and so the episode, is the same with or without rendering).
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        self._renderer.update_scene(d, camera="top")
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ----- extras ----------------------------------------------------------------------------------
    def adjacency(self) -> np.ndarray:
        """[N, N] bool: who may attend to whom at the current step (``possible_agents`` order)."""
        if self._adjacency is None:
            raise RuntimeError(f"{self}: adjacency() called before reset()")
        return self._adjacency.copy()

    # ----- helpers ---------------------------------------------------------------------------------
    def _record(self, obs: Obs) -> None:
        self._obs = flatten_obs(obs)
        self._adjacency = np.asarray(obs.adjacency, bool)

    def _split_obs(self) -> dict[str, np.ndarray]:
        return {a: self._obs[i].copy() for i, a in enumerate(self.possible_agents)}

    def _infos(self, metrics: Mapping[str, float]) -> dict[str, dict[str, float]]:
        metrics = {k: float(v) for k, v in metrics.items()}
        return {a: dict(metrics) for a in self.possible_agents}

    def _stack(self, actions: Mapping[str, Any]) -> np.ndarray:
        """The per-agent dict → int32 [N] or float32 [N, 2] in ``possible_agents`` order; ValueError if malformed."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"{self}: actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        unknown = sorted(str(a) for a in actions if a not in self.observation_spaces)
        if unknown:
            raise ValueError(f"{self}: actions for unknown agent(s) {unknown}; agents are {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"{self}: no action for live agent(s) {missing}")
        convert = self._continuous_action if self._continuous else self._discrete_action
        return np.stack([convert(a, actions[a]) for a in self.agents])

    def _discrete_action(self, agent: str, action: Any) -> np.int32:
        k = self.swarm_env.num_actions
        value = np.asarray(action) if isinstance(action, np.ndarray | np.generic) else action
        is_int = isinstance(value, int) or (isinstance(value, np.ndarray) and np.issubdtype(value.dtype, np.integer))
        if isinstance(value, bool) or not is_int or np.shape(value) != ():
            raise ValueError(
                f"{self}: action for {agent!r} must be an integer in [0, {k}) (Discrete), "
                f"got {action!r} of type {type(action).__name__} and shape {np.shape(action)}"
            )
        if not 0 <= int(value) < k:
            raise ValueError(f"{self}: action for {agent!r} must lie in [0, {k}), got {int(value)}")
        return np.int32(value)

    def _continuous_action(self, agent: str, action: Any) -> np.ndarray:
        try:
            value = np.asarray(action)
        except Exception:  # ragged or otherwise not array-like
            value = np.asarray(None)
        real = np.issubdtype(value.dtype, np.floating) or np.issubdtype(value.dtype, np.integer)
        if value.shape != (2,) or not real:
            raise ValueError(
                f"{self}: action for {agent!r} must be a float array of shape (2,) (Box(-1, 1, (2,))), "
                f"got {action!r} with dtype {value.dtype} and shape {value.shape}"
            )
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{self}: action for {agent!r} must be finite, got {value}")
        # Clipped before float32 (as the env would clip it): a finite 1e300 acts as 1, not as float32's inf.
        return np.clip(value, -1.0, 1.0).astype(np.float32)


def parallel_env(scene: str, render_mode: str | None = None, **config: Any) -> SwarmParallelEnv:
    """The scene as a PettingZoo ``ParallelEnv``; ``config`` as for ``swarm_mjx.make`` plus ``render_width``,
    ``render_height``. Unknown scenes or options raise ValueError."""
    return SwarmParallelEnv(scene, render_mode=render_mode, **config)


def env(scene: str, render_mode: str | None = None, **config: Any) -> AECEnv:
    """The scene as a PettingZoo ``AECEnv`` (``parallel_to_aec``, which adds the order-enforcing wrapper)."""
    return parallel_to_aec(parallel_env(scene, render_mode=render_mode, **config))
