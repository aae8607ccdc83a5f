"""The rules of the game as array functions over worlds: one implementation of each rule.

:class:`uavmj.tasks.UavTask` (one world: scalars, or batch shape ``(1,)``) and
:class:`uavmj.batch.BatchEnv` (``B`` worlds: leading batch dimensions) apply the game through
these functions only:

* :func:`scale_action`: normalised action -> (acceleration, turn rate), clipped;
* :func:`wrap_heading`: heading to [0, 2 pi);
* :func:`measured_fractions`: true ray distances -> the free fractions the lidar reports, with
  the lidar noise of docs/design.md §3.9 when it is on (keyed by :func:`stream_key`);
* :func:`observe`: readings (positions, headings, speeds, free fractions) -> goal lookup,
  optimal ray, the 11-number states (paper eq. 4) and the goal distances;
* :func:`event_code`: the outcome code per world in the fixed order of
  :data:`uavmj.sim.outcomes.OUTCOMES` (crashes, interception, target, early end), then the
  timeout; :func:`terminal_discount` for a finished episode;
* :func:`reward`: the guided terms (paper eq. 7-8), the sparse reward (eq. 9) and their weighted
  sum in :data:`REWARD_TERMS` order.

The plane geometry (distances, boundary, obstacle circles, heading wrap), the lidar
measurement and the action scaling live in :mod:`uavmj.sim` (``geometry``, ``lidar`` and
``models``), which the physics reads out too; they are re-exported here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from uavmj.sim.config import Config, RewardConfig
from uavmj.sim.geometry import distance, hit_obstacle, out_of_bounds, wrap_heading
from uavmj.sim.lidar import (
    TWO_PI,
    mark_optimal,
    measured_fractions,
    optimal_ray,
    stream_key,
    wrap_angle,
)
from uavmj.sim.models import scale_action
from uavmj.sim.outcomes import CODE, RUNNING, classify

__all__ = [
    "REWARD_TERMS",
    "Observed",
    "Reward",
    "RewardParts",
    "distance",
    "event_code",
    "goal_position",
    "guided_terms",
    "hit_obstacle",
    "measured_fractions",
    "observe",
    "out_of_bounds",
    "reward",
    "scale_action",
    "sparse_rewards",
    "stream_key",
    "target_position",
    "terminal_discount",
    "uav_state",
    "wrap_heading",
]

#: Names of the weighted reward parts, in the order they are summed (paper eq. 7-9).
REWARD_TERMS = ("distance", "lidar", "speed", "heading", "sparse")


def uav_state(
    position_km: np.ndarray,
    heading_rad: np.ndarray,
    speed_kmps: np.ndarray,
    fractions: np.ndarray,
    optimal_index: np.ndarray,
    x_max_km: float,
    y_max_km: float,
    max_speed_kmps: float,
) -> np.ndarray:
    """The 11-number state of paper eq. 4 (docs/design.md §3.1-3.2).

    ``[x / x_max, y / y_max, psi / 2 pi, v / v_max, rays...]`` with the optimal ray's entry set
    to 2. Shapes: position ``(..., 2)``, heading and speed ``(...)``, fractions ``(..., n)``.
    Returns ``(..., 4 + n)``.
    """
    position_km = np.asarray(position_km, dtype=float)
    head = np.stack(
        [
            position_km[..., 0] / x_max_km,
            position_km[..., 1] / y_max_km,
            np.asarray(heading_rad, dtype=float) / TWO_PI,
            np.asarray(speed_kmps, dtype=float) / max_speed_kmps,
        ],
        axis=-1,
    )
    return np.concatenate([head, mark_optimal(fractions, optimal_index)], axis=-1)


@dataclass(frozen=True)
class RewardParts:
    """Raw guided terms (paper eq. 7) of one side; arrays of the batch shape."""

    distance: np.ndarray  # R_d = d_{t-1} - d_t, km
    lidar: np.ndarray  # R_h = sum(x_n - 1), free fractions before marking
    speed: np.ndarray  # R_v = v / v_max
    heading: np.ndarray  # R_c = -|wrap(psi_opt - psi)| / pi

    def weighted(self, w: RewardConfig, sparse: np.ndarray) -> dict[str, np.ndarray]:
        """The five named parts of the reward; their sum is the reward."""
        return {
            "distance": w.w_distance * self.distance,
            "lidar": w.w_lidar * self.lidar,
            "speed": w.w_speed * self.speed,
            "heading": w.w_heading * self.heading,
            "sparse": np.asarray(sparse, dtype=float),
        }


def guided_terms(
    prev_goal_distance_km: np.ndarray,
    goal_distance_km: np.ndarray,
    fractions: np.ndarray,
    speed_kmps: np.ndarray,
    max_speed_kmps: float,
    optimal_offset_rad: np.ndarray,
) -> RewardParts:
    """Guided reward terms after a step (docs/design.md §3.3).

    ``optimal_offset_rad`` is the optimal ray's angle relative to the heading, so
    ``wrap(psi_opt - psi)`` equals it.
    """
    return RewardParts(
        distance=np.asarray(prev_goal_distance_km, dtype=float) - goal_distance_km,
        lidar=np.sum(np.asarray(fractions, dtype=float) - 1.0, axis=-1),
        speed=np.asarray(speed_kmps, dtype=float) / max_speed_kmps,
        heading=-np.abs(wrap_angle(optimal_offset_rad)) / np.pi,
    )


def sparse_rewards(outcome_code: np.ndarray, w: RewardConfig) -> tuple[np.ndarray, np.ndarray]:
    """Sparse rewards (attacker, defender) for outcome codes (docs/design.md §3.4).

    A crash costs the crasher ``collision_reward``; a success pays ``success_reward`` to the
    winner and its negative to the loser; other outcomes (running, timeout) pay nothing.
    """
    c = np.asarray(outcome_code)
    att = np.zeros(c.shape)
    dfd = np.zeros(c.shape)
    crash_a = (c == CODE["attacker_out_of_bounds"]) | (c == CODE["attacker_hit_obstacle"])
    crash_d = (c == CODE["defender_out_of_bounds"]) | (c == CODE["defender_hit_obstacle"])
    att_success = (c == CODE["target_reached"]) | (c == CODE["attacker_passed_defender"])
    dfd_success = c == CODE["intercepted"]
    att = np.where(crash_a, w.collision_reward, att)
    dfd = np.where(crash_d, w.collision_reward, dfd)
    att = np.where(att_success, w.success_reward, att)
    dfd = np.where(att_success, -w.success_reward, dfd)
    dfd = np.where(dfd_success, w.success_reward, dfd)
    att = np.where(dfd_success, -w.success_reward, att)
    return att, dfd


class Reward(NamedTuple):
    """One side's reward after a step; arrays of the batch shape."""

    raw: RewardParts  # the unweighted guided terms
    parts: dict[str, np.ndarray]  # REWARD_TERMS -> weighted part
    total: np.ndarray  # the parts summed in REWARD_TERMS order


