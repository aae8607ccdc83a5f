"""Scripted guidance defenders that fly on the radar numbers (docs/design.md §3.10, §3.11).

``scripted:guard`` (:class:`GuardPilot`) heads for the earliest point of the attacker's
straight line to the target that it reaches first, counting its kill radius, and guards the
target's edge on that line when there is none; ``scripted:pn`` (:class:`PNPilot`) is
proportional navigation, turn rate = N x the line-of-sight rate. Both fly at full throttle,
re-plan every step and avoid obstacles by the free ray nearest to the heading they want
(:meth:`RadarPilot.steer`). They read the own 11 numbers followed by the 5 radar numbers
(``radar = True``: the task and the batch hand them the radar numbers whatever
``observation.radar`` says, :func:`uavmj.tasks.rules.policy_input`), from which the attacker's
position and velocity follow (:func:`uavmj.sim.radar.relative_motion`), never its policy.
"""

from __future__ import annotations

import hashlib

import numpy as np

from uavmj.sim.config import Config
from uavmj.sim.lidar import OPTIMAL_MARK, TWO_PI, wrap_angle
from uavmj.sim.radar import RADAR_FIELDS, radar_scale, relative_motion
from uavmj.sim.world import lidar_offsets_rad

__all__ = [
    "PN_GAIN",
    "SCRIPTED_DEFENDERS",
    "GuardPilot",
    "PNPilot",
    "RadarPilot",
    "intercept_distance",
    "scripted_defender",
]

#: proportional navigation's default gain N
PN_GAIN = 3.0
#: a tie across the way counts when the rays within one spacing of the wanted heading hit
#: something closer than this fraction of the lidar range (4 km of the defender's 8)
TIE_WITHIN = 0.5
#: the smallest attacker speed the guard plans with (km/s): a standing attacker is a point
_MIN_SPEED_KMPS = 1e-6


def intercept_distance(
    rel_km: np.ndarray,
    line_km: np.ndarray,
    speed_ratio: np.ndarray,
    kill_radius_km: float,
    length_km: np.ndarray,
) -> np.ndarray:
    """How far along its line the attacker is first caught: the least ``s`` in ``[0,
    length_km]`` with ``|rel + s * line| <= R + k s``, NaN where there is none.

    ``rel_km`` ``(..., 2)`` the attacker's position relative to the defender, ``line_km``
    ``(..., 2)`` the unit direction it flies, ``speed_ratio`` ``k`` the defender's speed over
    the attacker's, ``R`` the kill radius: the defender, flying straight at ``k`` times the
    attacker's speed, is within ``R`` of the point when the attacker gets there. Squared,
    ``(1 - k^2) s^2 + 2 (rel . line - R k) s + |rel|^2 - R^2 <= 0``: the least root that is
    not negative, or 0 when already within ``R``.
    """
    rel = np.asarray(rel_km, dtype=float)
    k = np.asarray(speed_ratio, dtype=float)
    r = float(kill_radius_km)
    a = 1.0 - k * k
    b = 2.0 * (np.sum(rel * line_km, axis=-1) - r * k)
    c = np.sum(rel * rel, axis=-1) - r * r
    disc = b * b - 4.0 * a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    quad = np.abs(a) > 1e-12
    safe_a = np.where(quad, a, 1.0)
    r1, r2 = (-b - root) / (2.0 * safe_a), (-b + root) / (2.0 * safe_a)
    lo, hi = np.minimum(r1, r2), np.maximum(r1, r2)
    s_quad = np.where(lo >= 0.0, lo, np.where(hi >= 0.0, hi, np.nan))
    s_quad = np.where(disc >= 0.0, s_quad, np.nan)
    s_lin = np.where(b < 0.0, -c / np.where(b < 0.0, b, -1.0), np.nan)
    s = np.where(quad, s_quad, s_lin)
    s = np.where(c <= 0.0, 0.0, s)
    return np.where(s <= length_km, s, np.nan)


