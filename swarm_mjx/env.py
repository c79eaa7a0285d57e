"""The base swarm environment: State, the reset/step skeleton, physics substeps, shared task helpers.

A scene subclasses ``SwarmEnv`` and supplies four hooks: ``_compose`` (its MJCF), ``_sample`` (initial
positions from a key), ``_entities`` (the entity observation) and ``_task`` (named reward terms, the
terminal flag, metrics). Everything the task computes is a pure JAX function of a ``Snapshot`` of the
physics, so the MJX path (``step``) and the CPU MuJoCo path (``swarm_mjx.cpu``) share it line for line.
"""

from __future__ import annotations

import dataclasses
import operator
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from swarm_mjx import assign_pallas, contact
from swarm_mjx.pallas_grid import one_gpu
from swarm_mjx.scenes import compose

# Discrete actions, MAPE's order: no-op, -x, +x, -y, +y (a unit control; the actuator gear sets the force).
DISCRETE_CONTROLS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.float32)
NUM_DISCRETE_ACTIONS = 5
"""The default action count; an env's own is ``SwarmEnv.num_actions`` (more with ``EnvConfig.push_levels``)."""


def discrete_controls(push_levels: tuple[float, ...] = (1.0,)) -> np.ndarray:
    """[1 + 4 L, 2] unit controls of the discrete actions: no-op, then -x, +x, -y, +y at each push level in
    turn (the default ``(1.0,)``: ``DISCRETE_CONTROLS``)."""
    pushes = [DISCRETE_CONTROLS[1:] * np.float32(level) for level in push_levels]
    return np.concatenate([DISCRETE_CONTROLS[:1], *pushes]).astype(np.float32)


