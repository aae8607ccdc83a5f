"""Every number of the paper's Tables 3 and 5 and of docs/design.md §3, in frozen dataclasses.

Units are in the field names (km, s, rad). Every field carries an allowed range; constructing a
config with a value outside it raises :class:`ConfigError` naming the dotted key and the range.
Configs round-trip through TOML (:func:`load_config`, :func:`dump_config`) and take CLI-style
overrides (``"attacker.max_speed_kmps=0.3"``, :func:`apply_overrides`).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomlkit

from uavmj.sim import names
from uavmj.sim.atomic import atomic_write_text
from uavmj.sim.fields import ConfigError
from uavmj.sim.fields import Validated as _Validated
from uavmj.sim.fields import range_text as _range_text
from uavmj.sim.fields import ranged as _f
from uavmj.sim.inputs import read_input_text
from uavmj.sim.learner_config import DDPGConfig, SACConfig, TD3Config
from uavmj.sim.sim_config import DynamicsConfig, SimConfig

__all__ = [
    "ArenaConfig",
    "ConfigError",
    "Config",
    "DDPGConfig",
    "DefenderConfig",
    "DynamicsConfig",
    "LidarConfig",
    "ObservationConfig",
    "ObstacleConfig",
    "RewardConfig",
    "SACConfig",
    "SimConfig",
    "TD3Config",
    "TargetConfig",
    "UavConfig",
    "apply_overrides",
    "config_diff",
    "config_from_dict",
    "config_to_dict",
    "dump_config",
    "load_config",
    "replace",
]

UAV_NAMES = ("attacker", "defender")
#: Who carries the radar numbers in its observation (docs/design.md §3.10)
RADAR_MODES = ("none", "defender", "both")
#: The longest action history an observation may carry (docs/design.md §3.12)
MAX_PREVIOUS_ACTIONS = 8
INF = math.inf


@dataclass(frozen=True)
class ArenaConfig(_Validated):
    """The rectangular battlefield (Table 3). Leaving it ends the episode."""

    x_min_km: float = _f(0.0, -1e4, 1e4, doc="left boundary")
    x_max_km: float = _f(100.0, -1e4, 1e4, doc="right boundary")
    y_min_km: float = _f(0.0, -1e4, 1e4, doc="bottom boundary")
    y_max_km: float = _f(80.0, -1e4, 1e4, doc="top boundary")
    wall_thickness_km: float = _f(1.0, 0.01, 100.0, doc="thickness of the ray-blocking walls")

    _prefix = "arena."

    def _check_relations(self) -> None:
        if self.x_max_km <= self.x_min_km:
            raise ConfigError(
                f"arena.x_max_km = {self.x_max_km} must exceed arena.x_min_km = {self.x_min_km}"
            )
        if self.y_max_km <= self.y_min_km:
            raise ConfigError(
                f"arena.y_max_km = {self.y_max_km} must exceed arena.y_min_km = {self.y_min_km}"
            )


@dataclass(frozen=True)
class ObstacleConfig(_Validated):
    """Randomised cylinder obstacles (Table 3; overlap and clearance: docs/design.md §3.8)."""

    radii_km: tuple[float, ...] = _f(
        (4.0, 4.0, 4.0, 5.0, 5.0, 5.0, 6.0, 6.0, 6.0),
        0.01,
        1e3,
        doc="radius of each obstacle; the count is the length (paper: 3 each of 4, 5, 6 km)",
    )
    region_x_km: tuple[float, ...] = _f(
        (15.0, 85.0), -1e4, 1e4, doc="[min, max] of obstacle centre x"
    )
    region_y_km: tuple[float, ...] = _f(
        (15.0, 65.0), -1e4, 1e4, doc="[min, max] of obstacle centre y"
    )
    allow_overlap: bool = _f(False, doc="let obstacle circles overlap (the paper does not say)")
    min_gap_km: float = _f(0.0, 0.0, 1e3, doc="least free gap between two obstacle circles")
    start_clearance_km: float = _f(
        2.0, 0.0, 1e3, doc="least gap between an obstacle and a UAV start"
    )
    target_clearance_km: float = _f(
        2.0, 0.0, 1e3, doc="least gap between an obstacle and the target circle"
    )
    height_km: float = _f(2.0, 0.1, 100.0, doc="cylinder height (visual; rays fly at lidar height)")
    max_tries: int = _f(10000, 1, 10**7, doc="rejection-sampling attempts per obstacle")

    _prefix = "obstacles."

    def _check_relations(self) -> None:
        if len(self.radii_km) > names.MAX_OBSTACLES:
            raise ConfigError(
                f"obstacles.radii_km lists {len(self.radii_km)} obstacles; at most "
                f"{names.MAX_OBSTACLES} are allowed"
            )
        for name in ("region_x_km", "region_y_km"):
            lo_hi = getattr(self, name)
            if len(lo_hi) != 2 or lo_hi[1] < lo_hi[0]:
                raise ConfigError(
                    f"obstacles.{name} = {list(lo_hi)} must be [min, max], min <= max"
                )


@dataclass(frozen=True)
class UavConfig(_Validated):
    """One UAV's limits, lidar range, start and size (Table 3; speeds in km/s)."""

    max_speed_kmps: float = _f(
        0.34, 0.0, 10.0, lo_open=True, doc="v_max (Table 3: attacker 0.34, defender 0.30)"
    )
    max_accel_kmps2: float = _f(0.02, 0.0, 1.0, lo_open=True, doc="a_max (20 m/s^2)")
    max_turn_rate_radps: float = _f(
        math.pi / 15.7,
        0.0,
        2 * math.pi,
        lo_open=True,
        doc="omega_max (attacker pi/15.7, defender pi/22.6)",
    )
    lidar_range_km: float = _f(
        12.0, 0.0, 1e3, lo_open=True, doc="lidar range R (attacker 12, defender 8)"
    )
    start_x_km: float = _f(2.5, -1e4, 1e4, doc="start x")
    start_y_km: float = _f(2.5, -1e4, 1e4, doc="start y")
    start_heading_rad: float = _f(math.pi / 4, -100.0, 100.0, doc="start heading (wrapped)")
    start_speed_fraction: float = _f(0.5, 0.0, 1.0, doc="start speed as a fraction of v_max")
    hull_radius_km: float = _f(0.5, 0.001, 10.0, doc="radius of the hull the other lidar sees")

    _prefix = "uav."


