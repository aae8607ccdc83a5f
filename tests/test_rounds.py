"""Alternating rounds (``uavmj curriculum --rounds R``) and their round x round matrix."""

from __future__ import annotations

import json

import pytest
from helpers import set_flags

from uavmj.agents.curriculum import round_name, round_side, round_steps
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.rounds import round_matrix

ROUNDS = 6


def test_round_table():
    assert [round_name(r) for r in range(1, 8)] == [
        "stage1", "stage2", "stage3_transfer", "round4_defender", "round5_attacker",
        "round6_defender", "round7_attacker",
    ]  # fmt: skip
    steps = round_steps(6)
    assert [(s.name, s.stage, s.opponent_from, s.init_from) for s in steps] == [
        ("round4_defender", "stage4", "stage3_transfer", "stage2"),
        ("round5_attacker", "stage3", "round4_defender", "stage3_transfer"),
        ("round6_defender", "stage4", "round5_attacker", "round4_defender"),
    ]
    assert round_steps(3) == ()
    with pytest.raises(ValueError, match=r"rounds = 13 is not allowed: an integer in \[0, 12\]"):
        round_steps(13)


@pytest.fixture(scope="module")
def rounds_runs(tmp_path_factory):
    from uavmj.cli import main

    runs = tmp_path_factory.mktemp("rounds")
    sets = set_flags()
    args = ["curriculum", "--seeds", "0,1", "--out", str(runs), "--episodes", "3", *sets]
    assert main([*args, "--rounds", str(ROUNDS), "--procs", "1", "--no-progress"]) == 0
    return runs


def test_each_round_trains_against_the_last_round_and_starts_from_its_own_side(rounds_runs):
    for seed in (0, 1):
        d = rounds_runs / f"seed_{seed}"
        for r in range(4, ROUNDS + 1):
            info = json.loads((d / round_name(r) / "run.json").read_text())
            assert info["stage"] == ("stage4" if r % 2 == 0 else "stage3")
            assert info["learner"] == round_side(r)
            assert info["opponent"] == str(d / round_name(r - 1) / "policy.pt")
            assert info["init_actor"] == str(d / round_name(r - 2) / "policy.pt")


def test_matrix_cells_are_evaluations_of_the_round_pairs(rounds_runs, tmp_path):
    res = round_matrix(tmp_path, runs=rounds_runs, rounds=ROUNDS, episodes=5, progress=False)
    cells = {c["id"]: c for c in res["cells"]}
    # 3 attacker rounds x 3 defender rounds, both ways
    assert len(cells) == 18
    d = rounds_runs / "seed_1"
    for i, j, stage, side in ((5, 4, "stage3", "attacker"), (4, 1, "stage2", "defender")):
        att, dfd = (i, j) if side == "attacker" else (j, i)
        ref = evaluate(
            stage,
            attacker=str(d / round_name(att) / "policy.pt"),
            defender=str(d / round_name(dfd) / "policy.pt"),
            episodes=5,
        )
        cell = next(c for c in cells[f"round{i}_vs_round{j}"]["per_seed"] if c["seed"] == 1)
        assert cell["rate"] == ref[f"{side}_win_rate"]
    # the defender's rate against an attacker is not the attacker's against it
    for i, j in ((2, 1), (4, 5)):
        a, b = cells[f"round{i}_vs_round{j}"], cells[f"round{j}_vs_round{i}"]
        assert a["outcomes"] == b["outcomes"] and a["side"] != b["side"]
    assert [x["round"] for x in res["against_own_opponent"]] == [2, 3, 4, 5, 6]
    assert res["mean"][4][3] == pytest.approx(cells["round5_vs_round4"]["mean"])
    assert (tmp_path / "rounds.png").is_file() and "**" in (tmp_path / "rounds.md").read_text()