# A speed far above the 2 m/s terminal speed: beyond it the state is called exploding.
MAX_SPEED = 50.0
# Likewise a position further from the arena than MAX_SPEED times the elapsed time (``SwarmEnv.position_limit``).


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Settings shared by every scene. Sizes are static (they shape arrays); numbers are physics."""

    n_agents: int = 30
    """Number of agents (soccer: both teams together)."""
    episode_length: int = 50
    """Control steps before truncation."""
    continuous_actions: bool = False
    """False: Discrete(5) per agent. True: Box(-1, 1, (2,)) scaling the same force."""
    push_levels: tuple[float, ...] = (1.0,)
    """Discrete actions: the fractions of ``force`` a push may take, each in (0, 1]. The default is the SPEC's
    (and MAPE's) Discrete(5); ``(1.0, 0.25)`` gives Discrete(9): no-op, the four full pushes (actions 1-4, as
    before), then the four quarter pushes. A full push moves an agent's resting point by force x control_dt /
    damping = 0.2 m, so with the default the points an agent can come to rest at lie on a 0.2 m lattice; a
    quarter push makes it 0.05 m. An experiment's option (docs/RESULTS.md, "Formation's action lattice"), not
    the paper's; ignored with ``continuous_actions``."""
    comm_radius: float | None = None
    """Agents further apart than this may not attend to each other; None: all pairs."""
    control_dt: float = 0.1
    """Seconds per control step (MAPE's dt)."""
    substeps: int = 10
    """Physics steps per control step; dt = control_dt / substeps (0.01 s keeps the contacts stable)."""
    agent_radius: float = 0.05
    agent_mass: float = 1.0
    agent_damping: float = 2.5
    """Joint damping, N.s/m: with ``force`` = 5 N the terminal speed is 2 m/s."""
    force: float = 5.0
    """Actuator force, N, of a unit control."""
    contact: str = "spring"
    """'spring': swarm_mjx.contact forces (default); 'mjx': MuJoCo contacts (bench only); 'none'."""
    contact_stiffness: float = 5000.0
    contact_damping: float = 20.0
    contact_pairs: str = "all"
    """For contact='spring': 'all' (every pair, every substep; the default) or 'neighbours': per control step, a
    list of each body's ``contact_neighbours`` nearest bodies (``contact.neighbour_list``), and the substeps'
    forces over the listed pairs only (n x C instead of n x n). Exact while every pair that touches is listed:
    ``metrics['contact_list_unsafe']`` is 1.0 on a step where that cannot be guaranteed (more than
    ``contact_neighbours`` bodies within ``contact_margin`` of one, or a body that travelled half the margin),
    never silent. A speed option for large n; the MuJoCo CPU backend always takes every pair."""
    contact_neighbours: int = 16
    """For contact_pairs='neighbours': listed bodies per body."""
    contact_margin: float = 0.5
    """For contact_pairs='neighbours': metres of gap within which a pair is listed (twice what an agent at the
    2 m/s terminal speed covers in a 0.1 s control step, with 25% to spare)."""
    max_geom_pairs: int = 0
    """For contact='mjx': MJX's cap on candidate geom pairs (0: no cap)."""
    jacobian: str = "sparse"
    """MuJoCo's mass-matrix/Jacobian layout: 'sparse' (default: every agent is its own 2-dof tree, so the
    sparse factorisation is trivial; 1.4-2.0x faster than 'dense' per step on the CPU), 'dense' or 'auto'."""
    pipeline: str = "auto"
    """MJX pipeline per substep. 'full': ``mjx.step`` every substep. 'velocity': MJX's position stage
    (``mjx.fwd_position``) once per control step, then per substep MJX's velocity, actuation and
    acceleration stages and its Euler update. Exact for these scenes: every joint is a slide joint, so
    the mass matrix, the motion axes and the actuator moments do not depend on the positions
    (``tests/test_env.py`` holds the two pipelines to each other bitwise). 'auto' (default): 'velocity'
    where the model allows it (not with ``contact='mjx'``), else 'full'."""
    substep_unroll: int | str = "auto"
    """Unroll factor of the substep loop (XLA may fuse across unrolled substeps; same results). 'auto'
    (default): every substep where JAX runs on a GPU, 1 elsewhere (``EnvConfig.unrolls``). On a 2-core CPU the
    env alone steps 1.09x-1.17x faster unrolled (velocity pipeline, coverage-30, B = 64), but a PPO update's
    compile takes 1.1-1.2x longer (coverage-3, 30.5-32.7 s against 33.1-39.2 s), and on the CPU training is
    the network's time and the tests' time is compiling: so 1 there."""
    assignment_unroll: int | str = "auto"
    """Solver steps per loop trip of the optimal assignment (coverage, formation); same results for any
    value (``swarm_mjx.assign``). 'auto' (default): 8 where JAX runs on a GPU, 1 elsewhere
    (``EnvConfig.unrolls``). On an H200 (2026-12-15, coverage-30, B = 4096) the velocity pipeline with both
    unrolls made 0.612M env steps/s against 0.360M without them (0.793M with the warm start); on a 2-core CPU
    ``assignment_unroll=8`` is 0.96x and compiles 1.6x longer (docs/BENCHMARKS.md)."""
    assignment_warm_start: bool = True
    """Start each step's optimal assignment from the previous step's dual potentials (carried in
    ``info['assign_duals']``; ``info['assign_warm']`` is False, a cold start, on an episode's first step).
    The same optimum in fewer solver steps (``swarm_mjx.assign.assignment_cost_warm``)."""
    assignment_impl: str = "auto"
    """The optimal assignment's solver: 'jax' (``swarm_mjx.assign``, a ``lax.while_loop``; portable) or
    'pallas' (``swarm_mjx.assign_pallas``, one kernel with one program per solve, n <= 512: the whole solve on
    chip for n <= 64, above that a presolve in XLA and the search kernel; Pallas interpret mode where the
    default backend is the CPU). The same optimum either way: checked against scipy in interpret mode
    (tests/test_assign_pallas.py) and, compiled on one H100 (2026-12-22, ``bench/assign_check.py``), over random,
    tied and degenerate matrices at n = 5, 30, 64, 65, 100 and 300 and along coverage-30 and -100 rollouts;
    ``assignment_unroll`` applies to 'jax' only. 'auto' (default; ``EnvConfig.assignment_solver``): 'pallas'
    where JAX runs on one GPU and n <= 512, else 'jax'. On one H100 (2026-12-21, coverage-30, B = 4096, one
    process) the env stepped at 1.815M env steps/s with 'pallas' against 0.779M with 'jax'; with the search
    kernel (2026-12-22) coverage-300 stepped at 2.53x JaxMARL-300 and coverage-100 at 1.31x, where 'jax' had
    made 0.57x and 0.40x (docs/BENCHMARKS.md). Between n = 300 and 512 the compiled search kernel is not
    checked yet. Over several GPUs the kernel's custom call is not partitioned by GSPMD (not measured), and on
    the CPU it only interprets."""

    def __post_init__(self):
        self.validate()  # every config that exists is a valid one (``dataclasses.replace`` included)

    def validate(self) -> None:
        """ValueError naming the first field out of its valid range (scene configs add their own fields)."""
        for name in ("n_agents", "episode_length", "substeps"):
            check_number(self, name, (">=", 1), integer=True)
        for name in ("substep_unroll", "assignment_unroll"):
            if getattr(self, name) != "auto":
                check_number(self, name, (">=", 1), integer=True)
        check_number(self, "max_geom_pairs", (">=", 0), integer=True)
        check_bool(self, "continuous_actions")
        levels = self.push_levels
        if (
            not isinstance(levels, tuple)
            or not levels
            or not all(isinstance(v, int | float) and not isinstance(v, bool) and 0 < v <= 1 for v in levels)
            or len(set(levels)) != len(levels)
        ):
            raise ValueError(
                f"{type(self).__name__}.push_levels must be a non-empty tuple of distinct numbers in (0, 1] "
                f"(fractions of the force, e.g. (1.0, 0.25)), got {levels!r}"
            )
        check_bool(self, "assignment_warm_start")
        check_number(self, "comm_radius", (">", 0), optional=True)
        for name in ("control_dt", "agent_radius", "agent_mass", "force"):
            check_number(self, name, (">", 0))
        for name in ("agent_damping", "contact_stiffness", "contact_damping"):
            check_number(self, name, (">=", 0))
        check_choice(self, "contact", ("spring", "mjx", "none"))
        check_choice(self, "contact_pairs", ("all", "neighbours"))
        check_number(self, "contact_neighbours", (">=", 1), integer=True)
        check_number(self, "contact_margin", (">", 0))
        check_choice(self, "jacobian", ("sparse", "dense", "auto"))
        check_choice(self, "pipeline", ("auto", "full", "velocity"))
        check_choice(self, "assignment_impl", ("auto", "jax", "pallas"))

    def unrolls(self, backend: str | None = None) -> tuple[int, int]:
        """``(substep_unroll, assignment_unroll)`` with 'auto' resolved for ``backend`` (default: the one JAX
        runs on now): ``(substeps, 8)`` on a GPU, ``(1, 1)`` elsewhere."""
        gpu = (backend or jax.default_backend()) == "gpu"
        sub = self.substep_unroll if self.substep_unroll != "auto" else (self.substeps if gpu else 1)
        return sub, self.assignment_unroll if self.assignment_unroll != "auto" else (8 if gpu else 1)

    def assignment_solver(self, n: int, backend: str | None = None) -> str:
        """``assignment_impl`` with 'auto' resolved for an ``n x n`` assignment on ``backend`` (default: the one
        JAX runs on now): 'pallas' on a GPU when JAX sees one device and ``n <= assign_pallas.MAX_N_SEARCH``
        (512: the on-chip kernel up to 64, the search kernel past it), else 'jax'. An explicit 'pallas' past
        512 raises ValueError at trace time."""
        if self.assignment_impl != "auto":
            return self.assignment_impl
        return "pallas" if one_gpu(backend) and n <= assign_pallas.MAX_N_SEARCH else "jax"

    @property
    def timestep(self) -> float:
        return self.control_dt / self.substeps


