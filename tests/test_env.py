"""The environment API: jit once, vmap consistency, determinism, auto-reset, task semantics, bad input."""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import jitted, small_env
from scipy.optimize import linear_sum_assignment

import swarm_mjx
from swarm_mjx import env as env_mod
from swarm_mjx import pettingzoo, wrappers
from swarm_mjx.cpu import CpuEnv
from swarm_mjx.env import Snapshot
from swarm_mjx.nn import make_network
from swarm_mjx.scenes import compose


def random_actions(key, env, shape=()):
    return jax.random.randint(key, (*shape, env.n_agents), 0, env.num_actions, jnp.int32)


def rollout(env, step, state, key, steps):
    states = []
    for k in jax.random.split(key, steps):
        state = step(state, random_actions(k, env))
        states.append(state)
    return states


# ----- construction -------------------------------------------------------------------------------
def test_scenes_tuple():
    assert swarm_mjx.SCENES == ("coverage", "formation", "soccer")


def test_unknown_scene_lists_valid_ones():
    with pytest.raises(ValueError, match="coverage, formation, soccer"):
        swarm_mjx.make("hockey")


@pytest.mark.parametrize(
    "scene, overrides, message",
    [
        ("formation", {"n_agents": 5}, "even"),
        ("soccer", {"n_agents": 7}, "even"),
        ("coverage", {"n_agents": 0}, ">= 1"),
        ("soccer", {"n_agents": 0}, ">= 1"),
        ("coverage", {"n_agents": 10_000}, "do not fit"),
        ("coverage", {"bogus": 1}, "valid options"),
        ("coverage", {"contact": "magic"}, "contact must be"),
        ("coverage", {"pipeline": "warp"}, "pipeline must be"),
        ("coverage", {"substep_unroll": 0}, "substep_unroll"),
        ("coverage", {"assignment_unroll": 0}, "assignment_unroll"),
        ("coverage", {"substep_unroll": "fast"}, "substep_unroll"),
        ("coverage", {"assignment_impl": "cuda"}, "assignment_impl must be one of 'auto', 'jax', 'pallas'"),
        ("coverage", {"pipeline": "velocity", "contact": "mjx"}, "translation-only"),
        # Non-physical numbers: each names the field and its valid range.
        ("coverage", {"control_dt": 0.0}, r"control_dt must be a finite number > 0, got 0.0"),
        ("coverage", {"control_dt": -0.1}, r"control_dt must be a finite number > 0, got -0.1"),
        ("coverage", {"control_dt": float("nan")}, r"control_dt must be a finite number > 0, got nan"),
        ("formation", {"force": float("nan")}, r"force must be a finite number > 0, got nan"),
        ("coverage", {"contact_stiffness": -1.0}, r"contact_stiffness must be a finite number >= 0"),
        ("soccer", {"mouth_width": -0.5}, r"mouth_width must be a finite number > 0 and <= 1.6"),
        ("soccer", {"mouth_width": 2.0}, r"mouth_width must be a finite number > 0 and <= 1.6"),
        ("coverage", {"comm_radius": float("nan")}, r"comm_radius must be a finite number > 0 or None, got nan"),
        ("coverage", {"continuous_actions": "no"}, r"continuous_actions must be True or False, got 'no'"),
        ("coverage", {"substeps": 2.5}, r"substeps must be an integer >= 1, got 2.5"),
        ("coverage", {"n_agents": True}, r"n_agents must be an integer >= 1, got True"),
        ("coverage", {"arena_half": 0.0}, r"arena_half must be a finite number > 0, got 0.0"),
        ("formation", {"arena_half": float("inf")}, r"arena_half must be a finite number > 0, got inf"),
        ("formation", {"outer_radius": 0.4}, r"outer_radius must be a finite number > 0.5 \(inner_radius"),
        ("soccer", {"half_x": -1.2}, r"half_x must be a finite number > 0, got -1.2"),
        ("soccer", {"kickoff_gap": 1.2}, r"kickoff_gap must be a finite number >= 0 and < 1.2"),
        ("soccer", {"goal_weight": float("nan")}, r"goal_weight must be a finite number, got nan"),
        ("formation", {"push_levels": (1.0, 1.5)}, r"push_levels must be .* numbers in \(0, 1\]"),
        ("formation", {"push_levels": ()}, r"push_levels must be a non-empty tuple"),
        ("coverage", {"push_levels": (0.5, 0.5)}, r"push_levels must be .*distinct"),
        ("coverage", {"push_levels": [1.0, 0.25]}, r"push_levels must be a non-empty tuple"),
    ],
)
def test_invalid_config_is_a_value_error(scene, overrides, message):
    with pytest.raises(ValueError, match=message):
        swarm_mjx.make(scene, **overrides)


def test_model_is_composed_by_name(scene):
    env = small_env(scene)
    m = env.mj_model
    assert m.nu == 2 * env.n_agents
    assert m.opt.timestep == pytest.approx(env.config.control_dt / env.config.substeps)
    assert m.camera("top").id >= 0
    names = [m.body(i).name for i in range(m.nbody)]
    assert all(f"{a}/agent" in names for a in env.agent_names)
    assert ("ball/ball" in names) == (scene == "soccer")