def reward(
    prev_goal_distance_km: np.ndarray,
    goal_distance_km: np.ndarray,
    fractions: np.ndarray,
    speed_kmps: np.ndarray,
    max_speed_kmps: float,
    optimal_offset_rad: np.ndarray,
    sparse: np.ndarray,
    weights: RewardConfig,
) -> Reward:
    """The reward of one side (paper eq. 7-9): named weighted parts and their sum.

    Shapes: ``(...)`` except ``fractions`` ``(..., n_rays)`` (free fractions before marking).
    ``sparse`` is the side's entry of :func:`sparse_rewards`.
    """
    raw = guided_terms(
        prev_goal_distance_km,
        goal_distance_km,
        fractions,
        speed_kmps,
        max_speed_kmps,
        optimal_offset_rad,
    )
    parts = raw.weighted(weights, sparse)
    total = 0.0
    for k in REWARD_TERMS:
        total = total + parts[k]
    return Reward(raw, parts, total)


def target_position(config: Config) -> np.ndarray:
    """``(2,)`` centre of the target zone, km."""
    return np.array([config.target.x_km, config.target.y_km])


def goal_position(uav: str, positions_km: Mapping[str, np.ndarray], target_km: np.ndarray):
    """A UAV's goal: the attacker's is the target, the defender's the attacker's position."""
    if uav == "attacker":
        return target_km
    return positions_km["attacker"]


