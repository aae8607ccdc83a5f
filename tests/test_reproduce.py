"""uavmj reproduce over training seeds (a tiny real 2-seed curriculum), the protocol's checks,
and shipping one seed's policies with their provenance."""

from __future__ import annotations

import hashlib
import json
import math
import shutil

import numpy as np
import pytest
from helpers import SMALL, set_flags
from scipy import stats

from uavmj.experiments import reproduce as rep
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.protocol import POLICIES, ROWS, ProtocolError, policy_file
from uavmj.experiments.reproduce import reproduce
from uavmj.experiments.ship import representative_seed, ship

SEEDS = (0, 2)
EPISODES = 12  # results layouts per row and seed


@pytest.fixture(scope="module")
def curriculum(tmp_path_factory):
    """The five curriculum runs of seeds 0 and 2, one process per seed (3 episodes a run)."""
    from uavmj.cli import main

    runs = tmp_path_factory.mktemp("curriculum")
    sets = set_flags()
    args = ["curriculum", "--seeds", "0,2", "--procs", "2", "--out", str(runs), "--episodes", "3",
            *sets]  # fmt: skip
    assert main([*args, "--no-progress"]) == 0
    return runs


@pytest.fixture(scope="module")
def result(curriculum, tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    return out, reproduce(
        out, shipped=False, runs=curriculum, episodes=EPISODES, train=False, progress=False
    )


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_rows_are_per_seed_evaluations_on_the_results_layouts(curriculum, result):
    out, res = result
    ids = [r["id"] for r in res["rows"]]
    # the paper's rows and the baselines; no fine-tuning was trained: no beyond rows
    assert ids == [r.id for r in ROWS if r.block != "beyond"]
    assert res["seeds"] == list(SEEDS)
    stage2 = next(r for r in res["rows"] if r["id"] == "stage2")
    for cell in stage2["per_seed"]:
        d = curriculum / f"seed_{cell['seed']}"
        ref = evaluate(
            "stage2",
            attacker=str(d / "stage1" / "policy.pt"),
            defender=str(d / "stage2" / "policy.pt"),
            episodes=EPISODES,
            seed=rep.RESULTS_SEED,
        )
        assert cell["rate"] == ref["defender_win_rate"]
        assert cell["outcomes"] == ref["outcomes"]
        assert cell["policies"] == {
            "attacker": _sha(d / "stage1" / "policy.pt"),
            "defender": _sha(d / "stage2" / "policy.pt"),
        }
    for row in res["rows"]:
        rates = [c["rate"] for c in row["per_seed"]]
        pooled = {k: sum(c["outcomes"][k] for c in row["per_seed"]) for k in row["outcomes"]}
        assert row["outcomes"] == pooled
        assert sum(pooled.values()) == EPISODES * len(row["per_seed"])
        assert row["mean"] == pytest.approx(np.mean(rates))
        if row["id"] == "stage1_scripted":  # no training seed: one evaluation, Wilson
            assert row["seeds"] == [] and [c["seed"] for c in row["per_seed"]] == [None]
            assert "Wilson" in row["ci_method"]
            continue
        assert row["seeds"] == list(SEEDS) and "Student t" in row["ci_method"]
        half = stats.t.ppf(0.975, 1) * np.std(rates, ddof=1) / math.sqrt(2)
        lo, hi = np.mean(rates) - half, np.mean(rates) + half
        assert row["ci95"] == pytest.approx([max(lo, 0.0), min(hi, 1.0)])
        assert ("cut to [0, 100]%" in row["ci_method"]) == (lo < 0 or hi > 1)
        # two seeds: a resample's mean is the low rate, the middle or the high rate with
        # chances 1/4, 1/2, 1/4, so the 2.5% and 97.5% quantiles are the two rates
        assert row["ci95_bootstrap"] == pytest.approx([min(rates), max(rates)])
    t = res["transfer"]
    tr = {c["seed"]: c["rate"] for c in res["rows"][ids.index("stage3_transfer")]["per_seed"]}
    sc = {c["seed"]: c["rate"] for c in res["rows"][ids.index("stage3_scratch")]["per_seed"]}
    assert t["win_rate_difference"]["per_seed"] == {s: tr[s] - sc[s] for s in SEEDS}
    by_id = {r["id"]: {c["seed"]: c["rate"] for c in r["per_seed"]} for r in res["rows"]}
    assert [(p["a"], p["b"]) for p in res["paired"]] == [(a, b) for a, b, _ in rep.PAIRED]
    for p in res["paired"]:
        diffs = [by_id[p["a"]][s] - by_id[p["b"]][s] for s in SEEDS]
        assert p["seeds"] == list(SEEDS) and p["per_seed"] == dict(zip(SEEDS, diffs, strict=True))
        assert p["mean"] == pytest.approx(np.mean(diffs))
        assert (p["above"], p["below"], p["zero"]) == (
            sum(d > 0 for d in diffs), sum(d < 0 for d in diffs), sum(d == 0 for d in diffs)
        )  # fmt: skip
    on_disk = json.loads((out / "results.json").read_text())
    assert [r["id"] for r in on_disk["rows"]] == ids
    assert "### The paper's recipe" in (out / "results.md").read_text()


def test_the_paper_recipe_writes_what_it_wrote_before_algo(result):
    """The default (``--algo ddpg``) output is unchanged: no ``algo`` keys, the paper's ids,
    and the Markdown of every committed results.json is its committed results.md, byte for
    byte (the TD3/SAC blocks: tests/test_recipe_algo.py)."""
    from pathlib import Path

    from uavmj.experiments.results_md import results_markdown

    _, res = result
    assert list(res) == ["format", "version", "episodes", "results_seed", "model", "seeds",
                         "shipped", "rows", "transfer", "paired", "updated_seeds_only",
                         "machine"]  # fmt: skip
    assert list(res["transfer"]) == ["seeds", "transfer_better_seeds", "transfer_worse_seeds",
                                     "tied_seeds", "win_rate_difference",
                                     "episodes_to_threshold"]  # fmt: skip
    assert {r["block"] for r in res["rows"]} == {"paper", "baseline"}
    assert [p["description"] for p in res["paired"]] == [text for _, _, text in rep.PAIRED]
    results = Path(__file__).resolve().parents[1] / "results"
    for folder in ("", "beyond", "dynamic"):
        committed = json.loads((results / folder / "results.json").read_text())
        assert results_markdown(committed) == (results / folder / "results.md").read_text()


def test_a_second_run_reads_every_cell_from_the_cache(curriculum, result, monkeypatch):
    out, res = result

    def no_evaluation(*a, **k):
        raise AssertionError("evaluated again")

    monkeypatch.setattr(rep, "evaluate", no_evaluation)
    again = reproduce(
        out, shipped=False, runs=curriculum, episodes=EPISODES, train=False, progress=False
    )
    assert again["rows"] == res["rows"]


def _set_updates(log, updates: int) -> None:
    """Rewrite a run log's ``updates`` column to ``updates`` in every row."""
    import csv

    with log.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["updates"] = str(updates)
    with log.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_reading_aid_over_the_seeds_whose_stage1_updated(curriculum, result, tmp_path):
    out, res = result
    runs, again_out = tmp_path / "runs", tmp_path / "results"
    shutil.copytree(curriculum, runs)
    shutil.copytree(out, again_out)  # the cells' cache: same policies, so nothing re-evaluated
    _set_updates(runs / "seed_0/stage1/episodes.csv", 0)  # seed 0 never updated
    _set_updates(runs / "seed_2/stage1/episodes.csv", 7)
    assert rep.stage1_updates(runs / "seed_0") == 0 and rep.stage1_updates(runs / "seed_2") == 7
    again = reproduce(
        again_out, shipped=False, runs=runs, episodes=EPISODES, train=False, progress=False
    )
    assert again["rows"] == res["rows"]  # the protocol rows keep every seed
    aid = again["updated_seeds_only"]
    assert aid["seeds"] == [2] and aid["left_out"] == [0]
    paper = [r for r in res["rows"] if r["block"] == "paper"]
    assert [r["id"] for r in aid["rows"]] == [r["id"] for r in paper]
    for full, sub in zip(paper, aid["rows"], strict=True):
        cell = next(c for c in full["per_seed"] if c["seed"] == 2)
        assert sub["per_seed"] == [cell] and sub["mean"] == cell["rate"]
    md = (again_out / "results.md").read_text()
    assert "Reading aid, not a protocol row" in md and "left out: seeds 0" in md
    # every seed updated (or none did): no reading aid
    _set_updates(runs / "seed_0/stage1/episodes.csv", 3)
    assert (
        reproduce(
            again_out, shipped=False, runs=runs, episodes=EPISODES, train=False, progress=False
        )["updated_seeds_only"]
        is None
    )


def test_stage2_row_must_fly_the_attacker_its_defender_trained_against(curriculum, tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(curriculum, runs)
    # seed 0's stage-1 attacker swapped for seed 2's: the stage-2 defender never met it
    shutil.copyfile(runs / "seed_2/stage1/policy.pt", runs / "seed_0/stage1/policy.pt")
    with pytest.raises(ProtocolError, match="stage-2 defender of .*seed_0 trained against"):
        reproduce(tmp_path / "r", shipped=False, runs=runs, episodes=2, train=False,
                  progress=False)  # fmt: skip


def test_cross_play_needs_equal_budgets(curriculum, tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(curriculum, runs)
    cfg = runs / "seed_2/maddpg/config.toml"
    cfg.write_text(cfg.read_text().replace("episodes = 3", "episodes = 4", 1))
    with pytest.raises(ProtocolError, match="unequal training budgets .*seed_2"):
        reproduce(tmp_path / "r", shipped=False, runs=runs, episodes=2, train=False,
                  progress=False)  # fmt: skip


def test_a_run_still_training_is_not_evaluated(curriculum, tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(curriculum, runs, ignore=shutil.ignore_patterns("groups"))
    info = runs / "seed_2/stage3_scratch/run.json"
    info.write_text(info.read_text().replace('"status": "done"', '"status": "running"'))
    with pytest.raises(ProtocolError, match=r"seed_2/stage3_scratch has not finished"):
        reproduce(tmp_path / "r", shipped=False, runs=runs, episodes=2, train=False,
                  progress=False)  # fmt: skip


def test_shipped_seed_rebuilds_its_entries_of_every_row(curriculum, result, tmp_path):
    _, res = result
    dest = tmp_path / "policies"
    written = ship(curriculum, dest, seed=2)
    assert sorted(p.stem for p in written) == sorted(
        n for n, ref in POLICIES.items() if ref.block == "paper"
    )
    meta = {p.stem: json.loads((dest / f"{p.stem}.json").read_text()) for p in written}
    for name, m in meta.items():
        assert m["seed"] == 2 and m["sha256"] == _sha(dest / f"{name}.pt")
        assert (
            m["stage"]
            == json.loads((curriculum / "seed_2" / POLICIES[name].run / "run.json").read_text())[
                "stage"
            ]
        )
    assert meta["stage1_attacker"]["opponent_sha256"] is None
    assert meta["maddpg_attacker"]["opponent_sha256"] is None
    assert meta["stage2_defender"]["opponent_sha256"] == _sha(dest / "stage1_attacker.pt")
    for arm in ("stage3_transfer_attacker", "stage3_scratch_attacker"):
        assert meta[arm]["opponent_sha256"] == _sha(dest / "stage2_defender.pt")
    assert meta["stage2_defender"]["algo"] == "ddpg" and meta["maddpg_defender"]["algo"] == "maddpg"

    shipped = reproduce(
        tmp_path / "r",
        shipped=True,
        runs=curriculum,
        episodes=EPISODES,
        shipped_dir=dest,
        progress=False,
    )
    assert shipped["seeds"] == [2]
    for row in shipped["rows"]:
        full = next(r for r in res["rows"] if r["id"] == row["id"])
        want = [c for c in full["per_seed"] if c["seed"] in (2, None)]
        assert row["per_seed"] == want
        assert "Wilson" in row["ci_method"]


def test_shipped_set_must_be_one_seed(curriculum, tmp_path):
    dest = tmp_path / "policies"
    ship(curriculum, dest, seed=2)
    m = json.loads((dest / "stage2_defender.json").read_text())
    (dest / "stage2_defender.json").write_text(json.dumps({**m, "seed": 0}))
    with pytest.raises(ProtocolError, match="one seed's set"):
        reproduce(tmp_path / "r", shipped=True, runs=curriculum, episodes=2, shipped_dir=dest,
                  progress=False)  # fmt: skip


def test_representative_seed_is_the_lower_median_of_stage3_transfer():
    rates = {0: 0.9, 1: 0.5, 2: 0.7, 3: 0.8, 4: 0.7}
    res = {"rows": [{"id": "stage3_transfer",
                     "per_seed": [{"seed": s, "rate": r} for s, r in rates.items()]}]}  # fmt: skip
    # sorted by rate (then seed): 1 (.5), 2 (.7), 4 (.7), 3 (.8), 0 (.9): the median is seed 4
    assert representative_seed(res) == 4
    del rates[0]  # four seeds: 1, 2, 4, 3: the lower median is seed 2
    res["rows"][0]["per_seed"] = [{"seed": s, "rate": r} for s, r in rates.items()]
    assert representative_seed(res) == 2


def test_robustness_cells_are_evaluations_under_their_condition(curriculum, tmp_path):
    from uavmj.experiments.robustness import CONDITIONS, gain_overrides, robustness, sim_to_sim
    from uavmj.sim.config import Config, apply_overrides

    cfg = apply_overrides(Config(), list(gain_overrides(0.3)))
    base = Config().dynamics
    assert cfg.sim.model == "dynamic"
    assert cfg.dynamics.speed_gain_per_s == pytest.approx(0.3 * base.speed_gain_per_s)
    assert cfg.dynamics.yaw_gain_per_s == pytest.approx(0.3 * base.yaw_gain_per_s)
    assert cfg.dynamics.side_slip_damping_per_s == pytest.approx(0.3 * base.side_slip_damping_per_s)
    chosen = tuple(c for c in CONDITIONS if c.name in ("dynamic_gains_x0.1", "lidar_dropout_0.3"))
    res = robustness(
        tmp_path, runs=curriculum, episodes=6, conditions=chosen, rows=("stage3_transfer",),
        progress=False,
    )  # fmt: skip
    for c in chosen:
        (row,) = res["table"][c.name]
        for cell in row["per_seed"]:
            d = curriculum / f"seed_{cell['seed']}"
            ref = evaluate(
                "stage3",
                attacker=str(d / "stage3_transfer" / "policy.pt"),
                defender=str(d / "stage2" / "policy.pt"),
                episodes=6,
                config=apply_overrides(Config(), list(c.overrides)),
            )
            assert cell["outcomes"] == ref["outcomes"]
    md = (tmp_path / "robustness.md").read_text()
    assert "dynamic model, gains x0.1" in md and "Change from the first condition" in md
    # the change from the first condition, seed by seed
    (first,), (second,) = (res["table"][c.name] for c in chosen)
    change = res["change_from_nominal"][chosen[1].name]["stage3_transfer"]
    by_seed = {c["seed"]: c["rate"] for c in first["per_seed"]}
    assert change["per_seed"] == {
        c["seed"]: c["rate"] - by_seed[c["seed"]] for c in second["per_seed"]
    }
    assert res["nominal"] == chosen[0].name
    s2s = sim_to_sim(
        tmp_path, kinematic_runs=curriculum, dynamic_runs=curriculum, episodes=4,
        rows=("stage1",), progress=False,
    )  # fmt: skip
    assert set(s2s["table"]) == {f"{a}->{b}" for a in ("kinematic", "dynamic")
                                 for b in ("kinematic", "dynamic")}  # fmt: skip
    (on_dyn,) = s2s["table"]["kinematic->dynamic"]
    assert on_dyn["model"] == "dynamic"
    ref = evaluate("stage1", attacker=str(curriculum / "seed_0/stage1/policy.pt"), episodes=4,
                   model="dynamic")  # fmt: skip
    assert on_dyn["per_seed"][0]["outcomes"] == ref["outcomes"]
    # the cost of the other model, paired by seed: flown on dynamic minus on kinematic
    (on_kin,) = s2s["table"]["kinematic->kinematic"]
    gap = s2s["change_to_other_model"]["kinematic->dynamic"]["stage1"]
    kin_rate = {c["seed"]: c["rate"] for c in on_kin["per_seed"]}
    expected = {c["seed"]: c["rate"] - kin_rate[c["seed"]] for c in on_dyn["per_seed"]}
    assert gap["per_seed"] == expected
    assert "Flown on the other model minus" in (tmp_path / "sim_to_sim.md").read_text()


def test_shipped_set_without_provenance_is_refused(tmp_path):
    from uavmj.cli.errors import exit_status

    (tmp_path / "stage1_attacker.pt").write_bytes(b"old")
    with pytest.raises(ProtocolError, match="carry no provenance"):
        reproduce(tmp_path / "r", shipped=True, runs=tmp_path, episodes=2,
                  shipped_dir=tmp_path, progress=False)  # fmt: skip
    assert exit_status(ProtocolError("x")) == 2  # on the command line: one line, exit 2


def _reproduce_args(runs, *extra: str) -> list[str]:
    """``uavmj reproduce`` training seeds 0 and 2 into ``runs`` (3 episodes a run) and
    evaluating them on the module's ``EPISODES`` layouts."""
    return ["reproduce", "--runs", str(runs), "--out", str(runs.parent / f"{runs.name}_results"),
            "--seeds", "0,2", "--train-episodes", "3", "--episodes", str(EPISODES),
            *extra]  # fmt: skip


def test_reproduce_trains_in_groups_of_seeds_as_curriculum_does(
    curriculum, result, tmp_path, monkeypatch, capsys
):
    """``uavmj reproduce --procs 2`` trains as ``uavmj curriculum --seeds 0,2 --procs 2`` (the
    ``curriculum`` fixture): the same grouping (RUNS/groups.json), group checkpoints in
    RUNS/groups/<group>/<run>/, bitwise the same policy weights, so the same per-seed results;
    one progress bar per run over both groups; Ctrl-C exits 130 and the same command resumes;
    another ``--procs`` is refused in one line.

    Each group's process runs in this one (``_run_children`` stubbed: a spawned process's start
    costs ~9 s here, 10 of them ~90 s; the fixture and tests/test_groups.py spawn for real).
    ``--procs 1`` is not compared bitwise: torch's fused Adam rounds a stack of 2 seeds in the
    last bits unlike a stack of 1 (see tests/test_groups.py)."""
    import uavmj.experiments.groups as groups
    from uavmj.agents.policy import load_policy
    from uavmj.agents.presets import build_config
    from uavmj.agents.training import train
    from uavmj.cli import main
    from uavmj.experiments.seeds import read_groups

    def tiny(preset, episodes=None):  # the fixture's --set flags (helpers.SMALL)
        return build_config(preset, overrides=list(SMALL), episodes=episodes)

    bars, stop_at = [], ["stage3_transfer"]

    def in_this_process(specs, *, total, desc, progress):
        bars.append((desc, progress, [tuple(s.seed_list()) for s in specs]))
        if stop_at and desc.startswith(stop_at[0]):
            raise KeyboardInterrupt
        return [(train(s), None) for s in specs]

    monkeypatch.setattr(rep, "build_config", tiny)
    monkeypatch.setattr(groups, "_run_children", in_this_process)
    runs = tmp_path / "runs"
    assert main(_reproduce_args(runs, "--procs", "2")) == 130  # Ctrl-C in stage3_transfer
    assert "interrupted" in capsys.readouterr().err
    assert read_groups(runs) == read_groups(curriculum) == [(0,), (2,)]
    assert (runs / "seed_2/stage2/policy.pt").is_file()
    assert not (runs / "seed_0/stage3_transfer/policy.pt").exists()
    stop_at.clear()
    assert main(_reproduce_args(runs)) == 0  # the same command resumes (its grouping recorded)
    names = ("stage1", "stage2", "stage3_transfer", "stage3_scratch", "maddpg")
    # the finished runs are looked at again (each finds itself finished), the others trained
    assert [d.split(" ")[0] for d, _, _ in bars] == [*names[:3], *names]
    assert all(d.endswith("(2 seeds, 2 processes)") and p and g == [(0,), (2,)]
               for d, p, g in bars), bars  # fmt: skip
    for seed in (0, 2):
        for name in names:
            assert (runs / f"groups/seeds_{seed}/{name}/checkpoint.pt").is_file()
        for name in [n for n, ref in POLICIES.items() if ref.block == "paper"]:
            a, b = (load_policy(policy_file(d / f"seed_{seed}", name)) for d in (runs, curriculum))
            assert a.param_hash() == b.param_hash(), (seed, name)

    def cells(rows):  # a file's sha256 also covers its "git" (HEAD moves under a long test)
        return {r["id"]: [{k: v for k, v in c.items() if k != "policies"} for c in r["per_seed"]]
                for r in rows}  # fmt: skip

    res = json.loads((tmp_path / "runs_results/results.json").read_text())
    assert cells(res["rows"]) == cells(result[1]["rows"])  # rates, outcomes per seed
    assert main(_reproduce_args(runs, "--procs", "1")) == 2
    (err,) = [x for x in capsys.readouterr().err.splitlines() if "error:" in x]
    assert err.startswith("uavmj reproduce: error: ") and "was begun with --procs 2" in err


def test_reproduce_procs_is_checked(tmp_path, capsys):
    from uavmj.cli import main

    for extra, fragment in (
        (["--procs", "0"], "argument --procs: 0 must be at least 1"),
        (["--procs", "3"], "--procs 3 is out of range: allowed 1 to 2"),
        (["--procs", "2", "--no-train"], "--procs 2 trains: it does not go with --no-train"),
    ):
        try:
            rc = main(_reproduce_args(tmp_path / "x", "--quiet", *extra))
        except SystemExit as e:  # argparse
            rc = e.code
        err = capsys.readouterr().err
        lines = [x for x in err.splitlines() if "error:" in x]
        assert rc == 2 and len(lines) == 1, err
        assert lines[0].startswith("uavmj reproduce: error: ") and fragment in lines[0], lines[0]
    assert not (tmp_path / "x").exists() and not (tmp_path / "x_results").exists()
