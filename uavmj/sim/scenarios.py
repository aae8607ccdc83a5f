"""Obstacle layouts and starts: seeded sampling per Table 3, and scenario files.

A scenario file is JSON lines, one episode per line::

    {"obstacles": [[x_km, y_km, r_km], ...],
     "attacker": {"x": 2.5, "y": 2.5, "heading": 0.785, "speed": 0.17},   # optional
     "defender": {"x": 97.5, "y": 77.5, "heading": 3.93, "speed": 0.15}}  # optional

Units km, rad, km/s. Missing UAV entries take the config's start. With several defenders
(``defender.count = N``, docs/design.md §12) a line gives their starts as ``"defenders": [{...},
...]``, one per defender in order; the single ``"defender"`` key is for one defender, and a list
of another length than N is an error naming the field. Malformed lines raise
:class:`ScenarioError` with the line number and the field; an empty file is an error.

Given the run's :class:`~uavmj.sim.config.Config` (``load_scenarios(path, config)``,
``parse_scenario(data, where, config)`` or :func:`validate_scenario`), a scenario is also checked
against the world: every obstacle centre inside the arena, no two obstacles overlapping unless
``obstacles.allow_overlap``, every start strictly inside the arena and outside every obstacle
(where the termination rules would not end the episode at once), and every start speed in
[0, ``max_speed_kmps``].
"""

from __future__ import annotations

import difflib
import functools
import json
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavmj.sim import names
from uavmj.sim.atomic import atomic_write_text
from uavmj.sim.config import Config
from uavmj.sim.fields import shown
from uavmj.sim.inputs import iter_input_lines, open_input, parse_json

__all__ = [
    "MAX_SCENARIOS",
    "SCENARIO_FILE_LIMIT",
    "SCENARIO_LINE_LIMIT",
    "TRAINING_STREAM",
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
    "training_scenario",
    "validate_scenario",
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
    """One episode's layout: obstacles ``(n, 3)`` rows (x_km, y_km, r_km) and optional starts.

    ``defender`` is the start of a world's one defender, ``defenders`` those of its N
    defenders in order (at most one of the two is set).
    """

    obstacles: np.ndarray
    attacker: UavStart | None = None
    defender: UavStart | None = None
    extra: dict = field(default_factory=dict, compare=False)
    defenders: tuple[UavStart, ...] | None = None

    @property
    def radii_km(self) -> tuple[float, ...]:
        """Radii sorted ascending: the key of the compiled model that hosts this layout."""
        return tuple(sorted(float(r) for r in self.obstacles[:, 2]))

    def sorted_obstacles(self) -> np.ndarray:
        """Obstacles ordered by radius (stable), matching the model slots of ``radii_km``."""
        order = np.argsort(self.obstacles[:, 2], kind="stable")
        return self.obstacles[order]

    def own_start(self, uav: str, config: Config, where: str = "scenario") -> UavStart | None:
        """This scenario's own start for ``uav`` (None: the config's applies).

        Raises :class:`ScenarioError` where the scenario's defender starts do not fit
        ``defender.count``: a ``defenders`` list of another length, or the one-defender
        ``defender`` field in a world of several.
        """
        if names.side(uav) == "attacker":
            return self.attacker
        n = config.defender.count
        if self.defenders is not None:
            if len(self.defenders) != n:
                raise ScenarioError(
                    f"{where}: field 'defenders' has {len(self.defenders)} start(s) but "
                    f"defender.count = {n}: give one start per defender"
                )
            return self.defenders[names.defender_index(uav)]
        if self.defender is not None and n != 1:
            raise ScenarioError(
                f"{where}: field 'defender' is one defender's start but defender.count = {n}: "
                f"give 'defenders', a list of {n} starts"
            )
        return self.defender

    def start(self, uav: str, config: Config) -> UavStart:
        """This scenario's start for ``uav`` (any UAV name of the config's world), else the
        config's (:func:`default_start`)."""
        own = self.own_start(uav, config)
        return own if own is not None else default_start(config, uav)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"obstacles": [[float(v) for v in row] for row in self.obstacles]}
        for uav in ("attacker", "defender"):
            if getattr(self, uav) is not None:
                out[uav] = getattr(self, uav).to_dict()
        if self.defenders is not None:
            out["defenders"] = [s.to_dict() for s in self.defenders]
        return out


