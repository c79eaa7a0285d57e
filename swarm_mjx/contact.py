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
    eye = xp.eye(pos.shape[0], dtype=bool)
    # The diagonal's distance is 0; give it a safe positive value so the normal stays finite.
    dist = xp.sqrt(xp.sum(diff * diff, axis=-1) + eye)
    overlap = radius[:, None] + radius[None, :] - dist
    return _spring(diff, dist, vel[:, None, :] - vel[None, :, :], overlap, ~eye, stiffness, damping, xp)


def _spring(diff, dist, rel_vel, overlap, pair, stiffness, damping, xp):
    """The contact law summed over each row's partners: ``diff``, ``rel_vel`` [K, P, 2] (i minus partner),
    ``dist``, ``overlap`` and ``pair`` (which entries are real pairs) [K, P] -> [K, 2]."""
    normal = diff / dist[..., None]
    closing = xp.sum(rel_vel * normal, axis=-1)
    mag = xp.maximum(stiffness * overlap - damping * closing, 0.0)
    mag = xp.where((overlap > 0) & pair, mag, 0.0)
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


def neighbour_list(pos, radius, capacity: int, margin: float):
    """The bodies that may touch each body within a control step, for ``listed_pair_forces`` (JAX only).

    Per body ``i`` the ``capacity`` others with the smallest gaps ``|p_i - p_j| - r_i - r_j`` (most overlapped
    first), and how many bodies within ``margin`` of contact did not fit (0: every pair whose gap is under
    ``margin`` is listed, in both of its bodies' rows). ``capacity`` must be below the number of bodies.

    Args:
      pos: [K, 2] centres. radius: [K] radii. capacity: listed neighbours per body. margin: metres.
    Returns:
      (``idx`` int32 [K, capacity], ``overflow`` int32 scalar).
    """
    import jax
    import jax.numpy as jnp

    k = pos.shape[0]
    diff = pos[:, None, :] - pos[None, :, :]
    gap = jnp.sqrt(jnp.sum(diff * diff, axis=-1)) - (radius[:, None] + radius[None, :])
    gap = jnp.where(jnp.eye(k, dtype=bool), jnp.inf, gap)
    _, idx = jax.lax.top_k(-gap, capacity)
    near = jnp.sum(gap < margin, axis=-1)
    return idx.astype(jnp.int32), jnp.sum(jnp.maximum(near - capacity, 0)).astype(jnp.int32)


def listed_pair_forces(pos, vel, radius, idx, stiffness: float, damping: float):
    """``pair_forces`` over the listed pairs only: the force on body ``i`` from each ``idx[i, c]`` (JAX only).
    The same law term by term; equal to ``pair_forces`` up to summation order wherever every touching pair
    is listed (``neighbour_list`` with no overflow and no body travelling half its margin)."""
    import jax.numpy as jnp

    diff = pos[:, None, :] - pos[idx]  # [K, C, 2], from j to i
    dist = jnp.sqrt(jnp.sum(diff * diff, axis=-1))
    overlap = radius[:, None] + radius[idx] - dist
    return _spring(diff, dist, vel[:, None, :] - vel[idx], overlap, True, stiffness, damping, jnp)
