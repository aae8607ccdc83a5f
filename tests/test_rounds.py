"""Alternating rounds (``uavmj curriculum --rounds R``) and their round x round matrix."""

from __future__ import annotations

import json

import pytest
from helpers import SMALL, set_flags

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


def test_matrix_cells_are_evaluations_of_the_round_pairs(rounds_runs, tmp_path, monkeypatch):
    import uavmj.experiments.reproduce as reproduce

    flown = []

    def counted(*args, **kwargs):
        flown.append((args, kwargs))
        return evaluate(*args, **kwargs)

    monkeypatch.setattr(reproduce, "evaluate", counted)
    res = round_matrix(tmp_path, runs=rounds_runs, rounds=ROUNDS, episodes=5, progress=False)
    cells = {c["id"]: c for c in res["cells"]}
    # 3 attacker rounds x 3 defender rounds, both ways; each duel flies once per seed
    assert len(cells) == 18
    assert len(flown) == 9 * 2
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
    # each round against the same side's round before it, opponent by opponent, paired by seed
    later = {(d["round"], d["opponent"]): d for d in res["later_minus_earlier"]}
    assert len(later) == 4 * 3 and all(d["earlier"] == i - 2 for (i, _), d in later.items())
    for (i, j), d in later.items():
        now = {c["seed"]: c["rate"] for c in cells[f"round{i}_vs_round{j}"]["per_seed"]}
        before = {c["seed"]: c["rate"] for c in cells[f"round{i - 2}_vs_round{j}"]["per_seed"]}
        assert d["per_seed"] == {s: now[s] - before[s] for s in (0, 1)}
        assert d["mean"] == pytest.approx((now[0] - before[0] + now[1] - before[1]) / 2)
    assert res["mean"][4][3] == pytest.approx(cells["round5_vs_round4"]["mean"])
    assert (tmp_path / "rounds.png").is_file() and "**" in (tmp_path / "rounds.md").read_text()


# ----------------------------------------------------------------------------- --pool
def test_pool_round_table():
    steps = round_steps(6, pool=True)
    assert [(s.name, s.opponent_from, s.init_from, s.pool_from) for s in steps] == [
        ("round4_defender_pool", "stage3_transfer", "stage2", ("stage1",)),
        ("round5_attacker_pool", "round4_defender_pool", "stage3_transfer", ("stage2",)),
        ("round6_defender_pool", "round5_attacker_pool", "round4_defender_pool",
         ("stage3_transfer", "stage1")),
    ]  # fmt: skip


def test_pool_rounds_train_against_every_earlier_opponent(rounds_runs, tmp_path):
    from uavmj.agents.policy import load_policy
    from uavmj.cli import main

    args = ["curriculum", "--seeds", "0,1", "--out", str(rounds_runs), "--episodes", "3",
            *set_flags(), "--rounds", str(ROUNDS), "--pool", "--procs", "1", "--no-progress",
            "--only", "round4_defender_pool,round5_attacker_pool,round6_defender_pool"]  # fmt: skip
    assert main(args) == 0
    for seed in (0, 1):
        d = rounds_runs / f"seed_{seed}"
        info = json.loads((d / "round6_defender_pool" / "run.json").read_text())
        assert info["opponent"] == str(d / "round5_attacker_pool" / "policy.pt")
        assert info["opponent_pool"] == [
            str(d / "stage3_transfer" / "policy.pt"),
            str(d / "stage1" / "policy.pt"),
        ]
        assert info["init_actor"] == str(d / "round4_defender_pool" / "policy.pt")
        want = [
            load_policy(d / n / "policy.pt").param_hash() for n in ("stage3_transfer", "stage1")
        ]
        assert [h[seed] for h in info["opponent_pool_hash"]] == want
    res = round_matrix(tmp_path, runs=rounds_runs, rounds=ROUNDS, episodes=3, progress=False,
                       pool=True)  # fmt: skip
    assert res["runs"][3:] == ["round4_defender_pool", "round5_attacker_pool",
                               "round6_defender_pool"]  # fmt: skip


class _Turn:
    """A frozen defender that always turns one way; counts the rows it flies."""

    obs_dim = 11

    def __init__(self, turn: float) -> None:
        self.turn, self.rows = turn, 0

    def __call__(self, obs):
        import numpy as np

        self.rows += len(obs)
        return np.tile([0.0, self.turn], (len(obs), 1))


def test_each_episode_faces_its_drawn_member_and_a_pool_run_resumes_bit_for_bit(tmp_path):
    import csv

    import numpy as np

    from uavmj.agents.opponents import _PoolRows, pool_member
    from uavmj.agents.trainer import Trainer
    from uavmj.agents.training import RunSpec
    from uavmj.sim.config import Config, apply_overrides

    draws = [pool_member(3, e, 3) for e in range(600)]
    assert set(draws) == {0, 1, 2} and max(np.bincount(draws)) < 240  # about 200 each
    assert draws == [pool_member(3, e, 3) for e in range(600)]  # counter-based

    class _T:  # the trainer's part _PoolRows reads
        cfg = Config()

        class env:
            active_ids = np.array([1, 0, 2])

        class counts:
            pool_choice = np.array([1, 0, 1])

    call = _PoolRows([_Turn(-1.0), _Turn(1.0)], _T)
    obs = np.zeros((6, 11))  # two defenders' blocks of the three worlds
    np.testing.assert_array_equal(call(obs)[:, 1], [-1, 1, 1, -1, 1, 1])

    cfg = apply_overrides(
        Config(), ["sim.max_steps=30", "ddpg.checkpoint_every=2", "ddpg.episodes=6", *SMALL[1:4]]
    )

    def run(out, **kw):
        members = [_Turn(-1.0), _Turn(1.0), _Turn(0.5)]
        spec = RunSpec(stage="stage3", out=out, config=cfg, seeds=(0, 1), progress=False,
                       opponent=members[0], opponent_pool=tuple(members[1:]), **kw)  # fmt: skip
        Trainer(spec).run()
        return members

    members = run(tmp_path / "whole")
    # every step of an episode flew the member its (seed, episode) drew, and no other
    flown = np.zeros(3, np.int64)
    for k in (0, 1):
        with open(tmp_path / "whole" / f"seed_{k}" / "episodes.csv") as f:
            for row in csv.DictReader(f):
                flown[pool_member(k, int(row["episode"]), 3)] += int(row["steps"])
    assert [m.rows for m in members] == flown.tolist() and (flown > 0).sum() >= 2
    run(tmp_path / "parts", stop_after=3)
    run(tmp_path / "parts", resume=True)
    for k in (0, 1):
        a = (tmp_path / "whole" / f"seed_{k}" / "episodes.csv").read_text().splitlines()
        b = (tmp_path / "parts" / f"seed_{k}" / "episodes.csv").read_text().splitlines()
        assert [r.rsplit(",", 1)[0] for r in a] == [r.rsplit(",", 1)[0] for r in b]
