"""The substep convergence study (benchmarks/bench_substeps.py) on a tiny case."""

from __future__ import annotations

import math

import pytest

from uavmj.benchmarks import bench_substeps as bs
from uavmj.sim.config import Config, ConfigError

REF = bs.REFERENCE_DT_S


@pytest.fixture(scope="module")
def study() -> dict:
    """Reference itself as a candidate, then 0.05 s and 0.1 s; 2 sequences, 100 episodes."""
    return bs.run_study(
        Config(), (REF, 0.05, 0.1), episodes=100, sequences=2, steps=50, throughput=False
    )


def _row(study: dict, dt: float) -> dict:
    return next(r for r in study["table"] if math.isclose(r["sim_dt_s"], dt))


def test_reference_against_itself_is_exact(study: dict) -> None:
    row = _row(study, REF)
    assert row["traj_worst_max_pct"] == 0.0
    assert row["traj_mean_mean_pct"] == 0.0
    assert row["agree_pct"] == 100.0
    assert row["disagreeing"] == 0
    assert study["outcomes"]["candidates"][f"{REF:g}"]["same_length_pct"] == 100.0
    assert row["passes"]


def test_gap_grows_with_the_substep(study: dict) -> None:
    g = [_row(study, dt)["traj_worst_max_pct"] for dt in (REF, 0.05, 0.1)]
    assert 0.0 == g[0] < g[1] < g[2]
    for key in ("traj_uniform_worst_max_pct", "traj_held_worst_max_pct"):
        assert 0.0 < _row(study, 0.05)[key] <= _row(study, 0.1)[key]
    # the substep changes the dynamic model by far less than its own gap to eq. 3
    assert _row(study, 0.1)["traj_worst_max_pct"] < _row(study, 0.1)["vs_eq3_worst_max_pct"]


def test_choice_is_the_largest_passing_candidate(study: dict) -> None:
    passing = [r["sim_dt_s"] for r in study["table"] if r["passes"]]
    assert study["chosen_sim_dt_s"] == max(passing)
    md = bs.to_markdown(study)
    assert "Chosen default" in md and "| 0.1 | 10 |" in md


def test_choose_rejects_unstable_and_far_candidates() -> None:
    traj = {
        0.1: {"failures": [], "worst_max_pct": 0.2},
        0.2: {"failures": [], "worst_max_pct": 0.7},
        0.5: {"failures": ["held/attacker sequence 0: non-finite position"], "worst_max_pct": 0.1},
    }
    ok = {"agree_pct": 99.9, "all_codes_valid": True}
    outcomes = {"candidates": {0.1: ok, 0.2: ok, 0.5: ok}}
    chosen, verdict = bs.choose(traj, outcomes)
    assert chosen == 0.1
    assert not verdict[0.2]["trajectory_ok"] and not verdict[0.5]["stable"]
    outcomes["candidates"][0.1] = {"agree_pct": 99.4, "all_codes_valid": True}
    assert bs.choose(traj, outcomes)[0] is None


def test_candidates_must_divide_the_control_step() -> None:
    assert bs.parse_candidates("0.1,0.05,0.1", 1.0) == [0.05, 0.1]
    with pytest.raises(ConfigError):
        bs.parse_candidates("0.3", 1.0)
    with pytest.raises(ConfigError):
        bs.with_dt(Config(), 0.3)