def test_missing_mjcf_names_scene_and_file(tmp_path, monkeypatch):
    monkeypatch.setattr(compose, "ASSETS", tmp_path)
    with pytest.raises(FileNotFoundError, match=r"scene 'coverage'.*arena"):
        swarm_mjx.make("coverage", n_agents=2)
    (tmp_path / "arena.xml").write_text("<mujoco><worldbody><geom type='sphere'></mujoco>")
    with pytest.raises(ValueError, match=r"scene 'coverage'.*arena.xml"):
        swarm_mjx.make("coverage", n_agents=2)


# ----- jit, shapes, vmap, determinism -------------------------------------------------------------
def test_jit_once_shapes_and_finite(scene):
    env = small_env(scene)
    chex.clear_trace_counter()  # counts are per function name, shared by the scenes' bound methods
    step = chex.assert_max_traces(env.step, n=1)
    jstep = jax.jit(step)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    n, m = env.n_agents, {"coverage": env.n_agents, "formation": 1, "soccer": 3}[scene]
    f = 5 if scene == "soccer" else 2  # soccer: relative position and the entity-type one-hot
    for st in rollout(env, jstep, state, jax.random.PRNGKey(1), 12):
        obs, state = st.obs, st
        assert obs.self.shape == (n, 4) and obs.self.dtype == jnp.float32
        assert obs.entities.shape == (n, m, f) and obs.entities.dtype == jnp.float32
        assert obs.adjacency.shape == (n, n) and obs.adjacency.dtype == jnp.bool_
        assert obs.team.shape == (n,)
        assert state.reward.shape == (n,) and state.reward.dtype == jnp.float32
        assert state.terminated.shape == () and state.truncated.shape == ()
        for leaf in jax.tree.leaves((obs.self, obs.entities, state.reward, state.metrics)):
            assert np.all(np.isfinite(leaf))
    assert env.num_actions == 5


def test_vmap_equals_single_calls(scene):
    env, reset, step = jitted(scene)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    batched = jax.jit(jax.vmap(env.reset))(keys)
    actions = random_actions(jax.random.PRNGKey(4), env, (4,))
    batched = jax.jit(jax.vmap(env.step))(batched, actions)
    for b in range(4):
        single = step(reset(keys[b]), actions[b])
        np.testing.assert_allclose(batched.obs.self[b], single.obs.self, atol=1e-5)
        np.testing.assert_allclose(batched.reward[b], single.reward, atol=1e-5)
    same = jax.jit(jax.vmap(env.reset))(jnp.stack([keys[0], keys[0]]))
    np.testing.assert_array_equal(same.obs.self[0], same.obs.self[1])


def test_same_key_same_rollout_bitwise_and_keys_differ(scene):
    env = small_env(scene)
    batch = wrappers.batch(env, 2)

    @jax.jit
    def run(key):
        def body(state, k):
            state = batch.step(state, random_actions(k, env, (2,)))
            return state, (state.data.qpos, state.reward)

        return jax.lax.scan(body, batch.reset(key), jax.random.split(key, 210))[1]

    q1, r1 = run(jax.random.PRNGKey(7))
    q2, r2 = run(jax.random.PRNGKey(7))
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(r1, r2)
    assert q1.shape[0] == 210
    q3, _ = run(jax.random.PRNGKey(8))
    assert not np.allclose(q1[0], q3[0])
    _, reset, _ = jitted(scene)
    assert not np.allclose(reset(jax.random.PRNGKey(1)).obs.self, reset(jax.random.PRNGKey(2)).obs.self)


def test_start_without_overlap_at_300_agents():
    env = swarm_mjx.make("coverage", n_agents=300)
    pos = np.asarray(jax.jit(env.reset)(jax.random.PRNGKey(0)).obs.self[:, :2])
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(300) * 10
    assert d.min() >= 2 * env.config.agent_radius
    assert np.all(np.abs(pos) <= 1.0)


# ----- auto-reset and truncation ------------------------------------------------------------------
def test_truncation_then_auto_reset():
    env = swarm_mjx.make("coverage", n_agents=3, episode_length=3)
    auto = wrappers.AutoReset(env)
    state = auto.reset(jax.random.PRNGKey(0))
    step = jax.jit(auto.step)
    first = np.asarray(state.obs.self)
    a = jnp.full(3, 2, jnp.int32)
    seen = []
    for _ in range(3):
        state = step(state, a)
        seen.append((bool(state.terminated), bool(state.truncated), int(state.info["step"])))
    assert seen == [(False, False, 1), (False, False, 2), (False, True, 0)]
    # The returned obs starts the next episode (agents at rest); final_obs is the finished one's last.
    assert np.allclose(state.obs.self[:, 2:], 0.0)
    assert not np.allclose(state.info["final_obs"].self, state.obs.self)
    assert not np.allclose(state.obs.self, first)
    assert state.info["final_length"] == 3
    state = step(state, a)
    assert int(state.info["step"]) == 1 and not bool(state.truncated)


