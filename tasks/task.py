"""The curriculum stages and the duel as one dm_control ``Task`` class with per-stage settings.

* ``stage1``: the attacker alone must reach the target among obstacles.
* ``stage2``: the defender learns; a frozen attacker policy flies the attacker; the attacker's
  lidar does not see the defender (docs/design.md §3.7).
* ``stage3``: the attacker learns against a frozen defender and its lidar sees the defender.
* ``duel``: both act (dict actions), rewards per side, for MADDPG and cross-play.

A frozen opponent is any callable from its 11-number observation to an action in [-1, 1]^2
(one with an ``obs_dim`` attribute gets that many numbers of its observation, a radar pilot its
state and radar numbers, :func:`frozen_action`); the task only calls it (no noise, no
training). With several
defenders (``defender.count``, docs/design.md §12) every defender of the frozen or learning side
flies, each on its own observation. With ``observation.previous_actions`` every flying UAV's
observation also carries its own last actions (docs/design.md §3.12), pushed as it is
commanded (:meth:`UavTask._command`).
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
from uavmj.tasks import memory, rules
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


def frozen_action(
    policy: Policy, observation: np.ndarray, state_size: int, radar=None
) -> np.ndarray:
    """A frozen policy's action on a UAV's observation ``(..., n)`` (docs/design.md §12).

    A policy that says how long its input is (an ``obs_dim`` attribute, as trained policies and
    the scripted pilots have) gets the first ``obs_dim`` numbers; any other callable gets the
    UAV's own ``state_size``-number state. The own state comes first in every observation, so a
    one-defender policy flies each defender of a team on its own state. A radar pilot gets its
    state and ``radar``, the UAV's radar numbers (or a callable giving them; §3.10,
    :func:`uavmj.tasks.rules.policy_input`).
    """
    return policy(rules.policy_input(policy, observation, state_size, radar))


def learner_actions(task: UavTask, observation: Mapping, policies: Mapping[str, Any]) -> Any:
    """The learners' actions of one dm_control step from frozen policies (docs/design.md §12).

    Each learning UAV flies the policy given for it by name, else its side's; a side's policy
    that is a mapping by UAV name (a MADDPG team) flies each defender its own member; each on
    its own observation (:func:`frozen_action`). One learner: ``(2,)``; the N learning
    defenders of stage 2: ``(N, 2)`` (a crashed one's row is ignored); the duel:
    ``{uav: (2,)}`` for the UAVs still flying.
    """
    size = 4 + task.config.lidar.n_rays
    fly = {}
    for u in task.learners:
        p = policies[u] if u in policies else policies[names.side(u)]
        fly[u] = p[u] if isinstance(p, Mapping) else p
    radar = task.radar_view  # computed only for a radar pilot (§3.10)
    if task.learner is not None:
        state = observation["state"]
        if len(task.learners) == 1:
            u = task.learners[0]
            return frozen_action(fly[u], state, size, lambda: radar()[u])
        return np.stack(
            [
                frozen_action(fly[u], state[i], size, lambda u=u: radar()[u])
                for i, u in enumerate(fly)
            ]
        )
    return {
        u: frozen_action(p, observation[f"{u}_state"], size, lambda u=u: radar()[u])
        for u, p in fly.items()
        if task.alive.get(u, True)
    }


class UavTask(base.Task):
    """One uavmj task: a row of the stage table (:mod:`uavmj.tasks.stages`) played in one world.

    The world holds ``config.defender.count`` defenders (docs/design.md §12). Attributes:
    ``learner`` is the learning side (None in the duel), ``learners`` the UAVs it flies (one,
    or every defender of stage 2), ``opponents`` the frozen policy of each opponent UAV,
    ``active_uavs`` every UAV that flies, ``alive`` which defenders still fly,
    ``interceptor`` the index of the defender that intercepted (None otherwise) and
    ``crash_steps`` the step at which each crashed defender left.

    Args:
      config: world and reward settings.
      stage: the stage's row: who learns, who is frozen, who sees whom, the early end.
      opponents: frozen policies of the stage's opponent, keyed by side (every UAV of that side
        flies it, each on its own observation) or by UAV name.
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
        n_def = config.defender.count
        self.learner: str | None = stage.learner
        self.learners = stage.learner_uavs(n_def)
        given = dict(opponents or {})
        self.opponents = {
            u: given[u] if u in given else given[names.side(u)]
            for u in stage.opponent_uavs(n_def)
            if u in given or names.side(u) in given
        }
        self.active_uavs = stage.flying_uavs(n_def)
        self.defenders = tuple(u for u in self.active_uavs if names.side(u) == "defender")
        self.attacker_sees_defender = stage.sees_defender(config.lidar.defender_visible_in_duel)
        self.early_end = stage.early_end
        #: the UAVs whose observations carry the radar numbers (docs/design.md §3.10)
        self.radar_uavs = tuple(
            u
            for u in self.active_uavs
            if len(self.active_uavs) > 1 and rules.has_radar(u, config, stage)
        )
        self.scenarios = scenarios or ScenarioSource(None)
        self.scenario: Scenario | None = None
        self.steps = 0
        self.outcome: str | None = None
        self.interceptor: int | None = None
        self.alive: dict[str, bool] = dict.fromkeys(self.defenders, True)
        self.crash_steps: dict[str, int] = {}
        self.reward_terms: dict[str, dict[str, float]] = {}
        self.raw_terms: dict[str, dict[str, float]] = {}
        self.rewards: dict[str, float] = {}
        self._states: dict[str, np.ndarray] = {}
        self._obs: dict[str, np.ndarray] = {}
        self._readings: dict[str, Any] = {}
        #: each flying UAV's last actions, the latest first (docs/design.md §3.12; none: empty)
        self._history: dict[str, np.ndarray] = {}
        self._goal_distance: dict[str, float] = {}
        self._noise_episode = 0
        self._to_park: list[str] = []
        self._fresh = False

    # ------------------------------------------------------------------ specs
    def _one_action_spec(self, uav: str) -> specs.BoundedArray:
        return specs.BoundedArray((2,), np.float64, -1.0, 1.0, name=f"{uav}_action")

    def action_spec(self, physics: UavPhysics):
        """One learner UAV: ``(2,)``; every defender of stage 2: ``(N, 2)``, a row per defender
        in world order; the duel: a dict per UAV."""
        if self.learner:
            if len(self.learners) == 1:
                return self._one_action_spec(self.learners[0])
            n = len(self.learners)
            return specs.BoundedArray((n, 2), np.float64, -1.0, 1.0, name=f"{self.learner}_action")
        return {u: self._one_action_spec(u) for u in self.learners}

    def reward_spec(self):
        if self.learner:
            shape = () if len(self.learners) == 1 else (len(self.learners),)
            return specs.Array(shape, np.float64, name="reward")
        return {u: specs.Array((), np.float64, name=f"{u}_reward") for u in self.learners}

    def observation_spec(self, physics: UavPhysics):
        """``state`` (the learner's: ``(n,)``, or ``(N, n)`` for N learning defenders) and
        ``<uav>_state`` for every flying UAV (:func:`uavmj.tasks.rules.observation_size`)."""
        out = collections.OrderedDict()
        if self.learner:
            n = rules.observation_size(self.learners[0], self.config, self.stage)
            shape = (n,) if len(self.learners) == 1 else (len(self.learners), n)
            out["state"] = specs.Array(shape, np.float64, name="state")
        for u in self.active_uavs:
            k = f"{u}_state"
            n = rules.observation_size(u, self.config, self.stage)
            out[k] = specs.Array((n,), np.float64, name=k)
        return out

    # -------------------------------------------------------------- episodes
    def _positions(self, physics: UavPhysics) -> dict[str, np.ndarray]:
        return {u: physics.position(u) for u in self.active_uavs}

    def _flying(self) -> tuple[str, ...]:
        return tuple(u for u in self.active_uavs if self.alive.get(u, True))

    def initialize_episode(self, physics: UavPhysics) -> None:
        sc = self.scenarios.next(self.config, self.random)
        self.scenario = sc
        physics.set_obstacles(sc.sorted_obstacles())
        physics.set_active(self.active_uavs)
        for uav in self.active_uavs:
            s = sc.start(uav, self.config)
            physics.set_pose(uav, s.x, s.y, s.heading, s.speed)
        physics.set_lidar_visible("attacker", False)
        for d in physics.defenders:
            physics.set_lidar_visible(d, self.attacker_sees_defender and d in self.active_uavs)
        self.steps = 0
        self.outcome = None
        self.interceptor = None
        self.alive = dict.fromkeys(self.defenders, True)
        self.crash_steps = {}
        self._to_park = []
        self.reward_terms, self.raw_terms, self.rewards = {}, {}, {}
        self._states, self._obs = {}, {}
        if memory.history_size(self.config):
            self._history = {u: memory.new_history(self.config) for u in self.active_uavs}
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

    def _read(self, physics: UavPhysics) -> tuple[dict[str, Any], dict[str, rules.Observed]]:
        """Read the flying UAVs and compute their states: ``(readings, rules.observe(...))``;
        ``readings["pos"]`` holds every active UAV (a crashed defender's is masked by
        :attr:`alive` wherever it is used)."""
        au = self._flying()
        lidar = self.config.lidar
        key = rules.stream_key(self._noise_episode, self.steps) if lidar.noisy else None
        pos = self._positions(physics)
        readings = {
            "pos": pos,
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
            {u: pos[u] for u in au},
            readings["heading"],
            readings["speed"],
            readings["frac"],
            physics.ray_offsets(),
            self.config,
        )
        self._states.update({u: o.state for u, o in observed.items()})
        self._readings = readings
        return readings, observed

    def radar_view(self) -> dict[str, np.ndarray]:
        """``{uav: (5,)}`` every flying UAV's radar numbers of the latest readings
        (:func:`uavmj.tasks.rules.radar_part`, docs/design.md §3.10), whatever
        ``observation.radar`` says: what a radar pilot flies on. Empty without two sides."""
        r = self._readings
        return rules.radar_part(r["pos"], r["heading"], r["speed"], self.alive, self.config)

    def _compose(self, readings: dict[str, Any], uavs: tuple[str, ...]) -> None:
        """The observations of ``uavs`` (their states, radar numbers, §3.10, last actions,
        §3.12, and a defender's team part, §12)."""
        flying = dict(self.alive)
        radar = {}
        if self.radar_uavs:
            view = self.radar_view()
            radar = {u: view[u] for u in self.radar_uavs if u in uavs}
        states = {u: self._states[u] for u in uavs}
        obs = rules.observations(states, readings["pos"], flying, self.config, radar, self._history)
        self._obs.update(obs)
        self._fresh = True

    def _refresh(self, physics: UavPhysics) -> None:
        readings, _ = self._read(physics)
        self._compose(readings, self._flying())

    def _command(self, physics: UavPhysics, uav: str, action) -> None:
        """Command ``uav`` with ``action`` (2,) in [-1, 1] (clipped) and remember it (§3.12)."""
        cfg = self.config.uav(uav)
        u = np.asarray(action, dtype=float).reshape(2)
        if self._history:
            self._history[uav] = memory.push_action(self._history[uav], u)
        accel, turn = rules.scale_action(u, cfg.max_accel_kmps2, cfg.max_turn_rate_radps)
        physics.set_command(uav, accel, turn)

    def before_step(self, action, physics: UavPhysics) -> None:
        if not self._fresh:
            self._refresh(physics)
        for uav in self._to_park:  # crashed on the last step: it leaves the episode now
            physics.park(uav)
        self._to_park = []
        flying = self._flying()
        if self.learner:
            rows = np.asarray(action, dtype=float).reshape(len(self.learners), 2)
            for uav, row in zip(self.learners, rows, strict=True):
                if uav in flying:
                    self._command(physics, uav, row)
        else:
            for uav in self.learners:
                if uav in flying:
                    if uav not in action:
                        raise ValueError(f"actions lack {uav!r}: need {list(flying)}")
                    self._command(physics, uav, action[uav])
        state_size = 4 + self.config.lidar.n_rays
        for uav, policy in self.opponents.items():
            if uav in flying:
                obs = self._obs[uav].copy()
                radar = lambda u=uav: self.radar_view()[u]  # noqa: E731 - only a radar pilot calls it
                self._command(physics, uav, frozen_action(policy, obs, state_size, radar))

    def after_step(self, physics: UavPhysics) -> None:
        self.steps += 1
        before = self._flying()
        readings, observed = self._read(physics)
        alive_before = dict(self.alive)
        ev = rules.events(
            readings["pos"],
            physics.obstacles(),
            self.config,
            self.early_end,
            self.steps,
            alive=alive_before,
        )
        code = int(ev.code)
        self.outcome = OUTCOMES[code] if code != RUNNING else None
        if self.outcome == "intercepted":
            self.interceptor = int(ev.interceptor)
        w = self.config.reward
        sparse = rules.team_sparse_rewards(ev, alive_before, w)
        for uav in self.active_uavs:
            if uav not in before:  # left the episode earlier: nothing more
                self.reward_terms[uav] = dict.fromkeys(rules.REWARD_TERMS, 0.0)
                self.raw_terms[uav] = dict.fromkeys(("distance", "lidar", "speed", "heading"), 0.0)
                self.rewards[uav] = 0.0
                continue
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
        for uav, crashed in ev.crashed.items():
            if bool(crashed):
                self.alive[uav] = False
                self.crash_steps[uav] = self.steps
                if self.outcome is None:
                    self._to_park.append(uav)
        self._compose(readings, before)

    def get_observation(self, physics: UavPhysics) -> collections.OrderedDict:
        if not self._fresh:
            self._refresh(physics)
        obs = collections.OrderedDict()
        if self.learner:
            if len(self.learners) == 1:
                obs["state"] = self._obs[self.learners[0]].copy()
            else:
                obs["state"] = np.stack([self._obs[u] for u in self.learners])
        for uav in self.active_uavs:
            obs[f"{uav}_state"] = self._obs[uav].copy()
        return obs

    def get_reward(self, physics: UavPhysics):
        if self.learner:
            if len(self.learners) == 1:
                return self.rewards.get(self.learners[0], 0.0)
            return np.array([self.rewards.get(u, 0.0) for u in self.learners])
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
