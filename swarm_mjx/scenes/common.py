"""MJCF composition shared by the open-arena scenes (coverage, formation)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from swarm_mjx import assign
from swarm_mjx.env import SwarmEnv
from swarm_mjx.scenes import compose

AGENT_RGBA = (0.55, 0.45, 0.85, 1.0)


def compose_arena(env: SwarmEnv, agent_rgba) -> mujoco.MjSpec:
    """The arena with ``env.agent_names`` agents (colours from ``agent_rgba``) and its landmarks."""
    cfg = env.config
    spec = compose.load_part("arena", env.name)
    spec.modelname = env.name
    compose.add_agents(spec, env.agent_names, cfg, agent_rgba, env.name)
    landmark = compose.load_part("landmark", env.name)
    for i in range(env.n_landmarks):
        compose.attach_body(spec, landmark, f"landmark_{i}/", z=0.002)
    return spec


def assignment_carry0(shape: tuple[int, ...]) -> dict[str, jax.Array]:
    """The assignment warm start's carry on an episode's first step: no duals yet, so a cold solve.

    (A flag rather than NaN duals: checkpoints refuse non-finite floats.)"""
    return {"assign_duals": jnp.zeros(shape, jnp.float32), "assign_warm": jnp.zeros((), bool)}


def assign_warm(cost: jax.Array, carry: dict, unroll: int) -> tuple[jax.Array, dict]:
    """Assigned costs ``[..., n]`` of the optimal assignments of ``cost`` ``[..., n, n]``, warm-started from
    ``carry`` (``assignment_carry0``'s keys), and the carry for the next step."""
    solve = assign.assignment_cost_warm
    for _ in range(cost.ndim - 2):
        solve = jax.vmap(solve, in_axes=(0, 0, None))
    duals = jnp.where(carry["assign_warm"], carry["assign_duals"], jnp.nan)
    _, assigned, duals = solve(cost, duals, unroll)
    return assigned, {"assign_duals": duals, "assign_warm": jnp.ones((), bool)}