class RadarPilot:
    """The common part of the radar pilots: reading the observation, full throttle, steering.

    Args:
      config: the world's settings (ray angles, limits, arena, target, control step).
    """

    #: a radar pilot: it is handed its 11 numbers followed by the 5 radar numbers
    radar = True
    uav = "defender"
    name = "radar"

    def __init__(self, config: Config | None = None) -> None:
        config = config or Config()
        self.config = config
        self.n_rays = config.lidar.n_rays
        self._offsets = np.array(lidar_offsets_rad(config.lidar.n_rays, config.lidar.fov_deg))
        self._spacing = float(self._offsets[1] - self._offsets[0])
        #: the input length: 4 + lidar.n_rays own numbers, then the 5 radar numbers
        self.obs_dim = 4 + self.n_rays + RADAR_FIELDS
        d = config.defender
        self._max_turn = d.max_turn_rate_radps * config.sim.ctrl_dt_s
        self._range = d.lidar_range_km

    def __repr__(self) -> str:
        return f"scripted:{self.name}"

    def param_hash(self) -> str:
        """SHA-256 of the pilot's SPEC (``scripted:guard``, ``scripted:pn:4``): what a run's
        identity records of its frozen opponent (a trained policy's is of its weights)."""
        return hashlib.sha256(repr(self).encode()).hexdigest()

    def _read(self, x: np.ndarray):
        """Own position ``(..., 2)``, heading, speed, free fractions and radar numbers."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(
                f"{self!r} takes its {4 + self.n_rays} numbers and {RADAR_FIELDS} radar numbers "
                f"(lidar.n_rays = {self.n_rays}), got shape {x.shape}: build it from the run's "
                "config"
            )
        a = self.config.arena
        n = 4 + self.n_rays
        own = np.stack([x[..., 0] * a.x_max_km, x[..., 1] * a.y_max_km], axis=-1)
        heading = x[..., 2] * TWO_PI
        speed = x[..., 3] * self.config.defender.max_speed_kmps
        return own, heading, speed, x[..., 4:n], x[..., n:]

    def steer(self, want_rad: np.ndarray, rays: np.ndarray, clear_km: np.ndarray) -> np.ndarray:
        """The turn action toward a wanted heading (relative to the own) among obstacles.

        A ray is free when it is clear for ``clear_km`` (the distance to where the pilot is
        going, at most the lidar range); the optimal ray (marked 2, the freest) is free when
        any other ray is. The pilot turns straight to ``want_rad`` when it lies inside the
        fan between two free rays, else toward the free ray nearest to it, else (no ray
        free) toward the optimal ray. Free rays on both sides of ``want_rad`` within one ray
        spacing of the nearest, with something closer than :data:`TIE_WITHIN` of the range
        in the way, are a tie (an obstacle right across it): it goes to the side away from
        ``want_rad``, so that it keeps turning one way around the obstacle instead of swinging
        from side to side into it. Returns the turn action in [-1, 1].
        """
        want = wrap_angle(np.asarray(want_rad, dtype=float))
        marked = rays >= OPTIMAL_MARK - 1e-9
        need = np.clip(np.asarray(clear_km, dtype=float) / self._range, 0.0, 1.0)[..., None]
        free = (rays >= need - 1e-9) & ~marked
        some = free.any(axis=-1)
        free = free | (marked & some[..., None])
        off = self._offsets
        side = wrap_angle(off - want[..., None])  # > 0: the ray is left of the wanted heading
        gap = np.where(free, np.abs(side), np.inf)
        near = gap <= gap.min(axis=-1, keepdims=True) + self._spacing + 1e-9
        left, right = (near & (side > 0)).any(-1), (near & (side < 0)).any(-1)
        away = np.where((want < 0)[..., None], side > 0, side < 0)
        ahead = np.min(np.where(np.abs(side) <= self._spacing, rays, np.inf), axis=-1)
        tie = left & right & (ahead < TIE_WITHIN)
        gap = np.where(tie[..., None] & ~away, np.inf, gap)
        ray = np.where(some, off[np.argmin(gap, axis=-1)], off[np.argmax(marked, axis=-1)])
        hi = np.clip(np.searchsorted(off, want), 1, len(off) - 1)
        inside = (want >= off[0]) & (want <= off[-1])
        both = np.take_along_axis(free, hi[..., None], -1) & np.take_along_axis(
            free, hi[..., None] - 1, -1
        )
        turn = np.where(inside & both[..., 0], want, ray)
        return np.clip(turn / self._max_turn, -1.0, 1.0)

    def _act(self, turn: np.ndarray) -> np.ndarray:
        return np.stack([np.ones(np.shape(turn)), turn], axis=-1)


class GuardPilot(RadarPilot):
    """``scripted:guard``: heads for the earliest point of the attacker's straight line to the
    target that it reaches first (the defender at its v_max, the attacker at its measured
    speed, within ``target.kill_radius_km``; :func:`intercept_distance`), re-planned every
    step; where the line up to the target's edge has none, it heads for the point where the
    line meets that edge (guarding the target). Obstacles: :meth:`RadarPilot.steer`."""

    name = "guard"

    def aim(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The point it heads for ``(..., 2)`` (km) and whether it is an interception
        ``(...)`` (False: the target-edge fallback)."""
        own, heading, speed, _, radar = self._read(x)
        rel, vel = relative_motion(radar, heading, speed, self.config)
        t = self.config.target
        attacker = own + rel
        to_target = np.array([t.x_km, t.y_km]) - attacker
        length = np.hypot(to_target[..., 0], to_target[..., 1])
        line = to_target / np.where(length > 0.0, length, 1.0)[..., None]
        edge = np.maximum(length - t.radius_km, 0.0)
        att_speed = np.maximum(np.hypot(vel[..., 0], vel[..., 1]), _MIN_SPEED_KMPS)
        ratio = self.config.defender.max_speed_kmps / att_speed
        s = intercept_distance(rel, line, ratio, t.kill_radius_km, edge)
        found = ~np.isnan(s)
        point = attacker + np.where(found, s, edge)[..., None] * line
        return point, found

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``x`` ``(..., 4 + n_rays + 5)`` -> action ``(..., 2)`` in [-1, 1]."""
        own, heading, _, rays, _ = self._read(x)
        point, _ = self.aim(x)
        d = point - own
        want = np.arctan2(d[..., 1], d[..., 0]) - heading
        return self._act(self.steer(want, rays, np.hypot(d[..., 0], d[..., 1])))


class PNPilot(RadarPilot):
    """``scripted:pn`` (``scripted:pn:N``): proportional navigation, turn rate = N x the
    line-of-sight rate (clipped to the turn limit), full throttle; while the range opens
    (closing speed <= 0) it turns toward the attacker instead. Obstacles:
    :meth:`RadarPilot.steer`, toward the heading of this step's commanded turn.

    Args:
      config: the world's settings.
      gain: N (default :data:`PN_GAIN`).
    """

    name = "pn"

    def __init__(self, config: Config | None = None, gain: float = PN_GAIN) -> None:
        super().__init__(config)
        self.gain = float(gain)
        if self.gain != PN_GAIN:
            self.name = f"pn:{self.gain:g}"

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``x`` ``(..., 4 + n_rays + 5)`` -> action ``(..., 2)`` in [-1, 1]."""
        _, _, _, rays, radar = self._read(x)
        s = radar_scale(self.config)
        los_rate = radar[..., 4] * s.los_rate_radps
        bearing = np.arctan2(radar[..., 1], radar[..., 2])
        turn = self.gain * los_rate * self.config.sim.ctrl_dt_s
        want = np.where(radar[..., 3] > 0.0, turn, bearing)
        rng = radar[..., 0] * s.range_km
        return self._act(self.steer(want, rays, rng))


#: the scripted radar defenders by SPEC name (``scripted:NAME``; ``pn`` also as ``pn:N``)
SCRIPTED_DEFENDERS = {"guard": GuardPilot, "pn": PNPilot}
#: the allowed range of the PN gain N
PN_GAIN_RANGE = (0.5, 20.0)


def scripted_defender(name: str, config: Config | None = None) -> RadarPilot:
    """The radar pilot of a SPEC name: ``guard``, ``pn`` or ``pn:N`` (N in
    :data:`PN_GAIN_RANGE`); a ValueError names the allowed ones."""
    word, colon, arg = name.partition(":")
    if word not in SCRIPTED_DEFENDERS or (colon and word != "pn"):
        raise ValueError(f"no scripted defender {name!r}: one of guard, pn, pn:N")
    if not colon:
        return SCRIPTED_DEFENDERS[word](config)
    lo, hi = PN_GAIN_RANGE
    try:
        gain = float(arg)
    except ValueError:
        gain = float("nan")
    if not lo <= gain <= hi:
        raise ValueError(f"pn:{arg}: the gain N must be a number in [{lo:g}, {hi:g}]")
    return PNPilot(config, gain)
