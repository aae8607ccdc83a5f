"""N worlds of one task stepped together, for fast Monte Carlo evaluation.

:class:`BatchEnv` runs ``n_worlds`` episodes of ``stage1``, ``stage2``, ``stage3`` or ``duel``
at once: batched observations out, batched actions in, a termination mask and an outcome code
per world. Finished worlds drop out of every later computation (the active set is compacted).
The rules are those of the single-environment task (:class:`uavmj.tasks.UavTask`): the same
:func:`uavmj.sim.models.kinematic_step`, the same MuJoCo ray casting, and the same functions of
:mod:`uavmj.tasks.rules` (action scaling, state refresh, events, rewards) applied to arrays.
World ``k`` reproduces the single-env episode with the same scenario and actions
(``tests/test_batch.py``; with several defenders ``tests/test_defenders.py``). A world holds
``defender.count`` defenders (docs/design.md §12): a defender that crashes leaves its world's
episode (masked in every later computation, its hull off the attacker's rays) while the others
fly on.
:func:`uavmj.batch.driver.run_episodes` drives whole evaluations (one policy call per step on a
batch).

How the work is split:

* the kinematic model (paper eq. 3) is numpy on all active worlds at once;
* the dynamic model runs MuJoCo's physics in C, ``sim.n_substeps`` substeps per control step,
  with :class:`mujoco.batch.Batch` on a thread pool (:class:`uavmj.batch.models.PackedDynamics`:
  ``pack`` worlds side by side in each MuJoCo simulation so that per-call overheads are shared;
  the UAVs are independent kinematic trees, so each world's trajectory is bit-identical to the
  full single-env model);
* the lidar is MuJoCo's ray casting on one sensing model of the world geometry, once per
  control step for the active worlds, with a per-world cull that changes no free fraction
  (:class:`uavmj.batch.rays.BatchRays`);
* the running worlds' rows live in one :class:`uavmj.batch.worlds.ActiveWorlds`, every world's
  record in a :class:`~uavmj.batch.worlds.WorldRecords`; the snapshot is made of both.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from uavmj.batch.actions import Policy, check_finite, fly_policies, learner_actions
from uavmj.batch.models import PackedDynamics
from uavmj.batch.rays import RAY_BACKENDS, BatchRays
from uavmj.batch.worlds import ActiveWorlds, Layout, WorldRecords, from_state, to_state
from uavmj.sim import names
from uavmj.sim.config import Config, replace
from uavmj.sim.models import kinematic_step
from uavmj.sim.outcomes import RUNNING
from uavmj.sim.scenarios import (
    Scenario,
    UavStart,
    default_start,
    episode_scenario,
    scenario_list,
)
from uavmj.tasks import make_task, rules
from uavmj.tasks.rules import REWARD_TERMS

__all__ = ["RAY_BACKENDS", "BatchEnv", "BatchStep", "CompactStep", "UavLimits"]


class BatchStep(NamedTuple):
    """What :meth:`BatchEnv.step` returns; every array has one row per world (``n_worlds``)."""

    obs: dict[str, np.ndarray]  # uav -> (N, n): observation after the step (final once done)
    # (N,) the learner's when one UAV learns, else uav -> (N,) (the duel, stage 2 with several
    # defenders)
    reward: np.ndarray | dict[str, np.ndarray]
    done: np.ndarray  # (N,) bool: the episode has ended (now or earlier)
    outcome: np.ndarray  # (N,) int: code of uavmj.sim.outcomes.OUTCOMES, RUNNING (-1) while running


class CompactStep(NamedTuple):
    """What :meth:`BatchEnv.step_compact` returns: rows of the worlds active before the step."""

    ids: np.ndarray  # (B,) world ids of the rows
    reward: dict[str, np.ndarray]  # uav -> (B,) rewards of every UAV (0 for a crashed one)
    outcome: np.ndarray  # (B,) int: outcome code, RUNNING (-1) where the world goes on
    interceptor: np.ndarray | None = None  # (B,) int: the intercepting defender's index, or -1
    #: defender -> (B,) bool: still flying after the step (None with one defender, which
    #: never leaves a running episode)
    flying: dict[str, np.ndarray] | None = None


class UavLimits(NamedTuple):
    """One UAV's limits, from :class:`uavmj.sim.config.UavConfig`."""

    accel_max: float  # km/s^2
    turn_max: float  # rad/s
    speed_max: float  # km/s
    lidar_range: float  # km

    @classmethod
    def of(cls, config: Config, uav: str) -> UavLimits:
        c = config.uav(uav)
        return cls(c.max_accel_kmps2, c.max_turn_rate_radps, c.max_speed_kmps, c.lidar_range_km)


