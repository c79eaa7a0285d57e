"""MJCF composition shared by the open-arena scenes (coverage, formation)."""

from __future__ import annotations

import mujoco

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
