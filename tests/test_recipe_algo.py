"""``uavmj sweep --algo td3`` and ``uavmj reproduce --algo td3`` (issue 28, item 5): the
curriculum with another one-side algorithm, and its rows as the block "beyond: td3 recipe".

One tiny real sweep (2 seeds, 3 episodes a run, in this process) serves every test. Its
evaluations fly the results layouts with episodes cut to a few steps (``sim.max_steps``, see
:func:`short_episodes`): untrained TD3 actors fly to the 500-step timeout, and the cells are
compared with evaluations made here under the same cut.
"""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from helpers import SMALL, set_flags

from uavmj.agents.policy import load_policy
from uavmj.agents.presets import build_config
from uavmj.cli import main
from uavmj.experiments import reproduce as rep
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.protocol import ROWS, ProtocolError
from uavmj.experiments.seeds import SweepError
from uavmj.experiments.sweep_plan import parse_runs, plan_sweep
from uavmj.sim.config import Config, apply_overrides

SEEDS = (0, 2)
RUNS = ("stage1", "stage2", "stage3_transfer", "stage3_scratch", "maddpg")
EPISODES = 3  # results layouts per row and seed
CUT = ["sim.max_steps=6"]  # steps per evaluation episode


def short_episodes(config=None) -> Config:
    """The evaluation world of these tests: the default, with episodes cut to a few steps."""
    return apply_overrides(config or Config(), CUT)


def _sweep_args(out, algo: str = "td3") -> list[str]:
    sets = set_flags((*SMALL, "td3.learning_starts=60"))
    return ["sweep", "--seeds", "0,2", "--algo", algo, "--no-ray", "--group-size", "2",
            "--episodes", "3", "--out", str(out), *sets]  # fmt: skip


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """The five curriculum runs of seeds 0 and 2 with TD3 for stages 1-3, one group."""
    out = tmp_path_factory.mktemp("td3") / "sw"
    assert main(_sweep_args(out)) == 0
    return out


@pytest.fixture(scope="module")
def result(sweep, tmp_path_factory):
    """``uavmj reproduce --algo td3 --no-train`` over the sweep (short evaluation episodes)."""
    out = tmp_path_factory.mktemp("td3_results")

    def short(stage, **kw):
        return evaluate(stage, **{**kw, "config": short_episodes(kw.get("config"))})

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rep, "evaluate", short)
        argv = ["reproduce", "--algo", "td3", "--no-train", "--runs", str(sweep), "--out",
                str(out), "--episodes", str(EPISODES), "--quiet"]  # fmt: skip
        assert main(argv) == 0
    return out, json.loads((out / "results.json").read_text())


def test_the_sweep_trains_stages_1_to_3_with_td3_and_the_duel_with_maddpg(sweep, capsys):
    manifest = json.loads((sweep / "sweep.json").read_text())
    assert manifest["algo"] == "td3"
    for seed in SEEDS:
        for run in RUNS:
            info = json.loads((sweep / f"seed_{seed}" / run / "run.json").read_text())
            assert info["status"] == "done" and info["seed"] == seed
            assert info["algo"] == ("maddpg" if run == "maddpg" else "td3"), (seed, run)
            assert info["updates"] > 0  # td3.learning_starts=60 reached: TD3 updated
        assert load_policy(sweep / f"seed_{seed}" / "stage1" / "policy.pt").algo == "td3"
    capsys.readouterr()
    assert main(_sweep_args(sweep)) == 0  # the same command: everything finished
    assert "5 finished earlier, 0 to run" in capsys.readouterr().out


def test_resuming_with_another_algo_is_refused_in_one_line(sweep, capsys, tmp_path):
    before = {p: p.stat().st_mtime_ns for p in sweep.rglob("run.json")}
    capsys.readouterr()
    assert main(_sweep_args(sweep, "ddpg")) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("uavmj sweep: error: ") and "--algo td3" in line, line
    assert "not ddpg" in line and "another --out" in line
    assert {p: p.stat().st_mtime_ns for p in sweep.rglob("run.json")} == before
    # without the manifest, each seed folder's run.json still says whose run it holds
    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy, ignore=shutil.ignore_patterns("sweep.json", "groups"))
    config = build_config("paper", None, [*SMALL, "td3.learning_starts=60"], episodes=3)
    (job,) = plan_sweep(copy, config, list(SEEDS), parse_runs("stage1"), algo="td3")
    assert job.finished and job.spec.algo == "td3"
    # for DDPG it is not a finished run, and training over it is refused
    with pytest.raises(SweepError, match=r"seed_0/stage1 holds a td3 run, not ddpg"):
        plan_sweep(copy, config, list(SEEDS), parse_runs("stage1"), algo="ddpg")


