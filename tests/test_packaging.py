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
