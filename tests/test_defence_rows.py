"""The defence block (issue 30, part 3; ``uavmj defence --runs --team``) on a tiny real
2-seed radar curriculum and its radar team experiment: every row against an evaluation made
directly, the paired contrast seed by seed, the targets, and the refusals."""

from __future__ import annotations

import json
import shutil

import pytest
from helpers import set_flags

from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.protocol import ProtocolError
from uavmj.experiments.reproduce import RESULTS_SEED
from uavmj.sim.config import Config, apply_overrides, load_config

SEEDS = (0, 1)
EPISODES = 12
RADAR = "observation.radar=defender"
#: evaluation episodes long enough to end before the timeout (the training ones are 40 steps)
LONG = "sim.max_steps=400"


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    from uavmj.cli import main
    from uavmj.experiments.team import team_experiment

    runs = tmp_path_factory.mktemp("radar_curriculum")
    common = ["--seeds", "0,1", "--procs", "1", "--out", str(runs), "--episodes", "3",
              "--no-progress", *set_flags()]  # fmt: skip
    assert main(["curriculum", "--only", "stage1", *common]) == 0
    assert main(["curriculum", "--only", "stage2", *common, "--set", RADAR]) == 0
    # (the real block takes each seed's stage-3 attacker as it is; here it trains against the
    # radar defender, whose observation it does not share)
    assert main(["curriculum", "--only", "stage3_transfer", *common, "--set", RADAR]) == 0
    team = tmp_path_factory.mktemp("radar_team")
    team_experiment(runs, team, counts=(1, 3), kinds=("shared", "guard", "pn"),
                    overrides=(RADAR, LONG), eval_episodes=EPISODES, progress=False)  # fmt: skip
    out = tmp_path_factory.mktemp("defence")
    assert main(["defence", "--runs", str(runs), "--team", str(team), "--out", str(out),
                 "--episodes", str(EPISODES), "--quiet"]) == 0  # fmt: skip
    return runs, team, out, json.loads((out / "results.json").read_text())


def _rate(row: dict, seed: int) -> float:
    return next(c["rate"] for c in row["per_seed"] if c["seed"] == seed)


def test_rows_equal_direct_evaluations(block):
    runs, team, _, res = block
    rows = {r["id"]: r for r in res["rows"]}
    assert list(rows) == [
        "stage2_radar", "stage4_radar", "guard_vs_stage3", "pn_vs_stage3",
        "adapted_vs_stage4_radar", "adapted_vs_guard",
        "radar_team3_vs_stage3", "radar_team3_vs_adapted",
    ]  # fmt: skip
    for s in SEEDS:
        c, t = runs / f"seed_{s}", team / f"seed_{s}"
        assert load_config(c / "stage2" / "config.toml").observation.radar == "defender"
        # the protocol's world (the defaults), with the radar on
        ref = evaluate("stage2", attacker=str(c / "stage1" / "policy.pt"),
                       defender=str(c / "stage2" / "policy.pt"), episodes=EPISODES,
                       seed=RESULTS_SEED, config=apply_overrides(Config(), [RADAR]))  # fmt: skip
        assert _rate(rows["stage2_radar"], s) == ref["defender_win_rate"]
        base = load_config(c / "stage3_transfer" / "config.toml")
        cases = {  # row -> (attacker, defender, N, the side the row reports)
            "stage4_radar": (c / "stage3_transfer", str(t / "team1_shared"), 1, "defender"),
            "guard_vs_stage3": (c / "stage3_transfer", "scripted:guard", 1, "defender"),
            "adapted_vs_guard": (t / "attacker_vs_guard1", "scripted:guard", 1, "attacker"),
            "radar_team3_vs_adapted": (t / "attacker_vs_shared3", str(t / "team3_shared"), 3,
                                       "attacker"),
        }  # fmt: skip
        for rid, (a_dir, defender, n, side) in cases.items():
            cfg = apply_overrides(base, [RADAR, LONG, f"defender.count={n}"])
            ref = evaluate("stage3", attacker=str(a_dir / "policy.pt"), defender=defender,
                           episodes=EPISODES, seed=RESULTS_SEED, config=cfg)  # fmt: skip
            assert _rate(rows[rid], s) == ref[f"{side}_win_rate"], (rid, s)
    for r in rows.values():
        assert r["seeds"] == list(SEEDS) and r["block"] == "defence"
        assert r["mean"] == pytest.approx(sum(c["rate"] for c in r["per_seed"]) / len(SEEDS))
        assert sum(r["outcomes"].values()) == EPISODES * len(SEEDS)


def test_paired_contrast_and_targets(block):
    _, _, out, res = block
    rows = {r["id"]: r for r in res["rows"]}
    pair = next(p for p in res["paired"] if (p["a"], p["b"]) == ("stage4_radar", "guard_vs_stage3"))
    for s in SEEDS:
        want = _rate(rows["stage4_radar"], s) - _rate(rows["guard_vs_stage3"], s)
        assert pair["per_seed"][str(s)] == pytest.approx(want)
    targets = {t["of"]: t for t in res["targets"]}
    assert len(targets) == 4
    t = targets["stage2_radar"]
    assert t["value"] == rows["stage2_radar"]["mean"] and t["met"] == (t["value"] >= 0.60)
    t = targets["stage4_radar - guard_vs_stage3"]
    assert t["value"] == pytest.approx(pair["mean"]) and t["met"] == (t["value"] >= 0.05)
    t = targets["radar_team3_vs_adapted"]
    assert t["met"] == (rows["radar_team3_vs_adapted"]["mean"] <= 0.50)
    md = (out / "results.md").read_text()
    assert "`adapted_vs_guard`" in md and "| target |" in md


def test_refusals(block, tmp_path, capsys):
    from uavmj.cli import main
    from uavmj.experiments.defence_rows import defence_results

    runs, team, _, _ = block
    plain = tmp_path / "plain"  # stage 2 without the radar
    shutil.copytree(runs, plain)
    for s in SEEDS:
        cfg = plain / f"seed_{s}" / "stage2" / "config.toml"
        cfg.write_text(cfg.read_text().replace('radar = "defender"', 'radar = "none"'))
    with pytest.raises(ProtocolError, match="observation.radar=defender"):
        defence_results(plain, team, tmp_path / "o1", episodes=2, progress=False)
    shutil.copytree(runs, tmp_path / "runs2")
    with pytest.raises(ProtocolError, match="was made on"):  # the team of another curriculum
        defence_results(tmp_path / "runs2", team, tmp_path / "o2", episodes=2, progress=False)
    for argv, words in (
        (["--runs", str(runs), "--out", str(tmp_path / "o3")], "--team"),
        (["--runs", str(runs), "--team", str(team), "--attacker", "heuristic", "--out",
          str(tmp_path / "o4")], "--attacker"),
        (["--out", str(tmp_path / "o5")], "--attacker"),
    ):  # fmt: skip
        assert main(["defence", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