class Observed(NamedTuple):
    """What one UAV's readings give after :func:`observe`; arrays of the batch shape."""

    state: np.ndarray  # (..., 4 + n_rays) paper eq. 4, the optimal ray's entry marked 2
    optimal_offset: np.ndarray  # (...) the optimal ray's angle relative to the heading, rad
    goal_distance: np.ndarray  # (...) distance to the goal, km


def observe(
    positions_km: Mapping[str, np.ndarray],
    headings_rad: Mapping[str, np.ndarray],
    speeds_kmps: Mapping[str, np.ndarray],
    fractions: Mapping[str, np.ndarray],
    offsets_rad: np.ndarray,
    config: Config,
) -> dict[str, Observed]:
    """The state refresh of every flying UAV (the keys of ``positions_km``).

    Readings per UAV: position ``(..., 2)``, heading ``(...)`` in [0, 2 pi) (see
    :func:`wrap_heading`), speed ``(...)``, free fractions ``(..., n_rays)``; ``offsets_rad``
    ``(n_rays,)`` the ray angles relative to the heading.
    """
    arena = config.arena
    target = target_position(config)
    out = {}
    for uav, pos in positions_km.items():
        goal = goal_position(uav, positions_km, target)
        frac = fractions[uav]
        opt = optimal_ray(frac, headings_rad[uav], pos, goal, offsets_rad)
        state = uav_state(
            pos,
            headings_rad[uav],
            speeds_kmps[uav],
            frac,
            opt,
            arena.x_max_km,
            arena.y_max_km,
            config.uav(uav).max_speed_kmps,
        )
        out[uav] = Observed(state, offsets_rad[opt], distance(pos, goal))
    return out


def event_code(
    positions_km: Mapping[str, np.ndarray],
    obstacles_km: np.ndarray,
    config: Config,
    early_end: bool,
    steps: np.ndarray | int,
    maybe_hit: Mapping[str, np.ndarray] | None = None,
) -> np.ndarray:
    """Outcome code per world after a step: the first event in OUTCOMES order, else timeout.

    Args:
      positions_km: ``{uav: (..., 2)}`` the flying UAVs (absent UAVs fire no event).
      obstacles_km: ``(..., n, 3)`` obstacle rows (x, y, r).
      config: arena, target and ``sim.max_steps``.
      early_end: the stage ends when the attacker is closer to the target than the defender.
      steps: ``(...)`` control steps taken so far; at ``sim.max_steps`` a running world times
        out.
      maybe_hit: optional ``{uav: (B,) bool}`` broadphase: the rows where an obstacle hit is
        possible at all (a superset of the hits; see :func:`hit_obstacle`).

    Returns:
      ``(...)`` int codes of :data:`uavmj.sim.outcomes.OUTCOMES`, RUNNING (-1) where none.
    """
    a = positions_km.get("attacker")
    d = positions_km.get("defender")
    shape = np.shape(next(iter(positions_km.values())))[:-1]
    false = np.zeros(shape, dtype=bool)
    maybe = maybe_hit or {}
    target = target_position(config)
    tc = config.target

    def crashed(uav: str, p: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if p is None:
            return false, false
        return out_of_bounds(p, config.arena), hit_obstacle(p, obstacles_km, maybe.get(uav))

    a_out, a_hit = crashed("attacker", a)
    d_out, d_hit = crashed("defender", d)
    intercepted = reached = passed = false
    if a is not None:
        a_target = distance(a, target)
        reached = a_target <= tc.radius_km
    if a is not None and d is not None:
        intercepted = distance(a, d) <= tc.kill_radius_km
        if early_end:
            passed = a_target < distance(d, target)
    code = classify(a_out, a_hit, d_out, d_hit, intercepted, reached, passed)
    timeout = (code == RUNNING) & (np.asarray(steps) >= config.sim.max_steps)
    return np.where(timeout, CODE["timeout"], code)


def terminal_discount(code: np.ndarray | int) -> np.ndarray:
    """Discount of a finished episode: 1 for a timeout (truncation), 0 for an event."""
    return np.where(np.asarray(code) == CODE["timeout"], 1.0, 0.0)
