"""Obstacle layouts and starts: seeded sampling per Table 3, and scenario files.

A scenario file is JSON lines, one episode per line::

    {"obstacles": [[x_km, y_km, r_km], ...],
     "attacker": {"x": 2.5, "y": 2.5, "heading": 0.785, "speed": 0.17},   # optional
     "defender": {"x": 97.5, "y": 77.5, "heading": 3.93, "speed": 0.15}}  # optional

Units km, rad, km/s. Missing UAV entries take the config's start. Malformed lines raise
:class:`ScenarioError` with the line number and the field.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavmj.sim.atomic import atomic_write_text
from uavmj.sim.config import Config

__all__ = [
    "Scenario",
    "ScenarioError",
    "UavStart",
    "default_start",
    "episode_scenario",
    "load_scenarios",
    "parse_scenario",
    "sample_obstacles",
    "sample_scenario",
    "save_scenarios",
]


class ScenarioError(ValueError):
    """A scenario (file line or dict) is malformed; the message names the line and field."""


@dataclass(frozen=True)
class UavStart:
    """Initial pose of one UAV: km, rad, km/s."""

    x: float
    y: float
    heading: float
    speed: float

    def to_dict(self) -> dict[str, float]:
        return {"x": self.x, "y": self.y, "heading": self.heading, "speed": self.speed}


@dataclass(frozen=True)
class Scenario:
    """One episode's layout: obstacles ``(n, 3)`` rows (x_km, y_km, r_km) and optional starts."""

    obstacles: np.ndarray
    attacker: UavStart | None = None
    defender: UavStart | None = None
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def radii_km(self) -> tuple[float, ...]:
        """Radii sorted ascending: the key of the compiled model that hosts this layout."""
        return tuple(sorted(float(r) for r in self.obstacles[:, 2]))

    def sorted_obstacles(self) -> np.ndarray:
        """Obstacles ordered by radius (stable), matching the model slots of ``radii_km``."""
        order = np.argsort(self.obstacles[:, 2], kind="stable")
        return self.obstacles[order]

    def start(self, uav: str, config: Config) -> UavStart:
        """This scenario's start for ``uav``, else the config's."""
        own = getattr(self, uav)
        return own if own is not None else default_start(config, uav)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"obstacles": [[float(v) for v in row] for row in self.obstacles]}
        for uav in ("attacker", "defender"):
            if getattr(self, uav) is not None:
                out[uav] = getattr(self, uav).to_dict()
        return out


def default_start(config: Config, uav: str) -> UavStart:
    """Table 3 start of ``uav``, at ``start_speed_fraction`` of v_max (DESIGN.md 3.8)."""
    u = config.uav(uav)
    return UavStart(
        u.start_x_km,
        u.start_y_km,
        u.start_heading_rad % (2 * math.pi),
        u.start_speed_fraction * u.max_speed_kmps,
    )


def sample_obstacles(config: Config, rng: np.random.Generator) -> np.ndarray:
    """Sample centres for ``config.obstacles.radii_km`` by rejection (seeded by ``rng``).

    Centres are uniform in the region; unless ``allow_overlap`` no two circles come closer than
    ``min_gap_km``; every circle keeps ``start_clearance_km`` from both starts and
    ``target_clearance_km`` from the target circle. Larger obstacles are placed first.

    Returns:
      ``(n, 3)`` rows (x, y, r) in the order of ``radii_km``.
    """
    oc = config.obstacles
    radii = np.asarray(oc.radii_km, dtype=float)
    starts = np.array(
        [
            [config.attacker.start_x_km, config.attacker.start_y_km],
            [config.defender.start_x_km, config.defender.start_y_km],
        ]
    )
    target = np.array([config.target.x_km, config.target.y_km])
    out = np.zeros((len(radii), 3))
    placed: list[int] = []
    for k in np.argsort(-radii, kind="stable"):
        r = radii[k]
        for _ in range(oc.max_tries):
            c = np.array([rng.uniform(*oc.region_x_km), rng.uniform(*oc.region_y_km)])
            if np.any(np.hypot(*(starts - c).T) < r + oc.start_clearance_km):
                continue
            if np.hypot(*(target - c)) < r + config.target.radius_km + oc.target_clearance_km:
                continue
            if not oc.allow_overlap and placed:
                others = out[placed]
                gaps = np.hypot(*(others[:, :2] - c).T) - others[:, 2] - r
                if np.any(gaps < oc.min_gap_km):
                    continue
            out[k] = (c[0], c[1], r)
            placed.append(int(k))
            break
        else:
            raise ScenarioError(
                f"could not place obstacle {int(k)} (radius {r} km) in {oc.max_tries} tries "
                f"(obstacles.max_tries): loosen obstacles.min_gap_km or the clearances"
            )
    return out