def test_termination_is_not_truncation():
    env = swarm_mjx.make("coverage", n_agents=3)
    auto = wrappers.AutoReset(env)
    state = auto.reset(jax.random.PRNGKey(0))
    # Put each agent on a landmark: success on the next step.
    lm = state.data.mocap_pos[env._landmark_mocap, :2]
    qpos = state.data.qpos.at[env._agent_qpos].set(lm)
    state = state.replace(data=state.data.replace(qpos=qpos))
    state = jax.jit(auto.step)(state, jnp.zeros(3, jnp.int32))
    assert bool(state.terminated) and not bool(state.truncated)
    assert state.metrics["success"] == 1.0
    assert int(state.info["step"]) == 0


# ----- task semantics against independent oracles -------------------------------------------------
def snap_of(env, pos, landmarks=None, ball=(0.0, 0.0)):
    n = env.n_agents
    lm = jnp.zeros((0, 2)) if landmarks is None else jnp.asarray(landmarks, jnp.float32)
    z = jnp.zeros(2)
    return Snapshot(jnp.asarray(pos, jnp.float32), jnp.zeros((n, 2)), jnp.asarray(ball, jnp.float32), z, lm)


def first_step_task(env):
    """The scene's task on an episode's first step (its carry as after a reset), without the carry."""
    return jax.jit(lambda prev, cur: env._task(prev, cur, env._task_carry0())[:3])


@pytest.mark.parametrize("warm_start", [True, False])
def test_coverage_reward_is_scipy_optimal_assignment(warm_start):
    env = swarm_mjx.make("coverage", n_agents=12, assignment_warm_start=warm_start)
    rng = np.random.default_rng(0)
    task = jax.jit(env._task)
    carry = env._task_carry0()
    pos, lm = rng.uniform(-1, 1, (12, 2)), rng.uniform(-1, 1, (12, 2))
    for t in range(8):
        # Half the steps a small move (the warm start's case), half a fresh draw (a stale warm start).
        pos = pos + rng.normal(0, 0.1, pos.shape) if t % 2 else rng.uniform(-1, 1, (12, 2))
        dist = np.linalg.norm(pos[:, None] - lm[None], axis=-1)
        r, c = linear_sum_assignment(dist)
        s = snap_of(env, pos, lm)
        terms, done, _, carry = task(s, s, carry)
        np.testing.assert_allclose(terms["coverage"], -dist[r, c].mean(), rtol=1e-5)
        assert not bool(done)
    assert set(carry) == ({"assign_duals", "assign_warm"} if warm_start else set())


def ring_by_hand(centre, radius: float, m: int) -> np.ndarray:
    """[m, 2] a ring's targets as SPEC.md draws them, for m = 5 or 10 agents: the regular pentagon of
    circumradius ``radius`` centred on ``centre``, one vertex straight up (+y); its 5 vertices, then (m = 10)
    its 5 edge midpoints."""
    up = np.deg2rad(90.0 + 72.0 * np.arange(5))  # the vertices, 72 degrees apart from +y
    vertices = np.asarray(centre, np.float64) + radius * np.stack([np.cos(up), np.sin(up)], axis=-1)
    if m == 5:
        return vertices
    assert m == 10
    return np.concatenate([vertices, (vertices + np.roll(vertices, -1, axis=0)) / 2])


