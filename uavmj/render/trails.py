"""Trails of past positions, one entry per control step; no OpenGL, cheap to import.

A task or a Gymnasium adapter owns one :class:`TrailRecorder`: ``reset(physics)`` at the start
of an episode (or ``TrailRecorder(physics)``; it records the initial state), ``record(physics)``
after every control step and ``finish(outcome)`` when the episode ends.
:func:`uavmj.render.render_frame` draws it.
"""

from __future__ import annotations

import itertools

import numpy as np

from uavmj.sim import names

__all__ = ["TrailRecorder"]

_TOKENS = itertools.count(1)


class _Track:
    """A growable ``(n, 4)`` array of rows (x_km, y_km, heading_rad, speed_kmps)."""

    __slots__ = ("data", "n")

    def __init__(self) -> None:
        self.data = np.zeros((64, 4))
        self.n = 0

    def append(self, row: tuple[float, float, float, float]) -> None:
        if self.n == len(self.data):
            self.data = np.concatenate([self.data, np.zeros_like(self.data)])
        self.data[self.n] = row
        self.n += 1

    def view(self) -> np.ndarray:
        return self.data[: self.n]


class TrailRecorder:
    """Poses of the active UAVs at each control step, the initial state first.

    Args:
      physics: if given, :meth:`reset` on it at once (records the initial state).
      uavs: record only these UAVs (default: the physics' UAVs on the map at each record).

    Attributes:
      outcome: the episode's outcome label once :meth:`finish` was called, else None.
      steps: control steps recorded after the initial state (-1 before the first record).
      ctrl_dt_s: seconds per step (from the physics' config at :meth:`reset`).
      token: a number unique to this recorder and episode (renderers cache drawn trails by it).
    """

    def __init__(self, physics=None, uavs: tuple[str, ...] | None = None) -> None:
        self._tracks: dict[str, _Track] = {}
        self._only = tuple(uavs) if uavs is not None else None
        self.outcome: str | None = None
        self.steps = -1
        self.ctrl_dt_s = 1.0
        self.token = next(_TOKENS)
        if physics is not None:
            self.reset(physics)

    def reset(self, physics) -> None:
        """Forget the old episode and record the initial state of ``physics``."""
        self._tracks = {}
        self.outcome = None
        self.steps = -1
        self.token = next(_TOKENS)
        self.ctrl_dt_s = float(physics.config.sim.ctrl_dt_s)
        self.record(physics)

    def record(self, physics) -> None:
        """Append the current pose of each UAV on the map (call after every control step).

        The UAVs on the map are those not parked (:meth:`UavPhysics.present_uavs`): a
        defender that crashed and left the episode keeps the trail up to its crash.
        """
        present = physics.present_uavs() if hasattr(physics, "present_uavs") else None
        for uav in present if present is not None else physics.active_uavs:
            if self._only is not None and uav not in self._only:
                continue
            x, y = physics.position(uav)
            track = self._tracks.setdefault(uav, _Track())
            track.append((x, y, physics.heading(uav), physics.speed(uav)))
        self.steps += 1

    def finish(self, outcome: str | None) -> None:
        """Mark the episode as ended with ``outcome`` (shown in the HUD)."""
        self.outcome = outcome

    @property
    def uavs(self) -> tuple[str, ...]:
        """The UAVs with a trail, the attacker first, then the defenders in order."""
        return tuple(sorted(self._tracks, key=names.uav_index))

    @property
    def time_s(self) -> float:
        """Episode time of the last record, s."""
        return max(self.steps, 0) * self.ctrl_dt_s

    def positions(self, uav: str) -> np.ndarray:
        """``(n, 2)`` positions of ``uav`` in km (empty if it has no trail); a read-only view."""
        track = self._tracks.get(uav)
        out = track.view()[:, :2] if track else np.zeros((0, 2))
        out = out.view()
        out.flags.writeable = False
        return out

    def headings(self, uav: str) -> np.ndarray:
        """``(n,)`` headings of ``uav`` in rad."""
        track = self._tracks.get(uav)
        return track.view()[:, 2].copy() if track else np.zeros(0)

    def speeds(self, uav: str) -> np.ndarray:
        """``(n,)`` speeds of ``uav`` in km/s."""
        track = self._tracks.get(uav)
        return track.view()[:, 3].copy() if track else np.zeros(0)

    def append_point(self, uav: str, x: float, y: float, heading: float = 0.0, speed: float = 0.0):
        """Add one pose to ``uav``'s trail by hand (for trails not recorded from a physics)."""
        self._tracks.setdefault(uav, _Track()).append((x, y, heading, speed))

    def __len__(self) -> int:
        """Records so far (initial state included)."""
        return self.steps + 1 if self.steps >= 0 else 0