def test_reproduce_writes_the_td3_recipe_as_its_own_block(sweep, result):
    out, res = result
    want = [r for r in ROWS if r.block in ("paper", "baseline") and r.policies]
    ids = [r["id"] for r in res["rows"]]
    assert ids == [
        "td3_stage1", "td3_stage2", "td3_stage3_transfer", "td3_stage3_scratch",
        "td3_maddpg_attacker_vs_td3_defender", "td3_attacker_vs_maddpg_defender",
        "td3_defender_vs_maddpg_attacker", "td3_maddpg_defender_vs_td3_attacker",
        "td3_stage2_pursuit", "td3_stage3_scripted_vs_td3_defender",
        "td3_stage3_transfer_vs_pursuit", "stage1_scripted",
    ]  # fmt: skip
    assert res["algo"] == "td3" and res["seeds"] == list(SEEDS)
    blocks = {r["id"]: r["block"] for r in res["rows"]}
    assert [blocks[i] for i in ids[:8]] == ["beyond_td3"] * 8  # never the paper's block
    assert set(blocks[i] for i in ids[8:]) == {"baseline"}
    for row, base in zip(res["rows"], want, strict=False):
        # the same policies and whose win rate as the paper's row it renames; TD3 in the text
        assert (row["stage"], row["attacker"], row["defender"], row["side"], row["paper"]) == (
            base.stage, base.attacker, base.defender, base.side, base.paper
        )  # fmt: skip
        assert row["description"].startswith("TD3 recipe, ")
        assert not re.search(r"\bDDPG\b", row["description"])
    by_id = {r["id"]: r for r in res["rows"]}
    for seed in SEEDS:  # a cell is the evaluation of that seed's TD3 policies
        d = sweep / f"seed_{seed}"
        ref = evaluate("stage3", attacker=str(d / "stage3_transfer" / "policy.pt"),
                       defender=str(d / "stage2" / "policy.pt"), episodes=EPISODES,
                       seed=rep.RESULTS_SEED, config=short_episodes())  # fmt: skip
        (cell,) = [c for c in by_id["td3_stage3_transfer"]["per_seed"] if c["seed"] == seed]
        assert cell["rate"] == ref["attacker_win_rate"] and cell["outcomes"] == ref["outcomes"]
    t = res["transfer"]
    assert (t["algo"], t["a"], t["b"]) == ("td3", "td3_stage3_transfer", "td3_stage3_scratch")
    assert t["seeds"] == list(SEEDS)
    assert set(t["episodes_to_threshold"]["per_seed"]) == {"stage3_transfer", "stage3_scratch"}
    assert [(p["a"], p["b"]) for p in res["paired"]] == [
        ("td3_stage2", "td3_stage2_pursuit"),
        ("td3_stage3_transfer", "td3_stage3_scripted_vs_td3_defender"),
        ("td3_stage3_transfer_vs_pursuit", "td3_stage3_transfer"),
    ]
    md = (out / "results.md").read_text()
    assert "### Beyond the paper: the TD3 recipe" in md and "### The paper's recipe" not in md
    assert md.index("the TD3 recipe") < md.index("### Scripted pilots")
    assert "TD3 recipe: transfer minus non-transfer (stage-3 win rate, paired by seed, 2" in md


def _hand_rate(i: int, seed: int) -> float:
    """A made-up win rate of row ``i`` for ``seed``, different across rows and seeds."""
    return (i + 1) * (seed + 3) % 17 / 17


def test_the_td3_contrasts_pair_the_td3_rows_seed_by_seed(sweep, result, tmp_path, monkeypatch):
    """Every cached cell of the TD3 rows gets a made-up rate (the short episodes give 0 almost
    everywhere); a second reproduce reads the cells from the cache and pairs them by seed."""
    out, res = result
    again = tmp_path / "results"
    shutil.copytree(out, again)
    ids = [r["id"] for r in res["rows"]]
    for i, row in enumerate(ids[:-1]):  # the last, the scripted pilot, has no seed
        for seed in SEEDS:
            path = again / "evals" / row / f"seed_{seed}.json"
            cell = json.loads(path.read_text())
            path.write_text(json.dumps({**cell, "rate": _hand_rate(i, seed)}))

    def no_evaluation(*a, **k):
        raise AssertionError("evaluated again")

    monkeypatch.setattr(rep, "evaluate", no_evaluation)
    new = rep.reproduce(again, shipped=False, runs=sweep, episodes=EPISODES, train=False,
                        progress=False, algo="td3")  # fmt: skip

    def diff(a: str, b: str) -> dict[int, float]:
        return {s: _hand_rate(ids.index(a), s) - _hand_rate(ids.index(b), s) for s in SEEDS}

    t = new["transfer"]
    want = diff("td3_stage3_transfer", "td3_stage3_scratch")
    assert want == pytest.approx({0: -3 / 17, 2: 12 / 17})  # worse on seed 0, better on 2
    assert t["win_rate_difference"]["per_seed"] == pytest.approx(want)
    assert t["win_rate_difference"]["mean"] == pytest.approx(np.mean(list(want.values())))
    assert (t["transfer_better_seeds"], t["transfer_worse_seeds"], t["tied_seeds"]) == (1, 1, 0)
    for p in new["paired"]:
        assert p["per_seed"] == pytest.approx(diff(p["a"], p["b"])), p["description"]
        assert p["description"].startswith("TD3 recipe, ")
    md = (again / "results.md").read_text()
    d = t["win_rate_difference"]["mean"]
    head = "TD3 recipe: transfer minus non-transfer (stage-3 win rate, paired by seed, 2 seeds)"
    assert f"{head}: {100 * d:+.2f} points" in md


def test_the_paper_recipe_does_not_read_td3_runs(sweep, tmp_path):
    with pytest.raises(ProtocolError, match=r"seed_0/stage1 was trained by td3 .*--algo td3"):
        rep.reproduce(tmp_path / "r", shipped=False, runs=sweep, episodes=2, train=False,
                      progress=False)  # fmt: skip
    with pytest.raises(ProtocolError, match=r"stage1 was trained by td3 .*not sac"):
        rep.reproduce(tmp_path / "r", shipped=False, runs=sweep, episodes=2, train=False,
                      progress=False, algo="sac")  # fmt: skip
    with pytest.raises(ProtocolError, match="'maddpg' trains both sides"):
        rep.reproduce(tmp_path / "r", shipped=False, runs=sweep, episodes=2, train=False,
                      progress=False, algo="maddpg")  # fmt: skip
    assert not (tmp_path / "r").exists()
