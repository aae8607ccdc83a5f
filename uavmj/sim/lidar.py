"""Lidar post-processing: range fractions and the optimal-heading rule of paper Fig. 4.

The rays themselves come from MuJoCo rangefinder sensors (see :mod:`uavmj.sim.world`); these
functions turn distances into the observation entries. All accept leading batch dimensions:
``distances`` of shape ``(..., n_rays)``.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi
#: Fractions within this of the largest count as tied for "largest free fraction".
TIE_TOLERANCE = 1e-9
#: Value written into the optimal ray's entry of the observation (paper 3.1).
OPTIMAL_MARK = 2.0


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % TWO_PI - np.pi


def ray_fractions(distances_km: np.ndarray, range_km: float | np.ndarray) -> np.ndarray:
    """Distance / range in [0, 1]; a miss (-1) or a reading at or beyond the range is 1 (free).

    Args:
      distances_km: rangefinder readings, shape ``(..., n_rays)``; -1 means no hit.
      range_km: lidar range, scalar or broadcastable to ``distances_km``.
    """
    d = np.asarray(distances_km, dtype=float)
    r = np.asarray(range_km, dtype=float)
    frac = np.where(d < 0, 1.0, d / r)
    return np.clip(frac, 0.0, 1.0)


def optimal_ray(
    fractions: np.ndarray,
    heading_rad: np.ndarray | float,
    position_km: np.ndarray,
    goal_km: np.ndarray,
    offsets_rad: np.ndarray,
) -> np.ndarray:
    """Index of the optimal-heading ray (paper Fig. 4, docs/design.md §3.2).

    Among the rays with the largest free fraction, the one whose direction makes the smallest
    angle with the line of sight from ``position_km`` to ``goal_km``; remaining ties go to the
    lowest index.

    Args:
      fractions: ``(..., n_rays)`` free fractions.
      heading_rad: ``(...)`` headings.
      position_km, goal_km: ``(..., 2)`` positions.
      offsets_rad: ``(n_rays,)`` ray angles relative to the heading.
    Returns:
      integer array of shape ``(...)``.
    """
    fractions = np.asarray(fractions, dtype=float)
    rel = np.asarray(goal_km, dtype=float) - np.asarray(position_km, dtype=float)
    los = np.arctan2(rel[..., 1], rel[..., 0])
    ray_dir = np.asarray(heading_rad, dtype=float)[..., None] + np.asarray(offsets_rad)
    off_los = np.abs(wrap_angle(ray_dir - los[..., None]))
    best = fractions.max(axis=-1, keepdims=True)
    tied = fractions >= best - TIE_TOLERANCE
    return np.argmin(np.where(tied, off_los, np.inf), axis=-1)


def mark_optimal(fractions: np.ndarray, index: np.ndarray) -> np.ndarray:
    """A copy of ``fractions`` with the entry at ``index`` set to :data:`OPTIMAL_MARK`."""
    out = np.array(fractions, dtype=float, copy=True)
    np.put_along_axis(out, np.asarray(index)[..., None], OPTIMAL_MARK, axis=-1)
    return out