@dataclass(frozen=True)
class DefenderConfig(UavConfig):
    """The defenders' limits, lidar range, start and size (Table 3), and how many fly
    (docs/design.md §12); every defender has the same limits."""

    count: int = _f(
        1, 1, names.MAX_DEFENDERS, doc="defenders in the world (the paper: 1; docs/design.md §12)"
    )
    spread_deg: float = _f(
        30.0,
        0.0,
        180.0,
        doc="with several defenders: angle between neighbours' starts on the arc through the "
        "start around the target centre",
    )
    team_obs: bool = _f(
        True,
        doc="with several defenders: each one's observation appends its team-mates' relative "
        "positions to its own 11 numbers",
    )

    _prefix = "defender."


def _attacker() -> UavConfig:
    return UavConfig()


def _defender() -> DefenderConfig:
    return DefenderConfig(
        max_speed_kmps=0.30,
        max_turn_rate_radps=math.pi / 22.6,
        lidar_range_km=8.0,
        start_x_km=97.5,
        start_y_km=77.5,
        start_heading_rad=5 * math.pi / 4,
    )


@dataclass(frozen=True)
class LidarConfig(_Validated):
    """The lidar fan: ``n_rays`` rays evenly over ``fov_deg``, centred on the heading."""

    n_rays: int = _f(7, 2, 64, doc="rays per UAV (paper: 7)")
    fov_deg: float = _f(120.0, 1.0, 360.0, doc="angle covered, first to last ray (paper: 120)")
    height_km: float = _f(1.0, 0.01, 100.0, doc="height of the horizontal ray plane")
    defender_visible_in_duel: bool = _f(
        True, doc="in the duel, the attacker's lidar sees the defender's hull (docs/design.md §3.7)"
    )
    range_noise_std_m: float = _f(
        0.0,
        0.0,
        1e5,
        doc="Gaussian noise (std, metres) on each hit ray's measured distance; 0: off "
        "(docs/design.md §3.9)",
    )
    dropout_prob: float = _f(
        0.0, 0.0, 1.0, doc="probability that a ray reads 'nothing hit' (max range); 0: off"
    )

    _prefix = "lidar."

    @property
    def noisy(self) -> bool:
        """Whether the lidar readings carry noise or dropouts (docs/design.md §3.9)."""
        return self.range_noise_std_m > 0.0 or self.dropout_prob > 0.0