def rings_by_hand(centre, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(inner, outer) targets: the SPEC's circumradii 0.5 and 1.0."""
    return ring_by_hand(centre, 0.5, m), ring_by_hand(centre, 1.0, m)


def test_formation_perfect_formation_succeeds_and_near_miss_does_not():
    env = swarm_mjx.make("formation", n_agents=20)
    centre = np.array([0.2, -0.3])
    inner, outer = rings_by_hand(centre, 10)
    pos = np.concatenate([outer[::-1], inner])  # any order: the rings and the assignment decide
    task = first_step_task(env)
    terms, done, metrics = task(*[snap_of(env, pos, centre[None])] * 2)
    assert bool(done) and metrics["success"] == 1.0
    np.testing.assert_allclose(terms["formation"], 0.0, atol=1e-5)
    for ring in (0, 10):  # an outer agent, then an inner one, 0.15 off its target
        missed = pos.copy()
        missed[ring] += np.array([0.0, 0.15])
        terms, done, metrics = task(*[snap_of(env, missed, centre[None])] * 2)
        assert not bool(done) and metrics["success"] == 0.0
        np.testing.assert_allclose(terms["formation"], formation_oracle(env, missed, centre), rtol=1e-5)
        np.testing.assert_allclose(terms["formation"], -0.15 / 20, rtol=1e-4)


def test_formation_agent_groups_by_distance_to_the_landmark():
    """The plots' inner and outer teams are the reward's: nearest the landmark, not the origin. Here the
    two orderings differ (agent 1 sits on the origin, far from the landmark; agents 0 and 2 beside it)."""
    env = swarm_mjx.make("formation", n_agents=4)
    centre = np.array([0.5, 0.5])
    pos = np.array([[0.6, 0.6], [0.0, 0.0], [0.5, 0.4], [-0.9, -0.9]])
    by_origin = np.argsort(np.linalg.norm(pos, axis=-1))
    assert set(by_origin[:2]) == {1, 2}  # the old grouping would put agent 1 in the inner team
    order, bounds = env.agent_groups(snap_of(env, pos, centre[None]))
    assert bounds == [2] and sorted(order) == [0, 1, 2, 3]
    assert set(order[:2]) == {0, 2} and set(order[2:]) == {1, 3}
    # The reward's teams: the inner group on the inner ring and the outer group on the outer one succeed.
    inner, outer = (np.asarray(t) for t in env.targets(jnp.asarray(centre, jnp.float32)))
    placed = pos.copy()
    placed[order[:2]], placed[order[2:]] = inner, outer
    _, done, metrics = first_step_task(env)(*[snap_of(env, placed, centre[None])] * 2)
    assert bool(done) and metrics["success"] == 1.0 and metrics["in_place"] == 1.0
    moved = placed.copy()
    moved[order[0]] += [0.0, 0.15]  # one inner agent 0.15 m off its point: 3 of 4 in place, no success
    _, done, metrics = first_step_task(env)(*[snap_of(env, moved, centre[None])] * 2)
    assert not bool(done) and metrics["success"] == 0.0 and metrics["in_place"] == pytest.approx(0.75)


def test_coverage_in_place_counts_agents_within_the_success_radius_of_their_landmark():
    """``in_place``: the fraction of agents within 0.1 of the landmark an optimal assignment gives them."""
    env = swarm_mjx.make("coverage", n_agents=4)
    lm = np.array([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]])
    pos = lm[[3, 2, 1, 0]] + np.array([[0.05, 0.0], [0.0, -0.09], [0.12, 0.0], [0.3, 0.3]])
    _, done, metrics = first_step_task(env)(*[snap_of(env, pos, lm)] * 2)
    assert not bool(done) and metrics["in_place"] == pytest.approx(0.5)


def formation_oracle(env, pos, centre) -> float:
    """The formation reward by hand: split by distance to the landmark, then scipy within each team."""
    m = env.n_agents // 2
    inner, outer = rings_by_hand(centre, m)
    order = np.argsort(np.linalg.norm(pos - np.asarray(centre), axis=-1), kind="stable")
    cost = 0.0
    for idx, tgt in ((order[:m], inner), (order[m:], outer)):
        d = np.linalg.norm(pos[idx][:, None] - np.asarray(tgt)[None], axis=-1)
        r, c = linear_sum_assignment(d)
        cost += np.minimum(d[r, c], 2.0).sum()
    return -cost / env.n_agents


def test_formation_warm_start_along_a_trajectory():
    """Carrying the duals step to step (agents drifting, some crossing between rings) keeps the optimum."""
    env = swarm_mjx.make("formation", n_agents=10)
    task = jax.jit(env._task)
    carry = env._task_carry0()
    rng = np.random.default_rng(3)
    centre = np.array([0.1, 0.2])
    pos = rng.uniform(-1, 1, (10, 2))
    for _ in range(8):
        pos = pos + rng.normal(0, 0.1, pos.shape)
        s = snap_of(env, pos, centre[None])
        terms, _, _, carry = task(s, s, carry)
        assert bool(carry["assign_warm"])
        np.testing.assert_allclose(terms["formation"], formation_oracle(env, pos, centre), rtol=1e-5)


