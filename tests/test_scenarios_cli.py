"""``uavmj scenarios``: writes the sampler's layouts, honours --config / --set, reports errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from uavmj.cli import main
from uavmj.sim.config import Config, apply_overrides
from uavmj.sim.scenarios import load_scenarios, sample_scenario


def test_writes_sampled_layouts(tmp_path, capsys):
    out = tmp_path / "layouts.jsonl"
    assert main(["scenarios", "--n", "25", "--seed", "3", "--out", str(out)]) == 0
    assert "wrote 25 layouts" in capsys.readouterr().out
    loaded = load_scenarios(out)
    assert len(loaded) == 25
    # The same layouts as drawing from default_rng(seed) in order.
    rng = np.random.default_rng(3)
    for sc in loaded:
        assert np.array_equal(sc.obstacles, sample_scenario(Config(), rng).obstacles)
        assert sc.attacker is None and sc.defender is None
    # Deterministic by seed; another seed differs.
    again = tmp_path / "again.jsonl"
    other = tmp_path / "other.jsonl"
    main(["scenarios", "--n", "25", "--seed", "3", "--out", str(again), "--no-progress"])
    main(["scenarios", "--n", "25", "--seed", "4", "--out", str(other), "--no-progress"])
    assert again.read_text() == out.read_text()
    assert other.read_text() != out.read_text()


def test_config_file_and_overrides(tmp_path):
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text("[obstacles]\nradii_km = [2.0, 3.0, 9.0]\nmin_gap_km = 1.0\n")
    out = tmp_path / "s.jsonl"
    argv = ["scenarios", "--n", "40", "--out", str(out), "--config", str(cfg_file)]
    argv += ["--set", "obstacles.region_x_km=[20, 60]", "--no-progress"]
    assert main(argv) == 0
    cfg = apply_overrides(Config(), ["obstacles.radii_km=[2, 3, 9]", "obstacles.min_gap_km=1"])
    cfg = apply_overrides(cfg, ["obstacles.region_x_km=[20, 60]"])
    rng = np.random.default_rng(0)
    for sc in load_scenarios(out):
        assert sc.obstacles[:, 2].tolist() == [2.0, 3.0, 9.0]
        assert np.all((sc.obstacles[:, 0] >= 20) & (sc.obstacles[:, 0] <= 60))
        assert np.array_equal(sc.obstacles, sample_scenario(cfg, rng).obstacles)


@pytest.mark.parametrize(
    "extra,fragment",
    [
        (["--set", "obstacles.radius=3"], "obstacles.radius"),
        (["--set", "obstacles.radii_km=[40, 40, 40]", "--set", "obstacles.max_tries=50"], "tries"),
        (["--n", "0"], "--n"),
    ],
)
def test_errors_exit_2(tmp_path, capsys, extra, fragment):
    out = tmp_path / "s.jsonl"
    argv = ["scenarios", "--n", "5", "--out", str(out), "--no-progress", *extra]
    try:
        rc = main(argv)
    except SystemExit as e:  # --n is checked by argparse (its range: MAX_SCENARIOS)
        rc = e.code
    assert rc == 2
    assert fragment in capsys.readouterr().err
    assert not out.exists()  # nothing half-written


def test_module_entry_point(tmp_path):
    out = tmp_path / "s.jsonl"
    r = subprocess.run(
        [sys.executable, "-m", "uavmj", "scenarios", "--n", "3", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert len(load_scenarios(out)) == 3
    assert "layouts" in r.stderr  # the tqdm progress bar


def test_settings_reach_the_sampler_and_its_check(tmp_path, capsys):
    out = tmp_path / "s.jsonl"
    argv = ["scenarios", "--n", "3", "--out", str(out), "--no-progress"]
    argv += ["--set", "lidar.n_rays=9", "--set", "attacker.max_speed_kmps=0.4"]
    assert main(argv) == 0
    assert len(load_scenarios(out)) == 3
    # an obstacle region reaching past the arena gives layouts the check rejects: no file
    bad = tmp_path / "bad.jsonl"
    argv = ["scenarios", "--n", "3", "--out", str(bad), "--no-progress"]
    assert main([*argv, "--set", "obstacles.region_x_km=[15, 150]"]) == 2
    assert "centre outside the arena" in capsys.readouterr().err
    assert not bad.exists()
