"""The curriculum stages and the duel as one dm_control ``Task`` class with per-stage settings.

* ``stage1``: the attacker alone must reach the target among obstacles.
* ``stage2``: the defender learns; a frozen attacker policy flies the attacker; the attacker's
  lidar does not see the defender (docs/design.md §3.7).
* ``stage3``: the attacker learns against a frozen defender and its lidar sees the defender.
* ``duel``: both act (dict actions), rewards per side, for MADDPG and cross-play.

A frozen opponent is any callable from its 11-number observation to an action in [-1, 1]^2;
the task only calls it (no noise, no training).
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from uavmj.sim import names
from uavmj.sim.config import Config
from uavmj.sim.outcomes import OUTCOMES, RUNNING
from uavmj.sim.physics import UavPhysics
from uavmj.sim.scenarios import Scenario, sample_scenario, scenario_list
from uavmj.tasks import rules
from uavmj.tasks.stages import StageSpec

Policy = Callable[[np.ndarray], np.ndarray]
ScenarioLike = Scenario | Mapping | str | Path | Sequence[Scenario] | None
STATE_SIZE = 11


class ScenarioSource:
    """Where each episode's layout comes from: sampled, fixed, or a file's lines in turn.

    ``scenario`` takes every form of :func:`uavmj.sim.scenarios.scenario_list`; with ``config``
    each fixed layout is validated against it.
    """

    def __init__(self, scenario: ScenarioLike, config: Config | None = None) -> None:
        self._fixed: list[Scenario] | None = scenario_list(scenario, config=config)
        self.index = 0

    def radii_km(self, config: Config) -> tuple[float, ...]:
        if self._fixed:
            return self._fixed[0].radii_km
        return tuple(sorted(config.obstacles.radii_km))

    def next(self, config: Config, random: np.random.RandomState) -> Scenario:
        """The next episode's scenario (file lines cycle)."""
        if self._fixed is None:
            return sample_scenario(config, random)
        sc = self._fixed[self.index % len(self._fixed)]
        self.index += 1
        return sc


