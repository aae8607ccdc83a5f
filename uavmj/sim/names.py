"""Names of every MJCF element the code refers to: the one place that spells them.

A world holds the attacker and ``defender.count`` defenders (docs/design.md §12): the UAVs of
:func:`world_uavs`. With one defender they are :data:`UAVS`, ``attacker`` and ``defender``;
with N > 1 the defenders are ``defender_0`` ... ``defender_{N-1}``. Each UAV ``u`` owns a body
``u`` with joints ``u_x``, ``u_y``, ``u_yaw``, a hull geom, a visual geom, a thrust site, lidar
sites and rangefinders ``u_ray_<i>``, and actuators.
"""

from __future__ import annotations

#: The two sides, and the UAV names of a world with one defender.
UAVS = ("attacker", "defender")
SIDES = UAVS
#: Most defenders a world can hold (``defender.count``).
MAX_DEFENDERS = 4
#: Most obstacles a world can hold (the length of ``obstacles.radii_km``, and of a scenario's
#: ``obstacles``; the paper has 9). It bounds a scenario file's lines (docs/design.md §9.2).
MAX_OBSTACLES = 64


def defenders(count: int) -> tuple[str, ...]:
    """The defender names of a world with ``count`` defenders: ``("defender",)`` for one, else
    ``("defender_0", ..., "defender_{count-1}")``."""
    if count == 1:
        return ("defender",)
    return tuple(f"defender_{i}" for i in range(count))


def world_uavs(count: int) -> tuple[str, ...]:
    """Every UAV of a world with ``count`` defenders, the attacker first."""
    return ("attacker", *defenders(count))


def side(uav: str) -> str:
    """The side of a UAV name: ``"attacker"`` or ``"defender"`` (a ValueError otherwise)."""
    if uav == "attacker" or uav == "defender":
        return uav
    if uav.startswith("defender_") and uav[len("defender_") :].isdigit():
        return "defender"
    raise ValueError(f"uav = {uav!r} is not a UAV name: attacker, defender or defender_<i>")


def is_uav(name: str) -> bool:
    """Whether ``name`` is a UAV name (``attacker``, ``defender``, ``defender_<i>``)."""
    try:
        side(name)
    except ValueError:
        return False
    return True


def defender_index(uav: str) -> int:
    """The index of a defender among its world's defenders (``defender`` is 0)."""
    if side(uav) != "defender":
        raise ValueError(f"uav = {uav!r} is not a defender")
    return 0 if uav == "defender" else int(uav[len("defender_") :])


GROUND = "ground"
WALLS = ("wall_west", "wall_east", "wall_south", "wall_north")
TARGET_SITE = "target_zone"
TOP_CAMERA = "top"
LIGHT = "sun"


def uav_index(uav: str) -> int:
    """A UAV's stable index in a world: the attacker 0, defender ``i`` 1 + i."""
    return 0 if side(uav) == "attacker" else 1 + defender_index(uav)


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
