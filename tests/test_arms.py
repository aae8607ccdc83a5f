"""Arms compared over seeds: the per-seed evaluation under the protocol and the statistics
(interquartile mean, bootstrap intervals, probability of improvement, performance profile),
checked against scipy and hand-computed values."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.stats import trim_mean

from uavmj.assets import path as asset
from uavmj.experiments.arms import (
    arm_row,
    compare_arms,
    iqm,
    probability_of_improvement,
    profile,
)


def test_statistics_against_references():
    rates = [0.0, 0.5, 0.9, 0.95, 0.99, 1.0, 0.97, 0.93]
    assert iqm(rates) == pytest.approx(trim_mean(rates, 0.25))
    # the middle half of the sorted eight: 0.9, 0.93, 0.95, 0.97
    assert iqm(rates) == pytest.approx(np.mean([0.9, 0.93, 0.95, 0.97]))
    assert probability_of_improvement([1, 2], [0, 3]) == pytest.approx(0.5)
    assert probability_of_improvement([2, 2], [2, 1]) == pytest.approx(0.75)
    assert probability_of_improvement(rates, rates) == pytest.approx(0.5)
    np.testing.assert_allclose(
        profile([0.5, 0.95, 1.0], np.array([0.4, 0.9, 0.99])), [1, 2 / 3, 1 / 3]
    )
    row = arm_row("x", "td3", [{"seed": s, "rate": r} for s, r in enumerate(rates)], [0.0] * 8)
    assert row["dead_or_weak"] == 2 and row["p_improvement"] > 0.9
    lo, hi = row["iqm_ci95"]
    assert min(rates) <= lo <= row["iqm"] <= hi <= max(rates)


def test_compare_arms_flies_each_seeds_last_policy_and_caches(tmp_path):
    for arm, seeds in (("a", (3, 4)), ("b", (3,))):
        for seed in seeds:
            d = tmp_path / arm / f"seed_{seed}"
            d.mkdir(parents=True)
            shutil.copy(asset("policies/stage1_attacker.pt"), d / "policy.pt")
            preset = "tuned" if arm == "b" else "paper"
            (d / "run.json").write_text(json.dumps({"episodes_done": 1500, "preset": preset}))
    arms = [{"id": a, "algo": "ddpg", "folder": tmp_path / a} for a in ("a", "b")]
    out = tmp_path / "out"
    res = compare_arms(arms, out, episodes=30, baseline="a", progress=False)
    data = json.loads((out / "results.json").read_text())
    assert data == json.loads(json.dumps(res)) and (out / "profile.png").is_file()
    a, b = data["rows"]
    assert [c["seed"] for c in a["per_seed"]] == [3, 4]
    # the same policy on the same results layouts: the same rate for every seed and arm
    assert len({c["rate"] for c in a["per_seed"] + b["per_seed"]}) == 1
    assert b["p_improvement"] == pytest.approx(0.5) and "p_improvement" not in a
    assert set(a) >= {"id", "algo", "seeds", "per_seed", "mean", "ci95", "iqm", "iqm_ci95"}
    assert (a["preset"], b["preset"]) == ("paper", "tuned")  # what the seeds' run.json record
    cache = out / "evals" / "a" / "seed_3.json"
    stamp = cache.stat().st_mtime_ns
    compare_arms(arms, out, episodes=30, baseline="a", progress=False)
    assert cache.stat().st_mtime_ns == stamp  # read back, not flown again


def test_arms_on_the_selection_layouts_fly_the_selection_stream(tmp_path):
    """``layouts="selection"``: each seed flies the selection stream of SELECTION_SEED (for
    picking an arm), recorded as such, never the results layouts."""
    from uavmj.experiments.arms import SELECTION_SEED
    from uavmj.experiments.evaluation import evaluate
    from uavmj.sim.config import Config
    from uavmj.sim.layouts import layout

    d = tmp_path / "a" / "seed_0"
    d.mkdir(parents=True)
    shutil.copy(asset("policies/stage1_attacker.pt"), d / "policy.pt")
    arms = [{"id": "a", "algo": "ddpg", "folder": tmp_path / "a"}]
    res = compare_arms(arms, tmp_path / "out", episodes=20, layouts="selection", progress=False)
    assert res["layouts"] == "selection" and res["selection_seed"] == SELECTION_SEED
    cfg = Config()
    ref = evaluate(
        "stage1",
        attacker=str(d / "policy.pt"),
        episodes=20,
        scenarios=[layout(cfg, "selection", SELECTION_SEED, e) for e in range(20)],
    )
    (cell,) = res["rows"][0]["per_seed"]
    assert cell["outcomes"] == ref["outcomes"]
    with pytest.raises(ValueError, match="layouts = 'training'"):
        compare_arms(arms, tmp_path / "o2", episodes=2, layouts="training", progress=False)


def test_a_memory_arm_is_flown_with_its_previous_actions(tmp_path):
    """An arm trained with ``observation.previous_actions = 2`` is flown with its history (the
    protocol's world otherwise: its run's short episodes are not taken), equal to a direct
    evaluation under that one option; its cache key says so, a paper arm's does not."""
    from helpers import SMALL, set_flags

    from uavmj.agents.policy import PolicyError
    from uavmj.cli import main
    from uavmj.experiments.arms import flown_config
    from uavmj.experiments.evaluation import evaluate
    from uavmj.experiments.reproduce import RESULTS_SEED
    from uavmj.sim.config import Config, replace

    run = tmp_path / "mem" / "seed_5"
    argv = ["train", "--stage", "stage1", "--out", str(run), "--episodes", "2", "--no-progress"]
    assert main(argv + set_flags(SMALL) + ["--set", "observation.previous_actions=2"]) == 0
    paper = tmp_path / "paper" / "seed_5"
    paper.mkdir(parents=True)
    shutil.copy(asset("policies/stage1_attacker.pt"), paper / "policy.pt")
    config, changed = flown_config(run)
    assert changed == {"previous_actions": 2}
    assert config == replace(Config(), observation={"previous_actions": 2})
    assert config.sim == Config().sim  # the run's sim.max_steps = 40 is not the protocol's
    assert flown_config(paper) == (Config(), {})

    arms = [{"id": a, "algo": "ddpg", "folder": tmp_path / a} for a in ("mem", "paper")]
    out = tmp_path / "out"
    rows = compare_arms(arms, out, episodes=12, progress=False)["rows"]
    ref = evaluate("stage1", attacker=str(run / "policy.pt"), episodes=12, seed=RESULTS_SEED,
                   config=config)  # fmt: skip
    assert rows[0]["per_seed"][0]["rate"] == ref["attacker_win_rate"]
    assert rows[0]["per_seed"][0]["outcomes"] == ref["outcomes"]
    with pytest.raises(PolicyError, match="previous_actions"):  # what flying it bare would do
        evaluate("stage1", attacker=str(run / "policy.pt"), episodes=2, seed=RESULTS_SEED)
    keys = {a: json.loads((out / "evals" / a / "seed_5.json").read_text())["key"] for a in
            ("mem", "paper")}  # fmt: skip
    assert keys["mem"]["observation"] == {"previous_actions": 2}
    assert "observation" not in keys["paper"]
