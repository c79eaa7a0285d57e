"""MJCF composition shared by the open-arena scenes (coverage, formation)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from swarm_mjx import assign, assign_pallas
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


def assignment_outcome(assigned: jax.Array, success_radius: float) -> tuple[jax.Array, dict[str, jax.Array]]:
    """(success, metrics) from the assigned distances ``[..., n]`` of coverage or formation: success where every
    agent is within ``success_radius`` of its point; ``mean_assigned_distance`` and ``in_place``, the fraction
    of agents that are (success is all of them at once)."""
    near = assigned < success_radius
    success = jnp.all(near)
    metrics = {
        "success": success.astype(jnp.float32),
        "mean_assigned_distance": jnp.mean(assigned),
        "in_place": jnp.mean(near),
    }
    return success, metrics


def solve_assignment(cost: jax.Array, carry: dict, config) -> tuple[jax.Array, dict]:
    """Assigned costs ``[..., n]`` of the optimal assignments of ``cost`` ``[..., n, n]`` (one batched solve
    by ``config.assignment_impl``) and the carry for the next step: warm-started where ``carry`` holds duals
    (``assignment_carry0``), else cold (an empty carry stays empty)."""
    solve = _batched_solver(cost.shape, config)
    if not carry:
        return solve(cost, None)[0], carry
    duals = jnp.where(carry["assign_warm"], carry["assign_duals"], jnp.nan)
    assigned, duals = solve(cost, duals)
    return assigned, {"assign_duals": duals, "assign_warm": jnp.ones((), bool)}


def _batched_solver(shape: tuple[int, ...], config):
    """``(cost [..., n, n], duals [..., n] or None) -> (assigned, duals)``, every matrix of the batch at once."""
    if config.assignment_solver(shape[-1]) == "pallas":
        n, lead = shape[-1], shape[:-1]

        def solve(c, v):
            flat_v = None if v is None else v.reshape(-1, n)
            _, assigned, duals = assign_pallas.assignment_cost_pallas(c.reshape(-1, n, n), flat_v)
            return assigned.reshape(lead), duals.reshape(lead)

        return solve
    unroll = config.unrolls()[1]
    solve = lambda c, v: assign.assignment_cost_warm(c, v, unroll)[1:]
    for _ in range(len(shape) - 2):
        solve = jax.vmap(solve)
    return solve
