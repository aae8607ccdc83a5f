"""What a defender's losses are made of (``uavmj defence``): the summary by hand, and the
single-task episode ends against the batch on the same results layouts."""

from __future__ import annotations

import json

import pytest

import uavmj  # noqa: F401  (MUJOCO_GL=egl)
from uavmj.experiments.defence import NEAR_MISS_KM, anatomy


def test_anatomy_by_hand():
    ends = [
        {"outcome": "intercepted", "to_target_km": 10.0, "closest_km": 0.8},
        {"outcome": "intercepted", "to_target_km": 30.0, "closest_km": 0.5},
        {"outcome": "attacker_passed_defender", "to_target_km": 20.0, "closest_km": 2.0},
        {"outcome": "attacker_passed_defender", "to_target_km": 25.0, "closest_km": 9.0},
        {"outcome": "target_reached", "to_target_km": 4.0, "closest_km": 12.0},
        {"outcome": "attacker_hit_obstacle", "to_target_km": 50.0, "closest_km": 30.0},
        {"outcome": "defender_hit_obstacle", "to_target_km": 60.0, "closest_km": 1.5},
    ]
    a = anatomy(ends)
    assert a["episodes"] == 7 and a["defender_win_rate"] == pytest.approx(3 / 7)
    assert a["attacker_wins"] == {
        "defender_hit_obstacle": 1, "target_reached": 1, "attacker_passed_defender": 2,
        "defender_out_of_bounds": 0,
    }  # fmt: skip
    assert a["early_end_share"] == pytest.approx(2 / 4)
    assert a["intercept_to_target_km"]["0.5"] == pytest.approx(20.0)
    assert a["near_misses"] == 2 and NEAR_MISS_KM == 3.0  # 2.0 km and 1.5 km, not 9 or 12


def test_episode_ends_match_the_batch_and_interceptions_happen_outside_the_target(tmp_path):
    from uavmj.cli import main
    from uavmj.experiments.evaluation import evaluate
    from uavmj.experiments.reproduce import RESULTS_SEED
    from uavmj.sim.config import Config

    n, att = 6, "shipped:stage3_transfer_attacker"
    argv = ["defence", "--stage", "stage3", "--attacker", att, "--defender", "guard=scripted:guard",
            "--episodes", str(n), "--out", str(tmp_path), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    (row,) = json.loads((tmp_path / "defence.json").read_text())["rows"]
    ref = evaluate("stage3", attacker=att, defender="scripted:guard", episodes=n, seed=RESULTS_SEED)
    assert row["outcomes"] == ref["outcomes"]  # the batch on the same layouts
    cfg = Config()
    assert sum(row["outcomes"].values()) == n
    if row["outcomes"]["intercepted"]:
        assert row["intercept_to_target_km"]["0.1"] > cfg.target.radius_km