@pytest.mark.parametrize("n_agents", [10, 20])
def test_pentagon_targets_match_the_spec(n_agents):
    """Both rings' targets, as sets, are the hand-built pentagons' points (vertices; for 10 a ring, midpoints too)."""
    env = swarm_mjx.make("formation", n_agents=n_agents)
    centre = np.array([-0.1, 0.4])
    for got, want in zip(env.targets(jnp.asarray(centre)), rings_by_hand(centre, n_agents // 2), strict=True):
        got = np.asarray(got)
        assert got.shape == want.shape
        np.testing.assert_allclose(got[0], want[0], atol=1e-6)  # the +y vertex first
        gap = np.linalg.norm(got[:, None] - want[None], axis=-1)
        r, c = linear_sum_assignment(gap)
        np.testing.assert_allclose(gap[r, c], 0.0, atol=1e-6)


def test_soccer_goal_scores_and_near_miss_does_not():
    env = swarm_mjx.make("soccer", n_agents=4)
    pos = np.array([[-0.5, 0.0], [-0.5, 0.3], [0.5, 0.0], [0.5, 0.3]])
    task = first_step_task(env)
    before = snap_of(env, pos, ball=(1.15, 0.1))
    terms, done, m = task(before, snap_of(env, pos, ball=(1.21, 0.1)))
    assert bool(done) and m["goal_red"] == 1.0 and m["goal_blue"] == 0.0
    np.testing.assert_allclose(terms["goal"], [1, 1, -1, -1])
    terms, done, m = task(before, snap_of(env, pos, ball=(1.21, 0.3)))  # outside the mouth
    assert not bool(done) and m["goal_red"] == 0.0
    terms, done, m = task(snap_of(env, pos, ball=(-1.15, 0.0)), snap_of(env, pos, ball=(-1.25, 0.0)))
    assert bool(done) and m["goal_blue"] == 1.0
    total = sum(terms.values())
    np.testing.assert_allclose(total[:2].sum() + total[2:].sum(), 0.0, atol=1e-6)  # zero-sum


def test_soccer_mirrored_observations():
    env = swarm_mjx.make("soccer", n_agents=2)
    s = snap_of(env, [[-0.5, 0.2], [0.5, 0.2]], ball=(0.1, 0.0))
    obs = jax.jit(env.observe)(s)
    # Red and blue mirror images: same own state, same relative entities.
    np.testing.assert_allclose(obs.self[0], obs.self[1], atol=1e-6)
    np.testing.assert_allclose(obs.entities[0, 1:], obs.entities[1, 1:], atol=1e-6)
    ctrl, _ = env.action_to_ctrl(jnp.array([2, 2], jnp.int32))  # "+x" in each own frame
    np.testing.assert_allclose(ctrl, [[1, 0], [-1, 0]])


def test_soccer_scripted_team_goes_for_the_ball_from_behind():
    """``Soccer.scripted_actions`` (``evaluate.versus``' scripted opponent), read from the observation in each
    team's own frame: lined up behind the ball it pushes toward the opponent's goal; beside or in front of
    the ball it heads for the point behind it. Blue's actions are in its mirrored frame (+x attacks)."""
    env = swarm_mjx.make("soccer", n_agents=4)  # red 0, 1; blue 2, 3
    # red 0 behind the ball, red 1 beside it; blue 2 behind it (blue attacks -x), blue 3 in front of it.
    obs = jax.jit(env.observe)(snap_of(env, [[-0.5, 0.0], [0.0, 0.5], [0.5, 0.0], [-0.5, -0.3]], ball=(0.0, 0.0)))
    plus_x, minus_x, minus_y = 2, 1, 3  # rows of DISCRETE_CONTROLS
    np.testing.assert_array_equal(env.scripted_actions(obs), [plus_x, minus_y, plus_x, minus_x])
    batched = jax.tree.map(lambda x: jnp.stack([x, x]), obs)  # any leading batch axes
    assert env.scripted_actions(batched).shape == (2, 4)


def test_push_levels_add_weaker_pushes_that_move_the_resting_point_by_their_fraction():
    """``push_levels=(1.0, 0.25)``: Discrete(9), actions 1-4 the full pushes as before, 5-8 the quarter ones.
    A push from rest moves an agent's resting point (position + velocity x mass / damping) by the fraction
    times force x control_dt / damping = 0.2 m; the PettingZoo space and the action checks follow."""
    base, fine = swarm_mjx.make("coverage", n_agents=1), swarm_mjx.make("coverage", n_agents=1, push_levels=(1.0, 0.25))
    assert (base.num_actions, fine.num_actions) == (5, 9)
    np.testing.assert_array_equal(env_mod.discrete_controls(), env_mod.DISCRETE_CONTROLS)
    cfg = fine.config
    tau = cfg.agent_mass / cfg.agent_damping
    step = jax.jit(fine.step)
    state = jax.jit(fine.reset)(jax.random.PRNGKey(0))
    rest = lambda s: np.asarray(s.obs.self[0, :2] + tau * s.obs.self[0, 2:4])
    for action, expected in ((2, [0.2, 0.0]), (6, [0.05, 0.0]), (7, [0.0, -0.05]), (0, [0.0, 0.0])):
        before = rest(state)
        state = step(state, jnp.array([action], jnp.int32))
        # 0.2045 for the full push: the Euler substeps add 2% to the continuous-time 0.2 m.
        moved = rest(state) - before
        np.testing.assert_allclose(moved, expected, atol=0.03 * np.abs(expected).max() + 2e-3, err_msg=f"{action}")
    with pytest.raises(ValueError, match=r"\[0, 9\)"):
        fine.step(state, jnp.array([9], jnp.int32))
    par = pettingzoo.parallel_env("coverage", n_agents=1, push_levels=(1.0, 0.25))
    assert par.action_space(par.possible_agents[0]).n == 9
    par.reset(seed=0)
    with pytest.raises(ValueError, match=r"\[0, 9\)"):
        par.step({par.possible_agents[0]: 9})


def test_soccer_entity_types():
    """Each entity carries its type (ball, own goal, opponent goal) as a one-hot, the same for both colours,
    so the three are told apart even where their relative positions coincide; entity_types=False keeps the
    bare 2-d positions."""
    typed, bare = swarm_mjx.make("soccer", n_agents=2), swarm_mjx.make("soccer", n_agents=2, entity_types=False)
    # The ball on red's goal line: for every agent the ball and red's own goal are at the same place.
    s = snap_of(typed, [[-0.5, 0.2], [0.5, 0.2]], ball=(-1.2, 0.0))
    obs, old = jax.jit(typed.observe)(s), jax.jit(bare.observe)(s)
    assert obs.entities.shape == (2, 3, 5) and old.entities.shape == (2, 3, 2)
    np.testing.assert_allclose(obs.entities[..., :2], old.entities)
    for i in range(2):  # red (own frame) and blue (mirrored): the same types, in the same rows
        np.testing.assert_array_equal(obs.entities[i, :, 2:], np.eye(3))
    np.testing.assert_allclose(obs.entities[0, 0, :2], obs.entities[0, 1, :2], atol=1e-6)  # same position ...
    assert not np.allclose(obs.entities[0, 0], obs.entities[0, 1])  # ... different entities
    # Blue: the ball on red's goal line lies on its opponent goal.
    np.testing.assert_allclose(obs.entities[1, 0, :2], obs.entities[1, 2, :2], atol=1e-6)
    with pytest.raises(ValueError, match="entity_types"):
        swarm_mjx.make("soccer", n_agents=2, entity_types=1)
    net = make_network("sparse", typed.num_actions, multi_relational=True, hidden=16, qkv_dim=16)
    params = net.init(jax.random.PRNGKey(0), obs)  # the entity encoder takes F = 5
    assert params["params"]["entity_encoder"]["Dense_0"]["kernel"].shape == (5, 16)
    logits, value, _ = net.apply(params, obs)
    assert logits.shape == (2, 5) and np.all(np.isfinite(logits)) and np.all(np.isfinite(value))


# ----- bad input ----------------------------------------------------------------------------------
def test_wrong_action_shape_or_dtype(scene):
    env, reset, step = jitted(scene)
    state = reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"expected int32 actions of shape \(4,\)"):
        step(state, jnp.zeros(5, jnp.int32))
    with pytest.raises(ValueError, match="expected int32"):
        step(state, jnp.zeros(4, jnp.float32))
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        env.step(state, jnp.array([0, 1, 7, 0], jnp.int32))


def test_list_action_and_foreign_state_are_clear_errors():
    env, reset, step = jitted("coverage")
    state = reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"expected int32 actions of shape \(4,\) as a jax or numpy array, got a list"):
        env.step(state, [0, 1, 2, 3])
    other = jitted("coverage", n_agents=5)[1](jax.random.PRNGKey(0))  # a state of a 5-agent env
    batch = jax.vmap(reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    for wrong in (other, batch):
        for stepper in (step, env.step):
            with pytest.raises(ValueError, match=r"coverage \(n_agents=4\): the state does not come from this env"):
                stepper(wrong, jnp.zeros(4, jnp.int32))


def test_continuous_clipping_and_nan():
    env = swarm_mjx.make("coverage", n_agents=3, continuous_actions=True)
    assert env.num_actions == 2
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    big = jnp.array([[3.0, -7.0], [0.5, 0.2], [-1.5, 1.0]])
    np.testing.assert_array_equal(step(state, big).data.qpos, step(state, jnp.clip(big, -1, 1)).data.qpos)
    with pytest.raises(ValueError, match="finite"):
        env.step(state, big.at[0, 0].set(jnp.nan))
    # A finite float64 beyond float32 would reach the physics as inf: named, not called NaN.
    huge = np.asarray(big, np.float64)
    huge[1, 0] = 1e300
    with pytest.raises(ValueError, match=r"finite float32 values.*\['agent_1'\] got \[\[1e\+300, 0\.2"):
        env.step(state, huge)
    # Under jit a NaN cannot raise: it zeroes every control and is flagged.
    out = step(state, big.at[0, 0].set(jnp.nan))
    assert out.metrics["invalid_action"] == 1.0
    np.testing.assert_array_equal(out.data.ctrl, 0.0)
    np.testing.assert_array_equal(out.data.qpos, step(state, jnp.zeros((3, 2))).data.qpos)


# ----- numerical faults ---------------------------------------------------------------------------
def test_nan_state_ends_episode_with_masked_reward(scene):
    env, reset, step = jitted(scene)
    state = reset(jax.random.PRNGKey(0))
    state = state.replace(data=state.data.replace(qvel=state.data.qvel.at[0].set(jnp.nan)))
    out = step(state, jnp.zeros(env.n_agents, jnp.int32))
    assert bool(out.terminated) and out.metrics["unstable"] == 1.0
    np.testing.assert_array_equal(out.reward, 0.0)
    assert np.all(np.isfinite(out.obs.self)) and np.all(np.isfinite(out.obs.entities))


@pytest.mark.parametrize("backend", ["mjx", "cpu"])
def test_far_position_ends_episode_with_finite_step(scene, backend):
    """A huge but finite position (1e6, under CPU MuJoCo's own 1e10 check; 1e20, where squared distances
    overflow float32 and the reward turned -inf) ends the episode: reward masked, observations finite and
    within reach of the arena (its half-size plus one control step at 50 m/s). 3 m out of an open arena (no
    walls to fling the agent back) is left alone."""
    env, reset, step = jitted(scene)
    cpu = CpuEnv(env) if backend == "cpu" else None
    reach = {"coverage": 1.0, "formation": 1.0, "soccer": 1.2}[scene] + 50.0 * 0.1
    stop = np.zeros(env.n_agents, np.int32)
    cases = [(1e6, True), (1e20, True), (-1e20, True)] + ([(3.0, False)] if scene != "soccer" else [])
    for x, flagged in cases:
        state = reset(jax.random.PRNGKey(0))
        qpos = np.array(state.data.qpos)
        qpos[env._agent_qpos[0, 0]] = x
        if cpu is None:
            out = step(state.replace(data=state.data.replace(qpos=jnp.asarray(qpos))), jnp.asarray(stop))
        else:
            cpu.reset(jax.random.PRNGKey(0))
            cpu.set_state(qpos, np.zeros(env.mj_model.nv))
            out = cpu.step(stop)
        assert float(out.metrics["unstable"]) == float(flagged), x
        assert bool(out.terminated) == flagged, x
        for leaf in (out.obs.self, out.obs.entities, out.reward, *out.metrics.values()):
            assert np.all(np.isfinite(leaf)), x
        if flagged:
            np.testing.assert_array_equal(out.reward, 0.0)
            assert np.abs(out.obs.self[:, :2]).max() <= reach, x


def batch_rollout(env, steps: int, num_envs: int = 3) -> list:
    """The batched, auto-resetting states of a fixed-seed random-action rollout."""
    benv = wrappers.batch(env, num_envs)
    state = benv.reset(jax.random.PRNGKey(4))
    step = jax.jit(benv.step)
    states = []
    for k in jax.random.split(jax.random.PRNGKey(5), steps):
        state = step(state, random_actions(k, env, (num_envs,)))
        states.append(state)
    return states


def test_velocity_pipeline_changes_nothing_but_speed(scene):
    """The 'velocity' pipeline gives the full pipeline's rollout to the bit (unrolling is exact by
    construction: ``lax.fori_loop``'s ``unroll``; the assignment's is tested in test_assign.py)."""
    rollouts = []
    for env, reset, step in (jitted(scene, pipeline="full"), jitted(scene)):  # the default: 'velocity'
        states = rollout(env, step, reset(jax.random.PRNGKey(4)), jax.random.PRNGKey(5), 8)
        rollouts.append([(s.data.qpos, s.data.qvel, s.reward, s.terminated) for s in states])
    assert jitted(scene)[0].pipeline == "velocity"
    for a, b in zip(*rollouts, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_assignment_warm_start_over_auto_resets():
    """With the warm start (the default) every reward is still the optimum of the step's distances (read
    back from the step's last observation), and the carry goes cold with each new episode."""
    env = small_env("coverage", n_agents=8, episode_length=5)
    assert env.config.assignment_warm_start
    for state in batch_rollout(env, 12):
        done = np.asarray(state.terminated | state.truncated)
        np.testing.assert_array_equal(np.asarray(state.info["assign_warm"]), ~done)  # cold after a reset
        assert np.all(np.isfinite(np.asarray(state.info["assign_duals"])))
        dist = np.linalg.norm(np.asarray(state.info["final_obs"].entities, np.float64), axis=-1)  # [B, N, L]
        for b in range(dist.shape[0]):
            r, c = linear_sum_assignment(dist[b])
            np.testing.assert_allclose(state.reward[b], -dist[b][r, c].mean(), rtol=1e-5)
    assert set(small_env("coverage", assignment_warm_start=False).initial_info()) == {"step"}


def test_pallas_assignment_gives_the_jax_rewards():
    """``assignment_impl='pallas'`` (Pallas interpret mode on the CPU, one kernel over the vmapped batch) gives
    the JAX solver's rewards along an auto-resetting rollout, warm starts and cold episode starts included
    (formation's [2, m, m] batch: ``tests/test_assign_pallas.py``)."""
    runs = [batch_rollout(small_env("coverage", episode_length=4, assignment_impl=i), 6) for i in ("jax", "pallas")]
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(np.asarray(a.data.qpos), np.asarray(b.data.qpos))
        np.testing.assert_allclose(np.asarray(b.reward), np.asarray(a.reward), rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(a.info["assign_warm"]), np.asarray(b.info["assign_warm"]))


def test_contact_neighbour_list_is_every_pair_that_can_touch():
    """``contact.neighbour_list`` lists the most overlapped bodies first and counts those within the margin that
    did not fit; with every other body listed, ``listed_pair_forces`` is ``pair_forces``."""
    from swarm_mjx import contact

    rng = np.random.default_rng(95)
    pos = jnp.asarray(rng.uniform(-0.3, 0.3, (12, 2)), jnp.float32)  # crowded: many overlaps
    vel = jnp.asarray(rng.standard_normal((12, 2)), jnp.float32)
    radius = jnp.full(12, 0.05, jnp.float32)
    ref = contact.pair_forces(pos, vel, radius, 5000.0, 20.0, jnp)
    idx, overflow = contact.neighbour_list(pos, radius, 11, 0.5)
    assert int(overflow) == 0 and not (idx == jnp.arange(12)[:, None]).any()
    np.testing.assert_allclose(contact.listed_pair_forces(pos, vel, radius, idx, 5000.0, 20.0), ref, atol=1e-3)
    gap = np.linalg.norm(np.asarray(pos)[:, None] - np.asarray(pos)[None], axis=-1) - 0.1
    np.fill_diagonal(gap, np.inf)
    idx3, overflow3 = contact.neighbour_list(pos, radius, 3, 0.5)
    np.testing.assert_array_equal(np.sort(np.take_along_axis(gap, np.asarray(idx3), 1), 1), np.sort(gap, 1)[:, :3])
    assert int(overflow3) == int(np.maximum((gap < 0.5).sum(1) - 3, 0).sum()) > 0


def test_contact_neighbours_step_as_every_pair_and_flag_what_they_cannot_guarantee():
    """``contact_pairs='neighbours'``: from states along an every-pair rollout, one step equals the every-pair
    step up to float rounding (summation order), flagged safe; a crowd beyond the list's capacity is flagged
    unsafe, never silently; a bad choice is refused."""
    env_all = swarm_mjx.make("coverage", n_agents=30)
    env_nb = swarm_mjx.make("coverage", n_agents=30, contact_pairs="neighbours")
    step_all, step_nb = jax.jit(env_all.step), jax.jit(env_nb.step)
    key = jax.random.PRNGKey(96)
    state = jax.jit(env_all.reset)(key)
    assert "contact_list_unsafe" not in state.metrics
    for k in jax.random.split(key, 12):
        action = random_actions(k, env_all)
        ours = step_nb(state.replace(metrics=env_nb.zero_metrics()), action)
        state = step_all(state, action)
        assert float(ours.metrics["contact_list_unsafe"]) == 0.0
        np.testing.assert_allclose(ours.data.qpos, state.data.qpos, atol=1e-5)
        np.testing.assert_allclose(ours.data.qvel, state.data.qvel, atol=1e-4)
    # Six agents in a 0.2 m square: more than two bodies within the margin of each.
    crowd = swarm_mjx.make("coverage", n_agents=6, contact_pairs="neighbours", contact_neighbours=2)
    s = jax.jit(crowd.reset)(key)
    qpos = s.data.qpos.at[crowd._agent_qpos].set(jnp.asarray(np.random.default_rng(97).uniform(-0.1, 0.1, (6, 2))))
    s = s.replace(data=s.data.replace(qpos=qpos))
    assert float(jax.jit(crowd.step)(s, random_actions(key, crowd)).metrics["contact_list_unsafe"]) == 1.0
    with pytest.raises(ValueError, match="contact_pairs"):
        swarm_mjx.make("coverage", contact_pairs="grid")


def test_unrolls_auto_is_per_backend_and_explicit_values_stay():
    """'auto' (the default) unrolls every substep and 8 assignment steps on a GPU, nothing elsewhere; a number
    given is kept on every backend."""
    cfg = swarm_mjx.make("coverage", n_agents=3).config
    assert (cfg.substep_unroll, cfg.assignment_unroll) == ("auto", "auto")
    assert cfg.unrolls("gpu") == (cfg.substeps, 8)
    assert cfg.unrolls("cpu") == (1, 1) == cfg.unrolls()  # this machine runs JAX on the CPU
    given = dataclasses.replace(cfg, substep_unroll=5, assignment_unroll=2)
    assert given.unrolls("gpu") == given.unrolls("cpu") == (5, 2)


def test_assignment_solver_auto_is_the_kernel_on_one_gpu_only():
    """'auto' (the default) picks a Pallas kernel on a GPU (this process sees one device) for n <= 512 (the on-chip
    one to 64, the search one past it) and the portable while-loop solver on the CPU or past the kernels' size;
    a solver named is kept everywhere."""
    cfg = swarm_mjx.make("coverage", n_agents=3).config
    assert cfg.assignment_impl == "auto"
    assert [cfg.assignment_solver(n, "gpu") for n in (30, 65, 300, 512, 513)] == ["pallas"] * 4 + ["jax"]
    assert cfg.assignment_solver(30, "cpu") == "jax" == cfg.assignment_solver(30)  # JAX runs on the CPU here
    for impl in ("jax", "pallas"):
        named = dataclasses.replace(cfg, assignment_impl=impl)
        assert named.assignment_solver(30, "gpu") == named.assignment_solver(30, "cpu") == impl
