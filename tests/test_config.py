"""Config: Table 3 defaults, validation errors naming the dotted key and range, TOML, overrides."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import pytest

from uavmj.sim.config import (
    Config,
    ConfigError,
    apply_overrides,
    config_from_dict,
    config_to_dict,
    dump_config,
    load_config,
    replace,
)


def test_defaults_are_table_3():
    # The paper's numbers written again (docs/design.md §2), in km, s, rad.
    c = Config()
    assert (c.arena.x_min_km, c.arena.x_max_km, c.arena.y_min_km, c.arena.y_max_km) == (
        0,
        100,
        0,
        80,
    )
    assert sorted(c.obstacles.radii_km) == [4, 4, 4, 5, 5, 5, 6, 6, 6]
    assert c.obstacles.region_x_km == (15, 85) and c.obstacles.region_y_km == (15, 65)
    assert c.attacker.lidar_range_km == 12 and c.defender.lidar_range_km == 8
    assert c.lidar.n_rays == 7 and c.lidar.fov_deg == 120
    assert c.attacker.max_speed_kmps == pytest.approx(0.340)
    assert c.defender.max_speed_kmps == pytest.approx(0.300)
    assert c.attacker.max_accel_kmps2 == pytest.approx(0.020)
    assert c.defender.max_accel_kmps2 == pytest.approx(0.020)
    assert c.attacker.max_turn_rate_radps == pytest.approx(math.pi / 15.7)
    assert c.defender.max_turn_rate_radps == pytest.approx(math.pi / 22.6)
    assert (c.attacker.start_x_km, c.attacker.start_y_km) == (2.5, 2.5)
    assert c.attacker.start_heading_rad == pytest.approx(math.pi / 4)
    assert (c.defender.start_x_km, c.defender.start_y_km) == (97.5, 77.5)
    assert c.defender.start_heading_rad == pytest.approx(5 * math.pi / 4)
    assert (c.target.x_km, c.target.y_km, c.target.radius_km) == (95, 75, 5)
    assert c.target.kill_radius_km == 1
    assert c.sim.ctrl_dt_s == 1 and c.sim.max_steps == 500 and c.sim.n_substeps == 5
    d = c.ddpg
    assert (d.gamma, d.tau, d.buffer_size, d.batch_size) == (0.95, 0.01, 100_000, 64)
    assert (d.actor_lr, d.critic_lr, d.episodes) == (1e-5, 1e-4, 1500)
    assert d.actor_hidden == (128, 64) and d.critic_hidden == (128, 64)
    r = c.reward
    assert (r.w_distance, r.w_lidar, r.w_speed, r.w_heading) == (0.3, 0.2, 0.2, 0.3)
    assert (r.collision_reward, r.success_reward) == (-10, 10)


def test_frozen_and_hashable():
    c = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.sim.max_steps = 3  # type: ignore[misc]
    assert hash(c) == hash(Config()) and c == Config()


# (override, dotted key that the message must name, text of the allowed range or rule)
INVALID = [
    ("attacker.max_speed_kmps=0", "attacker.max_speed_kmps", "(0, 10]"),
    ("attacker.max_speed_kmps=11", "attacker.max_speed_kmps", "(0, 10]"),
    ("defender.max_turn_rate_radps=-0.1", "defender.max_turn_rate_radps", "(0, 6.28319]"),
    ("defender.lidar_range_km=0", "defender.lidar_range_km", "(0, 1000]"),
    ("attacker.start_speed_fraction=1.5", "attacker.start_speed_fraction", "[0, 1]"),
    ("lidar.n_rays=1", "lidar.n_rays", "[2, 64]"),
    ("lidar.n_rays=65", "lidar.n_rays", "[2, 64]"),
    ("lidar.fov_deg=400", "lidar.fov_deg", "[1, 360]"),
    ("target.radius_km=0", "target.radius_km", "(0, 1000]"),
    ("reward.collision_reward=5", "reward.collision_reward", "[-10000, 0]"),
    ("ddpg.gamma=1.01", "ddpg.gamma", "[0, 1]"),
    ("ddpg.batch_size=0", "ddpg.batch_size", "[1, 65536]"),
    ("sim.max_steps=0", "sim.max_steps", "[1, 1e+06]"),
    ("dynamics.mass=0", "dynamics.mass", "[0.001, 1000]"),
    ("arena.wall_thickness_km=0.001", "arena.wall_thickness_km", "[0.01, 100]"),
    ("arena.x_min_km=nan", "arena.x_min_km", "[-10000, 10000]"),
    ("arena.y_max_km=inf", "arena.y_max_km", "[-10000, 10000]"),
    ("obstacles.radii_km=[4, -1]", "obstacles.radii_km[1]", "[0.01, 1000]"),
    ("lidar.range_noise_std_m=-1", "lidar.range_noise_std_m", "[0, 100000]"),
    ("lidar.dropout_prob=1.5", "lidar.dropout_prob", "[0, 1]"),
    # wrong types
    ('attacker.max_speed_kmps="fast"', "attacker.max_speed_kmps", "(0, 10]"),
    ("attacker.max_speed_kmps=true", "attacker.max_speed_kmps", "(0, 10]"),
    ("lidar.n_rays=2.5", "lidar.n_rays", "[2, 64]"),
    ('lidar.n_rays="7"', "lidar.n_rays", "[2, 64]"),
    ("lidar.defender_visible_in_duel=1", "lidar.defender_visible_in_duel", "true or false"),
    ("sim.model=3", "sim.model", "'kinematic', 'dynamic'"),
    ("sim.model=brownian", "sim.model", "'kinematic', 'dynamic'"),
    ("obstacles.radii_km=4", "obstacles.radii_km", "list"),
    ("obstacles.radii_km=[]", "obstacles.radii_km", "empty"),
    ("ddpg.actor_hidden=[128.5]", "ddpg.actor_hidden[0]", "[1, 4096]"),
    # cross-field rules
    ("arena.x_max_km=-1", "arena.x_max_km", "arena.x_min_km"),
    ("arena.y_max_km=0", "arena.y_max_km", "arena.y_min_km"),
    ("obstacles.region_x_km=[50, 20]", "obstacles.region_x_km", "min <= max"),
    ("obstacles.region_y_km=[5]", "obstacles.region_y_km", "[min, max]"),
    ("defender.start_x_km=200", "defender.start_x_km", "inside the arena"),
    ("attacker.start_y_km=0", "attacker.start_x_km/start_y_km", "inside the arena"),
    ("sim.sim_dt_s=0.3", "sim.ctrl_dt_s", "whole multiple of sim.sim_dt_s"),
    ("sim.ctrl_dt_s=0.01", "sim.ctrl_dt_s", "whole multiple of sim.sim_dt_s"),
    # unknown keys and sections
    ("sim.modle=dynamic", "sim.modle", "allowed keys are ctrl_dt_s, max_steps, model, sim_dt_s"),
    ("simulation.model=dynamic", "simulation", "allowed sections are arena"),
]


@pytest.mark.parametrize("override,key,allowed", INVALID, ids=[i[0] for i in INVALID])
def test_invalid_value_names_key_and_range(override, key, allowed):
    with pytest.raises(ConfigError) as info:
        apply_overrides(Config(), [override])
    msg = str(info.value)
    assert key in msg, msg
    assert allowed in msg, msg


@pytest.mark.parametrize("override", [i[0] for i in INVALID[:22]])
def test_invalid_value_in_toml_file(tmp_path, override):
    # The same errors come from a TOML file, e.g. "[attacker]\nmax_speed_kmps = 0".
    key, _, value = override.partition("=")
    section, name = key.split(".")
    path = tmp_path / "bad.toml"
    path.write_text(f"[{section}]\n{name} = {value}\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert f"{section}.{name}" in str(info.value)


@pytest.mark.parametrize(
    "override,fragment",
    [
        ("sim.model", "section.key=value"),
        ("model=dynamic", "section.key"),
        ("a.b.c=1", "section.key"),
        ("=3", "section.key"),
    ],
)
def test_bad_override_syntax(override, fragment):
    with pytest.raises(ConfigError) as info:
        apply_overrides(Config(), [override])
    assert fragment in str(info.value)
    assert repr(override.partition("=")[0] if "=" in override else override) in str(info.value)


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim\nmodel = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    bad.write_text("sim = 3\n")
    with pytest.raises(ConfigError, match="'sim' must be a table"):
        load_config(bad)
    with pytest.raises(ConfigError, match="'attacker', 'defender'"):
        Config().uav("bomber")


def test_direct_construction_validates():
    from uavmj.sim.config import SimConfig, UavConfig

    with pytest.raises(ConfigError, match=r"max_speed_kmps .* \(0, 10\]"):
        UavConfig(max_speed_kmps=-1.0)
    with pytest.raises(ConfigError, match="sim.model"):
        SimConfig(model="warp")
    assert SimConfig(max_steps=7.0).max_steps == 7  # integral floats become ints
    assert isinstance(SimConfig(max_steps=7.0).max_steps, int)


def _nondefault() -> Config:
    return apply_overrides(
        Config(),
        [
            "sim.model=dynamic",
            "sim.sim_dt_s=0.025",
            "obstacles.radii_km=[3.5, 7.25, 1e-2]",
            "obstacles.allow_overlap=true",
            "attacker.max_turn_rate_radps=0.123456789012345678",
            "defender.start_heading_rad=-2.5",
            "ddpg.actor_hidden=[256, 128, 32]",
            "ddpg.learning_starts=5000",
            "reward.w_heading=-0.3",
            "lidar.n_rays=9",
        ],
    )


@pytest.mark.parametrize("make", [Config, _nondefault], ids=["default", "nondefault"])
def test_toml_round_trip(tmp_path, make):
    original = make()
    path = tmp_path / "c.toml"
    text = dump_config(original, path)
    assert path.read_text() == text
    loaded = load_config(path)
    assert loaded == original
    # Every field survives bit-exact, including floats such as pi / 15.7.
    assert config_to_dict(loaded) == config_to_dict(original)
    # Every section and every key is written out.
    data = tomllib.loads(text)
    for f in dataclasses.fields(Config):
        sec = getattr(original, f.name)
        assert set(data[f.name]) == {g.name for g in dataclasses.fields(sec)}


def test_overrides_apply():
    c = _nondefault()
    assert c.sim.model == "dynamic" and c.sim.n_substeps == 40
    assert c.obstacles.radii_km == (3.5, 7.25, 0.01)
    assert c.obstacles.allow_overlap is True
    assert c.attacker.max_turn_rate_radps == 0.123456789012345678
    assert c.defender.start_heading_rad == -2.5
    assert c.ddpg.actor_hidden == (256, 128, 32)
    assert c.reward.w_heading == -0.3
    # Untouched keys keep their values; the original is unchanged (frozen copies).
    assert c.attacker.max_speed_kmps == Config().attacker.max_speed_kmps
    assert Config().sim.model == "kinematic"
    # A file and overrides compose: overrides win.
    assert load_config(None, ["sim.max_steps=9"]).sim.max_steps == 9
    # Ints given for float fields become floats; later overrides win over earlier ones.
    c2 = apply_overrides(Config(), ["arena.x_max_km=120", "arena.x_max_km=110"])
    assert c2.arena.x_max_km == 110.0 and isinstance(c2.arena.x_max_km, float)


def test_file_then_overrides(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[sim]\nmodel = "dynamic"\nmax_steps = 100\n[defender]\nlidar_range_km = 9\n')
    c = load_config(path, ["sim.max_steps=200"])
    assert (c.sim.model, c.sim.max_steps, c.defender.lidar_range_km) == ("dynamic", 200, 9.0)
    # Keys not in the file keep their defaults (the attacker is unaffected by [defender]).
    assert c.attacker.lidar_range_km == 12.0


def test_replace_and_from_dict():
    c = replace(Config(), sim={"model": "dynamic"}, target={"radius_km": 3})
    assert c.sim.model == "dynamic" and c.target.radius_km == 3.0
    with pytest.raises(ConfigError, match="unknown key target.radius"):
        replace(Config(), target={"radius": 3})
    with pytest.raises(ConfigError, match="table of sections"):
        config_from_dict([1, 2])  # type: ignore[arg-type]


def test_config_diff_counts_a_missing_key_as_its_default():
    """The rule both resume checks (training checkpoints, sweep manifests) use."""
    import copy

    from uavmj.sim.config import config_diff

    defaults = config_to_dict(Config())
    new = config_to_dict(Config())
    old = copy.deepcopy(new)
    del old["ddpg"]["prior_weight"]  # a file written before the key existed
    del old["dynamics"]  # ... or before the whole section did
    assert config_diff(old, new, defaults=defaults) == []
    # without defaults a missing key differs from any value
    assert "ddpg.prior_weight: old <absent>, now 0.0" in config_diff(old, new)
    # a missing key is its default, so a new value other than the default is a change
    changed = config_to_dict(replace(Config(), ddpg={"prior_weight": 0.5, "batch_size": 16}))
    assert config_diff(old, changed, defaults=defaults, label="checkpoint") == [
        "ddpg.batch_size: checkpoint 64, now 16",
        "ddpg.prior_weight: checkpoint 0.0, now 0.5",
    ]
    # a key the current config no longer has (and no default knows) is reported too
    old["ddpg"]["retired"] = 1
    assert config_diff(old, new, defaults=defaults) == ["ddpg.retired: old 1, now <absent>"]
