"""N worlds of one task stepped together, for fast Monte Carlo evaluation.

:class:`BatchEnv` runs ``n_worlds`` episodes of ``stage1``, ``stage2``, ``stage3`` or ``duel``
at once: batched observations out, batched actions in, a termination mask and an outcome code
per world. Finished worlds drop out of every later computation (the active set is compacted).
The rules are those of the single-environment task (:class:`uavmj.tasks.UavTask`): the same
:func:`uavmj.sim.models.kinematic_step`, the same MuJoCo ray casting, and :mod:`uavmj.tasks.rules`
and :func:`uavmj.sim.outcomes.classify` applied to arrays. World ``k`` reproduces the single-env
episode with the same scenario and actions (``tests/test_batch.py``).
:func:`run_episodes` drives whole evaluations (one policy call per step on a batch).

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
  the single env, slower). Geoms beyond every UAV's lidar range are switched off per world first
  (a broadphase that changes no reading below the range, hence no free fraction).

>>> from uavmj.batch import run_episodes
>>> from uavmj.tasks.heuristics import optimal_heading_attacker
>>> res = run_episodes("stage1", optimal_heading_attacker(), 100, seed=0, progress=False)
>>> sum(res["outcomes"].values())
100
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import sys
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import mujoco.batch
import numpy as np

from uavmj.sim import names
from uavmj.sim.config import Config, replace
from uavmj.sim.lidar import TWO_PI, optimal_ray, ray_fractions
from uavmj.sim.models import kinematic_step
from uavmj.sim.outcomes import CODE, OUTCOMES, RUNNING, classify
from uavmj.sim.scenarios import (
    Scenario,
    ScenarioError,
    episode_scenario,
    load_scenarios,
    parse_scenario,
)
from uavmj.sim.world import lidar_offsets_rad, world_xml
from uavmj.tasks import rules
from uavmj.tasks.stages import stage_spec

__all__ = [
    "BatchEnv",
    "BatchStep",
    "RAY_BACKENDS",
    "episode_scenario",
    "evaluate_batched",
    "run_episodes",
]

Policy = Callable[[np.ndarray], np.ndarray]
#: ``"sensor"``: the world's rangefinder sensors (bit-identical to the single env);
#: ``"ray"``: ``mj_ray`` on the same geoms from the same poses, kinematics only (faster; ray
#: directions from numpy, so distances agree to about 1e-9 km at grazing incidence).
RAY_BACKENDS = ("sensor", "ray")
_STAGE_POS = int(mujoco.mjtStage.mjSTAGE_POS)
#: Geoms farther than range + this from a UAV are skipped by its rays (km; far above rounding).
_CULL_MARGIN_KM = 1e-6
#: Worlds a worker of run_episodes should have at least before a second worker is used.
_MIN_WORKER_BATCH = 1000
#: UAV bodies per MuJoCo simulation of the packed dynamics model (fastest measured here).
_UAVS_PER_SIM = 12


class BatchStep(NamedTuple):
    """What :meth:`BatchEnv.step` returns; every array has one row per world (``n_worlds``)."""

    obs: dict[str, np.ndarray]  # uav -> (N, 11): state after the step (final state once done)
    reward: np.ndarray | dict[str, np.ndarray]  # (N,) learner's, or uav -> (N,) in the duel
    done: np.ndarray  # (N,) bool: the episode has ended (now or earlier)
    outcome: np.ndarray  # (N,) int: code of uavmj.sim.outcomes.OUTCOMES, RUNNING (-1) while running


# ------------------------------------------------------------------------------- scenarios


def _scenario_list(scenarios: Any) -> list[Scenario] | None:
    if scenarios is None:
        return None
    if isinstance(scenarios, Scenario):
        out = [scenarios]
    elif isinstance(scenarios, Mapping):
        out = [parse_scenario(dict(scenarios))]
    elif isinstance(scenarios, (str, Path)):
        out = load_scenarios(scenarios)
    else:
        out = [s if isinstance(s, Scenario) else parse_scenario(dict(s)) for s in scenarios]
    if not out:
        raise ScenarioError("scenarios is empty")
    first = out[0].radii_km
    for k, sc in enumerate(out):
        if sc.radii_km != first:
            raise ScenarioError(
                f"scenario {k + 1} has obstacle radii {list(sc.radii_km)} but scenario 1 has "
                f"{list(first)}: one batch needs one set of radii"
            )
    return out


# ---------------------------------------------------------------------------------- models
def _sensing_model(
    config: Config,
    radii: tuple[float, ...],
    active: tuple[str, ...],
    defender_visible: bool,
    rays: str,
) -> mujoco.MjModel:
    """The world MJCF with only what the rays can see (and, for ``"sensor"``, the rangefinders).

    Removed: inactive UAVs (parked and invisible in the single env), actuators, cameras,
    lights, the ground plane (parallel to the rays), the UAV visuals (above the ray plane) and
    the attacker's hull (never visible, DESIGN 3.7); with ``rays="ray"`` also every UAV body
    but a visible defender's hull, and all sites and sensors (rays are cast from the poses).
    Rays never hit any of these, so readings are those of the full model.
    """
    spec = mujoco.MjSpec.from_string(world_xml(config, radii))
    keep = set(active)
    if rays == "ray":
        keep = {"defender"} if defender_visible and "defender" in active else set()
    for body in list(spec.worldbody.bodies):
        if body.name in names.UAVS and body.name not in keep:
            spec.delete(body)
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    for el in list(spec.worldbody.cameras) + list(spec.worldbody.lights):
        spec.delete(el)
    spec.delete(spec.geom(names.GROUND))
    if rays == "ray":
        for site in list(spec.sites):
            spec.delete(site)
        for sensor in list(spec.sensors):
            spec.delete(sensor)
    for uav in keep:
        spec.delete(spec.geom(names.visual_geom(uav)))
        if rays != "ray":
            spec.delete(spec.site(names.thrust_site(uav)))
        if uav == "attacker":
            spec.delete(spec.geom(names.hull_geom(uav)))
        else:
            spec.geom(names.hull_geom(uav)).rgba[3] = 1.0 if defender_visible else 0.0
    # Rays read a geom's alpha from its material when it has one: drop the materials so that
    # per-world geom_rgba can switch far geoms off (BatchEnv._cull).
    for geom in spec.geoms:
        geom.material = ""
    return spec.compile()


def _is_dead_actuator(a: ET.Element) -> bool:
    """A ``general`` actuator without dynamics whose gain and bias are all zero: force 0."""

    def zeros(key: str) -> bool:
        return all(float(v) == 0.0 for v in a.get(key, "0").split())

    return (
        a.tag == "general"
        and a.get("dyntype", "none") == "none"
        and a.get("gaintype", "fixed") == "fixed"
        and a.get("biastype", "none") in ("none", "affine")
        and zeros("gainprm")
        and zeros("biasprm")
    )


#: Pipeline stages the packed dynamics model has nothing for (no constraints, sensors, springs,
#: joint dampers, collisions): skipping them changes no number.
_DYN_DISABLE = (
    mujoco.mjtDisableBit.mjDSBL_CONSTRAINT,
    mujoco.mjtDisableBit.mjDSBL_SENSOR,
    mujoco.mjtDisableBit.mjDSBL_SPRING,
    mujoco.mjtDisableBit.mjDSBL_DAMPER,
    mujoco.mjtDisableBit.mjDSBL_WARMSTART,
    mujoco.mjtDisableBit.mjDSBL_MIDPHASE,
)


def _packed_dynamics_model(config: Config, active: tuple[str, ...], pack: int) -> mujoco.MjModel:
    """``pack`` copies of the active UAVs' bodies, joints and actuators, named ``w<k>_<name>``.

    Each copy is an independent kinematic tree (no contacts, no gravity), so MuJoCo computes each
    one with the same arithmetic as in the full world model: trajectories are bit-identical
    (``tests/test_batch.py``). Actuators that can only produce zero force (the drag servo when
    ``dynamics.drag_per_s = 0``) and pipeline stages the model has nothing for are left out.
    """
    root = ET.fromstring(world_xml(config))
    world = root.find("worldbody")
    bodies = {b.get("name"): b for b in world.findall("body")}
    for child in list(world):
        world.remove(child)
    root.remove(root.find("sensor"))
    actuators = root.find("actuator")
    templates = list(actuators)
    for a in templates:
        actuators.remove(a)
    templates = [a for a in templates if not _is_dead_actuator(a)]
    for k in range(pack):
        for uav in active:
            body = copy.deepcopy(bodies[uav])
            for el in list(body):
                if el.tag == "geom" or (
                    el.tag == "site" and el.get("name") != names.thrust_site(uav)
                ):
                    body.remove(el)
            for el in body.iter():
                if "name" in el.attrib:
                    el.set("name", f"w{k}_{el.get('name')}")
            world.append(body)
            for a in templates:
                ref = a.get("site") or a.get("joint")
                if ref in (names.thrust_site(uav), names.joint_yaw(uav)):
                    a2 = copy.deepcopy(a)
                    for key in ("name", "site", "joint"):
                        if key in a2.attrib:
                            a2.set(key, f"w{k}_{a2.get(key)}")
                    actuators.append(a2)
    model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    model.opt.jacobian = int(mujoco.mjtJacobian.mjJAC_SPARSE)
    for flag in _DYN_DISABLE:
        model.opt.disableflags |= int(flag)
    return model


def _default_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _task_settings(task_name: str, config: Config, opponent: Callable | None):
    from uavmj.tasks import make_task

    task = make_task(task_name, config=config, seed=0, opponent=opponent)
    return task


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
      opponent: frozen policy of the other UAV in stage2 / stage3 (default the scripted pilot),
        called once per step on the ``(B, 11)`` states of the active worlds.
      nthread: MuJoCo threads (default: the CPUs this process may use).
      rays: ray backend, one of :data:`RAY_BACKENDS`.
      pack: worlds per MuJoCo simulation of the dynamic model (default: 12 UAVs per simulation,
        the fastest measured here; more make the dense per-actuator work grow).

    Actions are ``(B, 2)`` arrays in [-1, 1] (one row per active world, in
    :attr:`active_ids` order; ``(n_worlds, 2)`` is accepted too) for the single learner, or a
    dict ``{uav: array}`` (required in the duel).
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
        self.early_end: bool = task.early_end
        self.attacker_sees_defender = task.attacker_sees_defender
        self.learner: str | None = task.learner
        self.nthread = int(nthread or _default_threads())
        self._scenarios = _scenario_list(scenarios)
        radii = (
            self._scenarios[0].radii_km
            if self._scenarios
            else tuple(sorted(config.obstacles.radii_km))
        )
        self._radii_key = tuple(float(r) for r in radii)

        # The sensing model: obstacles as mocap bodies, one row of mocap_pos per world.
        defender_visible = self.attacker_sees_defender and "defender" in self.active_uavs
        self.sense_model = _sensing_model(
            config, self._radii_key, self.active_uavs, defender_visible, rays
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
        self._limits = {
            u: (
                config.uav(u).max_accel_kmps2,
                config.uav(u).max_turn_rate_radps,
                config.uav(u).max_speed_kmps,
                config.uav(u).lidar_range_km,
            )
            for u in self.active_uavs
        }
        self._target = np.array([config.target.x_km, config.target.y_km])
        self._arange = np.arange(self.n_worlds, dtype=np.int32)
        # Broadphase: a geom that no ray of a world can reach within the lidar range is switched
        # off for that world (alpha 0, which rays skip). Every reading it could give is at or
        # beyond the range, i.e. "free", so the free fractions are exactly unchanged.
        self._rgba = self._sense.expand("geom_rgba")
        self._obstacle_geoms = np.array(
            [m.geom(names.obstacle_geom(k)).id for k in range(m.nmocap)]
        )
        self._wall_geoms = _as_slice(np.array([m.geom(w).id for w in names.WALLS]))
        self._obstacle_geoms = _as_slice(self._obstacle_geoms)
        self._hull = None
        if defender_visible:
            g = m.geom(names.hull_geom("defender")).id
            self._hull = (g, float(m.geom_size[g, 0]))
        margin = _CULL_MARGIN_KM
        self._hit2 = (self._radii + margin) ** 2
        self._reach2 = {
            u: (self._limits[u][3] + self._radii + margin) ** 2 for u in self.active_uavs
        }
        nr = len(self.active_uavs) * n_rays
        self._pnt = np.zeros((self.n_worlds, nr, 3))
        self._pnt[:, :, 2] = h
        self._vec = np.zeros((self.n_worlds, nr, 3))
        self._exclude = np.repeat(
            np.array([self._body[u] for u in self.active_uavs], dtype=np.int32), n_rays
        )

        if self.model_name == "dynamic":
            self._setup_dynamics(pack)

        n = self.n_worlds
        self._obs_full = {u: np.zeros((n, 4 + n_rays)) for u in self.active_uavs}
        self.done = np.ones(n, dtype=bool)
        self.outcome = np.full(n, RUNNING, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.returns = {u: np.zeros(n) for u in self.active_uavs}
        self.episode = np.full(n, -1, dtype=np.int64)
        self._ids = np.zeros(0, dtype=np.int32)
        self.obstacles = np.zeros((n, m.nmocap, 3))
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
        dm = _packed_dynamics_model(self.config, active, self.pack)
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
        for i, u in enumerate(active):
            qpos[:nb, i] = self._qpos[u]
            qvel[:nb, i] = self._qvel[u]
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
        for i, u in enumerate(active):
            self._qpos[u] = qpos[:nb, i].copy()
            self._qvel[u] = qvel[:nb, i].copy()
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
        """``{uav: (B, 11)}`` current states of the active worlds, in :attr:`active_ids` order."""
        return {u: s.copy() for u, s in self._state.items()}

    def observation(self) -> dict[str, np.ndarray]:
        """``{uav: (N, 11)}`` every world's latest state (finished worlds: the final one)."""
        return {u: o.copy() for u, o in self._obs_full.items()}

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
        nb = len(eps)
        cfg = self.config
        scs = [self.scenario(e) for e in eps]
        obstacles = np.stack([sc.sorted_obstacles() for sc in scs])
        self.episode[:] = -1
        self.episode[:nb] = eps
        self.done[:] = True
        self.done[:nb] = False
        self.outcome[:] = RUNNING
        self.steps[:] = 0
        for u in self.active_uavs:
            self.returns[u][:] = 0.0
            self._obs_full[u][:] = 0.0
        self._ids = np.arange(nb, dtype=np.int32)
        self.obstacles[:] = 0.0
        self.obstacles[:nb, :, :2] = obstacles[:, :, :2]
        self.obstacles[:nb, :, 2] = self._radii
        self._mocap = np.zeros((nb, self.sense_model.nmocap, 3))
        self._mocap[:, :, :2] = obstacles[:, :, :2]
        self._sense_mocap[:nb] = self._mocap
        self._ox = np.ascontiguousarray(self._mocap[:, :, 0])
        self._oy = np.ascontiguousarray(self._mocap[:, :, 1])
        self._obstacles = self.obstacles[:nb].copy()
        self._steps_c = np.zeros(nb, dtype=np.int64)
        self._ret_c = {u: np.zeros(nb) for u in self.active_uavs}

        self._qpos, self._qvel, self._act, self._warm = {}, {}, {}, {}
        for u in self.active_uavs:
            st = np.array([[*_start_tuple(sc, u, cfg)] for sc in scs])  # (nb, 4) x y heading v
            x, y, hd, v = st.T
            self._qpos[u] = np.stack([x, y, hd], axis=-1)
            # as UavPhysics.write_state: velocity along the heading, turn rate 0
            self._qvel[u] = np.stack([v * np.cos(hd), v * np.sin(hd), np.zeros(nb)], axis=-1)
            if self.model_name == "dynamic":
                lo, hi = self._actrange[u]
                self._act[u] = np.minimum(np.maximum(v, lo), hi)
                self._warm[u] = np.zeros((nb, 3))
        # The goal distance at the start (UavTask.initialize_episode).
        self._goal_distance = {}
        pos = {u: self._qpos[u][:, :2] for u in self.active_uavs}
        for u in self.active_uavs:
            self._goal_distance[u] = rules.distance(pos[u], self._goal(u, pos))
        self._refresh()
        for u in self.active_uavs:
            self._obs_full[u][:nb] = self._state[u]
        return self.observation()

    # ------------------------------------------------------------------------------ step
    def _goal(self, uav: str, pos: dict[str, np.ndarray]) -> np.ndarray:
        if uav == "attacker":
            return self._target
        return pos["attacker"]

    def _cast(self) -> dict[str, np.ndarray]:
        """Rangefinder distances ``{uav: (B, n_rays)}`` at the current poses (km; -1: miss).

        Active world ``i`` (compact row) lives in sensing simulation ``i``.
        """
        nb = len(self._ids)
        call_ids = None if nb == self.n_worlds else self._arange[:nb]
        for u, a in self._qadr.items():
            self._sense_qpos[:nb, a : a + 3] = self._qpos[u]
        self._cull()
        if self.rays == "sensor":
            with self._in_mujoco("rays"):
                self._sense.forward(call_ids, stage=_STAGE_POS)
            sd = self._sensordata[:nb]
            return {u: sd[:, self._sensor_adr[u]] for u in self.active_uavs}
        n_rays = len(self._offsets)
        pnt, vec = self._pnt[:nb], self._vec[:nb]
        co, so = self._cos_off, self._sin_off
        for i, u in enumerate(self.active_uavs):
            sl = slice(i * n_rays, (i + 1) * n_rays)
            q = self._qpos[u]
            pnt[:, sl, :2] = q[:, None, :2]
            # direction yaw + offset, by the angle-sum rule (2 trig calls a UAV, not 2 a ray)
            c, s_ = np.cos(q[:, 2:3]), np.sin(q[:, 2:3])
            np.subtract(c * co, s_ * so, out=vec[:, sl, 0])
            np.add(s_ * co, c * so, out=vec[:, sl, 1])
        with self._in_mujoco("rays"):
            dist, _ = self._sense.ray(pnt, vec, bodyexclude=self._exclude, ids=call_ids)
        return {u: dist[:, i * n_rays : (i + 1) * n_rays] for i, u in enumerate(self.active_uavs)}

    def _cull(self) -> None:
        """Switch off, per world, the geoms beyond every active UAV's lidar range."""
        nb = len(self._ids)
        a = self.config.arena
        near = np.zeros((nb, len(self._radii)), dtype=bool)
        walls = np.zeros((nb, 4), dtype=bool)
        self._d2 = {}
        for u in self.active_uavs:
            q = self._qpos[u]
            dx = self._ox - q[:, 0:1]
            dy = self._oy - q[:, 1:2]
            d2 = dx * dx + dy * dy
            self._d2[u] = d2
            near |= d2 <= self._reach2[u]
            reach = self._limits[u][3] + _CULL_MARGIN_KM
            walls[:, 0] |= q[:, 0] - a.x_min_km <= reach
            walls[:, 1] |= a.x_max_km - q[:, 0] <= reach
            walls[:, 2] |= q[:, 1] - a.y_min_km <= reach
            walls[:, 3] |= a.y_max_km - q[:, 1] <= reach
        alpha = self._rgba[:nb, :, 3]
        alpha[:, self._obstacle_geoms] = near
        alpha[:, self._wall_geoms] = walls
        if self._hull is not None:
            g, r = self._hull
            reach = self._limits["attacker"][3] + r + _CULL_MARGIN_KM
            d = self._qpos["attacker"][:, :2] - self._qpos["defender"][:, :2]
            alpha[:, g] = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= reach * reach

    def _refresh(self) -> None:
        """Rays, readouts and 11-number states of the active worlds (UavTask._refresh)."""
        dist = self._cast()
        arena = self.config.arena
        self._pos, self._heading, self._speed, self._frac, self._opt_offset = {}, {}, {}, {}, {}
        self._state = {}
        for u in self.active_uavs:
            q, qv = self._qpos[u], self._qvel[u]
            self._pos[u] = q[:, :2]
            # as UavPhysics.heading and .speed
            heading = np.mod(q[:, 2], TWO_PI)
            heading[heading >= TWO_PI] = 0.0
            self._heading[u] = heading
            self._speed[u] = np.hypot(qv[:, 0], qv[:, 1])
        for u in self.active_uavs:
            frac = ray_fractions(dist[u], self._limits[u][3])
            opt = optimal_ray(
                frac, self._heading[u], self._pos[u], self._goal(u, self._pos), self._offsets
            )
            self._frac[u] = frac
            self._opt_offset[u] = self._offsets[opt]
            self._state[u] = rules.uav_state(
                self._pos[u],
                self._heading[u],
                self._speed[u],
                frac,
                opt,
                arena.x_max_km,
                arena.y_max_km,
                self._limits[u][2],
            )

    def _actions(self, actions: Any) -> dict[str, np.ndarray]:
        nb = len(self._ids)
        if not isinstance(actions, Mapping):
            if self.learner is None:
                raise ValueError(
                    f"task {self.task_name!r} has learners {list(self.learners)}: "
                    "pass actions as a dict {uav: (B, 2) array}"
                )
            actions = {self.learner: actions}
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
        for u, policy in self.opponents.items():
            out[u] = np.asarray(policy(self._state[u].copy()), dtype=float).reshape(nb, 2)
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
        rewards, code = self._advance(actions)
        for u in self.active_uavs:
            self._obs_full[u][ids] = self._state[u]
            self.returns[u][ids] = self._ret_c[u]
        self.steps[ids] = self._steps_c
        reward_full = {}
        for u in self.learners:
            full = np.zeros(self.n_worlds)
            full[ids] = rewards[u]
            reward_full[u] = full
        self._finish(code)
        reward = reward_full[self.learner] if self.learner else reward_full
        return BatchStep(self.observation(), reward, self.done.copy(), self.outcome.copy())

    def _advance(self, actions: Any) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Step the active worlds; returns their rewards and outcome codes (compact rows)."""
        if len(self._ids) == 0:
            raise RuntimeError("every world is done: call reset()")
        acts = self._actions(actions)
        accel, turn = {}, {}
        for u in self.active_uavs:
            a_max, w_max, _, _ = self._limits[u]
            # as UavPhysics.set_action / set_command
            uu = np.clip(acts[u], -1.0, 1.0)
            accel[u] = np.clip(uu[:, 0] * a_max, -a_max, a_max)
            turn[u] = np.clip(uu[:, 1] * w_max, -w_max, w_max)
        if self.model_name == "dynamic":
            self._dyn_advance(accel, turn)
        else:
            for u in self.active_uavs:
                a_max, w_max, v_max, _ = self._limits[u]
                # as KinematicModel.advance and UavPhysics.write_state
                x, y, hd, v = kinematic_step(
                    self._qpos[u][:, 0],
                    self._qpos[u][:, 1],
                    self._heading[u],
                    self._speed[u],
                    accel[u],
                    turn[u],
                    self._dt,
                    v_max,
                    a_max,
                    w_max,
                )
                q = np.empty((len(x), 3))
                q[:, 0], q[:, 1], q[:, 2] = x, y, hd
                qv = np.empty((len(x), 3))
                qv[:, 0], qv[:, 1] = v * np.cos(hd), v * np.sin(hd)
                qv[:, 2] = turn[u]
                self._qpos[u], self._qvel[u] = q, qv
        self._steps_c += 1
        self._refresh()
        code = self._event_code()
        code[(code == RUNNING) & (self._steps_c >= self.config.sim.max_steps)] = CODE["timeout"]
        sparse = dict(zip(names.UAVS, rules.sparse_rewards(code, self.config.reward), strict=True))
        w = self.config.reward
        rewards = {}
        for u in self.active_uavs:
            d_now = rules.distance(self._pos[u], self._goal(u, self._pos))
            parts = rules.guided_terms(
                self._goal_distance[u],
                d_now,
                self._frac[u],
                self._speed[u],
                self._limits[u][2],
                self._opt_offset[u],
            )
            self._goal_distance[u] = d_now
            weighted = parts.weighted(w, sparse[u])
            r = 0.0  # summed in UavTask.after_step's order
            for k in rules.REWARD_TERMS:
                r = r + weighted[k]
            rewards[u] = r
            self._ret_c[u] += r
        return rewards, code

    def _event_code(self) -> np.ndarray:
        """UavTask._event_code on arrays: the first event in OUTCOMES order, or RUNNING."""
        cfg = self.config
        nb = len(self._ids)
        a_in = "attacker" in self.active_uavs
        d_in = "defender" in self.active_uavs
        false = np.zeros(nb, dtype=bool)
        pos = self._pos
        a_target = d_target = None
        a_out = a_hit = reached = d_out = d_hit = intercepted = passed = false
        if a_in:
            a_target = rules.distance(pos["attacker"], self._target)
            a_out = rules.out_of_bounds(pos["attacker"], cfg)
            a_hit = self._hit_obstacle("attacker")
            reached = a_target <= cfg.target.radius_km
        if d_in:
            d_target = rules.distance(pos["defender"], self._target)
            d_out = rules.out_of_bounds(pos["defender"], cfg)
            d_hit = self._hit_obstacle("defender")
        if a_in and d_in:
            d_uavs = rules.distance(pos["attacker"], pos["defender"])
            intercepted = d_uavs <= cfg.target.kill_radius_km
            if self.early_end:
                passed = a_target < d_target
        return classify(a_out, a_hit, d_out, d_hit, intercepted, reached, passed)

    def _hit_obstacle(self, uav: str) -> np.ndarray:
        """rules.hit_obstacle, evaluated only where a centre is within radius + margin."""
        maybe = np.any(self._d2[uav] <= self._hit2, axis=1)
        hit = np.zeros(len(maybe), dtype=bool)
        if maybe.any():
            hit[maybe] = rules.hit_obstacle(self._pos[uav][maybe], self._obstacles[maybe])
        return hit

    def _finish(self, code: np.ndarray) -> None:
        """Record the worlds that ended in the full arrays and drop them from the compact ones."""
        finished = code != RUNNING
        if not finished.any():
            return
        ids = self._ids[finished]
        self.outcome[ids] = code[finished]
        self.done[ids] = True
        self.steps[ids] = self._steps_c[finished]
        for u in self.active_uavs:
            self.returns[u][ids] = self._ret_c[u][finished]
            self._obs_full[u][ids] = self._state[u][finished]
        keep = ~finished
        self._ids = self._ids[keep]
        self._obstacles = self._obstacles[keep]
        self._mocap = self._mocap[keep]
        self._ox, self._oy = self._ox[keep], self._oy[keep]
        self._steps_c = self._steps_c[keep]
        for store in (
            self._qpos,
            self._qvel,
            self._act,
            self._warm,
            self._goal_distance,
            self._pos,
            self._heading,
            self._speed,
            self._frac,
            self._opt_offset,
            self._state,
            self._ret_c,
        ):
            for u in list(store):
                store[u] = store[u][keep]
        # keep active world i in sensing simulation i
        self._sense_mocap[: len(self._ids)] = self._mocap


def _as_slice(ids: np.ndarray) -> slice | np.ndarray:
    """``ids`` as a slice when they are consecutive (faster indexing), else unchanged."""
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


def _start_tuple(sc: Scenario, uav: str, config: Config) -> tuple[float, float, float, float]:
    s = sc.start(uav, config)
    return (s.x, s.y, s.heading, s.speed)


# ------------------------------------------------------------------------------- the driver
def _policies(env: BatchEnv, policy: Any) -> dict[str, Policy]:
    if isinstance(policy, Mapping):
        missing = [u for u in env.learners if u not in policy]
        if missing:
            raise ValueError(
                f"policies lack {missing}: task {env.task_name!r} needs {list(env.learners)}"
            )
        return {u: policy[u] for u in env.learners}
    if env.learner is None:
        raise ValueError(
            f"task {env.task_name!r} has learners {list(env.learners)}: pass a dict of policies"
        )
    return {env.learner: policy}


def run_episodes(
    task_name: str,
    policy: Policy | Mapping[str, Policy],
    n_episodes: int,
    *,
    model: str | None = "kinematic",
    config: Config | None = None,
    seed: int = 0,
    scenarios: Any = None,
    opponent: Callable | None = None,
    batch_size: int | None = None,
    progress: bool = True,
    nthread: int | None = None,
    workers: int | None = None,
    rays: str = "ray",
    pack: int | None = None,
) -> dict[str, Any]:
    """Run ``n_episodes`` episodes of ``task_name`` in batches and count the outcomes.

    Episode ``e`` plays scenario ``e % len(scenarios)`` or the layout sampled from
    ``(seed, e)``, whatever the batch size and worker count, so every policy pair meets the same
    layouts.

    Args:
      policy: a callable ``(B, 11) -> (B, 2)`` for the learner, called once per step on the
        active worlds of a worker's batch, or ``{uav: callable}`` (required in the duel).
      batch_size: worlds stepped together, over all workers (default ``min(n_episodes, 10000)``).
      nthread: CPU threads in all (default: the CPUs this process may use).
      workers: Python threads, each stepping its own :class:`BatchEnv` of ``batch_size /
        workers`` worlds with ``nthread / workers`` MuJoCo threads, so that numpy work and
        MuJoCo work of different worlds overlap (default 2 when there are 2 CPUs and at least
        2000 worlds, else 1). With more
        than one worker the policy is called from several threads: it must be thread-safe
        (numpy functions and torch modules in ``no_grad`` are); pass ``workers=1`` otherwise.
      Other arguments as :class:`BatchEnv`.

    Returns:
      dict with ``task``, ``model``, ``n_episodes``, ``outcomes`` (label -> count, every label of
      :data:`uavmj.sim.outcomes.OUTCOMES`), ``outcome_codes`` ``(n,)``, ``lengths`` ``(n,)``,
      ``returns`` (uav -> ``(n,)``), ``env_steps`` (sum of lengths), ``wall_seconds``,
      ``env_steps_per_s``, ``batch_size``, ``workers`` and ``mujoco_seconds`` (``physics`` and
      ``rays``: wall seconds inside MuJoCo's C calls, summed over the workers, whose threads
      ran ``workers * wall_seconds`` in all).
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes = {n_episodes} must be >= 1")
    t_start = time.perf_counter()
    nthread = int(nthread or _default_threads())
    size = min(int(batch_size or 10_000), n_episodes)
    if workers is None:
        # a second worker pays when each has enough worlds to amortise its per-step overhead
        workers = min(nthread, 2) if size >= 2 * _MIN_WORKER_BATCH else 1
    workers = max(1, min(int(workers), size))
    per_worker = -(-size // workers)
    envs = [
        BatchEnv(
            task_name,
            per_worker,
            model=model,
            config=config,
            seed=seed,
            scenarios=scenarios,
            opponent=opponent,
            nthread=max(1, nthread // workers),
            rays=rays,
            pack=pack,
        )
        for _ in range(workers)
    ]
    policies = _policies(envs[0], policy)
    codes = np.full(n_episodes, RUNNING, dtype=np.int64)
    lengths = np.zeros(n_episodes, dtype=np.int64)
    returns = {u: np.zeros(n_episodes) for u in envs[0].active_uavs}
    chunks = [
        np.arange(start, min(start + per_worker, n_episodes))
        for start in range(0, n_episodes, per_worker)
    ]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_episodes, unit="ep", file=sys.stderr, desc=task_name)

    lock = threading.Lock()

    def work(w: int) -> None:
        env = envs[w]
        for eps in chunks[w::workers]:
            env.reset(eps)
            while env.n_active:
                before = env.n_active
                obs = env._state  # compact states of the active worlds; read-only for policies
                _, code = env._advance({u: p(obs[u]) for u, p in policies.items()})
                env._finish(code)
                if bar is not None:
                    with lock:
                        bar.update(before - env.n_active)
            nb = len(eps)
            codes[eps] = env.outcome[:nb]
            lengths[eps] = env.steps[:nb]
            for u in env.active_uavs:
                returns[u][eps] = env.returns[u][:nb]

    if workers == 1:
        work(0)
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(workers) as pool:
            for f in [pool.submit(work, w) for w in range(workers)]:
                f.result()
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_start
    env_steps = int(lengths.sum())
    return {
        "task": task_name,
        "model": envs[0].model_name,
        "n_episodes": int(n_episodes),
        "outcomes": {name: int(np.sum(codes == i)) for i, name in enumerate(OUTCOMES)},
        "outcome_codes": codes,
        "lengths": lengths,
        "returns": returns,
        "env_steps": env_steps,
        "wall_seconds": wall,
        "env_steps_per_s": env_steps / wall if wall > 0 else math.inf,
        "batch_size": size,
        "workers": workers,
        "mujoco_seconds": {
            k: float(sum(env.mujoco_seconds[k] for env in envs)) for k in envs[0].mujoco_seconds
        },
    }


def evaluate_batched(
    stage: str,
    policies: Mapping[str, Policy],
    layouts: Sequence[Scenario],
    *,
    config: Config,
    batch_size: int = 10_000,
    progress: bool = False,
    workers: int | None = None,
    nthread: int | None = None,
) -> dict[str, Any]:
    """The batch backend of :func:`uavmj.experiments.evaluation.run_episodes`: episode ``k`` flies
    ``layouts[k]``; ``policies`` has a policy per UAV of the stage (in stage 2 the attacker's and
    in stage 3 the defender's is the frozen opponent). The model is ``config.sim.model``.

    Returns ``{"outcomes": [label, ...], "lengths": [steps, ...], "env_steps": int}`` in
    episode order.
    """
    spec = stage_spec(stage)
    opponent = policies[spec.opponent] if spec.opponent else None
    learners = {u: policies[u] for u in spec.learners}
    res = run_episodes(
        stage,
        learners,
        len(layouts),
        model=None,
        config=config,
        scenarios=list(layouts),
        opponent=opponent,
        batch_size=batch_size,
        progress=progress,
        workers=workers,
        nthread=nthread,
    )
    return {
        "outcomes": [OUTCOMES[c] for c in res["outcome_codes"]],
        "lengths": [int(n) for n in res["lengths"]],
        "env_steps": int(res["env_steps"]),
    }
