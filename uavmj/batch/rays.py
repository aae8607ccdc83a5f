"""The batch's lidar: MuJoCo ray casting for all worlds at once, with a per-world cull.

:class:`BatchRays` takes the active UAVs' poses and returns their rangefinder distances. It
casts on one compiled sensing model of the world geometry (:func:`~uavmj.batch.models.
sensing_model`; obstacles are mocap bodies, so a world's layout is its ``mocap_pos`` row), in C
on a thread pool: ``rays="ray"`` casts ``mj_ray`` from the UAV poses, ``rays="sensor"``
evaluates the world's rangefinder sensors (bit-identical to the single env, slower). Geoms that
no UAV's rays can reach within its lidar range (too far, or wholly outside its ray fan) are
switched off per world first, and with ``rays="ray"`` a UAV with nothing in reach casts no rays:
a broadphase that changes no reading below the range, hence no free fraction
(:meth:`BatchRays._cull`).
"""

from __future__ import annotations

from collections.abc import Mapping

import mujoco
import mujoco.batch
import numpy as np

from uavmj.batch.models import HULL_LIFT_KM, sensing_model, timed
from uavmj.sim import names
from uavmj.sim.config import Config
from uavmj.sim.lidar import reduce_last
from uavmj.sim.world import lidar_offsets_rad

__all__ = ["RAY_BACKENDS", "BatchRays"]

#: ``"sensor"``: the world's rangefinder sensors (bit-identical to the single env);
#: ``"ray"``: ``mj_ray`` on the same geoms from the same poses, kinematics only (faster; ray
#: directions from numpy, so distances agree to about 1e-9 km at grazing incidence).
RAY_BACKENDS = ("sensor", "ray")
_STAGE_POS = int(mujoco.mjtStage.mjSTAGE_POS)
#: Geoms farther than range + this from a UAV are skipped by its rays (km; far above rounding).
_CULL_MARGIN_KM = 1e-6