def default_threads() -> int:
    """The CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# ---------------------------------------------------------------------------- the batch env
class BatchEnv:
    """``n_worlds`` episodes of one task, stepped together.

    Args:
      task_name: ``stage1``, ``stage2``, ``stage3`` or ``duel`` (as :func:`uavmj.tasks.load`).
      n_worlds: number of worlds (episodes run at once).
      model: ``"kinematic"`` or ``"dynamic"``; ``None`` keeps ``config.sim.model``.
      config: settings (default: the paper's).
      seed: layouts are sampled from ``(seed, episode)`` (:func:`episode_scenario`) unless
        ``scenarios`` is given.
      scenarios: a scenario file path, a list of :class:`~uavmj.sim.scenarios.Scenario` or dicts,
        or one scenario: episode ``e`` plays scenario ``e % len(scenarios)``.
      opponent: frozen policy of the other side in stage2 / stage3 (default the scripted pilot),
        called once per step on the observations of the active worlds (every defender's rows
        stacked into one call; a policy gets its ``obs_dim`` first numbers, or the 11-number
        states, :func:`uavmj.tasks.task.frozen_action`).
      nthread: MuJoCo threads (default: the CPUs this process may use).
      rays: ray backend, one of :data:`RAY_BACKENDS`.
      pack: worlds per MuJoCo simulation of the dynamic model (default: 12 UAVs per simulation,
        the fastest measured here; more make the dense per-actuator work grow).

    Actions are ``(B, 2)`` arrays in [-1, 1] (one row per active world, in
    :attr:`active_ids` order; ``(n_worlds, 2)`` is accepted too) for the single learner, or a
    dict ``{uav: array}`` (required in the duel); the N learning defenders of stage 2 take a
    ``(B, N, 2)`` array or a dict. A crashed defender's actions are ignored.

    Attributes (besides the arguments): ``learner`` the learning side (None in the duel),
    ``learners`` the UAVs it flies, ``active_uavs`` every flying UAV, ``defenders`` the
    defenders; per world ``done``, ``outcome``, ``steps``, ``episode``, ``returns``,
    ``term_returns``, ``interceptor`` (the intercepting defender's index, -1 otherwise) and
    ``alive`` (``{defender: (N,) bool}``, final once a world is done).
    """

    def __init__(
        self,
        task_name: str,
        n_worlds: int,
        *,
        model: str | None = "kinematic",
        config: Config | None = None,
        seed: int = 0,
        scenarios: Any = None,
        opponent: Callable | None = None,
        nthread: int | None = None,
        rays: str = "ray",
        pack: int | None = None,
    ) -> None:
        config = config or Config()
        if model is not None and model != config.sim.model:
            config = replace(config, sim={"model": model})
        if rays not in RAY_BACKENDS:
            raise ValueError(f"rays = {rays!r} is not allowed: one of {', '.join(RAY_BACKENDS)}")
        if n_worlds < 1:
            raise ValueError(f"n_worlds = {n_worlds} must be >= 1")
        # the single-env task of these settings: who learns, flies, sees whom, the opponents
        task = make_task(task_name, config=config, seed=0, opponent=opponent)
        self.task_name = task_name
        self.config = config
        self.model_name = config.sim.model
        self.n_worlds = int(n_worlds)
        self.seed = int(seed)
        self.rays = rays
        self.learners: tuple[str, ...] = task.learners
        self.opponents: dict[str, Policy] = dict(task.opponents)
        self.active_uavs: tuple[str, ...] = task.active_uavs
        self.defenders: tuple[str, ...] = task.defenders
        self.early_end: bool = task.early_end
        self.attacker_sees_defender = task.attacker_sees_defender
        self.learner: str | None = task.learner
        self._team = len(self.defenders) > 1
        self.radar_uavs: tuple[str, ...] = task.radar_uavs  # with radar numbers, §3.10
        self.nthread = int(nthread or default_threads())
        self._scenarios = scenario_list(scenarios, "batch", config)
        radii = (
            self._scenarios[0].radii_km
            if self._scenarios
            else tuple(sorted(config.obstacles.radii_km))
        )
        #: wall seconds this env has spent inside MuJoCo's C calls since it was made:
        #: ``physics`` (the dynamic model's substeps) and ``rays`` (the lidar casts)
        self.mujoco_seconds = {"physics": 0.0, "rays": 0.0}
        self._lidar = BatchRays(
            config,
            self.n_worlds,
            tuple(float(r) for r in radii),
            self.active_uavs,
            self.defenders,
            defender_visible=self.attacker_sees_defender and bool(self.defenders),
            rays=rays,
            nthread=self.nthread,
            seconds=self.mujoco_seconds,
        )
        self.sense_model = self._lidar.model
        self._radii = self._lidar.radii
        self._dt = config.sim.n_substeps * self.sense_model.opt.timestep
        self._dynamics = None
        if self.model_name == "dynamic":
            self._dynamics = PackedDynamics(
                config, self.active_uavs, self.n_worlds, pack, self.nthread, self.mujoco_seconds
            )
            self.pack = self._dynamics.pack
        self._default_starts = {u: default_start(config, u) for u in self.active_uavs}
        # the active UAVs are stacked on axis 1 of the per-step arrays, in active_uavs order:
        # each rule is one array call for all of them (docs/design.md §12)
        limits = [UavLimits.of(config, u) for u in self.active_uavs]
        self._accel_max = np.array([lim.accel_max for lim in limits])
        self._turn_max = np.array([lim.turn_max for lim in limits])
        self._speed_max = np.array([lim.speed_max for lim in limits])
        self._uav_index = np.array([names.uav_index(u) for u in self.active_uavs])
        self._defender_cols = np.array(
            [self.active_uavs.index(d) for d in self.defenders], dtype=int
        )

        self._layout = Layout(
            uavs=self.active_uavs,
            defenders=self.defenders,
            n_obstacles=self.sense_model.nmocap,
            state_size=4 + config.lidar.n_rays,
            obs_size={u: rules.observation_size(u, config, task.stage) for u in self.active_uavs},
            dynamic=self._dynamics is not None,
            history_size=rules.history_size(config),
        )
        # every world's record; the attributes below are its arrays, written in place only
        self._records = rec = WorldRecords.new(self._layout, self.n_worlds)
        self.done, self.outcome, self.steps = rec.done, rec.outcome, rec.steps
        self.episode, self.returns = rec.episode, rec.returns
        #: ``{uav: {term: (N,)}}`` each flying UAV's episode sums of the weighted reward parts
        #: of :func:`uavmj.tasks.rules.reward` (:data:`~uavmj.tasks.rules.REWARD_TERMS`); they
        #: add up to :attr:`returns`. Recorded like ``returns``: final once a world is done.
        self.term_returns = rec.terms
        #: ``(N,)`` index of the defender that intercepted (docs/design.md §12), -1 otherwise
        self.interceptor = rec.interceptor
        #: ``{defender: (N,) bool}`` whether each defender still flies: updated by step(), by
        #: step_compact() when a world ends (final once done)
        self.alive = rec.alive
        #: ``(N, n_obstacles, 3)`` each world's obstacles: x, y, radius (km)
        self.obstacles = rec.obstacles
        #: ``(N,)`` the first word of each world's lidar noise stream (docs/design.md §3.9),
        #: ``seed`` for every world; the stream of a step is (this, the episode label, step),
        #: so give restarted worlds episode labels, and several seeds sharing one batch their
        #: own words here. Unused while the lidar is noise-free.
        self.noise_seeds = np.full(self.n_worlds, self.seed, dtype=np.int64)
        self._clear()  # no world running until reset() or restart()

    # ------------------------------------------------------------------------ properties
    @property
    def active_ids(self) -> np.ndarray:
        """Sorted ids of the worlds still running (rows of the compact arrays)."""
        return self._worlds.ids.copy()

    @property
    def n_active(self) -> int:
        return len(self._worlds)

    def active_obs(self) -> dict[str, np.ndarray]:
        """``{uav: (B, n)}`` current observations of the active worlds, in :attr:`active_ids`
        order (the 11-number states; a defender's team part follows, §12)."""
        return {u: s.copy() for u, s in self._worlds.obs.items()}

    def radar_view(self) -> dict[str, np.ndarray]:
        """``{uav: (B, 5)}`` the radar numbers a radar pilot flies on (:func:`rules.radar_part`)."""
        w, uavs = self._worlds, self.active_uavs
        pos, head, speed = ({u: a[:, i] for i, u in enumerate(uavs)}
                            for a in (w.qpos[:, :, :2], w.heading, w.speed))  # fmt: skip
        return rules.radar_part(pos, head, speed, w.alive, self.config)

    def observation(self) -> dict[str, np.ndarray]:
        """``{uav: (N, n)}`` every world's latest observation (finished worlds: the final one)."""
        return {u: o.copy() for u, o in self._records.obs.items()}

    # --------------------------------------------------------------------------- snapshot
    def get_state(self) -> dict[str, np.ndarray]:
        """A snapshot of every world, mid-episode included: ``{name: array}`` (copies; the
        keys and arrays: :func:`uavmj.batch.worlds.to_state`).

        A :class:`BatchEnv` built with the same task, config, opponent and ray backend and
        given this by :meth:`set_state` continues the episodes bit for bit
        (``tests/test_batch.py``); the readouts (rays, states) are recomputed from the poses,
        as :meth:`restart` does for the worlds that go on.
        """
        return to_state(self._layout, self._records, self._worlds)

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`get_state` snapshot (arrays, or anything ``np.asarray`` takes).

        Raises:
            ValueError: the snapshot is of another number of worlds or model, or lacks a key.
        """
        st = {key: np.asarray(v) for key, v in state.items()}
        want = set(self.get_state())
        if set(st) != want:
            missing, extra = sorted(want - set(st)), sorted(set(st) - want)
            raise ValueError(
                f"not a snapshot of this BatchEnv: missing {missing[:4]}, unexpected {extra[:4]}"
            )
        if int(st["n_worlds"]) != self.n_worlds or bool(st["dynamic"]) != (
            self.model_name == "dynamic"
        ):
            raise ValueError(
                f"snapshot of {int(st['n_worlds'])} worlds (dynamic: {bool(st['dynamic'])}), "
                f"this env has {self.n_worlds} ({self.model_name})"
            )

        w, team_obs = from_state(self._layout, st, self._records)
        self._worlds = w
        self._lidar.set_layouts(w.mocap)
        if len(w):
            self._refresh()
            w.obs = {**self._compose(), **team_obs}

    # --------------------------------------------------------------------------- episodes
    def scenario(self, episode: int) -> Scenario:
        """The layout and starts of episode ``episode``."""
        if self._scenarios is not None:
            return self._scenarios[int(episode) % len(self._scenarios)]
        return episode_scenario(self.config, self.seed, episode)

    def reset(self, episodes: Sequence[int] | np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Start episodes: world ``k`` plays episode ``episodes[k]`` (default ``k``).

        With fewer episodes than worlds the remaining worlds stay done. Returns
        ``{uav: (N, 11)}`` initial states.
        """
        eps = np.arange(self.n_worlds) if episodes is None else np.asarray(episodes, dtype=int)
        if eps.ndim != 1 or len(eps) > self.n_worlds or len(eps) == 0:
            raise ValueError(f"episodes must be 1 to {self.n_worlds} episode indices")
        self._clear()
        self._start(np.arange(len(eps)), [self.scenario(e) for e in eps], eps)
        return self.observation()

    def _clear(self) -> None:
        """Every world done, no active world (then :meth:`_start` adds worlds)."""
        self._records.reset(slice(None), -1)
        self.done[:] = True
        self._worlds = ActiveWorlds.zeros(self._layout, 0)

    def restart(
        self,
        world_ids: Sequence[int] | np.ndarray,
        scenarios: Sequence[Scenario],
        episodes: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Start new episodes in the finished worlds ``world_ids`` while the others go on.

        World ``world_ids[i]`` plays ``scenarios[i]`` from its start (labelled ``episodes[i]``
        in :attr:`episode`, default -1). The running worlds' states, steps and returns are
        untouched; :meth:`states` then holds the restarted worlds' initial states among the
        others' (rows in :attr:`active_ids` order). Shares :meth:`reset`'s start path.
        """
        ids = np.asarray(world_ids, dtype=np.int64).reshape(-1)
        if len(ids) != len(scenarios):
            raise ValueError(f"{len(ids)} world ids but {len(scenarios)} scenarios")
        if len(ids) == 0:
            return
        if ids.min() < 0 or ids.max() >= self.n_worlds or len(np.unique(ids)) != len(ids):
            raise ValueError(f"world ids {ids.tolist()} must be distinct, in [0, {self.n_worlds})")
        if not self.done[ids].all():
            busy = ids[~self.done[ids]]
            raise ValueError(f"worlds {busy[:5].tolist()} are still running: restart needs done")
        eps = np.full(len(ids), -1) if episodes is None else np.asarray(episodes, dtype=int)
        self._start(ids, list(scenarios), eps)

    def _start(self, ids: np.ndarray, scs: list[Scenario], eps: np.ndarray) -> None:
        """The one start path: put worlds ``ids`` (done) at their scenarios' starts and merge
        them into the compact arrays (kept in world-id order), then read their states."""
        cfg = self.config
        obstacles = np.stack([sc.sorted_obstacles() for sc in scs])  # (nb, n_obstacles, 3)
        self._records.reset(ids, eps)
        self.done[ids] = False
        self.obstacles[ids, :, :2] = obstacles[:, :, :2]
        self.obstacles[ids, :, 2] = self._radii
        starts = {  # (nb, 4) x y heading v
            u: np.array([_start_tuple(sc.own_start(u, cfg) or default) for sc in scs])
            for u, default in self._default_starts.items()
        }
        new, speed = ActiveWorlds.at_starts(self._layout, ids, self.obstacles[ids], starts)
        if self._dynamics is not None:
            new.act = self._dynamics.start_act(speed)
        self._worlds, is_new = self._worlds.merge(new)
        w = self._worlds
        kept_obs = w.obs  # zeros in the new rows
        self._lidar.set_layouts(w.mocap)
        # the running worlds' poses are unchanged, so their readouts come out as they were; their
        # observations are kept (a crashed defender's is frozen, §12)
        self._refresh()
        w.goal_distance = self._observed.goal_distance
        fresh = self._compose()
        w.obs = {u: np.where(is_new[:, None], fresh[u], kept_obs[u]) for u in fresh}
        for u in self.active_uavs:
            self._records.obs[u][ids] = w.obs[u][np.searchsorted(w.ids, ids)]

    # ------------------------------------------------------------------------------ step
    def _refresh(self) -> None:
        """Rays, readouts and 11-number states of the active worlds (:func:`rules.observe_uavs`
        on every UAV at once: arrays ``(B, U, ...)``)."""
        w = self._worlds
        dist = self._lidar.cast(w.qpos, w.alive)
        uavs = self.active_uavs
        poses, vel = w.qpos, w.qvel
        lidar = self.config.lidar
        key = None
        if lidar.noisy:  # each world's stream: (noise seed, episode label, step), §3.9
            key = rules.stream_key(self.noise_seeds[w.ids], self.episode[w.ids], w.steps)
        pos = poses[:, :, :2]
        w.heading = rules.wrap_heading(poses[:, :, 2])
        w.speed = np.hypot(vel[:, :, 0], vel[:, :, 1])
        self._fractions = rules.measured_fractions(
            dist, self._lidar.lidar_range, lidar, key, self._uav_index
        )
        self._pos = {u: pos[:, i] for i, u in enumerate(uavs)}
        target = rules.target_position(self.config)
        goals = np.empty_like(pos)
        for i, u in enumerate(uavs):
            goals[:, i] = rules.goal_position(u, self._pos, target)
        self._observed = rules.observe_uavs(
            pos,
            w.heading,
            w.speed,
            self._fractions,
            goals,
            self._speed_max,
            self._lidar.offsets,
            self.config,
        )
        state = self._observed.state
        w.state = {u: state[:, i] for i, u in enumerate(uavs)}

    def _compose(self) -> dict[str, np.ndarray]:
        """The observations, compact rows: each state, its radar numbers (§3.10), its last
        actions (§3.12) and a defender's team part masking the crashed (§12)."""
        w = self._worlds
        view = self.radar_view() if self.radar_uavs else {}
        radar = {u: view[u] for u in self.radar_uavs}
        out = {u: rules.own_part(s, radar.get(u), w.history.get(u)) for u, s in w.state.items()}
        if self._team:
            cols = self._defender_cols
            flying = np.stack([w.alive[d] for d in self.defenders], axis=1)
            states = np.stack([out[d] for d in self.defenders], axis=1)
            obs = rules.defender_observations(states, w.qpos[:, cols, :2], flying, self.config)
            out.update({d: obs[:, i] for i, d in enumerate(self.defenders)})
        return out

    def _actions(self, actions: Any) -> dict[str, np.ndarray]:
        """Every flying UAV's ``(B, 2)`` actions: the learners' given, the opponents' flown."""
        w = self._worlds
        out = learner_actions(
            actions, self.task_name, self.learner, self.learners, w.ids, self.n_worlds
        )
        out.update(fly_policies(self.opponents, w.obs, self._layout.state_size, self.radar_view))
        check_finite(out, w.ids)
        return out

    def step(self, actions: Any) -> BatchStep:
        """One control step of every active world; finished worlds are then dropped.

        ``actions``: ``(B, 2)`` rows for :attr:`active_ids` (or ``(N, 2)``), or ``{uav: ...}``.
        """
        ids = self._worlds.ids
        rewards, code, interceptor = self._advance(actions)
        self._records.record(self._worlds)
        reward_full = {}
        for u in self.learners:
            full = np.zeros(self.n_worlds)
            full[ids] = rewards[u]
            reward_full[u] = full
        self._finish(code, interceptor)
        reward = reward_full[self.learners[0]] if len(self.learners) == 1 else reward_full
        return BatchStep(self.observation(), reward, self.done.copy(), self.outcome.copy())

    def step_compact(self, actions: Any) -> CompactStep:
        """One control step of the active worlds, without :meth:`step`'s full-width arrays.

        For drivers that read :meth:`states` and the final :attr:`outcome`, :attr:`steps` and
        :attr:`returns`: the worlds that end are recorded and dropped as in :meth:`step`.
        ``actions`` as :meth:`step`. Returns the rows of the worlds active before the step.
        """
        ids = self._worlds.ids
        rewards, code, interceptor = self._advance(actions)
        flying = dict(self._worlds.alive) if self._team else None  # before _finish drops rows
        self._finish(code, interceptor)
        return CompactStep(ids, rewards, code, interceptor, flying)

    def flying(self) -> dict[str, np.ndarray]:
        """``{defender: (B,) bool}``: which defenders of the active worlds still fly (copies)."""
        return {d: self._worlds.alive[d].copy() for d in self.defenders}

    def states(self) -> dict[str, np.ndarray]:
        """``{uav: (B, n)}`` read-only views of the active worlds' observations (no copy)."""
        out = {}
        for u, s in self._worlds.obs.items():
            v = s.view()
            v.flags.writeable = False
            out[u] = v
        return out

    def _advance(self, actions: Any) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """Step the active worlds; returns their rewards, outcome codes and interceptors
        (compact rows)."""
        if len(self._worlds) == 0:
            raise RuntimeError("every world is done: call reset()")
        acts = self._actions(actions)
        w = self._worlds
        w.history = rules.push_rows(w.history, acts, w.alive)  # memory, §3.12 (else {})
        uavs = self.active_uavs
        u_all = np.stack([acts[u] for u in uavs], axis=1)  # (B, U, 2)
        accel, turn = rules.scale_action(u_all, self._accel_max, self._turn_max)
        if self._dynamics is not None:
            w.qpos, w.qvel, w.act, w.warm = self._dynamics.advance(
                w.qpos, w.qvel, w.act, w.warm, accel, turn
            )
        else:
            # as KinematicModel.advance and UavPhysics.write_state
            x, y, hd, v = kinematic_step(
                w.qpos[:, :, 0],
                w.qpos[:, :, 1],
                w.heading,
                w.speed,
                accel,
                turn,
                self._dt,
                self._speed_max,
                self._accel_max,
                self._turn_max,
            )
            w.qpos = np.stack([x, y, hd], axis=-1)
            w.qvel = np.stack([v * np.cos(hd), v * np.sin(hd), turn], axis=-1)
        w.steps += 1
        self._refresh()
        maybe = self._lidar.obstacle_candidates()  # (U, B): the obstacle test's broadphase
        maybe_hit = {u: maybe[i] for i, u in enumerate(uavs)}
        alive = w.alive  # the defenders flying before this step
        ev = rules.events(
            self._pos,
            w.obstacles,
            self.config,
            self.early_end,
            w.steps,
            maybe_hit,
            alive if self._team else None,
        )
        code = ev.code
        weights = self.config.reward
        sparse = rules.team_sparse_rewards(ev, alive, weights)
        o = self._observed
        rr = rules.reward(
            w.goal_distance,
            o.goal_distance,
            self._fractions,
            w.speed,
            self._speed_max,
            o.optimal_offset,
            np.stack([sparse[u] for u in uavs], axis=1),
            weights,
        )
        w.goal_distance = o.goal_distance
        total, parts = rr.total, rr.parts
        all_alive = not self._team or all(a.all() for a in alive.values())
        if not all_alive:  # a crashed defender earns nothing more (§12)
            live = np.stack([alive.get(u, np.ones(len(code), bool)) for u in uavs], axis=1)
            total = np.where(live, total, 0.0)
            parts = {t: np.where(live, p, 0.0) for t, p in parts.items()}
        w.returns += total
        for t in REWARD_TERMS:
            w.terms[t] += parts[t]
        rewards = {u: total[:, i] for i, u in enumerate(uavs)}
        if self._team:
            w.alive = {d: alive[d] & ~ev.crashed[d] for d in self.defenders}
        new = self._compose()  # one defender: the states as they are, unless radar or memory
        if not all_alive:  # a crashed defender's observation stays its last
            new = {
                u: np.where(alive[u][:, None], o, w.obs[u]) if u in alive else o
                for u, o in new.items()
            }
        w.obs = new
        return rewards, code, ev.interceptor

    def _finish(self, code: np.ndarray, interceptor: np.ndarray) -> None:
        """Record the worlds that ended in the full arrays and drop them from the compact ones."""
        finished = code != RUNNING
        if not finished.any():
            return
        w = self._worlds
        ids = w.ids[finished]
        self.outcome[ids] = code[finished]
        self.done[ids] = True
        self.interceptor[ids] = interceptor[finished]
        self._records.record(w, finished)
        # the readouts of _refresh outside the record are recomputed before their next use
        self._worlds = w.take(~finished)
        self._lidar.set_layouts(self._worlds.mocap)  # active world i in sensing simulation i


def _start_tuple(s: UavStart) -> tuple[float, float, float, float]:
    return (s.x, s.y, s.heading, s.speed)