def sample_scenario(config: Config, rng: np.random.Generator) -> Scenario:
    """A random layout with the config's starts."""
    return Scenario(obstacles=sample_obstacles(config, rng))


def episode_scenario(config: Config, seed: int, episode: int) -> Scenario:
    """The sampled layout of episode ``episode`` under ``seed``: ``default_rng([seed, episode])``.

    Independent of batch size and chunking, so every evaluation backend and every policy pair
    meets the same layouts. Results are cached (rejection sampling costs about 1 ms a layout;
    evaluations repeat layouts).
    """
    return _episode_scenario(config, int(seed), int(episode))


@functools.lru_cache(maxsize=20_000)
def _episode_scenario(config: Config, seed: int, episode: int) -> Scenario:
    return sample_scenario(config, np.random.default_rng([seed, episode]))


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where} = {value!r} must be a finite number")
    return float(value)


def _parse_start(value: Any, where: str) -> UavStart:
    if not isinstance(value, dict):
        raise ScenarioError(f"{where} must be an object with x, y, heading, speed")
    unknown = set(value) - {"x", "y", "heading", "speed"}
    if unknown:
        raise ScenarioError(
            f"{where} has unknown field(s) {sorted(unknown)}: allowed x, y, heading, speed"
        )
    for key in ("x", "y", "heading", "speed"):
        if key not in value:
            raise ScenarioError(f"{where}.{key} is missing")
    speed = _number(value["speed"], f"{where}.speed")
    if speed < 0:
        raise ScenarioError(f"{where}.speed = {speed} must be >= 0 km/s")
    return UavStart(
        _number(value["x"], f"{where}.x"),
        _number(value["y"], f"{where}.y"),
        _number(value["heading"], f"{where}.heading") % (2 * math.pi),
        speed,
    )


def parse_scenario(data: Any, where: str = "scenario") -> Scenario:
    """Validate one scenario dict; ``where`` prefixes error messages (e.g. ``"file:3"``)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: must be a JSON object with an 'obstacles' list")
    unknown = set(data) - {"obstacles", "attacker", "defender"}
    if unknown:
        raise ScenarioError(
            f"{where}: unknown field(s) {sorted(unknown)}: allowed obstacles, attacker, defender"
        )
    if "obstacles" not in data:
        raise ScenarioError(f"{where}: field 'obstacles' is missing")
    obs = data["obstacles"]
    if not isinstance(obs, list):
        raise ScenarioError(f"{where}: field 'obstacles' must be a list of [x_km, y_km, r_km]")
    rows = []
    for i, row in enumerate(obs):
        if not isinstance(row, list) or len(row) != 3:
            raise ScenarioError(f"{where}: field 'obstacles[{i}]' = {row!r} must be [x, y, r]")
        x, y, r = (_number(v, f"{where}: field 'obstacles[{i}]'") for v in row)
        if r <= 0:
            raise ScenarioError(f"{where}: field 'obstacles[{i}]' radius {r} must be > 0 km")
        rows.append((x, y, r))
    starts = {}
    for uav in ("attacker", "defender"):
        if uav in data:
            starts[uav] = _parse_start(data[uav], f"{where}: field '{uav}'")
    return Scenario(obstacles=np.array(rows, dtype=float).reshape(-1, 3), **starts)


def iter_scenarios(path: str | Path) -> Iterator[Scenario]:
    """Yield the scenarios of a JSON-lines file; blank lines are skipped."""
    path = Path(path)
    if not path.exists():
        raise ScenarioError(f"scenario file {path} does not exist")
    with path.open() as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            where = f"{path}:{lineno}"
            try:
                data = json.loads(line)
            except json.JSONDecodeError as e:
                raise ScenarioError(f"{where}: not valid JSON ({e.msg})") from None
            yield parse_scenario(data, where)


def load_scenarios(path: str | Path) -> list[Scenario]:
    """All scenarios of a JSON-lines file (see the module docstring)."""
    scenarios = list(iter_scenarios(path))
    if not scenarios:
        raise ScenarioError(f"scenario file {path} has no scenarios")
    return scenarios


def save_scenarios(path: str | Path, scenarios: Iterable[Scenario]) -> Path:
    """Write scenarios as JSON lines, atomically."""
    text = "".join(json.dumps(s.to_dict()) + "\n" for s in scenarios)
    return atomic_write_text(path, text)


def scenario_list(scenarios: Any, what: str = "environment") -> list[Scenario] | None:
    """Fixed layouts of an environment or batch from any accepted form, or None to sample.

    Accepted: None (sample), a :class:`Scenario`, a scenario dict, a JSON-lines file path, or a
    sequence of scenarios and dicts. An empty sequence and layouts with different obstacle radii
    (one compiled model holds one set of radii) raise :class:`ScenarioError`; ``what`` names the
    consumer in that message.
    """
    from collections.abc import Mapping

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
                f"{list(first)}: one {what} needs one set of radii"
            )
    return out