class BatchRays:
    """Lidar distances of the active UAVs of up to ``n_worlds`` worlds, from their poses.

    Args:
      config: settings (the lidar fan, the arena, each UAV's lidar range).
      n_worlds: sensing simulations; active world ``i`` (compact row ``i``) lives in the
        ``i``-th.
      radii: the obstacle radii (km) of every layout.
      active_uavs: the flying UAVs, the attacker first when it flies; the columns of the poses.
      defenders: the defenders among them.
      defender_visible: whether the attacker's rays see the defender hulls.
      rays: the backend, one of :data:`RAY_BACKENDS`.
      nthread: MuJoCo threads.
      seconds: wall seconds inside MuJoCo's casts are added to ``seconds["rays"]``.

    With several defenders only the attacker's rays see the defender hulls (a defender's lidar
    sees no UAV, docs/design.md §12): the ray backend casts them in the hulls' lifted plane, the
    rangefinders are evaluated twice.
    """

    def __init__(
        self,
        config: Config,
        n_worlds: int,
        radii: tuple[float, ...],
        active_uavs: tuple[str, ...],
        defenders: tuple[str, ...],
        *,
        defender_visible: bool,
        rays: str,
        nthread: int,
        seconds: dict[str, float],
    ) -> None:
        if rays not in RAY_BACKENDS:
            raise ValueError(f"rays = {rays!r} is not allowed: one of {', '.join(RAY_BACKENDS)}")
        self.backend = rays
        self.active_uavs = active_uavs
        self.n_worlds = n_worlds
        self._config = config
        self._seconds = seconds
        self._team = len(defenders) > 1
        # several defenders seen by the attacker: their hulls in a plane of the attacker's rays
        # only, so that one mj_ray call serves every UAV
        lift = HULL_LIFT_KM if self._team and defender_visible and rays == "ray" else None
        self.model = m = sensing_model(config, radii, active_uavs, defender_visible, rays, lift)
        self._sense = mujoco.batch.Batch(m, n_worlds, nthread=nthread)
        self._sense_qpos = self._sense.bind("qpos")
        self._sense_mocap = self._sense.bind("mocap_pos")
        if rays == "sensor":
            self._sensordata = self._sense.bind("sensordata")
        obstacle_geoms = np.array(
            [m.geom(names.obstacle_geom(k)).id for k in range(m.nmocap)], dtype=int
        )
        #: ``(n_obstacles,)`` the obstacle radii (km), in mocap order
        self.radii = m.geom_size[obstacle_geoms, 0]
        n_rays = config.lidar.n_rays
        #: ``(n_rays,)`` the ray directions relative to the heading (rad)
        self.offsets = np.array(lidar_offsets_rad(n_rays, config.lidar.fov_deg))
        self._cos_off, self._sin_off = np.cos(self.offsets), np.sin(self.offsets)

        # per UAV column: where its x (then y, yaw) sits in the sensing model's qpos (only UAVs
        # with a body there), its rangefinders' sensordata, the body its rays exclude
        self._qpos_cols: list[tuple[int, int]] = []
        self._sensor_adr: dict[str, np.ndarray] = {}
        bodies = {m.body(i).name for i in range(m.nbody)}
        exclude = []
        for col, uav in enumerate(active_uavs):
            if uav not in bodies:
                exclude.append(-1)
                continue
            jids = [m.joint(f(uav)).id for f in (names.joint_x, names.joint_y, names.joint_yaw)]
            adr = [int(m.jnt_qposadr[j]) for j in jids]
            if adr != list(range(adr[0], adr[0] + 3)):
                raise RuntimeError("unexpected qpos layout of the sensing model")
            self._qpos_cols.append((col, adr[0]))
            exclude.append(m.body(uav).id)
            if rays == "sensor":
                self._sensor_adr[uav] = np.array(
                    [m.sensor_adr[m.sensor(names.rangefinder(uav, i)).id] for i in range(n_rays)]
                )
        self._exclude_body = np.array(exclude, dtype=np.int32)
        # the attacker's rays (column 0) fly in the hulls' plane when the hulls are lifted
        h = config.lidar.height_km
        self._ray_z = np.full(len(active_uavs), h)
        if lift is not None:
            self._ray_z[0] = h + lift
        self._arange = np.arange(n_worlds, dtype=np.int32)

        # The cull switches a geom off for a world (alpha 0, which rays skip) when no ray of
        # that world can reach it within the lidar range: every reading it could give is at or
        # beyond the range, i.e. "free", so the free fractions are exactly unchanged.
        self._rgba = self._sense.expand("geom_rgba")
        self._obstacle_geoms = _as_slice(obstacle_geoms)
        self._wall_geoms = _as_slice(np.array([m.geom(w).id for w in names.WALLS]))
        self._hulls = []  # (defender, geom, radius) of the hulls the attacker's rays may hit
        if defender_visible:
            for d in defenders:
                g = m.geom(names.hull_geom(d)).id
                self._hulls.append((d, g, float(m.geom_size[g, 0])))
        # a defender's rays never hit a team-mate's hull: the rangefinders then need two passes
        self._two_passes = self._team and bool(self._hulls) and rays == "sensor"
        self._hull_geoms = np.array([g for _, g, _ in self._hulls], dtype=int)
        self._hull_cols = np.array([active_uavs.index(d) for d, _, _ in self._hulls], dtype=int)
        margin = _CULL_MARGIN_KM
        lidar_range = np.array([config.uav(u).lidar_range_km for u in active_uavs])
        #: ``(U, 1)`` each UAV column's lidar range (km)
        self.lidar_range = lidar_range[:, None]
        self._padded_radii = self.radii + margin
        self._padded_radii2 = self._padded_radii**2
        self._obstacle_reach2 = np.stack(
            [(r + self.radii + margin) ** 2 for r in lidar_range]
        )  # (U, n_obstacles)
        self._wall_reach = lidar_range + margin  # (U,)
        # the fan cull: (cos, sin) of the first and last ray offsets (convex fans only)
        self._fan = None
        if config.lidar.fov_deg < 180.0:
            self._fan = (
                (self._cos_off[0], self._sin_off[0]),
                (self._cos_off[-1], self._sin_off[-1]),
            )
        attacker_range = config.uav("attacker").lidar_range_km if self._hulls else 0.0
        self._hull_padded_radii = np.array([r + margin for _, _, r in self._hulls])
        self._hull_reach2 = (attacker_range + self._hull_padded_radii) ** 2

    def set_layouts(self, mocap: np.ndarray) -> None:
        """Put the obstacles ``mocap`` ``(B, n_obstacles, 3)`` of the active worlds, row ``i``
        in sensing simulation ``i``."""
        self._sense_mocap[: len(mocap)] = mocap
        self._ox = np.ascontiguousarray(mocap[:, :, 0])
        self._oy = np.ascontiguousarray(mocap[:, :, 1])

    def cast(self, poses: np.ndarray, flying: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """Rangefinder distances ``(B, U, n_rays)`` (km; -1: a miss) of the UAVs at ``poses``.

        ``poses``: ``(B, U, 3)`` the (x, y, yaw) of the active worlds' UAVs, in the layouts of
        :meth:`set_layouts`; ``flying``: ``{defender: (B,) bool}`` with several defenders (a
        crashed defender's hull is off the attacker's rays).
        """
        nb = len(poses)
        call_ids = None if nb == self.n_worlds else self._arange[:nb]
        for col, adr in self._qpos_cols:
            self._sense_qpos[:nb, adr : adr + 3] = poses[:, col]
        yaw = np.ascontiguousarray(poses[:, :, 2:3])
        cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)  # (B, U, 1)
        self._cull(poses, cos_yaw[..., 0], sin_yaw[..., 0], flying)
        if self.backend == "ray":
            return self._cast_mj_ray(poses, cos_yaw, sin_yaw)
        self._show(hulls=True)
        if self._two_passes:
            return self._sensors_two_passes(nb, call_ids)
        with timed(self._seconds, "rays"):
            self._sense.forward(call_ids, stage=_STAGE_POS)
        sd = self._sensordata[:nb]
        return np.stack([sd[:, self._sensor_adr[u]] for u in self.active_uavs], axis=1)

    def obstacle_candidates(self) -> np.ndarray:
        """``(U, B)`` bool: whether a UAV of the last :meth:`cast` has an obstacle centre
        within that obstacle's radius (plus the margin): the hit test's broadphase."""
        return reduce_last(np.logical_or, self._obstacle_d2 <= self._padded_radii2)

    def _cast_mj_ray(
        self, poses: np.ndarray, cos_yaw: np.ndarray, sin_yaw: np.ndarray
    ) -> np.ndarray:
        """``mj_ray`` for the ray backend: distances ``(B, U, n_rays)``, -1 for a miss.

        Only the rays of UAVs with some geom in reach are cast (:meth:`_cull`); the others
        would read a miss or a distance beyond the range, the same free fraction 1, so they
        read -1. Worlds are grouped by how many of their UAVs cast (one ``mj_ray`` call per
        group, the casting UAVs' rays first): every world's kinematics still run once, and a
        world where no UAV casts is skipped. ``cos_yaw``, ``sin_yaw``: ``(B, U, 1)``.
        """
        nb, n_uav = poses.shape[:2]
        n_rays = len(self.offsets)
        co, so = self._cos_off, self._sin_off
        dist = np.full((nb, n_uav, n_rays), -1.0)
        self._show(hulls=True)
        need = self._casting  # (B, U)
        count = need.sum(axis=1)
        order = np.argsort(~need, axis=1, kind="stable")  # casting UAVs first, in column order
        for k in range(1, n_uav + 1):
            rows = np.flatnonzero(count == k)
            if not len(rows):
                continue
            if k == n_uav:  # every UAV casts: no gather needed
                cols = None
                p, cc, ss = poses[rows], cos_yaw[rows], sin_yaw[rows]
                z, body = self._ray_z, self._exclude_body
            else:
                cols = order[rows, :k]  # (W, k)
                p = poses[rows[:, None], cols]
                cc, ss = cos_yaw[rows[:, None], cols], sin_yaw[rows[:, None], cols]
                z, body = self._ray_z[cols], self._exclude_body[cols]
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
            with timed(self._seconds, "rays"):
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

    def _sensors_two_passes(self, nb: int, call_ids: np.ndarray | None) -> np.ndarray:
        """The rangefinders where several defenders fly: the attacker's readings from a pass
        with the defender hulls it may see, the defenders' from one without, as the single env
        does."""
        with timed(self._seconds, "rays"):
            self._sense.forward(call_ids, stage=_STAGE_POS)
        sd = self._sensordata[:nb]
        out = {"attacker": sd[:, self._sensor_adr["attacker"]].copy()}
        self._show(hulls=False)
        with timed(self._seconds, "rays"):
            self._sense.forward(call_ids, stage=_STAGE_POS)
        sd = self._sensordata[:nb]
        out.update({u: sd[:, self._sensor_adr[u]] for u in self.active_uavs[1:]})
        return np.stack([out[u] for u in self.active_uavs], axis=1)

    def _cull(
        self,
        poses: np.ndarray,
        cos_yaw: np.ndarray,
        sin_yaw: np.ndarray,
        flying: Mapping[str, np.ndarray] | None,
    ) -> None:
        """Which geoms each active UAV's rays can reach within its lidar range, per world.

        ``poses``: ``(B, U, 3)`` as :meth:`cast`; ``cos_yaw``, ``sin_yaw``: ``(B, U)`` of their
        yaws; ``flying`` as :meth:`cast`.
        Sets ``_obstacle_d2`` and ``_near`` ``(U, B, n_obstacles)`` (squared distances to the
        obstacle centres, and which are in reach), ``_near_walls`` ``(U, B, 4)``,
        ``_near_hulls`` ``(B, n_hulls)`` (a hull in the attacker's reach, of a defender still
        flying) and ``_casting`` ``(B, U)`` (a UAV with anything in reach, ``rays="ray"``);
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
        a = self._config.arena
        margin = _CULL_MARGIN_KM
        by_uav = poses.transpose(1, 0, 2)  # (U, B, 3)
        x, y = by_uav[:, :, 0:1], by_uav[:, :, 1:2]
        dx = self._ox - x
        dy = self._oy - y
        d2 = dx * dx + dy * dy  # (U, B, n_obstacles)
        self._obstacle_d2 = d2
        near = d2 <= self._obstacle_reach2[:, None, :]
        x, y = x[:, :, 0], y[:, :, 0]
        gaps = (x - a.x_min_km, a.x_max_km - x, y - a.y_min_km, a.y_max_km - y)  # west .. north
        reach = self._wall_reach[:, None]  # (U, 1)
        if self._fan is None:
            walls = [g <= reach for g in gaps]
        else:
            c, s_ = cos_yaw.T, sin_yaw.T  # (U, B)
            (c0, s0), (c1, s1) = self._fan
            fx, fy = c * c0 - s_ * s0, s_ * c0 + c * s0  # the first ray's direction
            lx, ly = c * c1 - s_ * s1, s_ * c1 + c * s1  # the last ray's
            rho = self._padded_radii[None, None, :]
            # inward normals of the fan's edges: (-fy, fx) and (ly, -lx)
            near &= fx[..., None] * dy - fy[..., None] * dx >= -rho
            near &= ly[..., None] * dx - lx[..., None] * dy >= -rho
            rng = self.lidar_range  # (U, 1)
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
                rho_h = self._hull_padded_radii
                near_hull &= fx[0][:, None] * hy - fy[0][:, None] * hx >= -rho_h
                near_hull &= ly[0][:, None] * hx - lx[0][:, None] * hy >= -rho_h
            if self._team:
                near_hull &= np.stack([flying[u] for u, _, _ in self._hulls], axis=1)
            self._near_hulls = near_hull
        if self.backend == "ray":  # which UAVs have anything in reach at all (B, U)
            casting = reduce_last(np.logical_or, near)
            for w in walls:
                casting |= w
            if self._near_hulls is not None:
                casting[0] |= reduce_last(np.logical_or, self._near_hulls)
            self._casting = casting.T

    def _show(self, hulls: bool) -> None:
        """Switch on, per world, the geoms in reach of some UAV (:meth:`_cull`), the rest off
        (alpha 0, which rays skip); the defender hulls in the attacker's reach when ``hulls``,
        else none."""
        nb = self._near.shape[1]
        alpha = self._rgba[:nb, :, 3]
        alpha[:, self._obstacle_geoms] = np.any(self._near, axis=0)
        alpha[:, self._wall_geoms] = np.any(self._near_walls, axis=0)
        if self._near_hulls is not None:
            alpha[:, self._hull_geoms] = self._near_hulls if hulls else False


def _as_slice(ids: np.ndarray) -> slice | np.ndarray:
    """``ids`` as a slice when they are consecutive (faster indexing), else unchanged."""
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids
