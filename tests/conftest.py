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
