"""Sphere-sphere and sphere-wall contact as a spring-dashpot force, applied as ``qfrc_applied``.

MJX's JAX backend has no dynamic broad phase: every candidate geom pair holds a contact slot and
constraint rows on every step, and ``max_geom_pairs`` drops pairs silently (docs/BENCHMARKS.md has the
measurements). For planar spheres the contact force has a closed form, so it is computed here, once per
physics substep, with the same code on both backends: ``xp`` is ``jax.numpy`` for MJX and ``numpy`` for
CPU MuJoCo.

Normal force on body i from body j, with overlap ``delta = r_i + r_j - |p_i - p_j|`` and unit normal
``n`` pointing from j to i:  ``f = max(0, k * delta - c * (v_i - v_j) . n)`` while ``delta > 0``.
Walls (soccer) are half-planes with the same law. With k = 5000 N/m and c = 20 N.s/m two agents meeting
head-on at 2 m/s each overlap by at most about 4 cm (a 10 cm diameter), and the semi-implicit Euler step at
dt = 0.01 s stays stable even for a ball squeezed between two agents (omega * dt ~ 1.4 < 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Walls:
    """An axis-aligned box the bodies stay inside; the end walls may have a mouth.

    Attributes:
      half_x, half_y: the inner faces of the walls are at x = +-half_x, y = +-half_y.
      mouth_half_width: end walls are open where |y| < this, for the bodies flagged ``passes_mouth``.
    """

    half_x: float
    half_y: float
    mouth_half_width: float = 0.0


def pair_forces(pos, vel, radius, stiffness: float, damping: float, xp: Any):
    """Spring-dashpot forces between all pairs of planar spheres.

    Args:
      pos: [K, 2] centres. vel: [K, 2] velocities. radius: [K] radii (a constant array).
      stiffness: N/m. damping: N.s/m. xp: ``numpy`` or ``jax.numpy``.
    Returns:
      [K, 2] force on each body.
    """
    diff = pos[:, None, :] - pos[None, :, :]  # [K, K, 2], from j to i
    k = pos.shape[0]
    eye = xp.eye(k, dtype=bool)
    # The diagonal's distance is 0; give it a safe positive value so the normal stays finite.
    dist2 = xp.sum(diff * diff, axis=-1) + eye
    dist = xp.sqrt(dist2)
    normal = diff / dist[..., None]
    overlap = radius[:, None] + radius[None, :] - dist
    closing = xp.sum((vel[:, None, :] - vel[None, :, :]) * normal, axis=-1)
    mag = xp.maximum(stiffness * overlap - damping * closing, 0.0)
    mag = xp.where((overlap > 0) & ~eye, mag, 0.0)
    return xp.sum(mag[..., None] * normal, axis=1)


def _half_plane(coord, speed, rad, limit, stiffness, damping, xp):
    """Force along one axis from the walls at +-limit (positive pushes toward +)."""
    over_hi = coord + rad - limit
    over_lo = -limit - (coord - rad)
    f_hi = xp.where(over_hi > 0, -xp.maximum(stiffness * over_hi + damping * speed, 0.0), 0.0)
    f_lo = xp.where(over_lo > 0, xp.maximum(stiffness * over_lo - damping * speed, 0.0), 0.0)
    return f_hi + f_lo


def wall_forces(pos, vel, radius, passes_mouth, walls: Walls, stiffness: float, damping: float, xp: Any):
    """Forces from the walls of ``walls`` on planar spheres.

    Args:
      pos, vel: [K, 2]. radius: [K]. passes_mouth: [K] bool, bodies for which the end walls are open
      inside the goal mouth (the ball). walls: the box. stiffness, damping: as in ``pair_forces``.
    Returns:
      [K, 2] forces.
    """
    fy = _half_plane(pos[:, 1], vel[:, 1], radius, walls.half_y, stiffness, damping, xp)
    fx = _half_plane(pos[:, 0], vel[:, 0], radius, walls.half_x, stiffness, damping, xp)
    in_mouth = passes_mouth & (xp.abs(pos[:, 1]) < walls.mouth_half_width)
    fx = xp.where(in_mouth, 0.0, fx)
    return xp.stack([fx, fy], axis=-1)
