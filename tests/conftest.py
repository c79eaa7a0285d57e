"""Shared fixtures: small scenes so the suite stays fast on a 2-core CPU."""

from __future__ import annotations

import functools
import os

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

import jax
import pytest

import swarm_mjx

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
QUICK_COMPILE = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
"""XLA flags for the CLI tests' subprocesses, whose runs of a few updates spend most of their time compiling:
without LLVM's optimisation a coverage-3 smoke run of ``train/ppo_mjx.py`` took 61 s instead of 80 s, cold,
on a 2-core CPU (docs/BENCHMARKS.md). Not for this process: the learning-floor tests run 80 updates, and
ran slower under these flags (163 s and 191 s instead of 124 s each)."""


def subprocess_env(**extra: str) -> dict[str, str]:
    """The environment for a subprocess run of the CLIs: this one's (the compilation cache included), the
    repository on ``PYTHONPATH``, headless GL, ``QUICK_COMPILE`` added to ``XLA_FLAGS`` (and ``extra``'s)."""
    flags = " ".join(x for x in (os.environ.get("XLA_FLAGS", ""), QUICK_COMPILE, extra.pop("XLA_FLAGS", "")) if x)
    return {**os.environ, "MUJOCO_GL": os.environ["MUJOCO_GL"], "PYTHONPATH": ROOT, "XLA_FLAGS": flags, **extra}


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
