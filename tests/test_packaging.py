"""Every Python package of the source tree is listed for the wheel, and package data resolves."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_directory_is_listed_in_pyproject():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    dirs = cfg["package-dir"]
    found = set()
    for name, rel in dirs.items():
        base = ROOT / rel
        for init in base.rglob("__init__.py"):
            sub = init.parent.relative_to(base).parts
            found.add(".".join((name, *sub)))
    missing = found - listed
    assert not missing, f"packages missing from pyproject [tool.setuptools] packages: {missing}"


def test_assets_resolve():
    from uavmj.assets import path

    assert (path("world_base.xml")).is_file()
    assert (path("uav_wing.obj")).is_file()


def test_shipped_configs_equal_the_presets():
    import tomllib

    from uavmj.agents.presets import build_config
    from uavmj.assets import path
    from uavmj.sim.config import config_to_dict, load_config

    for name in ("paper", "tuned"):
        assert load_config(path(f"configs/{name}.toml")) == build_config(name), name
        # every key of every section is written out (a new setting must be listed too)
        written = tomllib.loads(path(f"configs/{name}.toml").read_text())
        for section, keys in config_to_dict(build_config(name)).items():
            missing = sorted(set(keys) - set(written.get(section, {})))
            assert not missing, f"configs/{name}.toml [{section}] lacks {missing}"
    text = path("configs/paper.toml").read_text()
    # Table 3 and Table 5 numbers, written out
    for needle in (
        "x_max_km = 100.0",
        "max_speed_kmps = 0.34",
        "max_speed_kmps = 0.3",
        "lidar_range_km = 12.0",
        "lidar_range_km = 8.0",
        "radius_km = 5.0",
        "kill_radius_km = 1.0",
        "gamma = 0.95",
        "tau = 0.01",
        "buffer_size = 100000",
        "batch_size = 64",
        "actor_lr = 1e-05",
        "critic_lr = 0.0001",
        "noise_sigma_start = 3.0",
        "episodes = 1500",
        "max_steps = 500",
    ):
        assert needle in text, needle
