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
batch); the models are cut by :mod:`uavmj.batch.models`.

How the work is split:

* the kinematic model (paper eq. 3) is numpy on all active worlds at once;
* the dynamic model runs MuJoCo's physics in C, ``sim.n_substeps`` substeps per control step,
  with :class:`mujoco.batch.Batch` on a thread pool. Its model holds only the UAV bodies, joints
  and actuators of the world MJCF (:func:`uavmj.sim.world.world_xml`), ``pack`` worlds side by side
  in each MuJoCo simulation so that per-call overheads are shared; the UAVs are independent
  kinematic trees, so each world's trajectory is bit-identical to the full single-env model;
* the lidar is MuJoCo's ray casting on one compiled sensing model of the world geometry (obstacles
  are mocap bodies: a world's layout is its ``mocap_pos`` row), once per control step for the
  active worlds, in C on the thread pool: ``rays="ray"`` casts ``mj_ray`` from the UAV poses
  (kinematics only), ``rays="sensor"`` evaluates the world's rangefinder sensors (bit-identical to
  the single env, slower). Geoms that no UAV's rays can reach within its lidar range (too far,
  or wholly outside its ray fan) are switched off per world first, and with ``rays="ray"`` a UAV
  with nothing in reach casts no rays (a broadphase that changes no reading below the range,
  hence no free fraction; :meth:`BatchEnv._cull`).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import mujoco
import mujoco.batch
import numpy as np

from uavmj.batch.models import HULL_LIFT_KM, packed_dynamics_model, sensing_model
from uavmj.sim import names
from uavmj.sim.config import Config, replace
from uavmj.sim.lidar import reduce_last
from uavmj.sim.models import kinematic_step
from uavmj.sim.outcomes import CODE, RUNNING
from uavmj.sim.scenarios import (
    Scenario,
    UavStart,
    default_start,
    episode_scenario,
    scenario_list,
)
from uavmj.sim.world import lidar_offsets_rad
from uavmj.tasks import make_task, rules
from uavmj.tasks.rules import REWARD_TERMS

if TYPE_CHECKING:
    from uavmj.tasks.task import UavTask

__all__ = ["RAY_BACKENDS", "BatchEnv", "BatchStep", "CompactStep", "UavLimits"]

Policy = Callable[[np.ndarray], np.ndarray]
#: ``"sensor"``: the world's rangefinder sensors (bit-identical to the single env);
#: ``"ray"``: ``mj_ray`` on the same geoms from the same poses, kinematics only (faster; ray
#: directions from numpy, so distances agree to about 1e-9 km at grazing incidence).
RAY_BACKENDS = ("sensor", "ray")
_STAGE_POS = int(mujoco.mjtStage.mjSTAGE_POS)
#: Geoms farther than range + this from a UAV are skipped by its rays (km; far above rounding).
_CULL_MARGIN_KM = 1e-6
#: UAV bodies per MuJoCo simulation of the packed dynamics model (fastest measured here).
_UAVS_PER_SIM = 12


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