def default_start(config: Config, uav: str) -> UavStart:
    """Table 3 start of ``uav``, at ``start_speed_fraction`` of v_max (docs/design.md §3.8);
    several defenders stand on the arc of :meth:`Config.defender_start` (§12)."""
    u = config.uav(uav)
    x, y, heading = u.start_x_km, u.start_y_km, u.start_heading_rad
    if names.side(uav) == "defender":
        x, y, heading = config.defender_start(names.defender_index(uav))
    return UavStart(x, y, heading % (2 * math.pi), u.start_speed_fraction * u.max_speed_kmps)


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
        [[config.attacker.start_x_km, config.attacker.start_y_km]]
        + [config.defender_start(i)[:2] for i in range(config.defender.count)]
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


#: first word of the training layouts' stream ``default_rng([TRAINING_STREAM, seed, episode, 1])``
TRAINING_STREAM = 0x7261696E


def training_scenario(config: Config, seed: int, episode: int) -> Scenario:
    """The sampled layout of training episode ``episode`` of seed ``seed``.

    Drawn from ``default_rng([TRAINING_STREAM, seed, episode, 1])``. SeedSequence pads its
    entropy with zero words to its pool size of 4, so an evaluation's ``[seed, episode]``
    (32-bit values) is ``[seed, episode, 0, 0]``: the last word (1 here) always differs, hence
    the training stream is disjoint from every evaluation's by construction. Not cached.
    """
    entropy = [TRAINING_STREAM, int(seed), int(episode), 1]
    return sample_scenario(config, np.random.default_rng(entropy))


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where} = {shown(value)} must be a finite number")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond any float
        number = math.inf
    if not math.isfinite(number):
        raise ScenarioError(f"{where} = {shown(value)} must be a finite number")
    return number


