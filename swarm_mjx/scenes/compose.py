"""Composing scenes from the hand-authored MJCF parts in ``assets/`` with ``mujoco.MjSpec``.

Every number that a scene config sets (agent radius, mass, damping, force, timestep) is written into the
spec here, so the MJCF files hold the structure and the config holds the values.
"""

from __future__ import annotations

import importlib.resources
from importlib.resources.abc import Traversable
from pathlib import Path

import mujoco


def _assets() -> Traversable:
    """The MJCF parts: the package data ``swarm_mjx.assets`` of an install (mapped from the top-level
    ``assets/``), or that top-level folder itself when a source checkout is on ``sys.path``."""
    try:
        return importlib.resources.files("swarm_mjx.assets")
    except ModuleNotFoundError:  # a source checkout: swarm_mjx.assets exists only once installed
        return Path(__file__).resolve().parents[2] / "assets"


ASSETS = _assets()


def load_part(name: str, scene: str) -> mujoco.MjSpec:
    """Parse ``assets/<name>.xml``; a missing or malformed file raises naming the scene and the file."""
    path = ASSETS / f"{name}.xml"
    if not path.is_file():
        raise FileNotFoundError(f"scene {scene!r}: MJCF part {name!r} not found at {path}")
    try:  # from the text: package data need not be a file on disk; the parts reference no other files
        return mujoco.MjSpec.from_string(path.read_text())
    except ValueError as err:  # MuJoCo's parser errors arrive as ValueError
        raise ValueError(f"scene {scene!r}: cannot parse MJCF {path}: {err}") from err


def compile_spec(spec: mujoco.MjSpec, scene: str) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as err:
        raise ValueError(f"scene {scene!r}: MuJoCo could not compile the composed model: {err}") from err


def attach_body(spec: mujoco.MjSpec, part: mujoco.MjSpec, prefix: str, z: float) -> None:
    """Attach a copy of ``part`` (a one-body MJCF) under a frame at height ``z``, names prefixed."""
    frame = spec.worldbody.add_frame(pos=[0.0, 0.0, z])
    spec.attach(part.copy(), prefix=prefix, frame=frame)


def add_agents(spec: mujoco.MjSpec, names, config, rgba, scene: str) -> None:
    """Attach one agent per name (prefix ``<name>/``) with the config's radius, mass, damping and force."""
    part = load_part("agent", scene)
    for name, colour in zip(names, rgba, strict=True):
        attach_body(spec, part, f"{name}/", z=config.agent_radius)
        geom = spec.geom(f"{name}/body")
        geom.size[0] = config.agent_radius
        geom.mass = config.agent_mass
        geom.rgba = colour
        for axis in ("x", "y"):
            spec.joint(f"{name}/{axis}").damping[0] = config.agent_damping
            spec.actuator(f"{name}/f{axis}").gear[0] = config.force


JACOBIANS = {
    "sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
    "dense": mujoco.mjtJacobian.mjJAC_DENSE,
    "auto": mujoco.mjtJacobian.mjJAC_AUTO,
}


def set_options(spec: mujoco.MjSpec, timestep: float, contact: str, max_geom_pairs: int, jacobian: str) -> None:
    """Physics options chosen by measurement (docs/BENCHMARKS.md).

    Euler with eulerdamp off (the damping is far from stiff at dt = 0.01 s); a sparse mass matrix by default
    (each agent is an independent 2-dof tree: MuJoCo's docs advise dense for contact-heavy models, but
    with no constraint rows the dense 2n x 2n factorisation is pure overhead, 1.4-2.0x on the CPU); Newton
    with one iteration for the optional MJX contacts; the constraint pipeline disabled entirely unless MJX
    contacts are asked for.
    """
    opt = spec.option
    opt.timestep = timestep
    opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    opt.jacobian = JACOBIANS[jacobian]
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.iterations = 1
    opt.ls_iterations = 4
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    if contact == "mjx":
        for geom in spec.geoms:
            if geom.name.endswith("/body") or geom.name.startswith("wall_"):
                geom.contype = 1
                geom.conaffinity = 1
        if max_geom_pairs > 0:
            spec.add_numeric(name="max_geom_pairs", data=[float(max_geom_pairs)])
    else:
        opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
