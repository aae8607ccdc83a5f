"""Builds the MJCF of a uavmj world from a :class:`~uavmj.sim.config.Config`.

The only module that knows the MJCF layout. One compiled model serves every episode that has the
same obstacle radii: each obstacle is a mocap body, so a new layout is new ``mocap_pos`` in
``MjData`` (no recompilation); :func:`world_xml` is cached by (config, radii).

Layout (units km): the arena ``[x_min, x_max] x [y_min, y_max]`` lies on the ground plane, four
wall boxes stand just outside it so that rays hit the boundary, the target zone is a *site*
(sites are never hit by rays), each UAV body (the attacker and ``defender.count`` defenders,
:func:`uavmj.sim.names.world_uavs`) flies at ``lidar.height_km`` on slide-x, slide-y and
hinge-yaw joints, carries a cylinder hull of ``hull_radius_km`` at the ray plane, ``n_rays``
rangefinder sites whose z-axes point along the rays, and a visual geom drawn above the obstacles
so that no ray can hit it. Each defender has its own colour (:data:`DEFENDER_RGBA`).
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET

from uavmj.assets import path as asset_path
from uavmj.sim import names
from uavmj.sim.config import Config

__all__ = ["DEFENDER_RGBA", "lidar_offsets_rad", "uav_rgba", "world_xml", "visual_height_km"]

#: The attacker's colour (its material in ``assets/world_base.xml``).
ATTACKER_RGBA = (0.10, 0.35, 0.95, 1.0)
#: Defender i's colour, i = 0..3: red (the one defender's, ``defender_material``), orange,
#: purple, magenta.
DEFENDER_RGBA = (
    (0.90, 0.12, 0.10, 1.0),
    (0.95, 0.50, 0.05, 1.0),
    (0.50, 0.20, 0.85, 1.0),
    (0.90, 0.25, 0.70, 1.0),
)


def uav_rgba(uav: str) -> tuple[float, float, float, float]:
    """The colour of a UAV (its material; the renderer draws its trail in it)."""
    if names.side(uav) == "attacker":
        return ATTACKER_RGBA
    return DEFENDER_RGBA[names.defender_index(uav)]


def lidar_offsets_rad(n_rays: int, fov_deg: float) -> tuple[float, ...]:
    """Ray angles relative to the heading: ``-fov/2 + i * fov/(n-1)``, i = 0..n-1 (rad)."""
    fov = math.radians(fov_deg)
    return tuple(-fov / 2 + i * fov / (n_rays - 1) for i in range(n_rays))


def visual_height_km(config: Config) -> float:
    """Height of the UAV visuals above the UAV body: above every obstacle top."""
    return config.obstacles.height_km + 0.5 - config.lidar.height_km


#: Name of the aircraft-shaped visual mesh (``assets/uav_wing.obj``, see uavmj.render.mesh).
UAV_MESH = "uav_wing"


@functools.lru_cache(maxsize=1)
def _uav_mesh_attrs() -> dict[str, str]:
    """``vertex``/``face`` attributes of the UAV mesh, inlined so the MJCF is self-contained."""
    vertices, faces = [], []
    for line in asset_path(UAV_MESH + ".obj").read_text().splitlines():
        parts = line.split()
        if parts and parts[0] == "v":
            vertices += parts[1:4]
        elif parts and parts[0] == "f":
            faces += [str(int(p.split("/")[0]) - 1) for p in parts[1:4]]
    return {"vertex": " ".join(vertices), "face": " ".join(faces)}


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.12g}" for v in values)


def _sub(parent: ET.Element, tag: str, **attrs: object) -> ET.Element:
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrs.items()})


def _add_uav(
    world: ET.Element, actuators: ET.Element, sensors: ET.Element, config: Config, uav: str
) -> None:
    u = config.uav(uav)
    dyn = config.dynamics
    h = config.lidar.height_km
    body = _sub(world, "body", name=uav, pos=_fmt(0, 0, h), simple="false")
    _sub(
        body,
        "inertial",
        pos="0 0 0",
        mass=_fmt(dyn.mass),
        diaginertia=_fmt(dyn.yaw_inertia, dyn.yaw_inertia, dyn.yaw_inertia),
    )
    _sub(body, "joint", name=names.joint_x(uav), type="slide", axis="1 0 0")
    _sub(body, "joint", name=names.joint_y(uav), type="slide", axis="0 1 0")
    _sub(body, "joint", name=names.joint_yaw(uav), type="hinge", axis="0 0 1")
    _sub(
        body,
        "geom",
        name=names.hull_geom(uav),
        type="cylinder",
        size=_fmt(u.hull_radius_km, 0.25),
        # rgba, not a material: mj_ray takes a geom's alpha from its material when it has one,
        # so set_lidar_visible (which writes geom_rgba) could not hide a hull with a material.
        rgba="0.5 0.5 0.5 1",
        group=3,
        contype=0,
        conaffinity=0,
    )
    vz = visual_height_km(config)
    _sub(
        body,
        "geom",
        name=names.visual_geom(uav),
        type="mesh",
        mesh=UAV_MESH,
        pos=_fmt(0, 0, vz),
        material=f"{uav}_material",
        group=1,
        contype=0,
        conaffinity=0,
    )
    _sub(body, "site", name=names.thrust_site(uav), pos="0 0 0", size="0.1")
    for i, phi in enumerate(lidar_offsets_rad(config.lidar.n_rays, config.lidar.fov_deg)):
        site = names.lidar_site(uav, i)
        _sub(
            body,
            "site",
            name=site,
            pos="0 0 0",
            size="0.05",
            zaxis=_fmt(math.cos(phi), math.sin(phi), 0.0),
            group=4,
        )
        _sub(
            sensors,
            "rangefinder",
            name=names.rangefinder(uav, i),
            site=site,
            cutoff=_fmt(u.lidar_range_km),
        )

    m = dyn.mass
    kv = dyn.speed_gain_per_s
    v_lo = dyn.min_speed_fraction * u.max_speed_kmps
    # Thrust: the commanded acceleration integrates into a speed set-point (act, clamped to
    # [v_stall, v_max]); force = m (kv + c_d) act - m kv v_fwd, limited to +-m F_max. With the
    # passive drag -m c_d v_fwd the net force is m (kv + c_d)(act - v_fwd): steady speed = act.
    _sub(
        actuators,
        "general",
        name=names.thrust_actuator(uav),
        site=names.thrust_site(uav),
        gear="1 0 0 0 0 0",
        dyntype="integrator",
        actlimited="true",
        actrange=_fmt(v_lo, u.max_speed_kmps),
        ctrlrange=_fmt(-u.max_accel_kmps2, u.max_accel_kmps2),
        gaintype="fixed",
        gainprm=_fmt(m * (kv + dyn.drag_per_s)),
        biastype="affine",
        biasprm=_fmt(0, 0, -m * kv),
        forcerange=_fmt(-m * dyn.max_thrust_per_mass_kmps2, m * dyn.max_thrust_per_mass_kmps2),
    )
    _sub(
        actuators,
        "general",
        name=names.drag_actuator(uav),
        site=names.thrust_site(uav),
        gear="1 0 0 0 0 0",
        ctrlrange="-1 1",
        gaintype="fixed",
        gainprm="0",
        biastype="affine",
        biasprm=_fmt(0, 0, -m * dyn.drag_per_s),
    )
    _sub(
        actuators,
        "general",
        name=names.side_slip_actuator(uav),
        site=names.thrust_site(uav),
        gear="0 1 0 0 0 0",
        ctrlrange="-1 1",
        gaintype="fixed",
        gainprm="0",
        biastype="affine",
        biasprm=_fmt(0, 0, -m * dyn.side_slip_damping_per_s),
    )
    _sub(
        actuators,
        "velocity",
        name=names.yaw_actuator(uav),
        joint=names.joint_yaw(uav),
        kv=_fmt(dyn.yaw_inertia * dyn.yaw_gain_per_s),
        ctrlrange=_fmt(-u.max_turn_rate_radps, u.max_turn_rate_radps),
        forcerange=_fmt(-dyn.max_yaw_torque, dyn.max_yaw_torque),
    )


@functools.lru_cache(maxsize=64)
def world_xml(config: Config, radii_km: tuple[float, ...] | None = None) -> str:
    """The MJCF text of a world with one mocap cylinder per radius (default: the config's)."""
    radii = tuple(config.obstacles.radii_km if radii_km is None else radii_km)
    root = ET.parse(asset_path("world_base.xml")).getroot()
    root.find("option").set("timestep", _fmt(config.sim.sim_dt_s))
    asset = root.find("asset")
    _sub(asset, "mesh", name=UAV_MESH, **_uav_mesh_attrs())
    known = {m.get("name") for m in asset.iter("material")}
    for uav in config.uavs:  # the base file has the attacker's and the one defender's
        if f"{uav}_material" not in known:
            _sub(asset, "material", name=f"{uav}_material", rgba=_fmt(*uav_rgba(uav)))
    world = root.find("worldbody")
    a = config.arena
    cx, cy = (a.x_min_km + a.x_max_km) / 2, (a.y_min_km + a.y_max_km) / 2
    hx, hy = (a.x_max_km - a.x_min_km) / 2, (a.y_max_km - a.y_min_km) / 2
    t = a.wall_thickness_km
    wall_h = config.obstacles.height_km
    _sub(
        world,
        "geom",
        name=names.GROUND,
        type="plane",
        size=_fmt(hx + t, hy + t, 1),
        pos=_fmt(cx, cy, 0),
        material="ground_material",
        contype=0,
        conaffinity=0,
    )
    walls = {
        "wall_west": ((a.x_min_km - t / 2, cy), (t / 2, hy + t)),
        "wall_east": ((a.x_max_km + t / 2, cy), (t / 2, hy + t)),
        "wall_south": ((cx, a.y_min_km - t / 2), (hx + t, t / 2)),
        "wall_north": ((cx, a.y_max_km + t / 2), (hx + t, t / 2)),
    }
    for wall in names.WALLS:
        (px, py), (sx, sy) = walls[wall]
        _sub(
            world,
            "geom",
            name=wall,
            type="box",
            size=_fmt(sx, sy, wall_h / 2),
            pos=_fmt(px, py, wall_h / 2),
            material="wall_material",
            contype=0,
            conaffinity=0,
        )
    tg = config.target
    _sub(
        world,
        "site",
        name=names.TARGET_SITE,
        type="cylinder",
        size=_fmt(tg.radius_km, 0.01),
        pos=_fmt(tg.x_km, tg.y_km, 0.02),
        material="target_material",
    )
    # Top-down camera framing the arena (plus walls) at the default 4:3 aspect.
    fovy = 45.0
    half = max(hy + t, (hx + t) * 3 / 4) * 1.04
    cam_z = half / math.tan(math.radians(fovy / 2))
    _sub(
        world,
        "camera",
        name=names.TOP_CAMERA,
        pos=_fmt(cx, cy, cam_z),
        xyaxes="1 0 0 0 1 0",
        fovy=_fmt(fovy),
    )
    for k, r in enumerate(radii):
        body = _sub(
            world, "body", name=names.obstacle_body(k), mocap="true", pos=_fmt(cx, cy, -10 * wall_h)
        )
        _sub(
            body,
            "geom",
            name=names.obstacle_geom(k),
            type="cylinder",
            size=_fmt(r, wall_h / 2),
            pos=_fmt(0, 0, wall_h / 2),
            material="obstacle_material",
            contype=0,
            conaffinity=0,
        )
    actuators = _sub(root, "actuator")
    sensors = _sub(root, "sensor")
    for uav in config.uavs:
        _add_uav(world, actuators, sensors, config, uav)
    root.find("visual/map").set("zfar", _fmt(4 * cam_z))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