@struct.dataclass
class Obs:
    """Per-agent observation pytree (leading axis: agents)."""

    self: jax.Array  # [N, 4] own (x, y, vx, vy)
    entities: jax.Array  # [N, M, F] entity features relative to the agent
    adjacency: jax.Array  # [N, N] bool, who may attend to whom
    team: jax.Array  # [N] int32


@struct.dataclass
class State:
    data: mjx.Data
    obs: Obs
    reward: jax.Array  # [N] float32
    terminated: jax.Array  # bool scalar: success or goal (or a numerical fault)
    truncated: jax.Array  # bool scalar: time limit
    metrics: dict[str, jax.Array]
    info: dict[str, Any]  # "step": int32 control steps taken


class Snapshot(NamedTuple):
    """What the task logic sees of the physics, on either backend."""

    pos: jax.Array  # [N, 2] agent centres
    vel: jax.Array  # [N, 2]
    ball_pos: jax.Array  # [2] (zeros where there is no ball)
    ball_vel: jax.Array  # [2]
    landmarks: jax.Array  # [L, 2]


class Init(NamedTuple):
    pos: jax.Array  # [N, 2]
    landmarks: jax.Array  # [L, 2]
    ball_pos: jax.Array  # [2]


class SwarmEnv:
    """Base class of the three scenes. Construct through ``swarm_mjx.make``."""

    name: str = "base"
    Config: type[EnvConfig] = EnvConfig
    outcomes: dict[str, str] = {"success": "success_rate"}
    """The 0/1 metrics that end an episode with an outcome, each with the name of its rate in evaluation;
    a game between teams lists one per team, in team order (the wins of team 0, then team 1)."""
    no_outcome: str | None = None
    """The name of the rate of episodes that end with none of ``outcomes`` (soccer: "draw"); None: unreported."""
    has_ball: bool = False
    ball_radius: float = 0.0
    walls: contact.Walls | None = None

    def __init__(self, config: EnvConfig):
        config.validate()
        self.config = config
        self._validate_scene()
        spec = self._compose()
        compose.set_options(spec, config.timestep, config.contact, config.max_geom_pairs, config.jacobian)
        self.mj_model: mujoco.MjModel = compose.compile_spec(spec, self.name)
        self.mj_spec = spec  # the composed scene; ``to_xml()`` gives MJCF for MuJoCo's viewer
        # CPU MuJoCo would silently reset a diverging state; we detect and surface it instead.
        self.mj_model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        self.mjx_model = mjx.put_model(self.mj_model)
        problems = self._position_dependence()
        if config.pipeline == "velocity" and problems:
            raise ValueError(f"pipeline='velocity' needs a translation-only model; {self.name} has {problems}")
        self.pipeline = config.pipeline if config.pipeline != "auto" else ("full" if problems else "velocity")
        """The pipeline in use: 'full' or 'velocity' (see ``EnvConfig.pipeline``)."""
        self._lookup_ids()

    # ----- construction -------------------------------------------------------------------------
    def _validate_scene(self) -> None:
        """Scene-specific size checks (ValueError naming what is allowed)."""

    def _compose(self) -> mujoco.MjSpec:
        raise NotImplementedError

    def _position_dependence(self) -> str:
        """What in the model makes the position stage change within a control step ('' if nothing).

        The 'velocity' pipeline reuses the position stage across substeps: only sound when nothing it
        computes depends on the positions (slide joints only, no tendons, constraints or sensors)."""
        m = self.mj_model
        problems = []
        if np.any(m.jnt_type != mujoco.mjtJoint.mjJNT_SLIDE):
            problems.append("joints other than slide joints")
        if m.ntendon or m.nsensor or m.neq:
            problems.append("tendons, sensors or equality constraints")
        if self.config.contact == "mjx":
            problems.append("MJX contacts (contact='mjx')")
        return ", ".join(problems)

    @property
    def agent_names(self) -> list[str]:
        return [f"agent_{i}" for i in range(self.config.n_agents)]

    @property
    def n_landmarks(self) -> int:
        return 0

    @property
    def arena_extent(self) -> float:
        """The largest |x| or |y| of any initial position (agents, landmarks, ball)."""
        raise NotImplementedError

    def position_limit(self, step) -> jax.Array:
        """The largest |x| or |y| a body can reach in ``step`` control steps from the arena without ever
        averaging more than ``MAX_SPEED``: beyond it the state has exploded (e.g. 1e20, where squared
        distances overflow float32 and the reward turns -inf)."""
        return self.arena_extent + MAX_SPEED * self.config.control_dt * jnp.asarray(step, jnp.float32)

    def _lookup_ids(self) -> None:
        m = self.mj_model
        jnt = lambda name: m.joint(name)
        self._agent_qpos = np.array(
            [[jnt(f"{a}/{ax}").qposadr[0] for ax in "xy"] for a in self.agent_names], dtype=np.int32
        )
        self._agent_dof = np.array(
            [[jnt(f"{a}/{ax}").dofadr[0] for ax in "xy"] for a in self.agent_names], dtype=np.int32
        )
        self._agent_act = np.array(
            [[m.actuator(f"{a}/f{ax}").id for ax in "xy"] for a in self.agent_names], dtype=np.int32
        )
        if self.has_ball:
            self._ball_qpos = np.array([jnt(f"ball/{ax}").qposadr[0] for ax in "xy"], dtype=np.int32)
            self._ball_dof = np.array([jnt(f"ball/{ax}").dofadr[0] for ax in "xy"], dtype=np.int32)
        self._landmark_mocap = np.array(
            [m.body(f"landmark_{i}/landmark").mocapid[0] for i in range(self.n_landmarks)], dtype=np.int32
        )
        # Every contact body (agents, then the ball): computed once, used by every substep.
        self._body_qpos, self._body_dof = self._agent_qpos, self._agent_dof
        if self.has_ball:
            self._body_qpos = np.concatenate([self._agent_qpos, self._ball_qpos[None]])
            self._body_dof = np.concatenate([self._agent_dof, self._ball_dof[None]])
        radius = [self.config.agent_radius] * self.config.n_agents
        passes = [False] * self.config.n_agents
        if self.has_ball:
            radius.append(self.ball_radius)
            passes.append(True)
        self._body_radius = np.array(radius, dtype=np.float32)
        self._passes_mouth = np.array(passes)

    # ----- public API ---------------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        return self.config.n_agents

    @property
    def num_actions(self) -> int:
        """Discrete actions per agent (5; 1 + 4 per push level); in continuous mode, the action dimension (2)."""
        return 2 if self.config.continuous_actions else 1 + 4 * len(self.config.push_levels)

    @property
    def team(self) -> np.ndarray:
        """[N] int32 team ids (zeros for the cooperative scenes)."""
        return np.zeros(self.config.n_agents, dtype=np.int32)

    @property
    def num_teams(self) -> int:
        return len(np.unique(self.team))

    @property
    def first_team(self) -> np.ndarray:
        """[N] bool, team 0: the side rewards are logged from (soccer's are zero-sum: a mean over both is 0)."""
        return np.asarray(self.team) == 0

    def agent_groups(self, final: Snapshot) -> tuple[np.ndarray, list[int]]:
        """Agents grouped for plots: (an order [N] of the agents, the group boundaries in that order).
        By team here; a scene whose groups form during the episode uses ``final``, the episode's last
        ``Snapshot`` (world frame: agents, landmarks, ball)."""
        team = np.asarray(self.team)
        order = np.argsort(team, kind="stable")
        return order, [int(b) + 1 for b in np.flatnonzero(np.diff(team[order]))]

    def initial(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Initial ``qpos`` [nq] and ``mocap_pos`` [nmocap, 3] from a key; shared by both backends."""
        init = self._sample(key)
        qpos = jnp.zeros(self.mj_model.nq, jnp.float32).at[self._agent_qpos].set(init.pos)
        if self.has_ball:
            qpos = qpos.at[self._ball_qpos].set(init.ball_pos)
        mocap = self._mocap0()
        if self.n_landmarks:
            mocap = mocap.at[self._landmark_mocap, :2].set(init.landmarks)
        return qpos, mocap

    def _mocap0(self) -> jax.Array:
        """[nmocap, 3] the mocap bodies' positions as authored, ordered by mocap id."""
        m = self.mj_model
        bodies = np.argsort(m.body_mocapid)[-m.nmocap :] if m.nmocap else np.zeros(0, int)
        return jnp.asarray(m.body_pos[bodies], jnp.float32).reshape(m.nmocap, 3)

    def reset(self, key: jax.Array) -> State:
        """A fresh episode drawn from ``key``. Pure; jit- and vmap-able."""
        qpos, mocap = self.initial(key)
        data = mjx.make_data(self.mjx_model).replace(qpos=qpos, mocap_pos=mocap)
        snap = self.snapshot(data.qpos, data.qvel, data.mocap_pos)
        info = self.initial_info()
        return State(
            data=data,
            obs=self.observe(snap),
            reward=jnp.zeros(self.n_agents, jnp.float32),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
            metrics=self.zero_metrics(),
            info=info,
        )

    def initial_info(self) -> dict[str, jax.Array]:
        """``State.info`` of a fresh episode: the step counter and what the task carries between steps."""
        return {"step": jnp.zeros((), jnp.int32), **self._task_carry0()}

    def zero_metrics(self) -> dict[str, jax.Array]:
        """The metrics dict of ``step`` with zero values (its shapes, without running the task)."""
        m = self.mj_model
        snap = self.snapshot(jnp.zeros(m.nq), jnp.zeros(m.nv), jnp.zeros((m.nmocap, 3)))
        shapes = jax.eval_shape(lambda: self.evaluate(snap, snap, self.initial_info(), False))
        zeros = {k: jnp.zeros(v.shape, v.dtype) for k, v in shapes.metrics.items()}
        if self.config.contact_pairs == "neighbours":  # step's own key (physics, not the task)
            zeros["contact_list_unsafe"] = jnp.float32(0.0)
        return zeros

    def step(self, state: State, action: jax.Array) -> State:
        """One control step. ``action``: int32 [N] (discrete) or float32 [N, 2] (continuous).

        Soccer actions are in each team's own (mirrored) frame, like its observations.
        """
        self.check_state(state)
        ctrl, invalid = self.action_to_ctrl(action)
        data = state.data
        prev = self.snapshot(data.qpos, data.qvel, data.mocap_pos)
        u = jnp.zeros(self.mj_model.nu, jnp.float32).at[self._agent_act].set(ctrl)
        data = data.replace(ctrl=u)

        data, unsafe = self.physics(data)
        cur = self.snapshot(data.qpos, data.qvel, data.mocap_pos)
        out = self.evaluate(prev, cur, state.info, invalid)
        metrics = out.metrics if unsafe is None else {**out.metrics, "contact_list_unsafe": unsafe}
        return State(data, out.obs, out.reward, out.terminated, out.truncated, metrics, out.info)

    def physics(self, data: mjx.Data) -> tuple[mjx.Data, jax.Array | None]:
        """``config.substeps`` MJX substeps with the contact forces recomputed before each one. Returns the
        data and, with ``contact_pairs='neighbours'``, whether this step's neighbour list may have missed a
        contact (1.0) or not (0.0); else None."""
        m, cfg = self.mjx_model, self.config
        listed = cfg.contact == "spring" and cfg.contact_pairs == "neighbours"
        listed = listed and cfg.contact_neighbours < len(self._body_radius) - 1  # else the list is every pair
        idx = overflow = None
        if listed:
            radius = jnp.asarray(self._body_radius)
            idx, overflow = contact.neighbour_list(
                data.qpos[self._body_qpos], radius, cfg.contact_neighbours, cfg.contact_margin
            )

        def forces(d):
            return self.contact_qfrc(d.qpos, d.qvel, jnp, idx)

        if self.pipeline == "full":

            def advance(d):
                return mjx.step(m, d.replace(qfrc_applied=forces(d)))

        else:
            data = mjx.fwd_position(m, data)

            def advance(d):
                d = d.replace(qfrc_applied=forces(d))
                d = mjx.fwd_acceleration(m, mjx.fwd_actuation(m, mjx.fwd_velocity(m, d)))
                return mjx.euler(m, d.replace(qacc=d.qacc_smooth))

        if not listed:
            data = jax.lax.fori_loop(0, cfg.substeps, lambda _, d: advance(d), data, unroll=cfg.unrolls()[0])
            return data, (jnp.float32(0.0) if cfg.contact_pairs == "neighbours" else None)

        def substep(_, carry):  # and the distance each body covered, for the list's guarantee
            d, travel = carry
            d = advance(d)
            return d, travel + jnp.linalg.norm(d.qvel[self._body_dof], axis=-1) * cfg.timestep

        travel0 = jnp.zeros(len(self._body_radius), data.qvel.dtype)
        data, travel = jax.lax.fori_loop(0, cfg.substeps, substep, (data, travel0), unroll=cfg.unrolls()[0])
        # A pair left out had a gap of at least the margin; it can have touched only if its bodies together
        # travelled that far.
        unsafe = (overflow > 0) | (2 * jnp.max(travel) >= cfg.contact_margin)
        return data, unsafe.astype(jnp.float32)

    def check_state(self, state: State) -> None:
        """ValueError unless ``state`` has this env's shapes (one env's, not a batch's; not another size's)."""
        expected = {"data.qpos": (self.mj_model.nq,), "obs.self": (self.n_agents, 4)}
        found = {"data.qpos": np.shape(state.data.qpos), "obs.self": np.shape(state.obs.self)}
        if found != expected:
            raise ValueError(
                f"{self.name} (n_agents={self.n_agents}): the state does not come from this env: expected "
                f"shapes {expected}, got {found} (a state of another scene or size, or a batch: step a batch "
                "with swarm_mjx.wrappers.batch)"
            )

    # ----- shared by both backends --------------------------------------------------------------
    def check_action(self, action) -> None:
        """Static checks of shape and dtype, plus value checks when the action is concrete.

        Raises ValueError saying what was expected. Inside ``jit`` only the static checks can run; NaN
        or out-of-range discrete actions are then flagged in ``metrics['invalid_action']`` and zero
        all controls, which is what CPU MuJoCo does with a NaN control.
        """
        n, continuous = self.n_agents, self.config.continuous_actions
        want_shape, want_kind = ((n, 2), jnp.floating) if continuous else ((n,), jnp.integer)
        expected = f"{'float32' if continuous else 'int32'} actions of shape {want_shape}"
        if not isinstance(action, jax.Array | np.ndarray | np.generic):
            raise ValueError(f"{self.name}: expected {expected} as a jax or numpy array, got a {type(action).__name__}")
        shape, dtype = tuple(np.shape(action)), jnp.result_type(action)
        if shape != want_shape or not jnp.issubdtype(dtype, want_kind):
            raise ValueError(f"{self.name}: expected {expected}, got {dtype} {shape}")
        if isinstance(action, jax.core.Tracer):
            return
        values = np.asarray(action)
        if continuous:
            # float32 is what the physics gets: 1e300 (float64) would become inf there.
            bad = ~(np.abs(values) <= np.finfo(np.float32).max)
            if bad.any():
                agents = [self.agent_names[i] for i in np.unique(np.nonzero(bad)[0])]
                raise ValueError(
                    f"{self.name}: actions must be finite float32 values (those beyond [-1, 1] act as clipped); "
                    f"{agents} got {values[np.any(bad, axis=-1)].tolist()}"
                )
        elif values.min() < 0 or values.max() >= self.num_actions:
            raise ValueError(f"{self.name}: discrete actions must lie in [0, {self.num_actions}), got {values}")

    def action_to_ctrl(self, action) -> tuple[jax.Array, jax.Array]:
        """Actions → unit controls [N, 2] in the world frame, and an ``invalid`` flag."""
        self.check_action(action)
        action = jnp.asarray(action)
        if self.config.continuous_actions:
            invalid = ~jnp.all(jnp.isfinite(action))
            ctrl = jnp.clip(action.astype(jnp.float32), -1.0, 1.0)
        else:
            k = self.num_actions
            invalid = jnp.any((action < 0) | (action >= k))
            ctrl = jnp.asarray(discrete_controls(self.config.push_levels))[jnp.clip(action, 0, k - 1)]
        ctrl = ctrl * self._frame_sign()
        return jnp.where(invalid, 0.0, ctrl), invalid

    def _frame_sign(self) -> jax.Array:
        """[N, 2] per-agent sign that maps its own frame to the world's (all ones but in soccer)."""
        return jnp.ones((self.n_agents, 2), jnp.float32)

    def snapshot(self, qpos, qvel, mocap_pos) -> Snapshot:
        qpos, qvel, mocap_pos = jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(mocap_pos)
        if self.has_ball:
            ball_pos, ball_vel = qpos[self._ball_qpos], qvel[self._ball_dof]
        else:
            ball_pos = ball_vel = jnp.zeros(2, qpos.dtype)
        return Snapshot(
            pos=qpos[self._agent_qpos],
            vel=qvel[self._agent_dof],
            ball_pos=ball_pos,
            ball_vel=ball_vel,
            landmarks=mocap_pos[self._landmark_mocap, :2],
        )

    def contact_qfrc(self, qpos, qvel, xp, neighbours=None):
        """Generalised contact forces [nv] for the current state (``xp``: numpy or jax.numpy); ``neighbours``:
        a ``contact.neighbour_list`` index (JAX only), the pairs to take, else every pair."""
        nv = self.mj_model.nv
        if self.config.contact != "spring":
            return xp.zeros(nv, dtype=xp.float32) if xp is jnp else np.zeros(nv)
        dof_idx = self._body_dof
        pos, vel = qpos[self._body_qpos], qvel[dof_idx]
        k, c = self.config.contact_stiffness, self.config.contact_damping
        if neighbours is None:
            force = contact.pair_forces(pos, vel, xp.asarray(self._body_radius), k, c, xp)
        else:
            force = contact.listed_pair_forces(pos, vel, jnp.asarray(self._body_radius), neighbours, k, c)
        if self.walls is not None:
            force = force + contact.wall_forces(
                pos, vel, xp.asarray(self._body_radius), xp.asarray(self._passes_mouth), self.walls, k, c, xp
            )
        if xp is jnp:
            return jnp.zeros(nv, force.dtype).at[dof_idx].set(force)
        out = np.zeros(nv)
        out[dof_idx] = force
        return out

    class Outcome(NamedTuple):
        obs: Obs
        reward: jax.Array
        terminated: jax.Array
        truncated: jax.Array
        metrics: dict
        info: dict

    def evaluate(self, prev: Snapshot, cur: Snapshot, info: dict, invalid, fault=False) -> SwarmEnv.Outcome:
        """Observation, reward, termination and metrics after a step from ``prev`` to ``cur``.

        A non-finite or exploding state (a speed beyond ``MAX_SPEED``, a position beyond
        ``position_limit``) or ``fault`` (e.g. a CPU MuJoCo warning) ends the episode with its reward masked
        and a finite observation (NaN as 0, positions and speeds clipped to those limits);
        ``metrics['unstable']`` says so. Clipping leaves a stable state as it is.
        """
        step = info["step"] + 1
        limit = self.position_limit(step)
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in cur]))
        speed_ok = jnp.all(jnp.abs(cur.vel) < MAX_SPEED) & jnp.all(jnp.abs(cur.ball_vel) < MAX_SPEED)
        where_ok = jnp.all(jnp.array([jnp.all(jnp.abs(x) <= limit) for x in (cur.pos, cur.ball_pos, cur.landmarks)]))
        unstable = ~(finite & speed_ok & where_ok) | jnp.asarray(fault)

        def clean(s: Snapshot) -> Snapshot:
            s = Snapshot(*(jnp.nan_to_num(x, posinf=0.0, neginf=0.0) for x in s))
            bounds = (limit, MAX_SPEED, limit, MAX_SPEED, limit)  # Snapshot's order: pos, vel, ball_pos, ...
            return Snapshot(*(jnp.clip(x, -b, b) for x, b in zip(s, bounds, strict=True)))

        prev, cur = clean(prev), clean(cur)
        carry = {k: info[k] for k in self._task_carry0()}
        terms, done, metrics, carry = self._task(prev, cur, carry)
        reward = sum(terms.values())
        metrics = {**metrics, **{f"reward/{k}": jnp.mean(v[self.first_team]) for k, v in terms.items()}}
        metrics["unstable"] = unstable.astype(jnp.float32)
        metrics["invalid_action"] = jnp.asarray(invalid).astype(jnp.float32)
        terminated = done | unstable
        return SwarmEnv.Outcome(
            obs=self.observe(cur),
            reward=jnp.where(unstable, 0.0, reward).astype(jnp.float32),
            terminated=terminated,
            truncated=(step >= self.config.episode_length) & ~terminated,
            metrics=metrics,
            info={**info, **carry, "step": step},
        )

    def observe(self, snap: Snapshot) -> Obs:
        own = jnp.concatenate([snap.pos, snap.vel], axis=-1) * jnp.tile(self._frame_sign(), (1, 2))
        if self.config.comm_radius is None:
            adjacency = jnp.ones((self.n_agents, self.n_agents), bool)
        else:
            d = jnp.linalg.norm(snap.pos[:, None] - snap.pos[None], axis=-1)
            adjacency = (d <= self.config.comm_radius) | jnp.eye(self.n_agents, dtype=bool)
        return Obs(
            self=own.astype(jnp.float32),
            entities=self._entities(snap).astype(jnp.float32),
            adjacency=adjacency,
            team=jnp.asarray(self.team),
        )

    # ----- scene hooks --------------------------------------------------------------------------
    def _sample(self, key: jax.Array) -> Init:
        raise NotImplementedError

    def _entities(self, snap: Snapshot) -> jax.Array:
        raise NotImplementedError

    def _task(self, prev: Snapshot, cur: Snapshot, carry: dict) -> tuple[dict, jax.Array, dict, dict]:
        """Returns (reward terms {name: [N]} already weighted, terminal flag, metrics, carry).

        ``carry``: what the task keeps from step to step (the keys of ``_task_carry0``; returned updated)."""
        raise NotImplementedError

    def _task_carry0(self) -> dict[str, jax.Array]:
        """The task's carry on an episode's first step (kept in ``State.info``; none by default)."""
        return {}


# ----- config checks ------------------------------------------------------------------------------
_COMPARE = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}


def check_number(config, name: str, *bounds, integer: bool = False, optional: bool = False, note: str = "") -> None:
    """ValueError unless ``config.<name>`` is a finite number (an integer if ``integer``; None if
    ``optional``) meeting every ``(op, bound)`` of ``bounds``, e.g. ``(">", 0)``; it names the field and the
    range (``note``: where a bound comes from)."""
    value = getattr(config, name)
    if optional and value is None:
        return
    types = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    ok = isinstance(value, types) and not isinstance(value, bool) and np.isfinite(value)
    if not (ok and all(_COMPARE[op](value, bound) for op, bound in bounds)):
        valid = "an integer" if integer else "a finite number"
        valid += "".join(f"{' and' if i else ''} {op} {bound:g}" for i, (op, bound) in enumerate(bounds))
        valid += " or None" if optional else ""
        raise ValueError(f"{name} must be {valid}{f' ({note})' if note else ''}, got {value!r}")


def check_bool(config, name: str) -> None:
    value = getattr(config, name)
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be True or False, got {value!r}")


def check_choice(config, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(config, name)
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")


# ----- helpers the scenes share -------------------------------------------------------------------
def grid_shape(n: int, width: float, height: float, radius: float) -> tuple[int, int]:
    """The coarsest grid over a width x height box with at least n cells that each hold a sphere."""
    rows = max(1, int(np.ceil(np.sqrt(n * height / width))))
    cols = int(np.ceil(n / rows))
    if width / cols < 2 * radius or height / rows < 2 * radius:
        raise ValueError(f"{n} agents of radius {radius} do not fit without overlap in a {width:g} x {height:g} box")
    return rows, cols


def sample_grid(key, n: int, lo, hi, radius: float, shape: tuple[int, int]) -> jax.Array:
    """n non-overlapping sphere centres in the box [lo, hi] (each [2]): a shuffled, jittered grid.

    Each sphere gets its own cell (a random permutation of the cells) and a uniform offset that keeps
    it inside that cell, so no two overlap, with no rejection loop: fixed cost at any n.
    """
    rows, cols = shape
    lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    cell = (hi - lo) / jnp.array([cols, rows], jnp.float32)
    k_perm, k_jit = jax.random.split(key)
    idx = jax.random.permutation(k_perm, rows * cols)[:n]
    corner = lo + jnp.stack([idx % cols, idx // cols], axis=-1) * cell
    jitter = jax.random.uniform(k_jit, (n, 2), minval=radius, maxval=cell - radius)
    return corner + jitter


def uniform(key, shape, lo: float, hi: float) -> jax.Array:
    return jax.random.uniform(key, shape, jnp.float32, lo, hi)
