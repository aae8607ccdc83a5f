"""The radar: what one UAV measures of another, as array functions (docs/design.md §3.10).

:func:`radar_track` is the geometry in physical units (km, km/s, rad/s) from the own pose and
the other UAV's position and velocity; :func:`radar_fields` normalises it into the 5 numbers of
the observation; :func:`relative_motion` inverts those numbers back into the other UAV's
position and velocity (what a scripted pilot flies on). Velocities are ``speed * (cos psi,
sin psi)``: the UAVs fly along their heading (paper eq. 3).

Shapes: positions and velocities ``(..., 2)``, headings and speeds ``(...)``; every function
broadcasts over the leading shape.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from uavmj.sim.config import Config

__all__ = [
    "RADAR_FIELDS",
    "RadarScale",
    "RadarTrack",
    "radar_fields",
    "radar_scale",
    "radar_track",
    "relative_motion",
    "velocity",
]

#: Numbers of the radar part of an observation: range, sin and cos of the bearing, closing
#: speed, line-of-sight rate (each normalised, :func:`radar_fields`).
RADAR_FIELDS = 5


class RadarTrack(NamedTuple):
    """One UAV's radar measurement of another; arrays of the leading shape."""

    range_km: np.ndarray  # distance between the two
    sin_bearing: np.ndarray  # bearing of the other from the own heading, counter-clockwise
    cos_bearing: np.ndarray
    closing_kmps: np.ndarray  # -d(range)/dt: positive while they close
    los_rate_radps: np.ndarray  # d(line-of-sight angle)/dt, counter-clockwise positive


class RadarScale(NamedTuple):
    """The normalisers of :func:`radar_fields` (docs/design.md §3.10)."""

    range_km: float  # the arena's diagonal
    speed_kmps: float  # attacker v_max + defender v_max: the largest closing speed
    los_rate_radps: float  # speed_kmps / target.kill_radius_km: the largest LOS rate outside it


def radar_scale(config: Config) -> RadarScale:
    """The normalisers of a world: arena diagonal, the two v_max summed, and that sum over the
    kill radius (the largest line-of-sight rate of two UAVs outside the kill radius)."""
    a = config.arena
    speed = config.attacker.max_speed_kmps + config.defender.max_speed_kmps
    return RadarScale(
        float(np.hypot(a.x_max_km - a.x_min_km, a.y_max_km - a.y_min_km)),
        float(speed),
        float(speed / config.target.kill_radius_km),
    )


def velocity(heading_rad: np.ndarray, speed_kmps: np.ndarray) -> np.ndarray:
    """``(..., 2)`` velocity of a UAV flying along its heading, km/s."""
    h = np.asarray(heading_rad, dtype=float)
    v = np.asarray(speed_kmps, dtype=float)
    return np.stack([v * np.cos(h), v * np.sin(h)], axis=-1)


def radar_track(
    own_km: np.ndarray,
    own_heading_rad: np.ndarray,
    own_speed_kmps: np.ndarray,
    other_km: np.ndarray,
    other_velocity_kmps: np.ndarray,
) -> RadarTrack:
    """The other UAV as the own radar sees it, in km, km/s and rad/s.

    With ``r = other - own`` and ``w = v_other - v_own``: range ``|r|``, bearing ``atan2(r) -
    psi`` (as sin and cos; 0 at zero range), closing speed ``-(r . w) / |r|`` and line-of-sight
    rate ``(r x w) / |r|^2`` (both 0 at zero range).
    """
    own = np.asarray(own_km, dtype=float)
    rel = np.asarray(other_km, dtype=float) - own
    w = np.asarray(other_velocity_kmps, dtype=float) - velocity(own_heading_rad, own_speed_kmps)
    rx, ry = rel[..., 0], rel[..., 1]
    rng = np.hypot(rx, ry)
    safe = np.where(rng > 0.0, rng, 1.0)
    h = np.asarray(own_heading_rad, dtype=float)
    ch, sh = np.cos(h), np.sin(h)
    sin_b = np.where(rng > 0.0, (ch * ry - sh * rx) / safe, 0.0)
    cos_b = np.where(rng > 0.0, (ch * rx + sh * ry) / safe, 1.0)
    closing = np.where(rng > 0.0, -(rx * w[..., 0] + ry * w[..., 1]) / safe, 0.0)
    los = np.where(rng > 0.0, (rx * w[..., 1] - ry * w[..., 0]) / safe**2, 0.0)
    return RadarTrack(rng, sin_b, cos_b, closing, los)


def radar_fields(track: RadarTrack, config: Config) -> np.ndarray:
    """The 5 observation numbers ``(..., 5)`` of a track: range / arena diagonal, sin and cos
    of the bearing, closing speed / (v_max sum) and LOS rate / (v_max sum / kill radius), the
    last two clipped to [-1, 1] (:func:`radar_scale`)."""
    s = radar_scale(config)
    return np.stack(
        [
            track.range_km / s.range_km,
            track.sin_bearing,
            track.cos_bearing,
            np.clip(track.closing_kmps / s.speed_kmps, -1.0, 1.0),
            np.clip(track.los_rate_radps / s.los_rate_radps, -1.0, 1.0),
        ],
        axis=-1,
    )


def relative_motion(
    fields: np.ndarray, own_heading_rad: np.ndarray, own_speed_kmps: np.ndarray, config: Config
) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`radar_fields`: the other UAV's position relative to the own ``(..., 2)``
    (km) and its velocity ``(..., 2)`` (km/s), from the 5 numbers and the own heading and
    speed. Exact wherever the fields were not clipped (every running state)."""
    f = np.asarray(fields, dtype=float)
    s = radar_scale(config)
    rng = f[..., 0] * s.range_km
    h = np.asarray(own_heading_rad, dtype=float)
    ch, sh = np.cos(h), np.sin(h)
    # the line-of-sight direction: the heading turned by the bearing
    ux = ch * f[..., 2] - sh * f[..., 1]
    uy = sh * f[..., 2] + ch * f[..., 1]
    closing = f[..., 3] * s.speed_kmps
    tangential = rng * f[..., 4] * s.los_rate_radps
    rel = np.stack([rng * ux, rng * uy], axis=-1)
    w = np.stack([-closing * ux - tangential * uy, -closing * uy + tangential * ux], axis=-1)
    return rel, w + velocity(h, own_speed_kmps)
