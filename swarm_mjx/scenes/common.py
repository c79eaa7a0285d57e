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


def assignment_carry0(config, shape: tuple[int, ...]) -> dict[str, jax.Array]:
    """The assignment's carry on an episode's first step: with ``config.assignment_warm_start`` no duals
    yet, so a cold solve (a flag rather than NaN duals: checkpoints refuse non-finite floats); else none."""
    if not config.assignment_warm_start:
        return {}
    return {"assign_duals": jnp.zeros(shape, jnp.float32), "assign_warm": jnp.zeros((), bool)}


def solve_assignment(cost: jax.Array, carry: dict, unroll: int) -> tuple[jax.Array, dict]:
    """Assigned costs ``[..., n]`` of the optimal assignments of ``cost`` ``[..., n, n]`` (one batched loop)
    and the carry for the next step: warm-started where ``carry`` holds duals (``assignment_carry0``),
    else cold (an empty carry stays empty)."""
    solve = lambda c, v: assign.assignment_cost_warm(c, v, unroll)
    for _ in range(cost.ndim - 2):
        solve = jax.vmap(solve)
    if not carry:
        return solve(cost, None)[1], carry
    duals = jnp.where(carry["assign_warm"], carry["assign_duals"], jnp.nan)
    _, assigned, duals = solve(cost, duals)
    return assigned, {"assign_duals": duals, "assign_warm": jnp.ones((), bool)}