@dataclass(frozen=True)
class ObservationConfig(_Validated):
    """What the observations hold beyond the paper's 11 numbers (docs/design.md §3.10).

    ``radar`` adds 5 numbers after a UAV's 11 (before a defender's team part, §12), about the
    attacker for a defender and about the nearest flying defender for the attacker:
    range / arena diagonal (in [0, 1] inside the arena), sin and cos of the bearing from the
    own heading (counter-clockwise positive), closing speed / (attacker + defender v_max)
    (positive when closing) and line-of-sight rate / ((attacker + defender v_max) /
    ``target.kill_radius_km``) (counter-clockwise positive), the last two clipped to [-1, 1]
    (no running state reaches the clip). Code: ``uavmj.sim.radar``.

    ``previous_actions`` (docs/design.md §3.12) adds a UAV's own last k clipped actions after
    those, the latest first: ``[a_{t-1}, ..., a_{t-k}]``, each (acceleration, turn rate) in
    [-1, 1], zeros before the first step. Code: ``uavmj.tasks.memory``.
    """

    radar: str = _f(
        "none",
        choices=RADAR_MODES,
        doc="radar numbers after the 11: 'none', 'defender' (each defender's, about the "
        "attacker) or 'both' (also the attacker's, about the nearest defender, stage 3 on)",
    )
    previous_actions: int = _f(
        0,
        0,
        MAX_PREVIOUS_ACTIONS,
        doc="memory: each UAV's own last k actions (2 numbers each, in [-1, 1], the latest "
        "first, zeros at the episode start) after the 11 and the radar numbers (§3.12)",
    )

    _prefix = "observation."


@dataclass(frozen=True)
class TargetConfig(_Validated):
    """The target zone the attacker must reach and the defender's kill radius (Table 3)."""

    x_km: float = _f(95.0, -1e4, 1e4, doc="target centre x")
    y_km: float = _f(75.0, -1e4, 1e4, doc="target centre y")
    radius_km: float = _f(5.0, 0.0, 1e3, lo_open=True, doc="R_t")
    kill_radius_km: float = _f(1.0, 0.0, 1e3, lo_open=True, doc="R_f, defender's attack distance")

    _prefix = "target."


@dataclass(frozen=True)
class RewardConfig(_Validated):
    """Paper eq. 7-9 as read in docs/design.md §3.3-3.4: weighted guided terms plus sparse +-10."""

    w_distance: float = _f(0.3, -100.0, 100.0, doc="alpha_1 on R_d = d_{t-1} - d_t (km)")
    w_lidar: float = _f(0.2, -100.0, 100.0, doc="alpha_2 on R_h = sum(x_n - 1)")
    w_speed: float = _f(0.2, -100.0, 100.0, doc="alpha_3 on R_v = v / v_max")
    w_heading: float = _f(0.3, -100.0, 100.0, doc="alpha_4 on R_c = -|wrap(psi_opt - psi)| / pi")
    collision_reward: float = _f(-10.0, -1e4, 0.0, doc="R_1 = R_2: boundary or obstacle")
    success_reward: float = _f(10.0, 0.0, 1e4, doc="R_3: target reached / attacker destroyed")

    _prefix = "reward."


