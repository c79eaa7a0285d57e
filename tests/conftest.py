"""Shared fixtures: small scenes so the suite stays fast on a 2-core CPU."""

from __future__ import annotations

import functools
import os
import subprocess
import sys

# MuJoCo reads MUJOCO_GL at its first import: headless OSMesa for the rendering tests on CPU machines.
os.environ.setdefault("MUJOCO_GL", "osmesa")
# Compiling is most of the suite's time on a 2-core CPU, and many tests (and the CLI tests' subprocesses,
# which inherit this environment) compile the same programs: JAX's persistent compilation cache, keyed by
# the compiled program itself, lets each be compiled once per machine. A stale entry is never used, only
# unused; delete the folder to reclaim the space.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(os.path.dirname(__file__)), ".pytest_cache", "jax")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

NO_FUSION_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
"""XLA's CPU fusion emitters (on by default in jax 0.10) compile the PPO update 2.2x slower with
``QUICK_COMPILE`` (19.8 s against 8.7 s for the smoke soccer update, cold) and 1.5x with XLA's defaults
(25 s against 17 s), and at the tests' sizes their code runs no faster (coverage-2's three-seed success test:
40 updates in 16 s with them, 10-12 s without; docs/BENCHMARKS.md, 2026-12-21): off for every test, the
``full_optimisation`` ones included. Not for the training CLI, whose 64 envs run 8% faster with them."""
QUICK_COMPILE = f"--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true {NO_FUSION_EMITTERS}"
"""XLA flags for this process and the CLI tests' subprocesses. Most tests spend their time compiling, and
without LLVM's optimisation they compile faster: tests/test_env.py and tests/test_nn.py took 288 s instead of
359 s, a coverage-3 smoke run of ``train/ppo_mjx.py`` 61 s instead of 80 s (cold, 2-core CPU;
docs/BENCHMARKS.md). The learning tests run long enough for the slower code to cost more than it saves (the
coverage-3 floors: 163 s and 191 s instead of 124 s each): ``full_optimisation`` runs those without them."""
FRESH = "SWARM_MJX_TEST_FULL_OPTIMISATION"
"""Set in the fresh pytest process of a ``full_optimisation`` test."""
DEFAULT_XLA_FLAGS = os.environ.get("XLA_FLAGS", "")


def join_flags(*flags: str) -> str:
    """One ``XLA_FLAGS`` value of the non-empty ``flags``."""
    return " ".join(x for x in flags if x)


if not os.environ.get(FRESH):  # XLA reads its flags when the first backend starts, after this
    os.environ["XLA_FLAGS"] = join_flags(DEFAULT_XLA_FLAGS, QUICK_COMPILE)

import jax  # noqa: E402
import pytest  # noqa: E402

import swarm_mjx  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def subprocess_env(**extra: str) -> dict[str, str]:
    """The environment for a subprocess run of the CLIs: this one's (the compilation cache and
    ``QUICK_COMPILE`` included), the repository on ``PYTHONPATH``, headless GL, and ``extra``'s."""
    flags = join_flags(os.environ.get("XLA_FLAGS", ""), extra.pop("XLA_FLAGS", ""))
    return {**os.environ, "MUJOCO_GL": os.environ["MUJOCO_GL"], "PYTHONPATH": ROOT, "XLA_FLAGS": flags, **extra}


def full_optimisation(test):
    """Run ``test`` in a fresh pytest process with XLA's default flags (not ``QUICK_COMPILE``), fusion emitters
    off: for the learning tests, whose time is mostly running compiled code. Its output comes back on failure."""

    @functools.wraps(test)
    def wrapper(*args, **kwargs):
        if os.environ.get(FRESH):
            return test(*args, **kwargs)
        nodeid = os.environ["PYTEST_CURRENT_TEST"].rsplit(" (", 1)[0]
        flags = join_flags(DEFAULT_XLA_FLAGS, NO_FUSION_EMITTERS)
        env = {**os.environ, FRESH: "1", "XLA_FLAGS": flags, "PYTHONPATH": ROOT}
        env.pop("PYTEST_XDIST_WORKER", None)
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "-p", "no:cacheprovider", "-rA", nodeid]
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        print(proc.stdout[-4000:])
        assert proc.returncode == 0, f"{nodeid} in a fresh process:\n{proc.stdout[-6000:]}{proc.stderr[-2000:]}"

    return wrapper


SMALL = dict.fromkeys(swarm_mjx.SCENES, {"n_agents": 4})
"""Each scene's test size, the same for all (soccer: 2 v 2; formation: two sub-teams of 2)."""


@functools.cache
def small_env(scene: str, **overrides):
    return swarm_mjx.make(scene, **{**SMALL[scene], **overrides})


@functools.cache
def jitted(scene: str, **overrides):
    """(env, jit(reset), jit(step)) cached across tests, so each scene compiles once."""
    env = small_env(scene, **overrides)
    return env, jax.jit(env.reset), jax.jit(env.step)


@pytest.fixture(params=swarm_mjx.SCENES)
def scene(request):
    return request.param


LONGEST_FIRST = (
    "test_cli.py",  # 385 s
    "test_ppo.py",  # 371
    "test_campaign.py",  # 245
    "test_env.py",  # 180
    "test_maac.py",  # 162
    "test_bfloat16_learning.py",  # 156
    "test_nn.py",  # 140
    "test_normaliser_pallas.py",  # 89
    "test_assign.py",  # 69
    "test_sharding.py",  # 69
    "test_pettingzoo.py",  # 61
    "test_scene_registry.py",  # 47
    "test_assign_pallas.py",  # 37
    "test_render.py",  # 32
    "test_mlp_pallas.py",  # 31
    "test_runs.py",  # 29
    "test_cpu.py",  # 27
    "test_entity_pallas.py",  # 21
    "test_packaging.py",  # 19
)
"""Test files by their time in a cold run on a 2-core CPU, longest first (the sum of their tests' durations,
2026-12-21, eighth session: ``--durations=0``, 2170 s over the two workers; docs/BENCHMARKS.md). With ``--dist
loadfile --no-loadscope-reorder`` (the README's command) the two workers take the files in this order, longest
first as for sharing any jobs between machines, instead of xdist's order by test count, which left the long
one-test files (the learning floors) for last. Files not named here follow, in their own order."""


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's tests keep their order
