"""The PettingZoo wrapper: PettingZoo's own API tests, seeding (against itself and the MJX env), bad input,
numerical faults, rendering and continuous actions. Small scenes (4 agents, 20-step episodes) keep it fast."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium
import jax
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

import swarm_mjx
from swarm_mjx import pettingzoo as spz

SMALL = {"coverage": {"n_agents": 4}, "formation": {"n_agents": 4}, "soccer": {"n_agents": 4}}
EPISODE = 20
# The API tests warn (they do not fail) about Box(-inf, inf) observations, which these are by design.
INF_BOUNDS = pytest.mark.filterwarnings("ignore:Agent's m.* observation space value is")


def config(scene: str, **overrides) -> dict:
    return {**SMALL[scene], "episode_length": EPISODE, **overrides}


@functools.cache
def shared(scene: str, continuous: bool = False) -> spz.SwarmParallelEnv:
    """One env per (scene, mode) reused across tests: each compiles its task functions once. Tests reset it."""
    return spz.parallel_env(scene, **config(scene, continuous_actions=continuous))


@functools.cache
def mjx_reset(scene: str):
    return jax.jit(swarm_mjx.make(scene, **config(scene)).reset)


def noop(penv) -> dict:
    """The do-nothing action of every live agent."""
    continuous = isinstance(penv.action_space(penv.possible_agents[0]), gymnasium.spaces.Box)
    return dict.fromkeys(penv.agents, np.zeros(2, np.float32) if continuous else 0)


# ----- PettingZoo's API tests ----------------------------------------------------------------------
@INF_BOUNDS
def test_parallel_api(scene):
    penv = shared(scene)
    parallel_api_test(penv, num_cycles=1000)
    assert penv.agents == []  # the test ran its episodes to the end


@INF_BOUNDS
def test_aec_api(scene):
    aec = spz.env(scene, **config(scene))
    api_test(aec, num_cycles=1000)
    assert aec.unwrapped.metadata["name"] == f"swarm_mjx_{scene}_v0"


@INF_BOUNDS
def test_aec_api_continuous(scene):
    api_test(parallel_to_aec(shared(scene, continuous=True)), num_cycles=1000)


def test_spaces_names_and_metadata(scene):
    penv = shared(scene)
    base = swarm_mjx.make(scene, **config(scene))
    assert penv.possible_agents == base.agent_names
    if scene == "soccer":
        assert penv.possible_agents == ["red_0", "red_1", "blue_0", "blue_1"]
    else:
        assert penv.possible_agents == [f"agent_{i}" for i in range(4)]
    m, f = base.reset(jax.random.PRNGKey(0)).obs.entities.shape[1:]
    for agent in penv.possible_agents:
        space = penv.observation_space(agent)
        assert space is penv.observation_space(agent) and penv.action_space(agent) is penv.action_space(agent)
        assert space.shape == (4 + m * f,) and space.dtype == np.float32
        assert penv.action_space(agent) == gymnasium.spaces.Discrete(5)
    cont = shared(scene, continuous=True).action_space(penv.possible_agents[0])
    assert cont == gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert penv.metadata == {
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "name": f"swarm_mjx_{scene}_v0",
        "is_parallelizable": True,
    }


def test_step_outputs_are_python_types(scene):
    penv = shared(scene)
    obs, infos = penv.reset(seed=1)
    assert set(obs) == set(infos) == set(penv.possible_agents) == set(penv.agents)
    steps = 0
    while penv.agents:
        obs, rewards, terms, truncs, infos = penv.step(noop(penv))
        steps += 1
        for agent in penv.possible_agents:
            assert type(rewards[agent]) is float and np.isfinite(rewards[agent])
            assert type(terms[agent]) is bool and type(truncs[agent]) is bool
            assert obs[agent].dtype == np.float32 and penv.observation_space(agent).contains(obs[agent])
            assert all(type(v) is float for v in infos[agent].values())
            assert {"unstable", "invalid_action"} <= set(infos[agent])
            assert ({"goal_red", "goal_blue"} if scene == "soccer" else {"success"}) <= set(infos[agent])
    assert steps == EPISODE and truncs[penv.possible_agents[0]] and not terms[penv.possible_agents[0]]
    assert penv.adjacency().shape == (4, 4) and penv.adjacency().dtype == bool


# ----- seeding ---------------------------------------------------------------------------------------
def rollout(penv, seed: int, steps: int):
    """``steps`` steps with seeded sampled actions, resetting (seed=None) whenever the episode ends."""
    trace = [penv.reset(seed=seed)]
    for i, agent in enumerate(penv.possible_agents):
        penv.action_space(agent).seed(100 + i)
    taken = resets = 0
    while taken < steps:
        if not penv.agents:
            trace.append(penv.reset())
            resets += 1
            continue
        trace.append(penv.step({a: penv.action_space(a).sample() for a in penv.agents}))
        taken += 1
    return trace, taken, resets


def assert_same_trace(a, b):
    assert len(a) == len(b)
    for out_a, out_b in zip(a, b, strict=True):
        obs_a, obs_b = out_a[0], out_b[0]
        assert obs_a.keys() == obs_b.keys()
        for agent in obs_a:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
        assert out_a[1:] == out_b[1:]  # rewards, terminations, truncations, infos (or the reset's infos)


def test_same_seed_same_rollout(scene):
    steps = 60
    first, taken, resets = rollout(shared(scene), seed=7, steps=steps)  # an env with a history
    second, taken_2, _ = rollout(spz.parallel_env(scene, **config(scene)), seed=7, steps=steps)  # a fresh one
    assert taken == taken_2 == steps
    assert resets >= steps // EPISODE - 1  # the unseeded resets are reproducible too
    assert_same_trace(first, second)
    moved = first[-1][0][shared(scene).possible_agents[0]]
    assert not np.array_equal(moved, first[0][0][shared(scene).possible_agents[0]])


def test_different_seeds_differ(scene):
    penv = shared(scene)
    a, _ = penv.reset(seed=1)
    b, _ = penv.reset(seed=2)
    c, _ = penv.reset(seed=1)
    agent = penv.possible_agents[0]
    assert not np.array_equal(a[agent], b[agent])
    np.testing.assert_array_equal(a[agent], c[agent])
    assert penv.episode_seed == 1


@pytest.mark.parametrize("seed", [0, 3, 2**32 - 1])
def test_seed_matches_mjx(scene, seed):
    penv = shared(scene)
    obs, _ = penv.reset(seed=seed)
    state = mjx_reset(scene)(jax.random.PRNGKey(seed))
    np.testing.assert_allclose(penv.cpu_env.data.qpos, np.asarray(state.data.qpos), atol=1e-6)
    for i, agent in enumerate(penv.possible_agents):
        np.testing.assert_allclose(obs[agent][:4], np.asarray(state.obs.self[i]), atol=1e-6)
        np.testing.assert_allclose(obs[agent][4:], np.asarray(state.obs.entities[i]).ravel(), atol=1e-6)
    np.testing.assert_array_equal(penv.adjacency(), np.asarray(state.obs.adjacency))


# ----- bad input -------------------------------------------------------------------------------------
def test_unknown_scene_and_options():
    with pytest.raises(ValueError, match="valid scenes: coverage, formation, soccer"):
        spz.parallel_env("hockey")
    with pytest.raises(ValueError, match="valid scenes"):
        spz.env("hockey")
    with pytest.raises(ValueError, match="unknown option"):
        spz.parallel_env("coverage", n_agent=4)
    with pytest.raises(ValueError, match="even n_agents"):
        spz.parallel_env("formation", n_agents=3)
    with pytest.raises(ValueError, match="render_mode"):
        spz.parallel_env("coverage", render_mode="human", n_agents=4)
    with pytest.raises(ValueError, match="render_width"):
        spz.parallel_env("coverage", render_mode="rgb_array", render_width=5000, n_agents=4)


def test_step_before_reset():
    penv = spz.parallel_env("coverage", **config("coverage"))
    with pytest.raises(RuntimeError, match="before reset"):
        penv.step(dict.fromkeys(penv.possible_agents, 0))
    with pytest.raises(RuntimeError, match="before reset"):
        penv.adjacency()


@pytest.mark.parametrize("seed", [-1, 2**32, 1.5, True])
def test_bad_seed(seed):
    with pytest.raises(ValueError, match="seed must be"):
        shared("coverage").reset(seed=seed)


def test_bad_discrete_actions(scene):
    penv = shared(scene)
    penv.reset(seed=5)
    first, second = penv.possible_agents[:2]
    good = dict.fromkeys(penv.agents, 0)
    cases = [
        ({**good, "agent_99": 0}, "unknown agent.*agent_99"),
        ({a: 0 for a in penv.agents if a != second}, f"no action for live agent.*{second}"),
        ({**good, second: 1.0}, f"{second!r} must be an integer"),
        ({**good, second: np.array([1, 2])}, f"{second!r} must be an integer.*shape \\(2,\\)"),
        ({**good, second: "up"}, f"{second!r} must be an integer"),
        ({**good, second: None}, f"{second!r} must be an integer"),
        ({**good, second: np.float32("nan")}, f"{second!r} must be an integer"),
        ({**good, first: 5}, f"{first!r} must lie in \\[0, 5\\)"),
        ({**good, first: np.int64(-1)}, f"{first!r} must lie in \\[0, 5\\)"),
    ]
    for actions, message in cases:
        with pytest.raises(ValueError, match=message):
            penv.step(actions)
    with pytest.raises(ValueError, match="must be a dict"):
        penv.step([0] * len(penv.agents))
    # Rejected actions change nothing: the next valid step is the episode's first.
    after_errors = penv.step({**good, first: 2})
    penv.reset(seed=5)
    clean = penv.step({**good, first: np.int32(2)})
    assert_same_trace([after_errors], [clean])


def test_bad_continuous_actions():
    penv = shared("soccer", continuous=True)
    penv.reset(seed=5)
    agent = "blue_1"
    good = {a: np.zeros(2, np.float32) for a in penv.agents}
    cases = [
        ({**good, agent: np.zeros(3)}, f"{agent!r} must be a float array of shape \\(2,\\).*shape \\(3,\\)"),
        ({**good, agent: np.zeros((1, 2))}, f"{agent!r} must be a float array"),
        ({**good, agent: np.array([True, False])}, f"{agent!r} must be a float array"),
        ({**good, agent: [0.0, [1.0]]}, f"{agent!r} must be a float array"),
        ({**good, agent: None}, f"{agent!r} must be a float array"),
        ({**good, agent: np.array([np.nan, 0.0])}, f"{agent!r} must be finite"),
        ({**good, agent: [0.0, np.inf]}, f"{agent!r} must be finite"),
    ]
    for actions, message in cases:
        with pytest.raises(ValueError, match=message):
            penv.step(actions)


def test_step_after_episode_end():
    penv = shared("formation")
    penv.reset(seed=0)
    for _ in range(EPISODE):
        *_, truncs, _ = penv.step(noop(penv))
    assert all(truncs.values()) and penv.agents == []
    with pytest.raises(RuntimeError, match="after the episode ended"):
        penv.step(dict.fromkeys(penv.possible_agents, 0))
    penv.reset(seed=0)
    assert penv.agents == penv.possible_agents


def test_instability_ends_the_episode():
    penv = shared("coverage")
    penv.reset(seed=0)
    qvel = penv.cpu_env.data.qvel.copy()
    qvel[0] = 1e11  # beyond mjMAXVAL: MuJoCo flags a bad qvel, and the speed is far past MAX_SPEED
    penv.cpu_env.set_state(penv.cpu_env.data.qpos.copy(), qvel)
    with pytest.warns(RuntimeWarning, match="unstable"):
        obs, rewards, terms, truncs, infos = penv.step(noop(penv))
    for agent in penv.possible_agents:
        assert terms[agent] is True and truncs[agent] is False
        assert rewards[agent] == 0.0 and infos[agent]["unstable"] == 1.0
        assert np.all(np.isfinite(obs[agent]))
    assert penv.agents == []
    with pytest.raises(RuntimeError, match="after the episode ended"):
        penv.step(noop(penv))


# ----- task semantics through the wrapper --------------------------------------------------------------
def test_soccer_goal_terminates_zero_sum():
    penv = shared("soccer")
    penv.reset(seed=0)
    m, d = penv.cpu_env.model, penv.cpu_env.data
    qpos, qvel = d.qpos.copy(), np.zeros_like(d.qvel)
    spots = {"red_0": (-0.5, 0.5), "red_1": (-0.5, -0.5), "blue_0": (0.5, 0.5), "blue_1": (0.5, -0.5)}
    for name, (x, y) in spots.items():
        qpos[m.joint(f"{name}/x").qposadr[0]], qpos[m.joint(f"{name}/y").qposadr[0]] = x, y
    qpos[m.joint("ball/x").qposadr[0]], qpos[m.joint("ball/y").qposadr[0]] = 1.15, 0.0
    qvel[m.joint("ball/x").dofadr[0]] = 2.0  # rolling into blue's goal: red scores
    penv.cpu_env.set_state(qpos, qvel)
    _, rewards, terms, truncs, infos = penv.step(noop(penv))
    assert all(terms.values()) and not any(truncs.values()) and penv.agents == []
    assert infos["red_0"]["goal_red"] == 1.0 and infos["blue_1"]["goal_blue"] == 0.0
    assert rewards["red_0"] == rewards["red_1"] > 0.9
    assert rewards["blue_0"] == rewards["blue_1"] == pytest.approx(-rewards["red_0"])


# ----- continuous actions ------------------------------------------------------------------------------
def test_out_of_range_continuous_actions_act_clipped():
    penv = shared("soccer", continuous=True)
    rng = np.random.default_rng(0)
    raw = [{a: rng.uniform(-4, 4, 2) for a in penv.possible_agents} for _ in range(10)]
    raw[3]["blue_1"] = np.array([1e300, -1e300])  # finite, far beyond float32's range
    raw[5]["red_0"] = np.array([-1e39, 0.5])
    clipped = [{a: np.clip(v, -1, 1).astype(np.float32) for a, v in step.items()} for step in raw]
    assert any(np.any(np.abs(v) > 1) for step in raw for v in step.values())
    traces = []
    for actions in (raw, clipped):
        trace = [penv.reset(seed=11)]
        trace += [penv.step(step) for step in actions]
        traces.append(trace)
    assert len(traces[0]) == 11
    assert_same_trace(*traces)
    assert not np.array_equal(traces[0][0][0]["red_0"], traces[0][-1][0]["red_0"])  # the actions moved it


# ----- rendering ---------------------------------------------------------------------------------------
def test_render_without_mode_returns_none():
    penv = shared("coverage")
    penv.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode=None"):
        assert penv.render() is None
    assert (penv.render_width, penv.render_height) == (480, 480)


RENDER_SCRIPT = textwrap.dedent(
    """
    import json
    import numpy as np
    from swarm_mjx import pettingzoo as spz

    penv = spz.parallel_env("soccer", render_mode="rgb_array", render_width=320, render_height=240,
                            n_agents=4, episode_length=20)
    actions = {a: 2 for a in penv.possible_agents}  # everyone pushes toward the opponent's goal
    frames, traces = [], []
    for render in (True, False):
        obs, _ = penv.reset(seed=3)
        trace = [obs["red_0"].tolist()]
        for _ in range(8):
            if render:
                frames.append(penv.render())
            trace.append(penv.step(actions)[0]["red_0"].tolist())
        traces.append(trace)
    penv.close()
    penv.close()
    f = frames[0]
    print(json.dumps({
        "dtype": str(f.dtype), "shape": list(f.shape), "all": all(x.dtype == np.uint8 for x in frames),
        "std": float(f.std()), "changes": bool(np.any(frames[0] != frames[-1])),
        "same_episode": traces[0] == traces[1],
    }))
    """
)


def test_render_rgb_array():
    """In a subprocess: MuJoCo picks its GL backend when first imported, which conftest has already done."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-c", RENDER_SCRIPT], env=env, cwd=repo, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["dtype"] == "uint8" and result["all"]
    assert result["shape"] == [240, 320, 3]
    assert result["std"] > 1.0  # not a constant frame
    assert result["changes"]  # the agents moved between the first and last frame
    assert result["same_episode"]  # rendering does not perturb the physics


def test_soccer_flat_observation_carries_entity_types():
    """D = 4 + 3 * 5: each entity's relative position then its type one-hot (ball, own goal, opponent goal),
    the same for both colours; ``entity_types=False`` gives the 2-d layout, D = 10."""
    penv = spz.parallel_env("soccer", n_agents=2)
    obs, _ = penv.reset(seed=0)
    for agent in ("red_0", "blue_0"):
        ent = obs[agent][4:].reshape(3, 5)
        np.testing.assert_array_equal(ent[:, 2:], np.eye(3))
    bare = spz.parallel_env("soccer", n_agents=2, entity_types=False)
    obs_bare, _ = bare.reset(seed=0)
    assert obs_bare["red_0"].shape == (10,)
    np.testing.assert_allclose(obs_bare["red_0"][4:].reshape(3, 2), obs["red_0"][4:].reshape(3, 5)[:, :2])
    penv.close()
    bare.close()