@dataclass(frozen=True)
class Config(_Validated):
    """The whole uavmj configuration: Table 3 world, Table 5 agent, docs/design.md §3 readings."""

    arena: ArenaConfig = field(default_factory=ArenaConfig)
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)
    attacker: UavConfig = field(default_factory=_attacker)
    defender: DefenderConfig = field(default_factory=_defender)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    td3: TD3Config = field(default_factory=TD3Config)
    sac: SACConfig = field(default_factory=SACConfig)

    def uav(self, name: str) -> UavConfig:
        """The :class:`UavConfig` of a UAV: ``"attacker"``, or any defender (``"defender"``,
        ``"defender_<i>"``: they share the ``defender`` section)."""
        try:
            return getattr(self, names.side(name))
        except (ValueError, AttributeError):
            raise ConfigError(
                f"uav = {name!r} is not allowed: one of 'attacker', 'defender', 'defender_<i>'"
            ) from None

    @property
    def uavs(self) -> tuple[str, ...]:
        """Every UAV of this config's world: the attacker, then ``defender.count`` defenders."""
        return names.world_uavs(self.defender.count)

    @property
    def defenders(self) -> tuple[str, ...]:
        """The defender names of this config's world (``names.defenders(defender.count)``)."""
        return names.defenders(self.defender.count)

    def defender_start(self, index: int) -> tuple[float, float, float]:
        """The default start ``(x_km, y_km, heading_rad)`` of defender ``index`` (§12).

        One defender starts at ``defender.start_x_km, start_y_km``. N defenders stand on the
        arc through that point around the target centre, ``defender.spread_deg`` apart and
        centred on it (defender i turned by ``(i - (N - 1) / 2) * spread_deg``, counter-
        clockwise), all with the configured heading; an odd count keeps the middle one on the
        configured start exactly.
        """
        d = self.defender
        turn = math.radians((index - (d.count - 1) / 2) * d.spread_deg)
        if turn == 0.0:
            return d.start_x_km, d.start_y_km, d.start_heading_rad
        tx, ty = self.target.x_km, self.target.y_km
        rx, ry = d.start_x_km - tx, d.start_y_km - ty
        c, s = math.cos(turn), math.sin(turn)
        return tx + c * rx - s * ry, ty + s * rx + c * ry, d.start_heading_rad

    def _check_relations(self) -> None:
        a = self.arena
        starts = [("attacker", (self.attacker.start_x_km, self.attacker.start_y_km), "")]
        for i in range(self.defender.count):
            x, y, _ = self.defender_start(i)
            how = f" (defender {i} of defender.count = {self.defender.count} on the arc of "
            how += f"defender.spread_deg = {self.defender.spread_deg:g})"
            starts.append(("defender", (x, y), how if self.defender.count > 1 else ""))
        for name, (x, y), how in starts:
            if not (a.x_min_km < x < a.x_max_km and a.y_min_km < y < a.y_max_km):
                raise ConfigError(
                    f"{name}.start_x_km/start_y_km = ({x}, {y}){how} must lie inside the "
                    f"arena ({a.x_min_km}, {a.x_max_km}) x ({a.y_min_km}, {a.y_max_km})"
                )


_SECTIONS = {f.name: f for f in dataclasses.fields(Config)}


def _section_type(name: str) -> type:
    return {
        "arena": ArenaConfig,
        "obstacles": ObstacleConfig,
        "attacker": UavConfig,
        "defender": DefenderConfig,
        "lidar": LidarConfig,
        "observation": ObservationConfig,
        "target": TargetConfig,
        "reward": RewardConfig,
        "dynamics": DynamicsConfig,
        "sim": SimConfig,
        "ddpg": DDPGConfig,
        "td3": TD3Config,
        "sac": SACConfig,
    }[name]


