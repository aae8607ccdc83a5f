"""The rules of the game as array functions: observation, reward terms, sparse rewards, events.

Shared by the single-environment dm_control tasks and the batched worlds, so that there is one
implementation of each rule. Every function accepts leading batch dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavmj.sim.config import Config, RewardConfig
from uavmj.sim.lidar import TWO_PI, mark_optimal
from uavmj.sim.outcomes import CODE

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
    """The 11-number state of paper eq. 4 (DESIGN.md 3.1-3.2).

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
    """Guided reward terms after a step (DESIGN.md 3.3).

    ``optimal_offset_rad`` is the optimal ray's angle relative to the heading, so
    ``wrap(psi_opt - psi)`` equals it.
    """
    return RewardParts(
        distance=np.asarray(prev_goal_distance_km, dtype=float) - goal_distance_km,
        lidar=np.sum(np.asarray(fractions, dtype=float) - 1.0, axis=-1),
        speed=np.asarray(speed_kmps, dtype=float) / max_speed_kmps,
        heading=-np.abs((np.asarray(optimal_offset_rad) + np.pi) % TWO_PI - np.pi) / np.pi,
    )


def sparse_rewards(outcome_code: np.ndarray, w: RewardConfig) -> tuple[np.ndarray, np.ndarray]:
    """Sparse rewards (attacker, defender) for outcome codes (DESIGN.md 3.4).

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


def out_of_bounds(position_km: np.ndarray, config: Config) -> np.ndarray:
    """Paper eq. 9 R_1: on or beyond the boundary. ``(..., 2)`` -> ``(...)``."""
    a = config.arena
    x, y = position_km[..., 0], position_km[..., 1]
    return (x <= a.x_min_km) | (x >= a.x_max_km) | (y <= a.y_min_km) | (y >= a.y_max_km)


def hit_obstacle(position_km: np.ndarray, obstacles_km: np.ndarray) -> np.ndarray:
    """Paper eq. 9 R_2: distance to some centre <= its radius.

    ``position_km`` ``(..., 2)``, ``obstacles_km`` ``(..., n, 3)`` -> ``(...)``.
    """
    rel = obstacles_km[..., :2] - np.asarray(position_km)[..., None, :]
    return np.any(np.hypot(rel[..., 0], rel[..., 1]) <= obstacles_km[..., 2], axis=-1)


def distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Euclidean distance between ``(..., 2)`` points."""
    d = np.asarray(p, dtype=float) - np.asarray(q, dtype=float)
    return np.hypot(d[..., 0], d[..., 1])
