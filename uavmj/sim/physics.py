"""A dm_control ``Physics`` with named UAV readouts; the only code that knows qpos indices.

Readouts take a UAV name of the world (``"attacker"``, ``"defender"``, or ``"defender_<i>"`` with
several defenders, :attr:`UavPhysics.uavs`): :meth:`UavPhysics.position` (km),
:meth:`~UavPhysics.heading` (rad in [0, 2 pi)), :meth:`~UavPhysics.speed` (km/s),
:meth:`~UavPhysics.rays` (fractions of the lidar range). ``physics.step()`` advances the active
UAVs with the configured :class:`~uavmj.sim.models.UavModel`; a crashed defender is
:meth:`~UavPhysics.park`-ed (docs/design.md §12).
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco

from uavmj.sim import geometry, names
from uavmj.sim.config import Config
from uavmj.sim.lidar import ray_fractions
from uavmj.sim.models import UavModel, make_model, scale_action
from uavmj.sim.world import lidar_offsets_rad, world_xml

__all__ = ["UavPhysics", "make_physics"]

#: Parked UAVs wait this far beyond the arena's top-right corner (km), each in its own slot.
_PARK_KM = 50.0
#: A UAV within this of the arena (km) is on the map (:meth:`UavPhysics.present_uavs`).
_PRESENT_MARGIN_KM = 10.0


@dataclass(frozen=True)
class _UavIndex:
    qpos: np.ndarray  # (3,) addresses of x, y, yaw in qpos
    qvel: np.ndarray  # (3,) addresses in qvel
    sensors: np.ndarray  # (n_rays,) addresses in sensordata
    thrust: int  # actuator id of the thrust servo (control = accel, km/s^2)
    yaw: int  # actuator id of the yaw-rate servo (control = turn rate, rad/s)
    act: int  # address of the thrust servo's speed set-point in act
    hull: int  # geom id of the hull


def _index(model: mujoco.MjModel, uav: str, n_rays: int) -> _UavIndex:
    def jid(name: str) -> int:
        return model.joint(name).id

    joints = [jid(names.joint_x(uav)), jid(names.joint_y(uav)), jid(names.joint_yaw(uav))]
    thrust = model.actuator(names.thrust_actuator(uav)).id
    return _UavIndex(
        qpos=np.array([model.jnt_qposadr[j] for j in joints]),
        qvel=np.array([model.jnt_dofadr[j] for j in joints]),
        sensors=np.array(
            [model.sensor_adr[model.sensor(names.rangefinder(uav, i)).id] for i in range(n_rays)]
        ),
        thrust=thrust,
        yaw=model.actuator(names.yaw_actuator(uav)).id,
        act=int(model.actuator_actadr[thrust]),
        hull=model.geom(names.hull_geom(uav)).id,
    )


class UavPhysics(dm_mujoco.Physics):
    """Physics of one uavmj world. Build it with :func:`make_physics`."""

    config: Config
    uav_model: UavModel
    active_uavs: tuple[str, ...]

    def _reload_from_data(self, data) -> None:
        super()._reload_from_data(data)
        model = self.model.ptr
        found = [model.body(i).name for i in range(model.nbody)]
        #: every UAV of this world, the attacker first (names.world_uavs)
        self.uavs = tuple(sorted((b for b in found if names.is_uav(b)), key=names.uav_index))
        self.defenders = tuple(u for u in self.uavs if names.side(u) == "defender")
        n_rays = model.nsensor // len(self.uavs)
        self._uav_index = {u: _index(model, u, n_rays) for u in self.uavs}
        self._hull_ids = np.array([self._uav_index[u].hull for u in self.defenders], dtype=int)
        self._attacker_sensors = self._uav_index["attacker"].sensors
        # whether another lidar may see each hull (set_lidar_visible); a parked UAV is hidden
        self._seen = {u: bool(model.geom_rgba[self._uav_index[u].hull, 3] > 0) for u in self.uavs}
        self._obstacle_geoms = np.array(
            [model.geom(names.obstacle_geom(k)).id for k in range(model.nmocap)], dtype=int
        )
        self._radii = model.geom_size[self._obstacle_geoms, 0].copy()

    def copy(self, share_model: bool = False) -> UavPhysics:
        new = super().copy(share_model=share_model)
        new.config, new.uav_model, new.active_uavs = self.config, self.uav_model, self.active_uavs
        new._seen = dict(self._seen)
        return new

    # ----------------------------------------------------------------- readouts
    def position(self, uav: str) -> np.ndarray:
        """``(2,)`` position (x, y) in km."""
        return self.data.qpos[self._uav_index[uav].qpos[:2]].copy()

    def heading(self, uav: str) -> float:
        """Heading in rad, wrapped to [0, 2 pi)."""
        return float(geometry.wrap_heading(float(self.data.qpos[self._uav_index[uav].qpos[2]])))

    def speed(self, uav: str) -> float:
        """Ground speed in km/s."""
        vx, vy = self.data.qvel[self._uav_index[uav].qvel[:2]]
        return math.hypot(vx, vy)

    def turn_rate(self, uav: str) -> float:
        """Yaw rate in rad/s."""
        return float(self.data.qvel[self._uav_index[uav].qvel[2]])

    def ray_distances(self, uav: str) -> np.ndarray:
        """``(n_rays,)`` raw rangefinder readings in km (-1 or >= range: nothing in range)."""
        return self.data.sensordata[self._uav_index[uav].sensors].copy()

    def rays(self, uav: str) -> np.ndarray:
        """``(n_rays,)`` lidar readings as fractions of the range, 1 = free."""
        return ray_fractions(self.ray_distances(uav), self.config.uav(uav).lidar_range_km)

    def ray_offsets(self) -> np.ndarray:
        """``(n_rays,)`` ray angles relative to the heading, rad."""
        return np.array(lidar_offsets_rad(self.config.lidar.n_rays, self.config.lidar.fov_deg))

    def command(self, uav: str) -> tuple[float, float]:
        """The commanded (acceleration km/s^2, turn rate rad/s), as clipped by set_command."""
        idx = self._uav_index[uav]
        return float(self.data.ctrl[idx.thrust]), float(self.data.ctrl[idx.yaw])

    def obstacles(self) -> np.ndarray:
        """``(n_obstacles, 3)`` rows of (x_km, y_km, radius_km)."""
        return np.column_stack([self.data.mocap_pos[:, :2], self._radii])

    @property
    def radii_km(self) -> np.ndarray:
        """``(n_obstacles,)`` radii of this model's obstacle slots, km."""
        return self._radii.copy()

    def target_km(self) -> np.ndarray:
        """``(2,)`` centre of the target zone."""
        return np.array([self.config.target.x_km, self.config.target.y_km])

    # Thin readouts of the rule geometry (uavmj.sim.geometry), for one UAV of this world.
    def distance_to_target(self, uav: str) -> float:
        """Distance from the UAV to the target centre, km."""
        return float(geometry.distance(self.position(uav), self.target_km()))

    def distance_between_uavs(self, a: str = "attacker", b: str | None = None) -> float:
        """Distance between two UAVs (default: the attacker and the first defender), km."""
        b = b or self.defenders[0]
        return float(geometry.distance(self.position(a), self.position(b)))

    def present_uavs(self) -> tuple[str, ...]:
        """The UAVs on the map (within 10 km of the arena): not parked (absent from the stage, or
        a defender that crashed and left, docs/design.md §12). Read from the pose alone, so that
        a replayed state shows who was flying then."""
        a = self.config.arena
        m = _PRESENT_MARGIN_KM
        out = []
        for u in self.uavs:
            x, y = self.data.qpos[self._uav_index[u].qpos[:2]]
            if a.x_min_km - m <= x <= a.x_max_km + m and a.y_min_km - m <= y <= a.y_max_km + m:
                out.append(u)
        return tuple(out)

    def out_of_bounds(self, uav: str) -> bool:
        """Paper eq. 9, R_1: on or beyond the arena boundary."""
        return bool(geometry.out_of_bounds(self.position(uav), self.config.arena))

    def hit_obstacle(self, uav: str) -> bool:
        """Paper eq. 9, R_2: within some obstacle circle (distance to centre <= radius)."""
        return bool(geometry.hit_obstacle(self.position(uav), self.obstacles()))

    # ----------------------------------------------------------------- writers
    def set_obstacles(self, obstacles_km: np.ndarray) -> None:
        """Place the obstacles: ``(n, 3)`` rows (x, y, r) whose radii match this model's slots."""
        obstacles_km = np.asarray(obstacles_km, dtype=float).reshape(-1, 3)
        if obstacles_km.shape[0] != len(self._radii) or not np.allclose(
            obstacles_km[:, 2], self._radii, atol=1e-9
        ):
            raise ValueError(
                f"obstacles radii {obstacles_km[:, 2].tolist()} do not match the model's slots "
                f"{self._radii.tolist()}; build the physics with these radii"
            )
        self.data.mocap_pos[:, :2] = obstacles_km[:, :2]
        self.data.mocap_pos[:, 2] = 0.0

    def write_state(
        self, uav: str, x: float, y: float, heading: float, speed: float, turn_rate: float = 0.0
    ) -> None:
        """Set pose and velocity (velocity along the heading) without recomputing sensors."""
        idx = self._uav_index[uav]
        self.data.qpos[idx.qpos] = (x, y, heading)
        self.data.qvel[idx.qvel] = (speed * math.cos(heading), speed * math.sin(heading), turn_rate)

    def set_pose(self, uav: str, x: float, y: float, heading: float, speed: float) -> None:
        """Place a UAV (km, rad, km/s); the dynamic model's speed set-point follows."""
        self.write_state(uav, x, y, heading, speed)
        idx = self._uav_index[uav]
        lo, hi = self.model.actuator_actrange[idx.thrust]
        self.data.act[idx.act] = min(max(speed, lo), hi)
        self.data.ctrl[[idx.thrust, idx.yaw]] = 0.0

    def set_command(self, uav: str, accel_kmps2: float, turn_rate_radps: float) -> None:
        """Command (a, omega), clipped to the UAV's limits."""
        cfg = self.config.uav(uav)
        idx = self._uav_index[uav]
        self.data.ctrl[idx.thrust] = np.clip(accel_kmps2, -cfg.max_accel_kmps2, cfg.max_accel_kmps2)
        self.data.ctrl[idx.yaw] = np.clip(
            turn_rate_radps, -cfg.max_turn_rate_radps, cfg.max_turn_rate_radps
        )

    def set_action(self, uav: str, action: np.ndarray) -> None:
        """Agent action ``(2,)`` in [-1, 1]: a = u0 a_max, omega = u1 omega_max (clipped)."""
        cfg = self.config.uav(uav)
        u = np.asarray(action, dtype=float).reshape(2)
        self.set_command(uav, *scale_action(u, cfg.max_accel_kmps2, cfg.max_turn_rate_radps))

    def set_lidar_visible(self, uav: str, visible: bool) -> None:
        """Whether the other UAV's lidar sees this UAV's hull (rays skip alpha-0 geoms).

        A parked UAV's hull is hidden whatever this says (:meth:`update_sensors`).
        """
        self._seen[uav] = bool(visible)
        self.model.geom_rgba[self._uav_index[uav].hull, 3] = 1.0 if visible else 0.0

    def lidar_visible(self, uav: str) -> bool:
        return bool(self.model.geom_rgba[self._uav_index[uav].hull, 3] > 0)

    def set_active(self, uavs: tuple[str, ...]) -> None:
        """Only these UAVs fly; the others are parked outside the arena, hidden from rays."""
        self.active_uavs = tuple(u for u in self.uavs if u in uavs)
        for uav in self.uavs:
            if uav not in self.active_uavs:
                self._park_pose(uav)
                self.set_lidar_visible(uav, False)

    def _park_pose(self, uav: str) -> None:
        a = self.config.arena
        k = names.uav_index(uav)
        self.set_pose(uav, a.x_max_km + _PARK_KM + 10.0 * k, a.y_max_km + _PARK_KM, 0.0, 0.0)

    def park(self, uav: str) -> None:
        """Take a UAV out of the episode (a crashed defender, docs/design.md §12): it stops, is
        parked outside the arena, no lidar sees its hull and the model no longer moves it."""
        self._park_pose(uav)
        self.active_uavs = tuple(u for u in self.active_uavs if u != uav)
        self.model.geom_rgba[self._uav_index[uav].hull, 3] = 0.0

    def parked_state(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """qpos/qvel/act of the parked UAVs, for restoring after a dynamic step."""
        out = []
        for uav in self.uavs:
            if uav not in self.active_uavs:
                idx = self._uav_index[uav]
                out.append((idx.qpos, self.data.qpos[idx.qpos].copy(), idx.qvel))
        return out

    def restore_parked(self, parked) -> None:
        for qpos_idx, qpos, qvel_idx in parked:
            self.data.qpos[qpos_idx] = qpos
            self.data.qvel[qvel_idx] = 0.0

    def update_sensors(self) -> None:
        """Recompute kinematics and rangefinders at the current state (cheap: no dynamics).

        With several defenders each lidar sees what docs/design.md §12 says: the attacker's the
        hulls of the flying defenders allowed by :meth:`set_lidar_visible`, a defender's none
        (not its team-mates'): where a hull is visible the rangefinders are evaluated twice,
        the defenders' readings from a pass with every defender hull hidden.
        """
        m, d = self.model.ptr, self.data.ptr
        mujoco.mj_kinematics(m, d)
        if len(self.defenders) > 1:
            present = self.present_uavs()
            alpha = np.array([self._seen[u] and u in present for u in self.defenders], float)
            m.geom_rgba[self._hull_ids, 3] = alpha
            mujoco.mj_sensorPos(m, d)
            if alpha.any():
                keep = d.sensordata[self._attacker_sensors].copy()
                m.geom_rgba[self._hull_ids, 3] = 0.0
                mujoco.mj_sensorPos(m, d)
                m.geom_rgba[self._hull_ids, 3] = alpha
                d.sensordata[self._attacker_sensors] = keep
            return
        mujoco.mj_sensorPos(m, d)

    def after_reset(self) -> None:
        """dm_control's ``mj_forward`` after a reset; with several defenders the rays again by
        :meth:`update_sensors` (a defender's lidar sees no team-mate)."""
        super().after_reset()
        # (dm_control also calls this while loading the model, before the readouts exist)
        if len(getattr(self, "defenders", ())) > 1 and hasattr(self, "config"):
            self.update_sensors()

    def step(self, nstep: int = 1) -> None:
        """One control step of ``nstep`` physics timesteps with the configured UAV model."""
        with self.check_invalid_state():
            self.uav_model.advance(self, nstep)


@functools.lru_cache(maxsize=32)
def _compiled(config: Config, radii: tuple[float, ...]) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(world_xml(config, radii))


def make_physics(
    config: Config, radii_km: tuple[float, ...] | None = None, model: str | None = None
) -> UavPhysics:
    """A fresh :class:`UavPhysics` for ``config`` (model compiled once per config and radii).

    Args:
      config: the world's settings.
      radii_km: obstacle radii of the model's slots (default ``config.obstacles.radii_km``).
      model: ``"kinematic"`` or ``"dynamic"`` (default ``config.sim.model``).
    """
    radii = tuple(float(r) for r in (config.obstacles.radii_km if radii_km is None else radii_km))
    compiled = _compiled(config, radii)
    physics = UavPhysics.from_model(dm_mujoco.wrapper.MjModel(_copy_model(compiled)))
    physics.config = config
    physics.uav_model = make_model(model or config.sim.model)
    physics.active_uavs = physics.uavs
    return physics


def _copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
    # Each physics owns its model: set_lidar_visible writes geom_rgba per task.
    return copy.copy(model)
