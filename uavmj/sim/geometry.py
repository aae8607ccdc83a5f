"""Plane geometry of the arena as array functions: distances, the boundary, obstacle circles.

The one implementation of the geometric predicates behind the termination rules (paper eq. 9):
:mod:`uavmj.tasks.rules` builds the event code from them and :class:`uavmj.sim.physics.UavPhysics`
reads them out per UAV. Every function accepts leading batch dimensions; units km and rad.
"""

from __future__ import annotations

import numpy as np

from uavmj.sim.config import ArenaConfig
from uavmj.sim.lidar import TWO_PI, mod_two_pi

__all__ = ["distance", "hit_obstacle", "out_of_bounds", "wrap_heading"]


def distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Euclidean distance between ``(..., 2)`` points (km) -> ``(...)``."""
    d = np.asarray(p, dtype=float) - np.asarray(q, dtype=float)
    return np.hypot(d[..., 0], d[..., 1])


def out_of_bounds(position_km: np.ndarray, arena: ArenaConfig) -> np.ndarray:
    """Paper eq. 9 R_1: on or beyond the arena boundary. ``(..., 2)`` -> ``(...)`` bool."""
    p = np.asarray(position_km, dtype=float)
    x, y = p[..., 0], p[..., 1]
    return (
        (x <= arena.x_min_km)
        | (x >= arena.x_max_km)
        | (y <= arena.y_min_km)
        | (y >= arena.y_max_km)
    )


def hit_obstacle(
    position_km: np.ndarray, obstacles_km: np.ndarray, rows: np.ndarray | None = None
) -> np.ndarray:
    """Paper eq. 9 R_2: distance to some obstacle centre <= its radius.

    Args:
      position_km: ``(..., 2)`` positions.
      obstacles_km: ``(..., n, 3)`` rows of (x, y, r).
      rows: optional ``(B,)`` bool mask over a leading batch axis (2-d position): only these
        rows are tested, the others are False. A broadphase passes the rows that may hit; the
        test itself is the same arithmetic either way.

    Returns:
      ``(...)`` bool.
    """
    if rows is not None:
        hit = np.zeros(len(rows), dtype=bool)
        if rows.any():
            hit[rows] = hit_obstacle(np.asarray(position_km)[rows], obstacles_km[rows])
        return hit
    rel = np.asarray(obstacles_km)[..., :2] - np.asarray(position_km)[..., None, :]
    return np.any(np.hypot(rel[..., 0], rel[..., 1]) <= obstacles_km[..., 2], axis=-1)


def wrap_heading(heading_rad: np.ndarray | float) -> np.ndarray:
    """Heading wrapped to [0, 2 pi); ``(...)`` -> ``(...)``.

    ``np.mod`` of a tiny negative angle rounds up to exactly 2 pi, which is mapped to 0.
    """
    w = mod_two_pi(heading_rad)
    return np.where(w >= TWO_PI, 0.0, w)
