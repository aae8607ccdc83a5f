"""Obstacle sampler properties over 1,000 seeds, and scenario files (round trip, bad lines)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uavmj.sim.config import Config, apply_overrides
from uavmj.sim.scenarios import (
    Scenario,
    ScenarioError,
    UavStart,
    default_start,
    load_scenarios,
    parse_scenario,
    sample_obstacles,
    sample_scenario,
    save_scenarios,
)

N_SEEDS = 1000


def _check_layout(obs: np.ndarray, cfg: Config) -> None:
    """Table 3 / docs/design.md §3.8 rules, written again with plain math."""
    oc = cfg.obstacles
    assert obs.shape == (len(oc.radii_km), 3)
    # Each slot keeps its configured radius (the sampler returns rows in radii_km order).
    assert list(obs[:, 2]) == list(oc.radii_km)
    starts = [
        (cfg.attacker.start_x_km, cfg.attacker.start_y_km),
        (cfg.defender.start_x_km, cfg.defender.start_y_km),
    ]
    for i, (x, y, r) in enumerate(obs):
        assert oc.region_x_km[0] <= x <= oc.region_x_km[1]
        assert oc.region_y_km[0] <= y <= oc.region_y_km[1]
        for sx, sy in starts:
            assert math.hypot(x - sx, y - sy) >= r + oc.start_clearance_km
        d_target = math.hypot(x - cfg.target.x_km, y - cfg.target.y_km)
        assert d_target >= r + cfg.target.radius_km + oc.target_clearance_km
        for j in range(i):
            xj, yj, rj = obs[j]
            assert math.hypot(x - xj, y - yj) - r - rj >= oc.min_gap_km


def test_sampler_properties_over_1000_seeds():
    cfg = Config()
    layouts = [sample_obstacles(cfg, np.random.default_rng(seed)) for seed in range(N_SEEDS)]
    for obs in layouts:
        _check_layout(obs, cfg)
    radii = sorted(float(r) for r in layouts[0][:, 2])
    assert radii == [4, 4, 4, 5, 5, 5, 6, 6, 6]
    # Centres cover the region (uniform sampling, not stuck in a corner).
    centres = np.concatenate([o[:, :2] for o in layouts])
    assert centres[:, 0].min() < 20 and centres[:, 0].max() > 80
    assert centres[:, 1].min() < 20 and centres[:, 1].max() > 60
    assert abs(centres[:, 0].mean() - 50) < 2 and abs(centres[:, 1].mean() - 40) < 2
    # All layouts differ.
    assert len({o.tobytes() for o in layouts}) == N_SEEDS


def test_sampler_with_gap_and_clearances():
    cfg = apply_overrides(
        Config(),
        [
            "obstacles.min_gap_km=3",
            "obstacles.start_clearance_km=20",
            "obstacles.target_clearance_km=10",
            "obstacles.radii_km=[2, 3, 4, 5, 6, 7]",
            "obstacles.region_x_km=[0, 100]",
            "obstacles.region_y_km=[0, 80]",
        ],
    )
    for seed in range(200):
        _check_layout(sample_obstacles(cfg, np.random.default_rng(seed)), cfg)


def test_overlap_allowed_when_asked():
    cfg = apply_overrides(
        Config(),
        ["obstacles.allow_overlap=true", "obstacles.radii_km=[6, 6, 6, 6, 6, 6, 6, 6, 6, 6, 6, 6]"],
    )
    overlaps = 0
    for seed in range(50):
        obs = sample_obstacles(cfg, np.random.default_rng(seed))
        d = np.hypot(*(obs[:, None, :2] - obs[None, :, :2]).transpose(2, 0, 1))
        overlaps += int(np.sum(np.triu(d < obs[:, None, 2] + obs[None, :, 2], k=1)))
    assert overlaps > 0


def test_determinism_by_seed():
    cfg = Config()
    a = sample_scenario(cfg, np.random.default_rng(123))
    b = sample_scenario(cfg, np.random.default_rng(123))
    c = sample_scenario(cfg, np.random.default_rng(124))
    assert np.array_equal(a.obstacles, b.obstacles)
    assert not np.allclose(a.obstacles[:, :2], c.obstacles[:, :2])
    # Sequential draws from one generator differ from each other.
    rng = np.random.default_rng(0)
    first, second = sample_obstacles(cfg, rng), sample_obstacles(cfg, rng)
    assert not np.array_equal(first, second)


@pytest.mark.parametrize(
    "overrides",
    [
        ["obstacles.radii_km=[30, 30, 30]"],  # cannot fit three in the region without overlap
        ["obstacles.region_x_km=[2.5, 2.5]", "obstacles.region_y_km=[2.5, 2.5]"],  # on a start
        ["obstacles.min_gap_km=500"],
    ],
)
def test_impossible_config_raises(overrides):
    cfg = apply_overrides(Config(), overrides + ["obstacles.max_tries=200"])
    with pytest.raises(ScenarioError, match="obstacles.max_tries"):
        sample_obstacles(cfg, np.random.default_rng(0))


def test_default_start():
    cfg = Config()
    s = default_start(cfg, "defender")
    assert (s.x, s.y) == (97.5, 77.5)
    assert s.heading == pytest.approx(5 * math.pi / 4)
    assert s.speed == pytest.approx(0.5 * 0.30)
    sc = Scenario(obstacles=np.zeros((0, 3)), attacker=UavStart(1, 2, 3, 0.1))
    assert sc.start("attacker", cfg) == UavStart(1, 2, 3, 0.1)
    assert sc.start("defender", cfg) == s


def test_sorted_obstacles_and_radii_key():
    obs = np.array([[1, 1, 6.0], [2, 2, 4.0], [3, 3, 5.0], [4, 4, 4.0]])
    sc = Scenario(obstacles=obs)
    assert sc.radii_km == (4.0, 4.0, 5.0, 6.0)
    assert sc.sorted_obstacles().tolist() == [[2, 2, 4], [4, 4, 4], [3, 3, 5], [1, 1, 6]]


# ------------------------------------------------------------------------- scenario files


def test_round_trip(tmp_path):
    cfg = Config()
    rng = np.random.default_rng(7)
    scenarios = [sample_scenario(cfg, rng) for _ in range(20)]
    scenarios.append(
        Scenario(
            obstacles=np.array([[10.5, 20.25, 4.0]]),
            attacker=UavStart(3.0, 4.0, 0.5, 0.2),
            defender=UavStart(90.0, 70.0, 4.0, 0.1),
        )
    )
    scenarios.append(Scenario(obstacles=np.zeros((0, 3))))
    path = save_scenarios(tmp_path / "s.jsonl", scenarios)
    lines = path.read_text().splitlines()
    assert len(lines) == len(scenarios)
    assert set(json.loads(lines[0])) == {"obstacles"}
    loaded = load_scenarios(path)
    assert len(loaded) == len(scenarios)
    for a, b in zip(loaded, scenarios, strict=True):
        assert np.array_equal(a.obstacles, b.obstacles)  # bit-exact floats through JSON
        assert a.attacker == b.attacker and a.defender == b.defender


def test_blank_lines_skipped_and_line_numbers_count_them(tmp_path):
    path = tmp_path / "s.jsonl"
    path.write_text('{"obstacles": []}\n\n   \n{"obstacles": [[1, 2]]}\n')
    with pytest.raises(ScenarioError) as info:
        load_scenarios(path)
    assert f"{path}:4:" in str(info.value)


def test_start_heading_wrapped(tmp_path):
    path = tmp_path / "s.jsonl"
    path.write_text(
        '{"obstacles": [], "attacker": {"x": 1, "y": 2, "heading": -1.0, "speed": 0}}\n'
    )
    (sc,) = load_scenarios(path)
    assert sc.attacker.heading == pytest.approx(2 * math.pi - 1.0)


GOOD = '{"obstacles": [[20, 30, 4], [50, 40, 5.5]]}'
ATT = '"attacker": {"x": 1, "y": 2, "heading": 0.5, "speed": 0.1}'

# (bad line, fragments the message must contain besides the line number)
BAD_LINES = [
    ('{"obstacles": [[20, 30, 4]', ["not valid JSON"]),
    ("obstacles: []", ["not valid JSON"]),
    ("[1, 2, 3]", ["JSON object", "obstacles"]),
    ("{}", ["'obstacles'", "missing"]),
    ('{"attacker": {"x": 1, "y": 2, "heading": 0, "speed": 0}}', ["'obstacles'", "missing"]),
    ('{"obstacles": {"x": 1}}', ["'obstacles'", "list"]),
    ('{"obstacles": [[20, 30, 4], [50, 40]]}', ["obstacles[1]", "[x, y, r]"]),
    ('{"obstacles": [[20, 30, 4, 1]]}', ["obstacles[0]", "[x, y, r]"]),
    ('{"obstacles": [5]}', ["obstacles[0]", "[x, y, r]"]),
    ('{"obstacles": [[20, 30, -4]]}', ["obstacles[0]", "radius", "> 0"]),
    ('{"obstacles": [[20, 30, 0]]}', ["obstacles[0]", "radius", "> 0"]),
    ('{"obstacles": [[20, "thirty", 4]]}', ["obstacles[0]", "'thirty'", "number"]),
    ('{"obstacles": [[20, null, 4]]}', ["obstacles[0]", "None", "number"]),
    ('{"obstacles": [[20, true, 4]]}', ["obstacles[0]", "True", "number"]),
    ('{"obstacles": [[20, NaN, 4]]}', ["obstacles[0]", "nan", "finite"]),
    ('{"obstacles": [], "obstacle_count": 9}', ["unknown field", "obstacle_count"]),
    ('{"obstacles": [], "attacker": [1, 2]}', ["'attacker'", "object"]),
    ('{"obstacles": [], "attacker": {"x": 1, "y": 2, "heading": 0}}', ["'attacker'", "speed"]),
    (
        '{"obstacles": [], "attacker": {"x": 1, "y": 2, "heading": 0, "speed": 0, "z": 1}}',
        ["'attacker'", "unknown field", "'z'"],
    ),
    (
        '{"obstacles": [], "defender": {"x": "a", "y": 2, "heading": 0, "speed": 0}}',
        ["'defender'", ".x", "'a'"],
    ),
    (
        '{"obstacles": [], "attacker": {"x": 1, "y": 2, "heading": 0, "speed": -0.1}}',
        ["'attacker'", ".speed", ">= 0"],
    ),
    (
        '{"obstacles": [], "attacker": {"x": 1, "y": 2, "heading": "north", "speed": 0.1}}',
        ["'attacker'", ".heading", "'north'"],
    ),
]


@pytest.mark.parametrize("bad,fragments", BAD_LINES, ids=[b[0][:40] for b in BAD_LINES])
def test_malformed_line_names_line_and_field(tmp_path, bad, fragments):
    path = tmp_path / "s.jsonl"
    path.write_text("\n".join([GOOD, "{" + ATT + ', "obstacles": []}', bad, GOOD]) + "\n")
    with pytest.raises(ScenarioError) as info:
        load_scenarios(path)
    msg = str(info.value)
    assert f"{path}:3:" in msg, msg
    for fragment in fragments:
        assert fragment in msg, msg


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenarios(tmp_path / "nope.jsonl")
    empty = tmp_path / "empty.jsonl"
    empty.write_text("\n")
    with pytest.raises(ScenarioError, match="no scenarios"):
        load_scenarios(empty)


def test_parse_scenario_dict():
    sc = parse_scenario(
        {"obstacles": [[1, 2, 3]], "defender": {"x": 1, "y": 2, "heading": 7, "speed": 0}}
    )
    assert sc.obstacles.tolist() == [[1.0, 2.0, 3.0]]
    assert sc.defender.heading == pytest.approx(7 - 2 * math.pi)
    assert sc.attacker is None
    with pytest.raises(ScenarioError, match="here: field 'obstacles' is missing"):
        parse_scenario({}, where="here")


# ----------------------------------------------------------------------------- against the config
def _start(**kw) -> dict:
    return {"x": 2.5, "y": 2.5, "heading": 0.785, "speed": 0.17, **kw}


WORLD_BAD = [
    ({"obstacles": [[120, 40, 4]]}, ["obstacles[0]", "centre outside the arena"]),
    ({"obstacles": [[40, 40, 5], [47, 40, 4]]}, ["obstacles[1]", "overlaps 'obstacles[0]'"]),
    ({"obstacles": [], "attacker": _start(x=-1.0)}, ["field 'attacker'", "not inside"]),
    ({"obstacles": [], "defender": _start(y=80.0)}, ["field 'defender'", "not inside"]),
    ({"obstacles": [[4, 4, 3]], "attacker": _start()}, ["field 'attacker'", "inside 'obst"]),
    ({"obstacles": [[4, 4, 3]]}, ["the config's attacker start", "inside 'obstacles[0]'"]),
    # the hull (0.5 km) counts: centre outside the obstacle / inside the arena is not enough
    ({"obstacles": [[10, 2.5, 7.2]], "attacker": _start()}, ["inside 'obstacles[0]'", "hull"]),
    ({"obstacles": [], "attacker": _start(x=0.3)}, ["field 'attacker'", "with its hull"]),
    ({"obstacles": [], "defender": _start(x=90, y=79.6)}, ["field 'defender'", "hull"]),
    ({"obstacles": [], "attacker": _start(speed=0.35)}, ["'attacker'.speed", "[0, 0.34]"]),
    ({"obstacles": [], "defender": _start(x=90, speed=0.31)}, ["'defender'.speed", "0.3]"]),
]


@pytest.mark.parametrize("data,fragments", WORLD_BAD, ids=[str(b[0])[:50] for b in WORLD_BAD])
def test_scenario_checked_against_the_config(tmp_path, data, fragments):
    cfg = Config()
    parse_scenario(data)  # well-formed: only the world rejects it
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "line 3", cfg)
    msg = str(info.value)
    assert msg.startswith("line 3: ")
    for fragment in fragments:
        assert fragment in msg, msg
    path = tmp_path / "s.jsonl"
    path.write_text("\n" + json.dumps(data) + "\n")
    with pytest.raises(ScenarioError, match=f"{path}:2: "):
        load_scenarios(path, cfg)


def test_validate_scenario_follows_the_config():
    from uavmj.sim.scenarios import validate_scenario

    clash = parse_scenario({"obstacles": [[40, 40, 5], [47, 40, 4]]})
    assert validate_scenario(clash, apply_overrides(Config(), ["obstacles.allow_overlap=true"]))
    fast = parse_scenario({"obstacles": [], "attacker": _start(speed=0.4)})
    assert validate_scenario(fast, apply_overrides(Config(), ["attacker.max_speed_kmps=0.4"]))
    far = parse_scenario({"obstacles": [[150, 40, 4]]})
    assert validate_scenario(far, apply_overrides(Config(), ["arena.x_max_km=200"]))
    # touching (not overlapping) obstacles and a start whose hull touches one are fine
    touching = parse_scenario(
        {"obstacles": [[40, 40, 5], [49, 40, 4]], "attacker": _start(x=34.5, y=40)}
    )
    assert validate_scenario(touching, Config()) is touching
    thin = parse_scenario({"obstacles": [[10, 2.5, 7.2]], "attacker": _start()})
    assert validate_scenario(thin, apply_overrides(Config(), ["attacker.hull_radius_km=0.2"]))
    for k in range(50):  # the sampler's layouts always pass
        validate_scenario(sample_scenario(Config(), np.random.default_rng(k)), Config())


def test_empty_file_is_an_error_for_the_iterator_too(tmp_path):
    from uavmj.sim.scenarios import iter_scenarios

    empty = tmp_path / "e.jsonl"
    empty.write_text("")
    with pytest.raises(ScenarioError, match="no scenarios"):
        list(iter_scenarios(empty))
