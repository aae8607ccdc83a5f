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
* :func:`events` (and its code, :func:`event_code`): the outcome code per world in the fixed
  order of :data:`uavmj.sim.outcomes.OUTCOMES` (crashes, interception, target, early end), then
  the timeout; with several defenders also which defender intercepted and which crashed and
  leave the episode (docs/design.md §12); :func:`terminal_discount` for a finished episode;
* :func:`reward`: the guided terms (paper eq. 7-8), the sparse reward (eq. 9,
  :func:`sparse_rewards`, per defender :func:`team_sparse_rewards`) and their weighted sum in
  :data:`REWARD_TERMS` order;
* :func:`observations`: each UAV's observation, its own state, its radar numbers when
  :func:`has_radar` (:func:`radar_rows`, §3.10), its action history (:func:`history_size`,
  §3.12), then a defender's team-mates' part (:func:`team_part`, §12);
  :func:`observation_size`; :func:`policy_input` (what a frozen policy reads of it).

The plane geometry (distances, boundary, obstacle circles, heading wrap), the lidar
measurement and the action scaling live in :mod:`uavmj.sim` (``geometry``, ``lidar`` and
``models``), which the physics reads out too; they are re-exported here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from uavmj.sim import names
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
from uavmj.sim.radar import RADAR_FIELDS
from uavmj.tasks.memory import history_size, own_part, push_action, push_rows
from uavmj.tasks.radar_view import has_radar, policy_input, radar_part, radar_rows
from uavmj.tasks.stages import StageSpec

__all__ = [
    "RADAR_FIELDS",
    "REWARD_TERMS",
    "TEAM_FIELDS",
    "Events",
    "Observed",
    "Reward",
    "RewardParts",
    "defender_observations",
    "distance",
    "event_code",
    "events",
    "goal_position",
    "guided_terms",
    "has_radar",
    "history_size",
    "hit_obstacle",
    "measured_fractions",
    "observation_size",
    "observations",
    "observe",
    "observe_uavs",
    "out_of_bounds",
    "own_part",
    "policy_input",
    "push_action",
    "push_rows",
    "radar_part",
    "radar_rows",
    "reward",
    "scale_action",
    "sparse_rewards",
    "stream_key",
    "target_position",
    "team_fields",
    "team_part",
    "team_sparse_rewards",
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
    max_speed_kmps: float | np.ndarray,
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
    """A UAV's goal: the attacker's is the target, every defender's the attacker's position."""
    if uav == "attacker":
        return target_km
    return positions_km["attacker"]


class Observed(NamedTuple):
    """What one UAV's readings give after :func:`observe`; arrays of the batch shape."""

    state: np.ndarray  # (..., 4 + n_rays) paper eq. 4, the optimal ray's entry marked 2
    optimal_offset: np.ndarray  # (...) the optimal ray's angle relative to the heading, rad
    goal_distance: np.ndarray  # (...) distance to the goal, km


def observe_uavs(
    position_km: np.ndarray,
    heading_rad: np.ndarray,
    speed_kmps: np.ndarray,
    fractions: np.ndarray,
    goal_km: np.ndarray,
    max_speed_kmps: float | np.ndarray,
    offsets_rad: np.ndarray,
    config: Config,
) -> Observed:
    """The state refresh of UAVs from their readings and goals: the optimal ray (§3.2), the
    11-number state (§3.1) and the goal distance, on arrays of any leading shape.

    Position and goal ``(..., 2)``, heading ``(...)`` in [0, 2 pi), speed ``(...)``, free
    fractions ``(..., n_rays)``; ``max_speed_kmps`` broadcasts against ``(...)`` (the batch
    stacks its UAVs on the last leading axis with a ``(U,)`` array of their v_max).
    """
    opt = optimal_ray(fractions, heading_rad, position_km, goal_km, offsets_rad)
    a = config.arena
    state = uav_state(
        position_km, heading_rad, speed_kmps, fractions, opt, a.x_max_km, a.y_max_km, max_speed_kmps
    )
    return Observed(state, offsets_rad[opt], distance(position_km, goal_km))


def observe(
    positions_km: Mapping[str, np.ndarray],
    headings_rad: Mapping[str, np.ndarray],
    speeds_kmps: Mapping[str, np.ndarray],
    fractions: Mapping[str, np.ndarray],
    offsets_rad: np.ndarray,
    config: Config,
) -> dict[str, Observed]:
    """The state refresh of every flying UAV (the keys of ``positions_km``): its goal
    (:func:`goal_position`), then :func:`observe_uavs`.

    Readings per UAV: position ``(..., 2)``, heading ``(...)`` in [0, 2 pi) (see
    :func:`wrap_heading`), speed ``(...)``, free fractions ``(..., n_rays)``; ``offsets_rad``
    ``(n_rays,)`` the ray angles relative to the heading.
    """
    target = target_position(config)
    out = {}
    for uav, pos in positions_km.items():
        goal = goal_position(uav, positions_km, target)
        out[uav] = observe_uavs(
            pos,
            headings_rad[uav],
            speeds_kmps[uav],
            fractions[uav],
            goal,
            config.uav(uav).max_speed_kmps,
            offsets_rad,
            config,
        )
    return out


class Events(NamedTuple):
    """What :func:`events` finds after a step; arrays of the batch shape ``(...)``."""

    code: np.ndarray  # int: outcome code of OUTCOMES, RUNNING (-1) while the episode goes on
    interceptor: np.ndarray  # int: index of the defender that intercepted, -1 otherwise
    crashed: dict[str, np.ndarray]  # defender -> bool: crashed on this step, leaves the episode


def events(
    positions_km: Mapping[str, np.ndarray],
    obstacles_km: np.ndarray,
    config: Config,
    early_end: bool,
    steps: np.ndarray | int,
    maybe_hit: Mapping[str, np.ndarray] | None = None,
    alive: Mapping[str, np.ndarray] | None = None,
) -> Events:
    """The events of a step: the first in OUTCOMES order, else the timeout (docs/design.md §4,
    §12).

    Args:
      positions_km: ``{uav: (..., 2)}`` the UAVs of the stage (absent UAVs fire no event);
        defenders in their world order (``defender_0`` first).
      obstacles_km: ``(..., n, 3)`` obstacle rows (x, y, r).
      config: arena, target and ``sim.max_steps``.
      early_end: the stage ends when the attacker is closer to the target than every flying
        defender.
      steps: ``(...)`` control steps taken so far; at ``sim.max_steps`` a running world times
        out.
      maybe_hit: optional ``{uav: (B,) bool}`` broadphase: the rows where an obstacle hit is
        possible at all (a superset of the hits; see :func:`hit_obstacle`).
      alive: optional ``{defender: (...) bool}``: the defenders still flying before the step
        (default all); a crashed one fires nothing and counts for nothing.

    The order, with several defenders: the attacker's crash ends the episode first (a
    defender's crash on that step does not count). Each other flying defender that leaves the
    arena or touches an obstacle crashes and leaves the episode; when that was the last one,
    the episode ends ``defender_out_of_bounds`` (if any of them left the arena) or
    ``defender_hit_obstacle``. Then the interception by any defender still flying (the
    interceptor is the closest, ties to the lowest index), the target, and the early end
    (closer to the target than every flying defender). One defender gives exactly the rules of
    §4.
    """
    a = positions_km.get("attacker")
    defenders = [u for u in positions_km if names.side(u) == "defender"]
    shape = np.shape(next(iter(positions_km.values())))[:-1]
    false = np.zeros(shape, dtype=bool)
    maybe = maybe_hit or {}
    alive = alive or {}
    target = target_position(config)
    tc = config.target

    def crashed(uav: str, p: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if p is None:
            return false, false
        return out_of_bounds(p, config.arena), hit_obstacle(p, obstacles_km, maybe.get(uav))

    a_out, a_hit = crashed("attacker", a)
    a_crash = a_out | a_hit
    crash, flying = {}, {}
    any_live = any_flying = d_out = d_hit = false
    for u in defenders:
        live = np.asarray(alive.get(u, True), dtype=bool)
        out, hit = crashed(u, positions_km[u])
        out, hit = out & live & ~a_crash, hit & live & ~a_crash
        crash[u] = out | hit
        flying[u] = live & ~crash[u]
        any_live, any_flying = any_live | live, any_flying | flying[u]
        d_out, d_hit = d_out | out, d_hit | hit
    none_left = any_live & ~any_flying
    d_out, d_hit = d_out & none_left, d_hit & none_left
    intercepted = reached = passed = false
    interceptor = np.full(shape, -1, dtype=np.int64)
    if a is not None:
        a_target = distance(a, target)
        reached = a_target <= tc.radius_km
    if a is not None and defenders:
        nearest = np.full(shape, np.inf)
        nearest_target = np.full(shape, np.inf)
        for i, u in enumerate(defenders):
            d = positions_km[u]
            gap = np.where(flying[u], distance(a, d), np.inf)
            closer = gap < nearest
            interceptor = np.where(closer, i, interceptor)
            nearest = np.where(closer, gap, nearest)
            if early_end:
                nearest_target = np.minimum(
                    nearest_target, np.where(flying[u], distance(d, target), np.inf)
                )
        intercepted = nearest <= tc.kill_radius_km
        if early_end:
            passed = any_flying & (a_target < nearest_target)
    code = classify(a_out, a_hit, d_out, d_hit, intercepted, reached, passed)
    timeout = (code == RUNNING) & (np.asarray(steps) >= config.sim.max_steps)
    code = np.where(timeout, CODE["timeout"], code)
    interceptor = np.where(code == CODE["intercepted"], interceptor, -1)
    return Events(code, interceptor, crash)


def event_code(
    positions_km: Mapping[str, np.ndarray],
    obstacles_km: np.ndarray,
    config: Config,
    early_end: bool,
    steps: np.ndarray | int,
    maybe_hit: Mapping[str, np.ndarray] | None = None,
    alive: Mapping[str, np.ndarray] | None = None,
) -> np.ndarray:
    """Outcome code per world after a step: the first event in OUTCOMES order, else timeout.

    The code of :func:`events` (same arguments).

    Returns:
      ``(...)`` int codes of :data:`uavmj.sim.outcomes.OUTCOMES`, RUNNING (-1) where none.
    """
    return events(positions_km, obstacles_km, config, early_end, steps, maybe_hit, alive).code


def team_sparse_rewards(
    ev: Events, alive: Mapping[str, np.ndarray], w: RewardConfig
) -> dict[str, np.ndarray]:
    """Sparse rewards of the attacker and of each defender after a step (docs/design.md §12).

    The attacker's are those of :func:`sparse_rewards`. A defender that crashed on this step
    gets ``collision_reward``; each defender still flying gets the team's: the defender share of
    :func:`sparse_rewards` (+10 for an interception by any of them, -10 when the attacker
    succeeds, 0 for the attacker's crash or a timeout); a defender that left earlier gets 0.
    ``alive``: ``{defender: (...) bool}`` flying before the step. One defender gives exactly
    :func:`sparse_rewards`.
    """
    att, dfd = sparse_rewards(ev.code, w)
    out = {"attacker": att}
    for u, c in ev.crashed.items():
        live = np.asarray(alive.get(u, True), dtype=bool)
        out[u] = np.where(c, w.collision_reward, np.where(live, dfd, 0.0))
    return out


#: Numbers per team-mate in a defender's observation: its position relative to the defender
#: over the arena size (x / x_max, y / y_max) and a flag, 1 while it flies (all 0 once it left).
TEAM_FIELDS = 3


def team_part(
    positions_km: Mapping[str, np.ndarray], flying: Mapping[str, np.ndarray], config: Config
) -> dict[str, np.ndarray]:
    """Each defender's view of its team-mates (docs/design.md §12): ``{defender: (..., 3 (N -
    1))}``, the other defenders in world order, each ``[dx / x_max, dy / y_max, 1]`` while it
    flies and zeros once it left. ``flying``: ``{defender: (...) bool}``. The dict form of
    :func:`team_fields`."""
    defenders = [u for u in positions_km if names.side(u) == "defender"]
    p = np.stack([np.asarray(positions_km[u], dtype=float) for u in defenders], axis=-2)
    live = np.stack([np.asarray(flying.get(u, True), dtype=bool) for u in defenders], axis=-1)
    team = team_fields(p, np.broadcast_to(live, p.shape[:-1]), config)
    return {u: team[..., i, :] for i, u in enumerate(defenders)}


def team_fields(positions_km: np.ndarray, flying: np.ndarray, config: Config) -> np.ndarray:
    """:func:`team_part` of N defenders stacked on an axis: positions ``(..., N, 2)``, flying
    ``(..., N)`` bool -> ``(..., N, 3 (N - 1))``, row i defender i's team-mates in order."""
    n = positions_km.shape[-2]
    a = config.arena
    rows, cols = _others(n)
    rel = (positions_km[..., cols, :] - positions_km[..., rows, :]) / np.array(
        [a.x_max_km, a.y_max_km]
    )
    live = flying[..., cols, None]
    fields = np.concatenate([np.where(live, rel, 0.0), live.astype(float)], axis=-1)
    return fields.reshape(positions_km.shape[:-2] + (n, TEAM_FIELDS * (n - 1)))


def _others(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), j != i, row-major: defender i's team-mates in world order."""
    rows = np.repeat(np.arange(n), n - 1)
    cols = np.array([j for i in range(n) for j in range(n) if j != i], dtype=int)
    return rows, cols


def observation_size(uav: str, config: Config, stage: StageSpec | str | None = None) -> int:
    """Length of a UAV's observation: the 11-number state (``4 + lidar.n_rays``), then
    :data:`RADAR_FIELDS` when :func:`has_radar`, :func:`history_size` (§3.12), a defender's
    then :data:`TEAM_FIELDS` per team-mate when ``defender.team_obs`` and there are several
    defenders (docs/design.md §12)."""
    n = 4 + config.lidar.n_rays + RADAR_FIELDS * has_radar(uav, config, stage)
    n += history_size(config)
    if names.side(uav) == "defender" and config.defender.team_obs:
        n += TEAM_FIELDS * (config.defender.count - 1)
    return n


def observations(
    states: Mapping[str, np.ndarray],
    positions_km: Mapping[str, np.ndarray],
    flying: Mapping[str, np.ndarray],
    config: Config,
    radar: Mapping[str, np.ndarray] | None = None,
    history: Mapping[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Each UAV's observation: its state (paper eq. 4, from :func:`observe`), its entry of
    ``radar`` (the UAVs that :func:`has_radar`, §3.10), its entry of ``history`` (its last
    actions, §3.12; :func:`own_part`), a defender's then :func:`team_part` when
    :func:`observation_size` says so; the first ``4 + n_rays`` numbers are always the state,
    so a one-defender policy flies on them."""
    radar, history = radar or {}, history or {}
    out = {u: own_part(s, radar.get(u), history.get(u)) for u, s in states.items()}
    defenders = [u for u in states if names.side(u) == "defender"]
    if not (config.defender.team_obs and config.defender.count > 1 and defenders):
        return out
    team = team_part(positions_km, flying, config)
    return {u: np.concatenate([s, team[u]], axis=-1) if u in team else s for u, s in out.items()}


def defender_observations(
    states: np.ndarray, positions_km: np.ndarray, flying: np.ndarray, config: Config
) -> np.ndarray:
    """:func:`observations` of N defenders stacked on an axis: states ``(..., N, k)`` (with
    their radar numbers and histories where they have them), positions ``(..., N, 2)``,
    flying ``(..., N)`` -> ``(..., N, k + 3 (N - 1))`` (the states alone without a team
    part)."""
    if not (config.defender.team_obs and states.shape[-2] > 1):
        return states
    return np.concatenate([states, team_fields(positions_km, flying, config)], axis=-1)


def terminal_discount(code: np.ndarray | int) -> np.ndarray:
    """Discount of a finished episode: 1 for a timeout (truncation), 0 for an event."""
    return np.where(np.asarray(code) == CODE["timeout"], 1.0, 0.0)