def _build_section(name: str, values: dict, base: Any) -> Any:
    cls = _section_type(name)
    known = {f.name for f in dataclasses.fields(cls)}
    for key in values:
        if key not in known:
            raise ConfigError(
                f"unknown key {name}.{key}: allowed keys are " + ", ".join(sorted(known))
            )
    merged = {f.name: getattr(base, f.name) for f in dataclasses.fields(cls)}
    merged.update(values)
    obj = cls.__new__(cls)
    for k, v in merged.items():
        object.__setattr__(obj, k, v)
    # Validate with the section's own dotted prefix so the error names e.g. "defender.x".
    try:
        obj.__post_init__()
    except ConfigError as e:
        msg = str(e)
        if msg.startswith("uav."):
            msg = f"{name}." + msg[len("uav.") :]
        raise ConfigError(msg) from None
    return obj


def config_from_dict(data: dict, base: Config | None = None) -> Config:
    """Build a :class:`Config` from nested dicts (as read from TOML) on top of ``base``."""
    base = base or Config()
    if not isinstance(data, dict):
        raise ConfigError(f"config must be a table of sections, got {type(data).__name__}")
    sections = {}
    for name, values in data.items():
        if name not in _SECTIONS:
            raise ConfigError(
                f"unknown section {name!r}: allowed sections are " + ", ".join(_SECTIONS)
            )
        if not isinstance(values, dict):
            raise ConfigError(f"section {name!r} must be a table of keys")
        sections[name] = _build_section(name, values, getattr(base, name))
    merged = {n: sections.get(n, getattr(base, n)) for n in _SECTIONS}
    return Config(**merged)


def config_to_dict(config: Config) -> dict:
    """Nested plain dicts (tuples as lists), ready for TOML or JSON."""
    out = {}
    for name in _SECTIONS:
        sec = getattr(config, name)
        out[name] = {
            f.name: list(v) if isinstance(v := getattr(sec, f.name), tuple) else v
            for f in dataclasses.fields(sec)
        }
    return out


# The writer is hand-made on purpose: tomli-w writes no comments and puts every array on
# several lines, while dump_config writes each key on one line with its doc and allowed range as
# a comment (assets/configs/*.toml). A config holds only booleans, integers, finite floats,
# strings and lists of numbers; repr() of a float and json.dumps() of a string are valid TOML.
def dump_config(config: Config, path: str | Path | None = None, *, header: str = "") -> str:
    """Write ``config`` as commented TOML (atomically when ``path`` is given); return the text.

    Every key carries its docstring and allowed range as a comment (tomlkit, which writes
    comments; two spaces before each ``#``).
    """
    doc = tomlkit.document()
    for line in header.splitlines():
        doc.add(tomlkit.comment(line))
    if header:
        doc.add(tomlkit.nl())
    for name in _SECTIONS:
        section = getattr(config, name)
        table = tomlkit.table()
        table.comment((type(section).__doc__ or "").strip().splitlines()[0])
        table.trivia.comment_ws = "  "
        for f in dataclasses.fields(section):
            value = getattr(section, f.name)
            item = tomlkit.item(list(value) if isinstance(value, tuple) else value)
            note = f.metadata.get("doc", "")
            if f.metadata and not isinstance(value, (bool, str)):
                note = f"{note}; allowed {_range_text(f.metadata)}" if note else ""
            elif f.metadata.get("choices"):
                note = f"{note}; {_range_text(f.metadata)}"
            if note:
                item.comment(note)
                item.trivia.comment_ws = "  "
            table.add(f.name, item)
        doc.add(name, table)
    text = tomlkit.dumps(doc)
    if path is not None:
        atomic_write_text(Path(path), text)
    return text