def _parse_start(value: Any, where: str) -> UavStart:
    if not isinstance(value, dict):
        raise ScenarioError(f"{where} must be an object with x, y, heading, speed")
    allowed = ("x", "y", "heading", "speed")
    unknown = set(value) - set(allowed)
    if unknown:
        first = sorted(unknown)[0]
        raise ScenarioError(
            f"{where} has unknown field(s) {sorted(unknown)}{_close(first, allowed)}: allowed "
            "x, y, heading, speed"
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


def _close(name: str, allowed: Iterable[str]) -> str:
    near = difflib.get_close_matches(name, list(allowed), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""


def parse_scenario(data: Any, where: str = "scenario", config: Config | None = None) -> Scenario:
    """Validate one scenario dict; ``where`` prefixes error messages (e.g. ``"file:3"``).

    With ``config`` the scenario is also checked against the world (:func:`validate_scenario`).
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: must be a JSON object with an 'obstacles' list")
    allowed = ("obstacles", "attacker", "defender", "defenders")
    unknown = set(data) - set(allowed)
    if unknown:
        first = sorted(unknown)[0]
        raise ScenarioError(
            f"{where}: unknown field(s) {sorted(unknown)}{_close(first, allowed)}: allowed "
            "obstacles, attacker, defender, defenders"
        )
    if "obstacles" not in data:
        raise ScenarioError(f"{where}: field 'obstacles' is missing")
    obs = data["obstacles"]
    if not isinstance(obs, list):
        raise ScenarioError(f"{where}: field 'obstacles' must be a list of [x_km, y_km, r_km]")
    if len(obs) > names.MAX_OBSTACLES:
        raise ScenarioError(
            f"{where}: field 'obstacles' lists {len(obs)} obstacles; at most "
            f"{names.MAX_OBSTACLES} are allowed"
        )
    rows = []
    for i, row in enumerate(obs):
        if not isinstance(row, list) or len(row) != 3:
            raise ScenarioError(f"{where}: field 'obstacles[{i}]' = {row!r} must be [x, y, r]")
        x, y, r = (_number(v, f"{where}: field 'obstacles[{i}]'") for v in row)
        if r <= 0:
            raise ScenarioError(f"{where}: field 'obstacles[{i}]' radius {r} must be > 0 km")
        rows.append((x, y, r))
    starts: dict[str, Any] = {}
    for uav in ("attacker", "defender"):
        if uav in data:
            starts[uav] = _parse_start(data[uav], f"{where}: field '{uav}'")
    if "defenders" in data:
        if "defender" in data:
            raise ScenarioError(
                f"{where}: fields 'defender' and 'defenders' both given: 'defender' is the start "
                "of one defender, 'defenders' the list of several"
            )
        listed = data["defenders"]
        if not isinstance(listed, list) or not 1 <= len(listed) <= names.MAX_DEFENDERS:
            raise ScenarioError(
                f"{where}: field 'defenders' must be a list of 1 to {names.MAX_DEFENDERS} starts "
                "{x, y, heading, speed}, one per defender"
            )
        starts["defenders"] = tuple(
            _parse_start(v, f"{where}: field 'defenders[{i}]'") for i, v in enumerate(listed)
        )
    sc = Scenario(obstacles=np.array(rows, dtype=float).reshape(-1, 3), **starts)
    return sc if config is None else validate_scenario(sc, config, where)


def _fmt(v: float) -> str:
    return f"{v:g}"


def validate_scenario(sc: Scenario, config: Config, where: str = "scenario") -> Scenario:
    """Check a parsed scenario against the run's ``config``; returns it unchanged.

    Raises :class:`ScenarioError` (prefixed by ``where``, e.g. ``"layouts.jsonl:3"``) for an
    obstacle whose centre is outside the arena, two overlapping obstacles while
    ``obstacles.allow_overlap`` is false, a start (the scenario's or, where it has none, the
    config's) whose hull (``hull_radius_km``) crosses the arena boundary or overlaps an obstacle,
    or a start speed outside [0, ``max_speed_kmps``].
    """
    a = config.arena
    box = f"[{_fmt(a.x_min_km)}, {_fmt(a.x_max_km)}] x [{_fmt(a.y_min_km)}, {_fmt(a.y_max_km)}]"
    obs = np.asarray(sc.obstacles, dtype=float).reshape(-1, 3)
    eps = 1e-9
    for i, (x, y, r) in enumerate(obs):
        if not (r > 0 and math.isfinite(x) and math.isfinite(y) and math.isfinite(r)):
            raise ScenarioError(
                f"{where}: field 'obstacles[{i}]' = {[float(x), float(y), float(r)]} needs finite "
                "numbers and a radius > 0 km"
            )
        if not (a.x_min_km <= x <= a.x_max_km and a.y_min_km <= y <= a.y_max_km):
            raise ScenarioError(
                f"{where}: field 'obstacles[{i}]' = [{_fmt(x)}, {_fmt(y)}, {_fmt(r)}] has its "
                f"centre outside the arena {box} km"
            )
    if not config.obstacles.allow_overlap and len(obs) > 1:
        d = np.hypot(obs[:, None, 0] - obs[None, :, 0], obs[:, None, 1] - obs[None, :, 1])
        gap = d - obs[:, None, 2] - obs[None, :, 2]
        for i, j in zip(*np.nonzero(np.triu(gap < -eps, k=1)), strict=True):
            raise ScenarioError(
                f"{where}: field 'obstacles[{j}]' overlaps 'obstacles[{i}]' (centres "
                f"{d[i, j]:.3g} km apart, radii {_fmt(obs[i, 2])} + {_fmt(obs[j, 2])} km) while "
                "obstacles.allow_overlap = false"
            )
    for uav in config.uavs:
        own = sc.own_start(uav, config, where)
        st = own if own is not None else default_start(config, uav)
        if own is None:
            field_name = f"the config's {uav} start"
        elif sc.defenders is not None and names.side(uav) == "defender":
            field_name = f"field 'defenders[{names.defender_index(uav)}]'"
        else:
            field_name = f"field '{uav}'"
        side = names.side(uav)
        u = config.uav(uav)
        # the UAV's hull (radius hull_radius_km) must start wholly inside the arena and clear
        # of every obstacle: a start across a wall or an obstacle edge is no layout to fly
        h = u.hull_radius_km
        inside = (
            a.x_min_km + h <= st.x <= a.x_max_km - h and a.y_min_km + h <= st.y <= a.y_max_km - h
        )
        if not inside:
            raise ScenarioError(
                f"{where}: {field_name} at ({_fmt(st.x)}, {_fmt(st.y)}) is not inside the arena "
                f"{box} km with its hull ({side}.hull_radius_km = {_fmt(h)})"
            )
        if len(obs):
            gaps = np.hypot(obs[:, 0] - st.x, obs[:, 1] - st.y) - obs[:, 2] - h
            if np.any(gaps < -eps):
                i = int(np.argmin(gaps))
                raise ScenarioError(
                    f"{where}: {field_name} at ({_fmt(st.x)}, {_fmt(st.y)}) is inside "
                    f"'obstacles[{i}]' = [{_fmt(obs[i, 0])}, {_fmt(obs[i, 1])}, {_fmt(obs[i, 2])}] "
                    f"with its hull ({side}.hull_radius_km = {_fmt(h)})"
                )
        if own is not None and not 0 <= own.speed <= u.max_speed_kmps * (1 + 1e-9):
            raise ScenarioError(
                f"{where}: {field_name}.speed = {_fmt(own.speed)} km/s is outside "
                f"[0, {_fmt(u.max_speed_kmps)}] ({side}.max_speed_kmps)"
            )
    return sc


#: Most lines (scenarios and blank lines) a scenario file may hold: ten times the 10,000
#: layouts of the results protocol and the README's example.
MAX_SCENARIOS = 100_000
#: Longest line of a scenario file: 8 KiB. The longest line uavmj writes has
#: ``names.MAX_OBSTACLES`` obstacles and 1 + ``names.MAX_DEFENDERS`` starts, 212 numbers: 4.5 kB
#: with every number at its longest (``-9999.123456789012``; tests/test_errors.py).
SCENARIO_LINE_LIMIT = 8 << 10
#: Largest scenario file: :data:`MAX_SCENARIOS` lines of :data:`SCENARIO_LINE_LIMIT` bytes
#: (800 MiB; a file of the paper's 9 obstacles takes about 600 bytes a line).
SCENARIO_FILE_LIMIT = MAX_SCENARIOS * SCENARIO_LINE_LIMIT


def iter_scenarios(path: str | Path, config: Config | None = None) -> Iterator[Scenario]:
    """Yield the scenarios of a JSON-lines file, checked against ``config`` if given; blank
    lines are skipped, and a file without scenarios raises :class:`ScenarioError`. The file
    must be a regular file within the bounds above (:mod:`uavmj.sim.inputs`)."""
    path = Path(path)
    what = "scenario file"
    count = 0
    with open_input(path, what, SCENARIO_FILE_LIMIT, ScenarioError) as f:
        lines = iter_input_lines(f, str(path), SCENARIO_LINE_LIMIT, MAX_SCENARIOS, ScenarioError)
        for lineno, line in lines:
            if not line.strip():
                continue
            where = f"{path}:{lineno}"
            count += 1
            yield parse_scenario(parse_json(line, where, ScenarioError), where, config)
    if count == 0:
        raise ScenarioError(f"scenario file {path} has no scenarios (a JSON object per line)")


def load_scenarios(path: str | Path, config: Config | None = None) -> list[Scenario]:
    """All scenarios of a JSON-lines file (see the module docstring), checked against the run's
    ``config`` if given (:func:`validate_scenario`)."""
    return list(iter_scenarios(path, config))


def save_scenarios(path: str | Path, scenarios: Iterable[Scenario]) -> Path:
    """Write scenarios as JSON lines, atomically."""
    text = "".join(json.dumps(s.to_dict()) + "\n" for s in scenarios)
    return atomic_write_text(path, text)


def scenario_list(
    scenarios: Any, what: str = "environment", config: Config | None = None
) -> list[Scenario] | None:
    """Fixed layouts of an environment or batch from any accepted form, or None to sample.

    Accepted: None (sample), a :class:`Scenario`, a scenario dict, a JSON-lines file path, or a
    sequence of scenarios and dicts. With ``config`` every file line and dict is checked against
    it (:func:`validate_scenario`); :class:`Scenario` objects pass as they are (they come from the
    sampler or from a file read with a config, and checking 10,000 of them again would cost a
    tenth of a batch evaluation). An empty sequence and layouts with different obstacle radii
    (one compiled model holds one set of radii) raise :class:`ScenarioError`; ``what`` names the
    consumer in that message.
    """
    if scenarios is None:
        return None
    if isinstance(scenarios, (str, Path)):
        out = load_scenarios(scenarios, config)
    else:
        items = [scenarios] if isinstance(scenarios, (Scenario, Mapping)) else list(scenarios)
        out = []
        for k, s in enumerate(items):
            where = f"scenario {k + 1}"
            if isinstance(s, Scenario):
                out.append(s)
            else:
                out.append(parse_scenario(dict(s), where, config))
    if not out:
        raise ScenarioError(f"scenarios is empty: a {what} needs at least one layout")
    first = out[0].radii_km
    for k, sc in enumerate(out):
        if sc.radii_km != first:
            raise ScenarioError(
                f"scenario {k + 1} has obstacle radii {list(sc.radii_km)} but scenario 1 has "
                f"{list(first)}: one {what} needs one set of radii"
            )
    return out
