"""The radar part of the observations (docs/design.md §3.10): who carries it, each UAV's
radar numbers as one array call, and what a frozen policy reads.

The geometry is :mod:`uavmj.sim.radar`; :mod:`uavmj.tasks.rules` re-exports these functions
and composes the observations (:func:`uavmj.tasks.rules.observations`). The single task and
the batch both call :func:`radar_rows` (through :func:`radar_part` for the task's dicts) and
:func:`policy_input`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from uavmj.sim import names
from uavmj.sim.config import Config
from uavmj.sim.geometry import distance
from uavmj.sim.radar import radar_fields, radar_track, velocity
from uavmj.tasks.stages import StageSpec, stage_spec

__all__ = ["has_radar", "policy_input", "radar_part", "radar_rows"]


def has_radar(uav: str, config: Config, stage: StageSpec | str | None = None) -> bool:
    """Whether a UAV's observation carries the radar numbers (``observation.radar``,
    docs/design.md §3.10): every defender's unless ``"none"``; the attacker's with ``"both"``
    in the stages of :attr:`StageSpec.attacker_radar` (``stage`` None: such a stage)."""
    mode = config.observation.radar
    if names.side(uav) == "defender":
        return mode != "none"
    if isinstance(stage, str):
        stage = stage_spec(stage)
    return mode == "both" and (stage is None or stage.attacker_radar)


def radar_rows(
    positions_km: np.ndarray,
    headings_rad: np.ndarray,
    speeds_kmps: np.ndarray,
    flying: np.ndarray,
    config: Config,
) -> np.ndarray:
    """Every UAV's radar numbers (docs/design.md §3.10) with the UAVs stacked on an axis in
    world order, the attacker first, then N >= 1 defenders: positions ``(..., U, 2)``,
    headings and speeds ``(..., U)``, flying ``(..., U)`` bool -> ``(..., U, 5)``. A defender's
    row is about the attacker, the attacker's about the nearest flying defender (ties to the
    lowest index); :func:`uavmj.sim.radar.radar_fields` of
    :func:`uavmj.sim.radar.radar_track`, every UAV flying along its heading."""
    p = np.asarray(positions_km, dtype=float)
    h = np.asarray(headings_rad, dtype=float)
    v = np.asarray(speeds_kmps, dtype=float)
    vel = velocity(h, v)
    own = radar_track(p[..., 1:, :], h[..., 1:], v[..., 1:], p[..., :1, :], vel[..., :1, :])
    gap = np.where(flying[..., 1:], distance(p[..., :1, :], p[..., 1:, :]), np.inf)
    k = np.argmin(gap, axis=-1)[..., None, None]
    near = radar_track(
        p[..., 0, :],
        h[..., 0],
        v[..., 0],
        np.take_along_axis(p[..., 1:, :], k, axis=-2)[..., 0, :],
        np.take_along_axis(vel[..., 1:, :], k, axis=-2)[..., 0, :],
    )
    return np.concatenate(
        [radar_fields(near, config)[..., None, :], radar_fields(own, config)], axis=-2
    )


def radar_part(
    positions_km: Mapping[str, np.ndarray],
    headings_rad: Mapping[str, np.ndarray],
    speeds_kmps: Mapping[str, np.ndarray],
    flying: Mapping[str, np.ndarray],
    config: Config,
) -> dict[str, np.ndarray]:
    """:func:`radar_rows` on dicts: ``{uav: (..., 5)}`` for the UAVs of ``positions_km`` (the
    attacker and its defenders in world order; empty without both). A UAV missing from
    ``headings_rad``/``speeds_kmps`` (a crashed defender) counts as not flying."""
    uavs = list(positions_km)
    if "attacker" not in uavs or len(uavs) < 2:
        return {}
    shape = np.shape(positions_km[uavs[0]])[:-1]
    zero = np.zeros(shape)
    rows = radar_rows(
        np.stack([np.asarray(positions_km[u], dtype=float) for u in uavs], axis=-2),
        np.stack([np.asarray(headings_rad.get(u, zero), dtype=float) for u in uavs], axis=-1),
        np.stack([np.asarray(speeds_kmps.get(u, zero), dtype=float) for u in uavs], axis=-1),
        np.stack(
            [np.broadcast_to(flying.get(u, True), shape) & (u in headings_rad) for u in uavs], -1
        ),
        config,
    )
    return {u: rows[..., i, :] for i, u in enumerate(uavs)}


def policy_input(policy, observation: np.ndarray, state_size: int, radar=None) -> np.ndarray:
    """What a frozen policy reads of a UAV's observation ``(..., n)`` (docs/design.md §3.10,
    §12). A radar pilot (a ``radar`` attribute that is true, as ``scripted:guard``) reads
    the own ``state_size`` numbers followed by the UAV's radar numbers ``radar`` (``(...,
    5)``, or a callable giving them), computed whatever ``observation.radar`` says; a policy
    with an ``obs_dim`` attribute the first ``obs_dim`` numbers; any other the state."""
    observation = np.asarray(observation)
    if getattr(policy, "radar", False):
        radar = radar() if callable(radar) else radar
        if radar is None:
            raise ValueError(f"{policy!r} flies on radar numbers: this stage has no radar target")
        return np.concatenate([observation[..., :state_size], radar], axis=-1)
    return observation[..., : getattr(policy, "obs_dim", state_size)]
