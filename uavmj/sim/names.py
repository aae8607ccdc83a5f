"""Names of every MJCF element the code refers to: the one place that spells them.

Each UAV ``u`` in :data:`UAVS` owns a body ``u`` with joints ``u_x``, ``u_y``, ``u_yaw``, a hull
geom, a visual geom, a thrust site, lidar sites and rangefinders ``u_ray_<i>``, and actuators.
"""

from __future__ import annotations

UAVS = ("attacker", "defender")

GROUND = "ground"
WALLS = ("wall_west", "wall_east", "wall_south", "wall_north")
TARGET_SITE = "target_zone"
TOP_CAMERA = "top"
LIGHT = "sun"


def uav_index(uav: str) -> int:
    """A UAV's stable index in a world: the attacker 0, the defender 1."""
    return UAVS.index(uav)


def obstacle_body(k: int) -> str:
    """Mocap body of obstacle ``k``."""
    return f"obstacle_{k}"


def obstacle_geom(k: int) -> str:
    """Cylinder geom of obstacle ``k``."""
    return f"obstacle_{k}_geom"


def joint_x(uav: str) -> str:
    return f"{uav}_x"


def joint_y(uav: str) -> str:
    return f"{uav}_y"


def joint_yaw(uav: str) -> str:
    return f"{uav}_yaw"


def hull_geom(uav: str) -> str:
    """The collision hull the other UAV's lidar can see (radius ``hull_radius_km``)."""
    return f"{uav}_hull"


def visual_geom(uav: str) -> str:
    """The aircraft-shaped visual, drawn above the ray plane so that no ray hits it."""
    return f"{uav}_visual"


def thrust_site(uav: str) -> str:
    return f"{uav}_thrust_site"


def lidar_site(uav: str, i: int) -> str:
    return f"{uav}_lidar_{i}"


def rangefinder(uav: str, i: int) -> str:
    return f"{uav}_ray_{i}"


def thrust_actuator(uav: str) -> str:
    """Forward-speed servo: control = commanded acceleration a (km/s^2)."""
    return f"{uav}_thrust"


def yaw_actuator(uav: str) -> str:
    """Yaw-rate servo: control = commanded turn rate omega (rad/s)."""
    return f"{uav}_yaw_rate"


def side_slip_actuator(uav: str) -> str:
    """Passive lateral damper (no control)."""
    return f"{uav}_side_slip"


def drag_actuator(uav: str) -> str:
    """Passive aerodynamic drag along the body axis (no control)."""
    return f"{uav}_drag"