class UavTask(base.Task):
    """One uavmj task: a row of the stage table (:mod:`uavmj.tasks.stages`) played in one world.

    Args:
      config: world and reward settings.
      stage: the stage's row: who learns, who is frozen, who sees whom, the early end.
      opponents: frozen policies of the stage's opponent, keyed by UAV name.
      scenarios: where layouts come from.
      random: seed or ``RandomState`` (dm_control convention).
    """

    def __init__(
        self,
        *,
        config: Config,
        stage: StageSpec,
        opponents: Mapping[str, Policy] | None = None,
        scenarios: ScenarioSource | None = None,
        random=None,
    ) -> None:
        super().__init__(random=random)
        self.config = config
        self.stage = stage
        self.learners = stage.learners
        self.opponents = dict(opponents or {})
        self.active_uavs = stage.flying
        self.attacker_sees_defender = stage.sees_defender(config.lidar.defender_visible_in_duel)
        self.early_end = stage.early_end
        self.scenarios = scenarios or ScenarioSource(None)
        self.scenario: Scenario | None = None
        self.steps = 0
        self.outcome: str | None = None
        self.reward_terms: dict[str, dict[str, float]] = {}
        self.raw_terms: dict[str, dict[str, float]] = {}
        self.rewards: dict[str, float] = {}
        self._states: dict[str, np.ndarray] = {}
        self._goal_distance: dict[str, float] = {}
        self._noise_episode = 0
        self._fresh = False

    # ------------------------------------------------------------------ specs
    @property
    def learner(self) -> str | None:
        """The single learning UAV, or None in the duel."""
        return self.learners[0] if len(self.learners) == 1 else None

    def _one_action_spec(self, uav: str) -> specs.BoundedArray:
        return specs.BoundedArray((2,), np.float64, -1.0, 1.0, name=f"{uav}_action")

    def action_spec(self, physics: UavPhysics):
        if self.learner:
            return self._one_action_spec(self.learner)
        return {u: self._one_action_spec(u) for u in self.learners}

    def reward_spec(self):
        if self.learner:
            return specs.Array((), np.float64, name="reward")
        return {u: specs.Array((), np.float64, name=f"{u}_reward") for u in self.learners}

    def observation_spec(self, physics: UavPhysics):
        shape = (4 + self.config.lidar.n_rays,)
        keys = (["state"] if self.learner else []) + [f"{u}_state" for u in self.active_uavs]
        return collections.OrderedDict((k, specs.Array(shape, np.float64, name=k)) for k in keys)

    # -------------------------------------------------------------- episodes
    def _positions(self, physics: UavPhysics) -> dict[str, np.ndarray]:
        return {u: physics.position(u) for u in self.active_uavs}

    def initialize_episode(self, physics: UavPhysics) -> None:
        sc = self.scenarios.next(self.config, self.random)
        self.scenario = sc
        physics.set_obstacles(sc.sorted_obstacles())
        physics.set_active(self.active_uavs)
        for uav in self.active_uavs:
            s = sc.start(uav, self.config)
            physics.set_pose(uav, s.x, s.y, s.heading, s.speed)
        physics.set_lidar_visible("attacker", False)
        physics.set_lidar_visible(
            "defender", self.attacker_sees_defender and "defender" in self.active_uavs
        )
        self.steps = 0
        self.outcome = None
        self.reward_terms, self.raw_terms, self.rewards = {}, {}, {}
        # the episode's lidar noise stream (docs/design.md §3.9): drawn only when the lidar is
        # noisy, so that a noise-free run's layouts use the random state exactly as before
        self._noise_episode = (
            int(self.random.randint(0, 2**62, dtype=np.int64)) if self.config.lidar.noisy else 0
        )
        pos = self._positions(physics)
        target = rules.target_position(self.config)
        self._goal_distance = {
            u: float(rules.distance(pos[u], rules.goal_position(u, pos, target)))
            for u in self.active_uavs
        }
        self._fresh = False  # sensors are computed by after_reset, after this method

    def _refresh(self, physics: UavPhysics) -> tuple[dict[str, Any], dict[str, rules.Observed]]:
        """Read every active UAV and compute its state: ``(readings, rules.observe(...))``."""
        au = self.active_uavs
        lidar = self.config.lidar
        key = rules.stream_key(self._noise_episode, self.steps) if lidar.noisy else None
        readings = {
            "pos": self._positions(physics),
            "heading": {u: physics.heading(u) for u in au},
            "speed": {u: physics.speed(u) for u in au},
            "frac": {
                u: rules.measured_fractions(
                    physics.ray_distances(u),
                    self.config.uav(u).lidar_range_km,
                    lidar,
                    key,
                    names.uav_index(u),
                )
                for u in au
            },
        }
        observed = rules.observe(
            readings["pos"],
            readings["heading"],
            readings["speed"],
            readings["frac"],
            physics.ray_offsets(),
            self.config,
        )
        self._states = {u: o.state for u, o in observed.items()}
        self._fresh = True
        return readings, observed

    def _command(self, physics: UavPhysics, uav: str, action) -> None:
        cfg = self.config.uav(uav)
        u = np.asarray(action, dtype=float).reshape(2)
        accel, turn = rules.scale_action(u, cfg.max_accel_kmps2, cfg.max_turn_rate_radps)
        physics.set_command(uav, accel, turn)

    def before_step(self, action, physics: UavPhysics) -> None:
        if not self._fresh:
            self._refresh(physics)
        if self.learner:
            self._command(physics, self.learner, action)
        else:
            for uav in self.learners:
                self._command(physics, uav, action[uav])
        for uav, policy in self.opponents.items():
            self._command(physics, uav, policy(self._states[uav].copy()))

    def after_step(self, physics: UavPhysics) -> None:
        self.steps += 1
        readings, observed = self._refresh(physics)
        code = int(
            rules.event_code(
                readings["pos"], physics.obstacles(), self.config, self.early_end, self.steps
            )
        )
        self.outcome = OUTCOMES[code] if code != RUNNING else None
        w = self.config.reward
        sparse = dict(zip(names.UAVS, rules.sparse_rewards(np.array(code), w), strict=True))
        for uav in self.active_uavs:
            o = observed[uav]
            r = rules.reward(
                self._goal_distance[uav],
                o.goal_distance,
                readings["frac"][uav],
                readings["speed"][uav],
                self.config.uav(uav).max_speed_kmps,
                o.optimal_offset,
                sparse[uav],
                w,
            )
            self._goal_distance[uav] = float(o.goal_distance)
            self.reward_terms[uav] = {k: float(v) for k, v in r.parts.items()}
            self.raw_terms[uav] = {
                k: float(getattr(r.raw, k)) for k in ("distance", "lidar", "speed", "heading")
            }
            self.rewards[uav] = float(r.total)

    def get_observation(self, physics: UavPhysics) -> collections.OrderedDict:
        if not self._fresh:
            self._refresh(physics)
        obs = collections.OrderedDict()
        if self.learner:
            obs["state"] = self._states[self.learner].copy()
        for uav in self.active_uavs:
            obs[f"{uav}_state"] = self._states[uav].copy()
        return obs

    def get_reward(self, physics: UavPhysics):
        if self.learner:
            return self.rewards.get(self.learner, 0.0)
        return {u: self.rewards.get(u, 0.0) for u in self.learners}

    def get_termination(self, physics: UavPhysics) -> float | None:
        if self.outcome is None:
            return None
        return float(rules.terminal_discount(OUTCOMES.index(self.outcome)))

    def success(self, outcome: str | None = None) -> bool:
        """Whether ``outcome`` (default: this episode's) is a win for the stage's judged side."""
        return self.stage.is_win(self.outcome if outcome is None else outcome)


class UavEnvironment(control.Environment):
    """A dm_control Environment whose reward spec is the task's (a dict in the duel)."""

    def reward_spec(self):
        return self.task.reward_spec()


def make_environment(task: UavTask, physics: UavPhysics) -> control.Environment:
    """Wrap a task in a dm_control Environment with ``ctrl_dt_s`` control steps.

    The 500-step limit is the task's own truncation (discount 1) so that an event on the last
    step still ends the episode with discount 0.
    """
    cfg = task.config.sim
    return UavEnvironment(physics, task, time_limit=float("inf"), control_timestep=cfg.ctrl_dt_s)
