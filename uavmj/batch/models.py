"""The batch's MuJoCo models, cut from the world MJCF by MjSpec, and its packed dynamics.

Both models start from the world MJCF (:func:`uavmj.sim.world.world_xml`) and remove what their
job never touches, so that every number they compute is the one the full world model computes.
:class:`PackedDynamics` steps the dynamic model of the active worlds on the packed model.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

from uavmj.sim import names
from uavmj.sim.config import Config
from uavmj.sim.world import world_xml

__all__ = ["DYN_DISABLE", "PackedDynamics", "packed_dynamics_model", "sensing_model", "timed"]

#: Pipeline stages the packed dynamics model has nothing for (no constraints, sensors, springs,
#: joint dampers, collisions): skipping them changes no number.
DYN_DISABLE = (
    mujoco.mjtDisableBit.mjDSBL_CONSTRAINT,
    mujoco.mjtDisableBit.mjDSBL_SENSOR,
    mujoco.mjtDisableBit.mjDSBL_SPRING,
    mujoco.mjtDisableBit.mjDSBL_DAMPER,
    mujoco.mjtDisableBit.mjDSBL_WARMSTART,
    mujoco.mjtDisableBit.mjDSBL_MIDPHASE,
)


#: With several defenders and ``rays="ray"``, the height (km) above the lidar plane of the
#: plane where the sensing model holds the defender hulls and the attacker's rays fly.
HULL_LIFT_KM = 2.0


def sensing_model(
    config: Config,
    radii: tuple[float, ...],
    active: tuple[str, ...],
    defender_visible: bool,
    rays: str,
    hull_lift_km: float | None = None,
) -> mujoco.MjModel:
    """The world MJCF with only what the rays can see (and, for ``"sensor"``, the rangefinders).

    Removed: inactive UAVs (parked and invisible in the single env), actuators, cameras,
    lights, the ground plane (parallel to the rays), the UAV visuals (above the ray plane) and
    the attacker's hull (never visible, docs/design.md §3.7); with ``rays="ray"`` also every UAV
    body but the visible defenders' hulls, and all sites and sensors (rays are cast from the
    poses).
    Rays never hit any of these, so readings are those of the full model.

    ``hull_lift_km`` (several defenders, ``rays="ray"``; docs/design.md §12): the defender hulls
    are lifted by this much, and the obstacles and walls reach above them, so that rays cast
    in the lifted plane (the attacker's) see obstacles, walls and hulls and rays in the lidar
    plane (the defenders') obstacles and walls only. The geoms are vertical prisms and the rays
    horizontal, so every distance is the one in the lidar plane.
    """
    spec = mujoco.MjSpec.from_string(world_xml(config, radii))
    keep = set(active)
    if rays == "ray":
        keep = {u for u in active if names.side(u) == "defender"} if defender_visible else set()
    for body in list(spec.worldbody.bodies):
        if names.is_uav(body.name) and body.name not in keep:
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
    if hull_lift_km is not None:
        top = config.lidar.height_km + hull_lift_km + 1.0
        walls = [spec.geom(w) for w in names.WALLS]
        obstacles = [spec.geom(names.obstacle_geom(k)) for k in range(len(radii))]
        for geom in walls + obstacles:
            half = 1 if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER else 2
            geom.size[half] = top / 2
            geom.pos[2] = top / 2
        for uav in keep:
            spec.geom(names.hull_geom(uav)).pos[2] = hull_lift_km
    # Rays read a geom's alpha from its material when it has one: drop the materials so that
    # per-world geom_rgba can switch far geoms off (BatchRays._cull).
    for geom in spec.geoms:
        geom.material = ""
    return spec.compile()


def _is_dead_actuator(a: mujoco.MjsActuator) -> bool:
    """An actuator without dynamics whose gain and bias are all zero: it produces force 0."""
    return (
        a.dyntype == mujoco.mjtDyn.mjDYN_NONE
        and a.gaintype == mujoco.mjtGain.mjGAIN_FIXED
        and a.biastype in (mujoco.mjtBias.mjBIAS_NONE, mujoco.mjtBias.mjBIAS_AFFINE)
        and not np.any(a.gainprm)
        and not np.any(a.biasprm)
    )


def packed_dynamics_model(config: Config, active: tuple[str, ...], pack: int) -> mujoco.MjModel:
    """``pack`` copies of the active UAVs' bodies, joints and actuators, named ``w<k>_<name>``.

    One world's part (the active UAV bodies without geoms, their thrust sites, joints and live
    actuators) is cut from the world MJCF and attached ``pack`` times. Each copy is an
    independent kinematic tree (no contacts, no gravity), so MuJoCo computes each one with the
    same arithmetic as in the full world model: trajectories are bit-identical
    (``tests/test_batch.py``). Actuators that can only produce zero force (the drag servo when
    ``dynamics.drag_per_s = 0``) and pipeline stages the model has nothing for are left out.
    Layout: world slot ``k`` holds the active UAVs in order, each UAV's actuators together.
    """
    part = mujoco.MjSpec.from_string(world_xml(config))
    thrust_sites = {names.thrust_site(u) for u in active}
    for body in list(part.worldbody.bodies):
        if body.name not in active:
            part.delete(body)
    for el in list(part.worldbody.cameras) + list(part.worldbody.lights):
        part.delete(el)
    for sensor in list(part.sensors):
        part.delete(sensor)
    for geom in list(part.geoms):
        part.delete(geom)
    for site in list(part.sites):
        if site.name not in thrust_sites:
            part.delete(site)
    for actuator in list(part.actuators):
        if _is_dead_actuator(actuator):
            part.delete(actuator)
    for asset in list(part.materials) + list(part.textures) + list(part.meshes):
        part.delete(asset)
    part.copy_during_attach = True  # attach a deep copy each time
    root = part.copy()
    # (list the actuators only after deleting the bodies: that can delete actuators too)
    for body in list(root.worldbody.bodies):
        root.delete(body)
    for actuator in list(root.actuators):
        root.delete(actuator)
    for k in range(pack):
        root.attach(part, prefix=f"w{k}_", frame=root.worldbody.add_frame())
    model = root.compile()
    model.opt.jacobian = int(mujoco.mjtJacobian.mjJAC_SPARSE)
    for flag in DYN_DISABLE:
        model.opt.disableflags |= int(flag)
    return model


@contextlib.contextmanager
def timed(seconds: dict[str, float], part: str) -> Iterator[None]:
    """Add the wall time of the enclosed MuJoCo call to ``seconds[part]``."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        seconds[part] += time.perf_counter() - t0


#: UAV bodies per MuJoCo simulation of the packed dynamics model (fastest measured here).
_UAVS_PER_SIM = 12


class PackedDynamics:
    """The dynamic model of up to ``n_worlds`` worlds, ``pack`` of them per MuJoCo simulation.

    The worlds' states live in the caller's compact arrays: :meth:`advance` packs the rows into
    the first simulations, steps them ``config.sim.n_substeps`` times on a thread pool and
    returns the new rows. Wall seconds inside MuJoCo are added to ``seconds["physics"]``.
    """

    def __init__(
        self,
        config: Config,
        active: tuple[str, ...],
        n_worlds: int,
        pack: int | None,
        nthread: int,
        seconds: dict[str, float],
    ) -> None:
        self.pack = k = int(pack or max(1, _UAVS_PER_SIM // len(active)))
        model = packed_dynamics_model(config, active, k)
        self._batch = mujoco.batch.Batch(model, -(-n_worlds // k), nthread=nthread)
        self._n_substeps = config.sim.n_substeps
        self._seconds = seconds
        n_uav = len(active)
        slots = np.arange(k * n_uav).reshape(k, n_uav)

        def slot_ids(lookup: Callable[[str], Any], name: Callable[[str], str]) -> np.ndarray:
            """``(pack, U)`` ids of an element of each slot's UAVs (slot s: world s's UAVs)."""
            return np.array([[lookup(f"w{s}_{name(u)}").id for u in active] for s in range(k)])

        qadr = model.jnt_qposadr[slot_ids(model.joint, names.joint_x)]
        thrust = slot_ids(model.actuator, names.thrust_actuator)
        yaw = slot_ids(model.actuator, names.yaw_actuator)
        n_act = model.nu // (k * n_uav)
        if not (
            np.array_equal(qadr, slots * 3)
            and model.nq == model.nv == 3 * k * n_uav
            and np.array_equal(thrust, slots * n_act)
            and np.array_equal(model.actuator_actadr[thrust], slots)
            and model.na == k * n_uav
        ):
            raise RuntimeError("unexpected layout of the packed dynamics model")
        self._n_act = n_act
        self._yaw_col = int(yaw[0, 0] - thrust[0, 0])  # the yaw actuator's place in a UAV's
        ranges = model.actuator_actrange[thrust[0]]  # (U, 2) of the thrust activations
        self._act_lo, self._act_hi = ranges[:, 0], ranges[:, 1]
        self._views = {
            key: self._batch.bind(key) for key in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart")
        }

    def start_act(self, speed: np.ndarray) -> np.ndarray:
        """The thrust activations ``(B, U)`` of UAVs starting at ``speed`` ``(B, U)`` km/s."""
        return np.minimum(np.maximum(speed, self._act_lo), self._act_hi)

    def advance(
        self,
        qpos: np.ndarray,
        qvel: np.ndarray,
        act: np.ndarray,
        warm: np.ndarray,
        accel: np.ndarray,
        turn: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One control step: ``qpos``, ``qvel``, ``act``, ``warm`` after it (new arrays).

        ``qpos`` / ``qvel`` ``(B, U, 3)``, thrust activations ``act`` ``(B, U)``, the warm
        starts ``warm`` ``(B, U, 3)``; controls ``accel`` and ``turn`` ``(B, U)``.
        """
        nb, n_uav = act.shape
        k = self.pack
        nsim = -(-nb // k)
        rows = nsim * k
        packed = {
            "qpos": np.zeros((rows, n_uav, 3)),
            "qvel": np.zeros((rows, n_uav, 3)),
            "act": np.zeros((rows, n_uav)),
            "qacc_warmstart": np.zeros((rows, n_uav, 3)),
            "ctrl": np.zeros((rows, n_uav, self._n_act)),
        }
        packed["qpos"][:nb] = qpos
        packed["qvel"][:nb] = qvel
        packed["act"][:nb] = act
        packed["qacc_warmstart"][:nb] = warm
        packed["ctrl"][:nb, :, 0] = accel
        packed["ctrl"][:nb, :, self._yaw_col] = turn
        v = self._views
        for key, a in packed.items():
            v[key][:nsim] = a.reshape(nsim, -1)
        ids = None if nsim == self._batch.nsim else np.arange(nsim, dtype=np.int32)
        with timed(self._seconds, "physics"):
            self._batch.step(ids, nstep=self._n_substeps)
        return tuple(
            v[key][:nsim].reshape(shape)[:nb].copy()
            for key, shape in (
                ("qpos", (rows, n_uav, 3)),
                ("qvel", (rows, n_uav, 3)),
                ("act", (rows, n_uav)),
                ("qacc_warmstart", (rows, n_uav, 3)),
            )
        )