def load_config(
    path: str | Path | None = None,
    overrides: list[str] | None = None,
    *,
    base: Config | None = None,
) -> Config:
    """Read a TOML config (any subset of sections and keys) over ``base`` (default: the
    paper's defaults), then apply ``overrides``."""
    config = base or Config()
    if path is not None:
        config = config_from_dict(read_config_file(path), config)
    if overrides:
        config = apply_overrides(config, overrides)
    return config


#: Largest config file read: 1 MiB, about 100 times the commented default config that
#: ``dump_config`` writes (9.2 kB) and room for a 64-obstacle ``radii_km`` many times over.
CONFIG_FILE_LIMIT = 1 << 20


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The TOML of a config file as a dict: a regular file of at most
    :data:`CONFIG_FILE_LIMIT` bytes of UTF-8 (:mod:`uavmj.sim.inputs`); :class:`ConfigError`
    naming the file otherwise."""
    text = read_input_text(path, "config file", CONFIG_FILE_LIMIT, ConfigError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {path} is not valid TOML: {e}") from None
    except RecursionError:
        raise ConfigError(f"config file {path}: TOML nested too deeply") from None
    except ValueError:  # an integer longer than Python converts (4300 digits)
        raise ConfigError(
            f"config file {path}: an integer of more than {sys.get_int_max_str_digits()} "
            "digits; no value can be that long"
        ) from None


def _parse_value(text: str, key: str = "value") -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word such as dynamic
    except RecursionError:
        raise ConfigError(f"override {key}: the value is nested too deeply") from None
    except ValueError:  # an integer longer than Python converts (4300 digits)
        raise ConfigError(
            f"override {key}: an integer of more than {sys.get_int_max_str_digits()} digits; no "
            "value can be that long"
        ) from None


def apply_overrides(config: Config, overrides: list[str]) -> Config:
    """Apply ``["section.key=value", ...]`` (values in TOML syntax; bare words are strings)."""
    data: dict[str, dict] = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like section.key=value")
        key, _, value = item.partition("=")
        parts = key.strip().split(".")
        if len(parts) != 2:
            raise ConfigError(f"override key {key!r} must be section.key, e.g. sim.model")
        data.setdefault(parts[0], {})[parts[1]] = _parse_value(value.strip(), key.strip())
    return config_from_dict(data, config)


def replace(config: Config, **sections: dict) -> Config:
    """``replace(cfg, sim={"model": "dynamic"})``: a copy with some keys changed."""
    return config_from_dict(sections, config)


_ABSENT = object()  # a key one side of config_diff lacks


def config_diff(
    old: dict, new: dict, *, defaults: dict | None = None, label: str = "old"
) -> list[str]:
    """``"section.key: <label> old_value, now new_value"`` for each key where the nested config
    dicts ``old`` (a saved run's) and ``new`` (:func:`config_to_dict`) differ, sorted by key.

    A key that one side lacks (a config of another version) counts
    as its value in ``defaults`` (e.g. ``config_to_dict(Config())``) when that has it; otherwise
    it differs from any value and shows as ``<absent>``.
    """
    return _diff(old, new, defaults or {}, label, "")


def _diff(old: dict, new: dict, defaults: dict, label: str, prefix: str) -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        va, vb = old.get(k, defaults.get(k, _ABSENT)), new.get(k, defaults.get(k, _ABSENT))
        if isinstance(va, dict) and isinstance(vb, dict):
            sub = defaults.get(k)
            out += _diff(va, vb, sub if isinstance(sub, dict) else {}, label, f"{prefix}{k}.")
        elif va is _ABSENT or vb is _ABSENT or va != vb:
            shown = ["<absent>" if v is _ABSENT else repr(v) for v in (va, vb)]
            out.append(f"{prefix}{k}: {label} {shown[0]}, now {shown[1]}")
    return out