def _task_settings(task_name: str, config: Config, opponent: Callable | None) -> UavTask:
    """The single-env task of these settings: who learns, flies, sees whom, the opponents."""
    return make_task(task_name, config=config, seed=0, opponent=opponent)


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
        task = _task_settings(task_name, config, opponent)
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
        self.nthread = int(nthread or default_threads())
        self._scenarios = scenario_list(scenarios, "batch", config)
        radii = (
            self._scenarios[0].radii_km
            if self._scenarios
            else tuple(sorted(config.obstacles.radii_km))
        )
        self._radii_key = tuple(float(r) for r in radii)

        # The sensing model: obstacles as mocap bodies, one row of mocap_pos per world.
        defender_visible = self.attacker_sees_defender and bool(self.defenders)
        # several defenders seen by the attacker: their hulls in a plane of the attacker's rays
        # only (a defender's lidar sees no UAV, §12); the rangefinder backend casts twice
        lift = HULL_LIFT_KM if self._team and defender_visible and rays == "ray" else None
        self.sense_model = sensing_model(
            config, self._radii_key, self.active_uavs, defender_visible, rays, lift
        )
        m = self.sense_model
        self._sense = mujoco.batch.Batch(m, self.n_worlds, nthread=self.nthread)
        self._sense_qpos = self._sense.bind("qpos")
        self._sense_mocap = self._sense.bind("mocap_pos")
        if rays == "sensor":
            self._sensordata = self._sense.bind("sensordata")
        self._radii = np.array(
            [m.geom_size[m.geom(names.obstacle_geom(k)).id, 0] for k in range(m.nmocap)]
        )
        n_rays = config.lidar.n_rays
        self._offsets = np.array(lidar_offsets_rad(n_rays, config.lidar.fov_deg))
        self._cos_off, self._sin_off = np.cos(self._offsets), np.sin(self._offsets)
        self._qadr = {}  # qpos address of x (then y, yaw) of the UAVs in the sensing model
        self._sensor_adr = {}
        self._body = {}  # body each UAV's rays exclude (-1: not in the sensing model)
        for uav in self.active_uavs:
            self._body[uav] = -1
            if uav not in [m.body(i).name for i in range(m.nbody)]:
                continue
            jids = [m.joint(f(uav)).id for f in (names.joint_x, names.joint_y, names.joint_yaw)]
            adr = [int(m.jnt_qposadr[j]) for j in jids]
            if adr != list(range(adr[0], adr[0] + 3)):
                raise RuntimeError("unexpected qpos layout of the sensing model")
            self._qadr[uav] = adr[0]
            self._body[uav] = m.body(uav).id
            if rays == "sensor":
                self._sensor_adr[uav] = np.array(
                    [m.sensor_adr[m.sensor(names.rangefinder(uav, i)).id] for i in range(n_rays)]
                )
        h = config.lidar.height_km
        self._ray_height = h
        self._nstep = config.sim.n_substeps
        self._dt = self._nstep * m.opt.timestep
        self._limits = {u: UavLimits.of(config, u) for u in self.active_uavs}
        self._default_starts = {u: default_start(config, u) for u in self.active_uavs}
        # the active UAVs are stacked on axis 1 of the per-step arrays, in active_uavs order:
        # each rule is one array call for all of them (docs/design.md §12)
        lims = [self._limits[u] for u in self.active_uavs]
        self._accel_u = np.array([lim.accel_max for lim in lims])
        self._turn_u = np.array([lim.turn_max for lim in lims])
        self._vmax_u = np.array([lim.speed_max for lim in lims])
        self._range_u = np.array([lim.lidar_range for lim in lims])[:, None]
        self._uav_index = np.array([names.uav_index(u) for u in self.active_uavs])
        self._defender_cols = np.array(
            [self.active_uavs.index(d) for d in self.defenders], dtype=int
        )
        self._attacker_cols = np.array(
            [i for i, u in enumerate(self.active_uavs) if u == "attacker"], dtype=int
        )
        self._n_uav = len(self.active_uavs)
        self._qadr_cols = [(self.active_uavs.index(u), a) for u, a in self._qadr.items()]
        self._arange = np.arange(self.n_worlds, dtype=np.int32)
        # Broadphase: a geom that no ray of a world can reach within the lidar range is switched
        # off for that world (alpha 0, which rays skip). Every reading it could give is at or
        # beyond the range, i.e. "free", so the free fractions are exactly unchanged.
        self._rgba = self._sense.expand("geom_rgba")
        self._obstacle_geoms = np.array(
            [m.geom(names.obstacle_geom(k)).id for k in range(m.nmocap)], dtype=int
        )
        self._wall_geoms = _as_slice(np.array([m.geom(w).id for w in names.WALLS]))
        self._obstacle_geoms = _as_slice(self._obstacle_geoms)
        self._hulls = []  # (defender, geom, radius) of the hulls the attacker's rays may hit
        if defender_visible:
            for d in self.defenders:
                g = m.geom(names.hull_geom(d)).id
                self._hulls.append((d, g, float(m.geom_size[g, 0])))
        # a defender's rays never hit a team-mate's hull (§12): with several defenders and
        # visible hulls the rangefinders are evaluated twice (_cast_split)
        self._split = self._team and bool(self._hulls) and rays == "sensor"
        self._hull_geoms = np.array([g for _, g, _ in self._hulls], dtype=int)
        margin = _CULL_MARGIN_KM
        self._reach2 = {
            u: (self._limits[u].lidar_range + self._radii + margin) ** 2 for u in self.active_uavs
        }
        self._reach2_u = np.stack([self._reach2[u] for u in self.active_uavs])  # (U, n_obst)
        self._reach_u = np.array(
            [self._limits[u].lidar_range + margin for u in self.active_uavs]
        )  # (U,)
        self._rho = self._radii + margin  # obstacle radii with the margin
        self._hit2 = self._rho**2
        # the fan cull of _cull: (cos, sin) of the first and last ray offsets (convex fans only)
        self._fan = None
        if config.lidar.fov_deg < 180.0:
            self._fan = (
                (self._cos_off[0], self._sin_off[0]),
                (self._cos_off[-1], self._sin_off[-1]),
            )
        self._hull_cols = np.array(
            [self.active_uavs.index(d) for d, _, _ in self._hulls], dtype=int
        )
        att_range = self._limits["attacker"].lidar_range if self._hulls else 0.0
        self._hull_rho = np.array([r + margin for _, _, r in self._hulls])
        self._hull_reach2 = (att_range + self._hull_rho) ** 2

        # per UAV column: the height of its rays (the attacker's, first, fly in the hulls'
        # plane when they are lifted) and the body they exclude
        self._ray_z = np.full(len(self.active_uavs), h)
        if lift is not None:
            self._ray_z[0] = h + lift
        self._body_u = np.array([self._body[u] for u in self.active_uavs], dtype=np.int32)

        if self.model_name == "dynamic":
            self._setup_dynamics(pack)

        n = self.n_worlds
        self._obs_size = {u: rules.observation_size(u, config) for u in self.active_uavs}
        self._obs_full = {u: np.zeros((n, self._obs_size[u])) for u in self.active_uavs}
        self.done = np.ones(n, dtype=bool)
        self.outcome = np.full(n, RUNNING, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.returns = {u: np.zeros(n) for u in self.active_uavs}
        #: ``{uav: {term: (N,)}}`` each flying UAV's episode sums of the weighted reward parts
        #: of :func:`uavmj.tasks.rules.reward` (:data:`~uavmj.tasks.rules.REWARD_TERMS`); they
        #: add up to :attr:`returns`. Recorded like ``returns``: final once a world is done.
        self.term_returns = {u: {t: np.zeros(n) for t in REWARD_TERMS} for u in self.active_uavs}
        self.episode = np.full(n, -1, dtype=np.int64)
        #: ``(N,)`` index of the defender that intercepted (docs/design.md §12), -1 otherwise
        self.interceptor = np.full(n, -1, dtype=np.int64)
        #: ``{defender: (N,) bool}`` whether each defender still flies: updated by step(), by
        #: step_compact() when a world ends (final once done)
        self.alive = {d: np.ones(n, dtype=bool) for d in self.defenders}
        #: ``(N,)`` the first word of each world's lidar noise stream (docs/design.md §3.9),
        #: ``seed`` for every world; the stream of a step is (this, the episode label, step),
        #: so give restarted worlds episode labels, and several seeds sharing one batch their
        #: own words here. Unused while the lidar is noise-free.
        self.noise_seeds = np.full(n, self.seed, dtype=np.int64)
        self._ids = np.zeros(0, dtype=np.int32)
        self.obstacles = np.zeros((n, m.nmocap, 3))
        self._clear()  # no world running until reset() or restart()
        #: wall seconds this env has spent inside MuJoCo's C calls since it was made:
        #: ``physics`` (the dynamic model's substeps) and ``rays`` (the lidar casts)
        self.mujoco_seconds = {"physics": 0.0, "rays": 0.0}

    @contextlib.contextmanager
    def _in_mujoco(self, part: str) -> Iterator[None]:
        """Add the wall time of the enclosed MuJoCo call to ``mujoco_seconds[part]``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.mujoco_seconds[part] += time.perf_counter() - t0

    # ----------------------------------------------------------------------- dynamic model
    def _setup_dynamics(self, pack: int | None) -> None:
        active = self.active_uavs
        self.pack = int(pack or max(1, _UAVS_PER_SIM // len(active)))
        dm = packed_dynamics_model(self.config, active, self.pack)
        self.dyn_model = dm
        nsim = -(-self.n_worlds // self.pack)
        self._dyn = mujoco.batch.Batch(dm, nsim, nthread=self.nthread)
        nu_ = len(active)
        # The layout of each simulation: slot k holds world k's active UAVs in order.
        qadr = np.array(
            [
                [dm.jnt_qposadr[dm.joint(f"w{k}_{names.joint_x(u)}").id] for u in active]
                for k in range(self.pack)
            ]
        )
        expect = np.arange(self.pack * nu_).reshape(self.pack, nu_) * 3
        thrust = np.array(
            [
                [dm.actuator(f"w{k}_{names.thrust_actuator(u)}").id for u in active]
                for k in range(self.pack)
            ]
        )
        yaw = np.array(
            [
                [dm.actuator(f"w{k}_{names.yaw_actuator(u)}").id for u in active]
                for k in range(self.pack)
            ]
        )
        actadr = dm.actuator_actadr[thrust]
        n_act = dm.nu // (self.pack * nu_)
        if not (
            np.array_equal(qadr, expect)
            and dm.nq == dm.nv == 3 * self.pack * nu_
            and np.array_equal(thrust, np.arange(self.pack * nu_).reshape(self.pack, nu_) * n_act)
            and np.array_equal(actadr, np.arange(self.pack * nu_).reshape(self.pack, nu_))
            and dm.na == self.pack * nu_
        ):
            raise RuntimeError("unexpected layout of the packed dynamics model")
        self._n_act = n_act
        self._yaw_col = int(yaw[0, 0] - thrust[0, 0])
        self._actrange = {
            u: tuple(dm.actuator_actrange[thrust[0, i]]) for i, u in enumerate(active)
        }
        b = self._dyn
        self._dyn_views = {
            "qpos": b.bind("qpos"),
            "qvel": b.bind("qvel"),
            "act": b.bind("act"),
            "ctrl": b.bind("ctrl"),
            "qacc_warmstart": b.bind("qacc_warmstart"),
        }

    def _dyn_advance(self, accel: dict[str, np.ndarray], turn: dict[str, np.ndarray]) -> None:
        """Pack the active worlds' states into the first simulations, step them, unpack."""
        active = self.active_uavs
        nb = len(self._ids)
        k = self.pack
        nsim = -(-nb // k)
        rows = nsim * k
        nu_ = len(active)
        qpos = np.zeros((rows, nu_, 3))
        qvel = np.zeros((rows, nu_, 3))
        act = np.zeros((rows, nu_))
        warm = np.zeros((rows, nu_, 3))
        ctrl = np.zeros((rows, nu_, self._n_act))
        qpos[:nb] = self._q
        qvel[:nb] = self._qv
        for i, u in enumerate(active):
            act[:nb, i] = self._act[u]
            warm[:nb, i] = self._warm[u]
            ctrl[:nb, i, 0] = accel[u]
            ctrl[:nb, i, self._yaw_col] = turn[u]
        v = self._dyn_views
        v["qpos"][:nsim] = qpos.reshape(nsim, -1)
        v["qvel"][:nsim] = qvel.reshape(nsim, -1)
        v["act"][:nsim] = act.reshape(nsim, -1)
        v["qacc_warmstart"][:nsim] = warm.reshape(nsim, -1)
        v["ctrl"][:nsim] = ctrl.reshape(nsim, -1)
        ids = None if nsim == self._dyn.nsim else np.arange(nsim, dtype=np.int32)
        with self._in_mujoco("physics"):
            self._dyn.step(ids, nstep=self._nstep)
        qpos = v["qpos"][:nsim].reshape(rows, nu_, 3)
        qvel = v["qvel"][:nsim].reshape(rows, nu_, 3)
        act = v["act"][:nsim].reshape(rows, nu_)
        warm = v["qacc_warmstart"][:nsim].reshape(rows, nu_, 3)
        self._q, self._qv = qpos[:nb].copy(), qvel[:nb].copy()
        for i, u in enumerate(active):
            self._act[u] = act[:nb, i].copy()
            self._warm[u] = warm[:nb, i].copy()

    # ------------------------------------------------------------------------ properties
    @property
    def active_ids(self) -> np.ndarray:
        """Sorted ids of the worlds still running (rows of the compact arrays)."""
        return self._ids.copy()

    @property
    def n_active(self) -> int:
        return len(self._ids)

    def active_obs(self) -> dict[str, np.ndarray]:
        """``{uav: (B, n)}`` current observations of the active worlds, in :attr:`active_ids`
        order (the 11-number states; a defender's team part follows, §12)."""
        return {u: s.copy() for u, s in self._obs.items()}

    def observation(self) -> dict[str, np.ndarray]:
        """``{uav: (N, n)}`` every world's latest observation (finished worlds: the final one)."""
        return {u: o.copy() for u, o in self._obs_full.items()}

    # --------------------------------------------------------------------------- snapshot
    def get_state(self) -> dict[str, np.ndarray]:
        """A snapshot of every world, mid-episode included: ``{name: array}`` (copies).

        Holds the compact arrays of the active worlds (``ids`` ``(B,)``, per UAV ``qpos`` /
        ``qvel`` ``(B, 3)``, the dynamic model's ``act`` ``(B,)`` and ``warm`` ``(B, 3)``
        warm start, ``return`` and ``term/<term>`` ``(B,)``, ``goal_distance`` ``(B,)`` km;
        ``steps`` ``(B,)``, ``mocap`` / ``obstacles`` ``(B, n_obstacles, 3)``) and the
        full-width ones (``done``, ``outcome``, ``steps``, ``episode`` ``(N,)``, ``obstacles``
        ``(N, n_obstacles, 3)``, per UAV ``obs`` ``(N, 11)``, ``returns`` and ``term/<term>``
        ``(N,)``), plus ``n_worlds`` and ``dynamic`` (0-d) to check the restoring env. With
        several defenders also ``interceptor`` ``(N,)``, per defender ``alive`` (compact and
        full) and its compact observation ``obs`` (a crashed defender's is frozen). Keys are
        ``"c/..."`` (compact) and ``"f/..."`` (full), a UAV's ``"<name>/<uav>"``.

        A :class:`BatchEnv` built with the same task, config, opponent and ray backend and
        given this by :meth:`set_state` continues the episodes bit for bit
        (``tests/test_batch.py``); the readouts (rays, states) are recomputed from the poses,
        as :meth:`restart` does for the worlds that go on.
        """
        st: dict[str, np.ndarray] = {
            "n_worlds": np.array(self.n_worlds),
            "dynamic": np.array(self.model_name == "dynamic"),
            "c/ids": self._ids,
            "c/steps": self._steps_c,
            "c/mocap": self._mocap,
            "c/obstacles": self._obstacles,
            "f/done": self.done,
            "f/outcome": self.outcome,
            "f/steps": self.steps,
            "f/episode": self.episode,
            "f/obstacles": self.obstacles,
        }
        for i, u in enumerate(self.active_uavs):
            st[f"c/qpos/{u}"] = self._q[:, i]
            st[f"c/qvel/{u}"] = self._qv[:, i]
            st[f"c/return/{u}"] = self._ret_c[:, i]
            st[f"c/goal_distance/{u}"] = self._goal_distance_u[:, i]
            st[f"f/obs/{u}"] = self._obs_full[u]
            st[f"f/returns/{u}"] = self.returns[u]
            if self.model_name == "dynamic":
                st[f"c/act/{u}"] = self._act[u]
                st[f"c/warm/{u}"] = self._warm[u]
            for t in REWARD_TERMS:
                st[f"c/term/{t}/{u}"] = self._terms_c[t][:, i]
                st[f"f/term/{t}/{u}"] = self.term_returns[u][t]
        if self._team:  # several defenders (§12); a one-defender snapshot keeps its old keys
            st["f/interceptor"] = self.interceptor
            for d in self.defenders:
                st[f"c/alive/{d}"] = self._alive_c[d]
                st[f"f/alive/{d}"] = self.alive[d]
                st[f"c/obs/{d}"] = self._obs[d]
        return {key: np.array(v, copy=True) for key, v in st.items()}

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

        def get(key: str, dtype: Any = float) -> np.ndarray:
            return np.array(st[key], dtype=dtype, copy=True)

        self.done[:] = st["f/done"]
        self.outcome[:] = st["f/outcome"]
        self.steps[:] = st["f/steps"]
        self.episode[:] = st["f/episode"]
        self.obstacles[:] = st["f/obstacles"]
        self._ids = get("c/ids", np.int32)
        self._steps_c = get("c/steps", np.int64)
        self._mocap = get("c/mocap")
        self._obstacles = get("c/obstacles")
        uavs = self.active_uavs
        self._ret_c = np.stack([get(f"c/return/{u}") for u in uavs], axis=1)
        self._terms_c = {
            t: np.stack([get(f"c/term/{t}/{u}") for u in uavs], axis=1) for t in REWARD_TERMS
        }
        self._q = np.stack([get(f"c/qpos/{u}") for u in uavs], axis=1)
        self._qv = np.stack([get(f"c/qvel/{u}") for u in uavs], axis=1)
        for u in self.active_uavs:
            self._obs_full[u][:] = st[f"f/obs/{u}"]
            self.returns[u][:] = st[f"f/returns/{u}"]
            if self.model_name == "dynamic":
                self._act[u] = get(f"c/act/{u}")
                self._warm[u] = get(f"c/warm/{u}")
            for t in REWARD_TERMS:
                self.term_returns[u][t][:] = st[f"f/term/{t}/{u}"]
        if self._team:
            self.interceptor[:] = st["f/interceptor"]
            for d in self.defenders:
                self._alive_c[d] = get(f"c/alive/{d}", bool)
                self.alive[d][:] = st[f"f/alive/{d}"]
        else:  # one defender: an interception is by defender 0
            self.interceptor[:] = np.where(self.outcome == CODE["intercepted"], 0, -1)
            self._alive_c = {d: np.ones(len(self._ids), dtype=bool) for d in self.defenders}
        self._ox = np.ascontiguousarray(self._mocap[:, :, 0])
        self._oy = np.ascontiguousarray(self._mocap[:, :, 1])
        nb = len(self._ids)
        self._sense_mocap[:nb] = self._mocap
        if nb:
            self._refresh()
            self._obs = self._compose()
            if self._team:
                for d in self.defenders:
                    self._obs[d] = get(f"c/obs/{d}")
        else:
            self._heading_u = np.zeros((0, self._n_uav))
            self._speed_u = np.zeros((0, self._n_uav))
            n_state = 4 + self.config.lidar.n_rays
            self._state = {u: np.zeros((0, n_state)) for u in self.active_uavs}
            self._obs = {u: np.zeros((0, self._obs_size[u])) for u in self.active_uavs}
        self._goal_distance_u = np.stack([get(f"c/goal_distance/{u}") for u in uavs], axis=1)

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
        """Every world done, empty compact arrays (then :meth:`_start` adds worlds)."""
        self.episode[:] = -1
        self.done[:] = True
        self.outcome[:] = RUNNING
        self.steps[:] = 0
        self.obstacles[:] = 0.0
        for u in self.active_uavs:
            self.returns[u][:] = 0.0
            self._obs_full[u][:] = 0.0
            for t in REWARD_TERMS:
                self.term_returns[u][t][:] = 0.0
        self.interceptor[:] = -1
        for d in self.defenders:
            self.alive[d][:] = True
        nm = self.sense_model.nmocap
        self._ids = np.zeros(0, dtype=np.int32)
        self._mocap = np.zeros((0, nm, 3))
        self._obstacles = np.zeros((0, nm, 3))
        self._steps_c = np.zeros(0, dtype=np.int64)
        n_uav = self._n_uav
        self._ret_c = np.zeros((0, n_uav))  # (B, U) episode sums, active_uavs order
        self._terms_c = {t: np.zeros((0, n_uav)) for t in REWARD_TERMS}
        self._goal_distance_u = np.zeros((0, n_uav))
        self._heading_u, self._speed_u = np.zeros((0, n_uav)), np.zeros((0, n_uav))
        # (B, U, 3) x, y, yaw and their rates of the active UAVs (qpos / qvel of each)
        self._q, self._qv = np.zeros((0, n_uav, 3)), np.zeros((0, n_uav, 3))
        self._obs = {u: np.zeros((0, self._obs_size[u])) for u in self.active_uavs}
        self._alive_c = {d: np.zeros(0, dtype=bool) for d in self.defenders}
        self._act, self._warm = {}, {}
        if self.model_name == "dynamic":
            self._act = {u: np.zeros(0) for u in self.active_uavs}
            self._warm = {u: np.zeros((0, 3)) for u in self.active_uavs}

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
        nb = len(ids)
        obstacles = np.stack([sc.sorted_obstacles() for sc in scs])  # (nb, n_obstacles, 3)
        self.episode[ids] = eps
        self.done[ids] = False
        self.outcome[ids] = RUNNING
        self.steps[ids] = 0
        self.interceptor[ids] = -1
        for d in self.defenders:
            self.alive[d][ids] = True
        for u in self.active_uavs:
            self.returns[u][ids] = 0.0
            self._obs_full[u][ids] = 0.0
            for t in REWARD_TERMS:
                self.term_returns[u][t][ids] = 0.0
        self.obstacles[ids] = 0.0
        self.obstacles[ids, :, :2] = obstacles[:, :, :2]
        self.obstacles[ids, :, 2] = self._radii
        mocap = np.zeros((nb, self.sense_model.nmocap, 3))
        mocap[:, :, :2] = obstacles[:, :, :2]
        new: dict[str, dict[str, np.ndarray]] = {"qpos": {}, "qvel": {}, "act": {}, "warm": {}}
        for u in self.active_uavs:
            default = self._default_starts[u]
            st = np.array(  # (nb, 4) x y heading v
                [_start_tuple(sc.own_start(u, cfg) or default) for sc in scs]
            )
            x, y, hd, v = st.T
            new["qpos"][u] = np.stack([x, y, hd], axis=-1)
            # as UavPhysics.write_state: velocity along the heading, turn rate 0
            new["qvel"][u] = np.stack([v * np.cos(hd), v * np.sin(hd), np.zeros(nb)], axis=-1)
            if self.model_name == "dynamic":
                lo, hi = self._actrange[u]
                new["act"][u] = np.minimum(np.maximum(v, lo), hi)
                new["warm"][u] = np.zeros((nb, 3))
        all_ids = np.concatenate([self._ids, ids.astype(np.int32)])
        order = np.argsort(all_ids, kind="stable")
        n_old = len(self._ids)
        self._ids = all_ids[order]

        def merge(old: np.ndarray, add: np.ndarray) -> np.ndarray:
            return np.concatenate([old, add])[order]

        is_new = merge(np.zeros(n_old, dtype=bool), np.ones(nb, dtype=bool))
        old_obs = {u: merge(o, np.zeros((nb, o.shape[1]))) for u, o in self._obs.items()}
        for d in self.defenders:
            self._alive_c[d] = merge(self._alive_c[d], np.ones(nb, dtype=bool))
        self._mocap = merge(self._mocap, mocap)
        self._obstacles = merge(self._obstacles, self.obstacles[ids])
        self._steps_c = merge(self._steps_c, np.zeros(nb, dtype=np.int64))
        self._ret_c = merge(self._ret_c, np.zeros((nb, self._n_uav)))
        self._terms_c = {t: merge(v, np.zeros((nb, self._n_uav))) for t, v in self._terms_c.items()}
        uavs = self.active_uavs
        self._q = merge(self._q, np.stack([new["qpos"][u] for u in uavs], axis=1))
        self._qv = merge(self._qv, np.stack([new["qvel"][u] for u in uavs], axis=1))
        for u in self.active_uavs:
            if self.model_name == "dynamic":
                self._act[u] = merge(self._act[u], new["act"][u])
                self._warm[u] = merge(self._warm[u], new["warm"][u])
        self._ox = np.ascontiguousarray(self._mocap[:, :, 0])
        self._oy = np.ascontiguousarray(self._mocap[:, :, 1])
        # keep active world i in sensing simulation i
        self._sense_mocap[: len(self._ids)] = self._mocap
        # the running worlds' poses are unchanged, so their readouts come out as they were; their
        # observations are kept (a crashed defender's is frozen, §12)
        self._refresh()
        self._goal_distance_u = self._observed_u.goal_distance
        fresh = self._compose()
        self._obs = {u: np.where(is_new[:, None], fresh[u], old_obs[u]) for u in fresh}
        for u in self.active_uavs:
            self._obs_full[u][ids] = self._obs[u][np.searchsorted(self._ids, ids)]

    # ------------------------------------------------------------------------------ step
    def _cast(self) -> np.ndarray:
        """Rangefinder distances ``(B, U, n_rays)`` at the current poses (km; -1: miss), the
        UAVs in :attr:`active_uavs` order.

        Active world ``i`` (compact row) lives in sensing simulation ``i``. With several
        defenders only the attacker's rays see the defender hulls (a defender's lidar sees no
        UAV, §12): the ray backend casts them in the hulls' lifted plane
        (:func:`~uavmj.batch.models.sensing_model`), the rangefinders are evaluated twice.
        """
        nb = len(self._ids)
        call_ids = None if nb == self.n_worlds else self._arange[:nb]
        for i, a in self._qadr_cols:
            self._sense_qpos[:nb, a : a + 3] = self._q[:, i]
        poses = self._q
        yaw = np.ascontiguousarray(poses[:, :, 2:3])
        c, s_ = np.cos(yaw), np.sin(yaw)  # (B, U, 1)
        self._cull(poses, c[..., 0], s_[..., 0])
        if self.rays == "sensor":
            self._show(slice(None), hulls=True)
            if self._split:
                return self._cast_split(nb, call_ids)
            with self._in_mujoco("rays"):
                self._sense.forward(call_ids, stage=_STAGE_POS)
            sd = self._sensordata[:nb]
            return np.stack([sd[:, self._sensor_adr[u]] for u in self.active_uavs], axis=1)
        return self._cast_rays(poses, c, s_)

    def _cast_rays(self, poses: np.ndarray, c: np.ndarray, s_: np.ndarray) -> np.ndarray:
        """``mj_ray`` for the ray backend: distances ``(B, U, n_rays)``, -1 for a miss.

        Only the rays of UAVs with some geom in reach are cast (:meth:`_cull`); the others
        would read a miss or a distance beyond the range, the same free fraction 1, so they
        read -1. Worlds are grouped by how many of their UAVs cast (one ``mj_ray`` call per
        group, the casting UAVs' rays first): every world's kinematics still run once, and a
        world where no UAV casts is skipped.
        ``c``, ``s_``: ``(B, U, 1)`` cosine and sine of the yaws.
        """
        nb, n_uav = poses.shape[:2]
        n_rays = len(self._offsets)
        co, so = self._cos_off, self._sin_off
        dist = np.full((nb, n_uav, n_rays), -1.0)
        self._show(slice(None), hulls=True)
        need = self._casts  # (B, U)
        count = need.sum(axis=1)
        order = np.argsort(~need, axis=1, kind="stable")  # casting UAVs first, in column order
        for k in range(1, n_uav + 1):
            rows = np.flatnonzero(count == k)
            if not len(rows):
                continue
            if k == n_uav:  # every UAV casts: no gather needed
                cols = None
                p, cc, ss = poses[rows], c[rows], s_[rows]
                z, body = self._ray_z, self._body_u
            else:
                cols = order[rows, :k]  # (W, k)
                p = poses[rows[:, None], cols]
                cc, ss = c[rows[:, None], cols], s_[rows[:, None], cols]
                z, body = self._ray_z[cols], self._body_u[cols]
            w = len(rows)
            pnt = np.empty((w, k, n_rays, 3))
            # (x and y one at a time: numpy copies a broadcast pair of numbers slowly)
            pnt[..., 0] = p[:, :, 0:1]
            pnt[..., 1] = p[:, :, 1:2]
            pnt[..., 2] = z[..., None]
            vec = np.zeros((w, k, n_rays, 3))
            # direction yaw + offset, by the angle-sum rule (2 trig calls a UAV, not 2 a ray)
            np.subtract(cc * co, ss * so, out=vec[..., 0])
            np.add(ss * co, cc * so, out=vec[..., 1])
            exclude = np.broadcast_to(body[..., None], (w, k, n_rays)).reshape(w, k * n_rays)
            with self._in_mujoco("rays"):
                d, _ = self._sense.ray(
                    pnt.reshape(w, k * n_rays, 3),
                    vec.reshape(w, k * n_rays, 3),
                    bodyexclude=exclude,
                    ids=rows.astype(np.int32),
                )
            d = d.reshape(w, k, n_rays)
            if cols is None:
                dist[rows] = d
            else:
                dist[rows[:, None], cols] = d
        return dist

    def _cast_split(self, nb: int, call_ids: np.ndarray | None) -> np.ndarray:
        """The rangefinders where several defenders fly: the attacker's readings from a pass
        with the defender hulls it may see, the defenders' from one without (a defender's
        lidar sees no UAV, §12), as the single env does."""
        with self._in_mujoco("rays"):
            self._sense.forward(call_ids, stage=_STAGE_POS)
        sd = self._sensordata[:nb]
        out = {"attacker": sd[:, self._sensor_adr["attacker"]].copy()}
        self._show(slice(None), hulls=False)
        with self._in_mujoco("rays"):
            self._sense.forward(call_ids, stage=_STAGE_POS)
        sd = self._sensordata[:nb]
        out.update({u: sd[:, self._sensor_adr[u]] for u in self.active_uavs[1:]})
        return np.stack([out[u] for u in self.active_uavs], axis=1)

    def _cull(self, poses: np.ndarray, cos_yaw: np.ndarray, sin_yaw: np.ndarray) -> None:
        """Which geoms each active UAV's rays can reach within its lidar range, per world.

        ``poses``: ``(B, U, 3)`` the active UAVs' (x, y, yaw), in :attr:`active_uavs` order;
        ``cos_yaw``, ``sin_yaw``: ``(B, U)`` of their yaws.
        Sets ``_d2`` and ``_near`` ``(U, B, n_obstacles)`` (squared distances to the obstacle
        centres, and which are in reach), ``_near_walls`` ``(U, B, 4)`` and ``_near_hulls``
        ``(B, n_hulls)`` (a hull in the attacker's reach, of a defender still flying);
        :meth:`_show` switches the geoms on for a call. (UAV-major, so that the union over
        UAVs is an element-wise or.)

        In reach means within range of the UAV *and*, when the field of view is below 180
        degrees, not wholly outside the fan between its first and last rays: a disc of radius
        ``rho`` that lies beyond one of the fan's edge lines by more than ``rho`` meets no ray,
        and a wall whose side lies farther than the fan reaches towards it neither (the
        extent of the fan along a direction is 1 when the fan holds that direction, else the
        larger of its edge rays'). The margin keeps every test conservative by far more than
        rounding.
        """
        a = self.config.arena
        margin = _CULL_MARGIN_KM
        by_uav = poses.transpose(1, 0, 2)  # (U, B, 3)
        x, y = by_uav[:, :, 0:1], by_uav[:, :, 1:2]
        dx = self._ox - x
        dy = self._oy - y
        d2 = dx * dx + dy * dy  # (U, B, n_obstacles)
        self._d2 = d2
        near = d2 <= self._reach2_u[:, None, :]
        x, y = x[:, :, 0], y[:, :, 0]
        gaps = (x - a.x_min_km, a.x_max_km - x, y - a.y_min_km, a.y_max_km - y)  # west .. north
        reach = self._reach_u[:, None]  # (U, 1)
        if self._fan is None:
            walls = [g <= reach for g in gaps]
        else:
            c, s_ = cos_yaw.T, sin_yaw.T  # (U, B)
            (c0, s0), (c1, s1) = self._fan
            fx, fy = c * c0 - s_ * s0, s_ * c0 + c * s0  # the first ray's direction
            lx, ly = c * c1 - s_ * s1, s_ * c1 + c * s1  # the last ray's
            rho = self._rho[None, None, :]
            # inward normals of the fan's edges: (-fy, fx) and (ly, -lx)
            near &= fx[..., None] * dy - fy[..., None] * dx >= -rho
            near &= ly[..., None] * dx - lx[..., None] * dy >= -rho
            rng = self._range_u  # (U, 1)
            walls = []
            # towards -x, +x, -y, +y: (n_first . e, n_last . e, e . first, e . last)
            for gap, (p0, p1, e0, e1) in zip(
                gaps,
                ((fy, -ly, -fx, -lx), (-fy, ly, fx, lx), (-fx, lx, -fy, -ly), (fx, -lx, fy, ly)),
                strict=True,
            ):
                ext = np.where((p0 >= 0.0) & (p1 >= 0.0), 1.0, np.maximum(e0, e1))
                walls.append((gap <= rng * ext + margin) | (gap <= margin))
        self._near = near
        self._near_walls = np.stack(walls, axis=2)
        self._near_hulls = None
        if self._hulls:  # a crashed defender's hull is gone (§12)
            d = poses[:, self._hull_cols, :2] - poses[:, :1, :2]  # (B, H, 2) from the attacker
            hx, hy = d[..., 0], d[..., 1]
            near_hull = hx * hx + hy * hy <= self._hull_reach2
            if self._fan is not None:
                rho_h = self._hull_rho
                near_hull &= fx[0][:, None] * hy - fy[0][:, None] * hx >= -rho_h
                near_hull &= ly[0][:, None] * hx - lx[0][:, None] * hy >= -rho_h
            if self._team:
                near_hull &= np.stack([self._alive_c[u] for u, _, _ in self._hulls], axis=1)
            self._near_hulls = near_hull
        if self.rays == "ray":  # which UAVs have anything in reach at all (B, U)
            casts = reduce_last(np.logical_or, near)
            for w in walls:
                casts |= w
            if self._near_hulls is not None:
                casts[0] |= reduce_last(np.logical_or, self._near_hulls)
            self._casts = casts.T

    def _show(self, cols: slice | np.ndarray, hulls: bool) -> None:
        """Switch on, per world, the geoms in reach of the UAVs ``cols`` (columns of
        :attr:`active_uavs`), the rest off (alpha 0, which rays skip); the defender hulls in
        the attacker's reach when ``hulls``, else none. Every reading a switched-off geom
        could give is at or beyond the range, i.e. "free", so the free fractions are exactly
        unchanged."""
        nb = len(self._ids)
        alpha = self._rgba[:nb, :, 3]
        alpha[:, self._obstacle_geoms] = np.any(self._near[cols], axis=0)
        alpha[:, self._wall_geoms] = np.any(self._near_walls[cols], axis=0)
        if self._near_hulls is not None:
            alpha[:, self._hull_geoms] = self._near_hulls if hulls else False

    def _refresh(self) -> None:
        """Rays, readouts and 11-number states of the active worlds (:func:`rules.observe_uavs`
        on every UAV at once: arrays ``(B, U, ...)``)."""
        dist = self._cast()
        uavs = self.active_uavs
        poses, vel = self._q, self._qv
        lidar = self.config.lidar
        key = None
        if lidar.noisy:  # each world's stream: (noise seed, episode label, step), §3.9
            ids = self._ids
            key = rules.stream_key(self.noise_seeds[ids], self.episode[ids], self._steps_c)
        pos = poses[:, :, :2]
        self._heading_u = rules.wrap_heading(poses[:, :, 2])
        self._speed_u = np.hypot(vel[:, :, 0], vel[:, :, 1])
        self._frac_u = rules.measured_fractions(dist, self._range_u, lidar, key, self._uav_index)
        self._pos = {u: pos[:, i] for i, u in enumerate(uavs)}
        target = rules.target_position(self.config)
        goals = np.empty_like(pos)
        for i, u in enumerate(uavs):
            goals[:, i] = rules.goal_position(u, self._pos, target)
        self._observed_u = rules.observe_uavs(
            pos,
            self._heading_u,
            self._speed_u,
            self._frac_u,
            goals,
            self._vmax_u,
            self._offsets,
            self.config,
        )
        state = self._observed_u.state
        self._state = {u: state[:, i] for i, u in enumerate(uavs)}

    def _compose(self) -> dict[str, np.ndarray]:
        """The observations of the current states (:func:`rules.defender_observations`: a
        defender's team part masks the crashed team-mates, §12), compact rows."""
        out = dict(self._state)
        if self._team:
            cols = self._defender_cols
            flying = np.stack([self._alive_c[d] for d in self.defenders], axis=1)
            obs = rules.defender_observations(
                self._observed_u.state[:, cols], self._q[:, cols, :2], flying, self.config
            )
            out.update({d: obs[:, i] for i, d in enumerate(self.defenders)})
        return out

    def _actions(self, actions: Any) -> dict[str, np.ndarray]:
        nb = len(self._ids)
        if not isinstance(actions, Mapping):
            if self.learner is None:
                raise ValueError(
                    f"task {self.task_name!r} has learners {list(self.learners)}: "
                    "pass actions as a dict {uav: (B, 2) array}"
                )
            actions = {self.learner: actions}
        if len(self.learners) > 1 and self.learner in actions:  # (B, N, 2): every defender
            rows = np.asarray(actions[self.learner], dtype=float)
            n = len(self.learners)
            if rows.shape[1:] != (n, 2):
                raise ValueError(
                    f"{self.learner} actions have shape {rows.shape}: expected ({nb}, {n}, 2) "
                    f"or ({self.n_worlds}, {n}, 2), a row per defender"
                )
            actions = {u: rows[:, i] for i, u in enumerate(self.learners)}
        out = {}
        for u in self.learners:
            if u not in actions:
                raise ValueError(f"actions lack {u!r}: need {list(self.learners)}")
            a = np.asarray(actions[u], dtype=float)
            if a.ndim == 1 and nb == 1:
                a = a[None]
            if a.shape == (self.n_worlds, 2) and nb != self.n_worlds:
                a = a[self._ids]
            if a.shape != (nb, 2):
                raise ValueError(
                    f"{u} actions have shape {a.shape}: expected ({nb}, 2) for the active "
                    f"worlds or ({self.n_worlds}, 2)"
                )
            out[u] = a
        out.update(fly_policies(self.opponents, self._obs, 4 + self.config.lidar.n_rays))
        for u, a in out.items():
            if not np.isfinite(a).all():
                rows = self._ids[~np.isfinite(a).all(axis=1)]
                raise ValueError(f"{u} actions are not finite in worlds {rows[:5].tolist()}")
        return out

    def step(self, actions: Any) -> BatchStep:
        """One control step of every active world; finished worlds are then dropped.

        ``actions``: ``(B, 2)`` rows for :attr:`active_ids` (or ``(N, 2)``), or ``{uav: ...}``.
        """
        ids = self._ids
        rewards, code, interceptor = self._advance(actions)
        for d in self.defenders:
            self.alive[d][ids] = self._alive_c[d]
        for u in self.active_uavs:
            self._obs_full[u][ids] = self._obs[u]
        for i, u in enumerate(self.active_uavs):
            self.returns[u][ids] = self._ret_c[:, i]
            for t in REWARD_TERMS:
                self.term_returns[u][t][ids] = self._terms_c[t][:, i]
        self.steps[ids] = self._steps_c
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
        ids = self._ids
        rewards, code, interceptor = self._advance(actions)
        flying = dict(self._alive_c) if self._team else None  # before _finish drops rows
        self._finish(code, interceptor)
        return CompactStep(ids, rewards, code, interceptor, flying)

    def flying(self) -> dict[str, np.ndarray]:
        """``{defender: (B,) bool}``: which defenders of the active worlds still fly (copies)."""
        return {d: self._alive_c[d].copy() for d in self.defenders}

    def states(self) -> dict[str, np.ndarray]:
        """``{uav: (B, n)}`` read-only views of the active worlds' observations (no copy)."""
        out = {}
        for u, s in self._obs.items():
            v = s.view()
            v.flags.writeable = False
            out[u] = v
        return out

    def _advance(self, actions: Any) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """Step the active worlds; returns their rewards, outcome codes and interceptors
        (compact rows)."""
        if len(self._ids) == 0:
            raise RuntimeError("every world is done: call reset()")
        acts = self._actions(actions)
        uavs = self.active_uavs
        u_all = np.stack([acts[u] for u in uavs], axis=1)  # (B, U, 2)
        accel, turn = rules.scale_action(u_all, self._accel_u, self._turn_u)
        if self.model_name == "dynamic":
            self._dyn_advance(
                {u: accel[:, i] for i, u in enumerate(uavs)},
                {u: turn[:, i] for i, u in enumerate(uavs)},
            )
        else:
            # as KinematicModel.advance and UavPhysics.write_state
            poses = self._q
            x, y, hd, v = kinematic_step(
                poses[:, :, 0],
                poses[:, :, 1],
                self._heading_u,
                self._speed_u,
                accel,
                turn,
                self._dt,
                self._vmax_u,
                self._accel_u,
                self._turn_u,
            )
            self._q = np.stack([x, y, hd], axis=-1)
            self._qv = np.stack([v * np.cos(hd), v * np.sin(hd), turn], axis=-1)
        self._steps_c += 1
        self._refresh()
        # broadphase of the obstacle test: the rows with a centre within radius + margin
        maybe = reduce_last(np.logical_or, self._d2 <= self._hit2)  # (U, B)
        maybe_hit = {u: maybe[i] for i, u in enumerate(uavs)}
        alive = self._alive_c  # the defenders flying before this step
        ev = rules.events(
            self._pos,
            self._obstacles,
            self.config,
            self.early_end,
            self._steps_c,
            maybe_hit,
            alive if self._team else None,
        )
        code = ev.code
        w = self.config.reward
        sparse = rules.team_sparse_rewards(ev, alive, w)
        o = self._observed_u
        rr = rules.reward(
            self._goal_distance_u,
            o.goal_distance,
            self._frac_u,
            self._speed_u,
            self._vmax_u,
            o.optimal_offset,
            np.stack([sparse[u] for u in uavs], axis=1),
            w,
        )
        self._goal_distance_u = o.goal_distance
        total, parts = rr.total, rr.parts
        all_alive = not self._team or all(a.all() for a in alive.values())
        if not all_alive:  # a crashed defender earns nothing more (§12)
            live = np.stack([alive.get(u, np.ones(len(code), bool)) for u in uavs], axis=1)
            total = np.where(live, total, 0.0)
            parts = {t: np.where(live, p, 0.0) for t, p in parts.items()}
        self._ret_c += total
        for t in REWARD_TERMS:
            self._terms_c[t] += parts[t]
        rewards = {u: total[:, i] for i, u in enumerate(uavs)}
        if self._team:
            self._alive_c = {d: alive[d] & ~ev.crashed[d] for d in self.defenders}
            new = self._compose()
            if not all_alive:  # a crashed defender's observation stays its last
                new = {
                    u: np.where(alive[u][:, None], o, self._obs[u]) if u in alive else o
                    for u, o in new.items()
                }
            self._obs = new
        else:
            self._obs = dict(self._state)
        return rewards, code, ev.interceptor

    def _finish(self, code: np.ndarray, interceptor: np.ndarray) -> None:
        """Record the worlds that ended in the full arrays and drop them from the compact ones."""
        finished = code != RUNNING
        if not finished.any():
            return
        ids = self._ids[finished]
        self.outcome[ids] = code[finished]
        self.done[ids] = True
        self.steps[ids] = self._steps_c[finished]
        self.interceptor[ids] = interceptor[finished]
        if self._team:
            for d in self.defenders:
                self.alive[d][ids] = self._alive_c[d][finished]
        for i, u in enumerate(self.active_uavs):
            self.returns[u][ids] = self._ret_c[finished, i]
            self._obs_full[u][ids] = self._obs[u][finished]
            for t in REWARD_TERMS:
                self.term_returns[u][t][ids] = self._terms_c[t][finished, i]
        keep = ~finished
        self._ret_c = self._ret_c[keep]
        self._terms_c = {t: v[keep] for t, v in self._terms_c.items()}
        self._goal_distance_u = self._goal_distance_u[keep]
        self._heading_u, self._speed_u = self._heading_u[keep], self._speed_u[keep]
        self._q, self._qv = self._q[keep], self._qv[keep]
        self._ids = self._ids[keep]
        self._obstacles = self._obstacles[keep]
        self._mocap = self._mocap[keep]
        self._ox, self._oy = self._ox[keep], self._oy[keep]
        self._steps_c = self._steps_c[keep]
        # the other readouts of _refresh are recomputed before their next use; heading and
        # speed are inputs of the kinematic step
        for store in (
            self._act,
            self._warm,
            self._state,
            self._obs,
            self._alive_c,
        ):
            for u in list(store):
                store[u] = store[u][keep]
        # keep active world i in sensing simulation i
        self._sense_mocap[: len(self._ids)] = self._mocap


def fly_policies(
    policies: Mapping[str, Policy], obs: Mapping[str, np.ndarray], state_size: int
) -> dict[str, np.ndarray]:
    """Actions ``{uav: (B, 2)}`` of frozen policies on the UAVs' observations ``{uav: (B, n)}``.

    UAVs that share a policy (the N defenders of a side) are flown by one call on their rows
    stacked; each policy gets its ``obs_dim`` first numbers of an observation, or the
    ``state_size``-number state (:func:`uavmj.tasks.task.frozen_action`).
    """
    groups: dict[int, list[str]] = {}
    for u, p in policies.items():
        groups.setdefault(id(p), []).append(u)
    out = {}
    for uavs in groups.values():
        policy = policies[uavs[0]]
        n = getattr(policy, "obs_dim", state_size)
        rows = [np.ascontiguousarray(obs[u][:, :n]) for u in uavs]
        x = rows[0] if len(rows) == 1 else np.concatenate(rows)
        a = np.asarray(policy(x), dtype=float).reshape(len(x), 2)
        nb = len(rows[0])
        for i, u in enumerate(uavs):
            out[u] = a[i * nb : (i + 1) * nb]
    return out


def _as_slice(ids: np.ndarray) -> slice | np.ndarray:
    """``ids`` as a slice when they are consecutive (faster indexing), else unchanged."""
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


def _start_tuple(s: UavStart) -> tuple[float, float, float, float]:
    return (s.x, s.y, s.heading, s.speed)
