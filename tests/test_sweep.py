"""``uavmj sweep`` (Ray and in-process) and ``uavmj report``.

The sweeps run the real kinematic tasks with a few short episodes. The report is checked on a
synthetic sweep folder whose success sequences are known, against means, t-intervals and
episodes-to-threshold computed here independently of :mod:`uavmj.experiments.report`.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from uavmj.agents.curriculum import run_curriculum
from uavmj.agents.presets import build_config
from uavmj.agents.training import train
from uavmj.cli import main
from uavmj.experiments.seeds import (
    SweepError,
    default_group_size,
    group_name,
    parse_seeds,
    seed_groups,
)
from uavmj.experiments.sweep import run_sweep
from uavmj.experiments.sweep_plan import parse_runs, plan_sweep

RUN_ORDER = ("stage1", "stage2", "stage3_transfer", "stage3_scratch", "maddpg")
TINY = [
    "ddpg.learning_starts=64",
    "ddpg.batch_size=32",
    "sim.max_steps=40",
    "ddpg.checkpoint_every=1",
]


def tiny_config(episodes: int):
    return build_config("paper", None, TINY, episodes=episodes)


def rows(path: Path) -> list[dict]:
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


# ----------------------------------------------------------------------------- parsing, plan
def test_parse_seeds_and_runs():
    assert parse_seeds("0-9") == list(range(10))
    assert parse_seeds("0,3,5") == [0, 3, 5]
    assert parse_seeds("4") == [4]
    assert parse_seeds("5,0-2,2") == [0, 1, 2, 5]
    for bad in ("", "a", "3-1", "-2", "1-x"):
        with pytest.raises(SweepError):
            parse_seeds(bad)
    everything = ("stage1", "stage2", "stage3_transfer", "stage3_scratch", "maddpg")
    assert parse_runs("curriculum") == everything
    assert parse_runs("stage2, stage1") == ("stage1", "stage2")  # curriculum order
    with pytest.raises(SweepError, match="stage9"):
        parse_runs("stage1,stage9")


def test_seed_groups_are_sized_to_the_cpus():
    assert seed_groups(list(range(16)), default_group_size(16, 2)) == [
        tuple(range(8)),
        tuple(range(8, 16)),
    ]
    assert [len(g) for g in seed_groups(list(range(10)), 3)] == [3, 3, 2, 2]
    assert seed_groups([5, 0, 3], 8) == [(0, 3, 5)]
    assert default_group_size(3, 16) == 1
    assert group_name((0, 1, 2)) == "seeds_0-2" and group_name((0, 3)) == "seeds_0_3"
    assert group_name((4,)) == "seeds_4"


def test_plan_respects_the_curriculum_dependencies(tmp_path):
    jobs = plan_sweep(tmp_path, tiny_config(2), [0, 1, 7], parse_runs("curriculum"), group_size=2)
    assert [j.seeds for j in jobs] == [(0, 1)] * 5 + [(7,)] * 5  # one job per (group, run)
    deps = {j.key: set(j.deps) for j in jobs}
    for g in ("seeds_0-1", "seeds_7"):
        p = f"{g}/"
        assert deps[p + "stage1"] == set() and deps[p + "maddpg"] == set()
        assert deps[p + "stage2"] == {p + "stage1"}
        assert deps[p + "stage3_transfer"] == {p + "stage2", p + "stage1"}
        assert deps[p + "stage3_scratch"] == {p + "stage2"}
    order = [j.key for j in jobs]
    for key, need in deps.items():  # listed after what they wait for
        assert all(order.index(n) < order.index(key) for n in need)
    j = {x.key: x for x in jobs}
    t = j["seeds_0-1/stage3_transfer"].spec
    assert t.seeds == (0, 1) and t.threads == 1
    assert t.out == tmp_path / "groups/seeds_0-1/stage3_transfer"  # the group's checkpoint
    assert j["seeds_0-1/stage3_transfer"].seed_dirs == [
        tmp_path / f"seed_{s}/stage3_transfer" for s in (0, 1)
    ]
    assert t.per_seed(t.init_actor) == [
        str(tmp_path / f"seed_{s}/stage1/policy.pt") for s in (0, 1)
    ]
    s = j["seeds_7/stage3_scratch"].spec
    assert s.init_actor is None
    assert s.per_seed(s.opponent) == [str(tmp_path / "seed_7/stage2/policy.pt")]
    # a dependency outside --runs must have finished already
    with pytest.raises(SweepError, match="add stage2 to --runs"):
        plan_sweep(tmp_path, tiny_config(2), [0], ("stage3_scratch",))


@pytest.mark.parametrize("algo", ["ddpg", "sac"])
def test_plan_evaluates_each_run_with_its_own_policies(tmp_path, algo):
    """``--eval-episodes``: each job's evaluation flies that run's policies (the duel both of
    MADDPG's), whichever algorithm trains the one-side runs (``--algo``)."""
    jobs = plan_sweep(tmp_path, tiny_config(2), [3], RUN_ORDER, algo=algo, eval_episodes=2)
    d = tmp_path / "seed_3"
    flown = {j.run: (j.spec.algo, j.eval_args[0]["stage"], j.eval_args[0]["attacker"],
                     j.eval_args[0]["defender"]) for j in jobs}  # fmt: skip
    assert flown == {
        "stage1": (algo, "stage1", f"{d}/stage1/policy.pt", None),
        "stage2": (algo, "stage2", f"{d}/stage1/policy.pt", f"{d}/stage2/policy.pt"),
        "stage3_transfer": (algo, "stage3", f"{d}/stage3_transfer/policy.pt",
                            f"{d}/stage2/policy.pt"),
        "stage3_scratch": (algo, "stage3", f"{d}/stage3_scratch/policy.pt",
                           f"{d}/stage2/policy.pt"),
        "maddpg": ("maddpg", "duel", f"{d}/maddpg/policy_attacker.pt",
                   f"{d}/maddpg/policy_defender.pt"),
    }  # fmt: skip


# ----------------------------------------------------------------------------- running
SMALL = ["ddpg.learning_starts=32", "ddpg.batch_size=16", "ddpg.buffer_size=400"]
SMALL += ["sim.max_steps=30", "ddpg.checkpoint_every=1"]


def small_config(episodes: int):
    return build_config("paper", None, SMALL, episodes=episodes)


def same_run(a: Path, b: Path) -> None:
    """Two seed folders of one run hold the same episodes and the same actor."""
    from uavmj.agents.policy import load_policy

    ra, rb = rows(a / "episodes.csv"), rows(b / "episodes.csv")
    assert len(ra) == len(rb) > 0
    for x, y in zip(ra, rb, strict=True):
        x.pop("wall_s", None), y.pop("wall_s", None)
        assert x == y
    sa, sb = (load_policy(d).actor.state_dict() for d in (a, b))
    assert sa.keys() == sb.keys()
    assert all(bool((sa[k] == sb[k]).all()) for k in sa)


def test_two_groups_train_each_seed_as_one_group_does(tmp_path):
    """4 seeds in 2 groups of 2 (stage1, then stage2 per group) give each seed the episodes
    and actors of the 4 seeds trained in one group (the trainer is seed-independent)."""
    cfg, runs = small_config(3), ("stage1", "stage2")
    lines: list[str] = []
    manifest = run_sweep(
        tmp_path / "sw", cfg, [0, 1, 2, 3], runs, use_ray=False, group_size=2, log=lines.append
    )
    assert "4 seed(s) in 2 group(s) of at most 2" in lines[0]
    assert sorted(manifest["jobs"]) == [f"seeds_{g}/{r}" for g in ("0-1", "2-3") for r in runs]
    assert all(j["status"] == "done" for j in manifest["jobs"].values())
    assert (tmp_path / "sw/groups/seeds_2-3/stage2/checkpoint.pt").is_file()
    run_curriculum(tmp_path / "one", cfg, seeds=(0, 1, 2, 3), only=runs, threads=1, progress=False)
    for seed in range(4):
        for run in runs:
            same_run(tmp_path / f"sw/seed_{seed}/{run}", tmp_path / f"one/seed_{seed}/{run}")
        info = json.loads((tmp_path / f"sw/seed_{seed}/stage2/run.json").read_text())
        assert info["seed"] == seed and info["group"]["seeds"] == [seed - seed % 2, seed | 1]
        assert info["init_actor"] == str(tmp_path / f"sw/seed_{seed}/stage1/policy.pt")


def test_interrupted_sweep_resumes_without_repeating_finished_groups(tmp_path, monkeypatch):
    """One group finished, one stopped mid-way (group checkpoint at episode 2), then the whole
    sweep: the finished group is not touched, the stopped one continues at episode 2, the rest
    run. Ray is hidden, so this is also the in-process path."""
    import uavmj.experiments.distributed

    monkeypatch.setattr(uavmj.experiments.distributed, "ray_available", lambda: False)
    out, cfg, runs = tmp_path / "sw", small_config(4), ("stage1", "stage2")
    lines: list[str] = []
    run_sweep(out, cfg, [0, 1], ("stage1",), group_size=2, log=lines.append)
    assert any("one after another in this process" in x for x in lines)
    done = [out / f"seed_{s}" / "stage1" for s in (0, 1)]
    files = ("episodes.csv", "run.json", "policy.pt")
    before = {d / p: (d / p).read_bytes() for d in done for p in files}
    stopped = next(j for j in plan_sweep(out, cfg, [2, 3], runs) if j.run == "stage1")
    assert stopped.key == "seeds_2-3/stage1"
    assert not train(replace(stopped.spec, stop_after=2)).done

    lines.clear()
    manifest = run_sweep(out, cfg, [0, 1, 2, 3], runs, log=lines.append)  # size 2 recorded
    assert "in 2 group(s) of at most 2" in lines[0] and "1 finished earlier, 3 to run" in lines[0]
    assert {p: p.read_bytes() for p in before} == before  # not run again
    for seed in range(4):
        for run in runs:
            run_dir = out / f"seed_{seed}" / run
            assert [r["episode"] for r in rows(run_dir / "episodes.csv")] == ["0", "1", "2", "3"]
            info = json.loads((run_dir / "run.json").read_text())
            assert info["status"] == "done" and info["episodes_done"] == 4
    for key in ("seeds_0-1/stage1", "seeds_0-1/stage2", "seeds_2-3/stage1", "seeds_2-3/stage2"):
        assert manifest["jobs"][key]["status"] == "done"
    for seed in (2, 3):
        resumed = json.loads((out / f"seed_{seed}/stage1/run.json").read_text())
        assert resumed["last_session"]["episodes"] == [2, 4]
    assert manifest["jobs"]["seeds_2-3/stage1"]["result"]["session_episodes"] == 2
    on_disk = json.loads((out / "sweep.json").read_text())
    assert on_disk["jobs"] == manifest["jobs"] and len(on_disk["sessions"]) == 2
    assert on_disk["seeds"] == [0, 1, 2, 3] and on_disk["config"]["ddpg"]["batch_size"] == 16
    # a third call has nothing to do; other groups for begun runs, or another config, refused
    lines.clear()
    run_sweep(out, cfg, [0, 1, 2, 3], runs, log=lines.append)
    assert "4 finished earlier, 0 to run" in lines[0]
    more = small_config(6)
    train(replace(plan_sweep(out, more, [2, 3], runs)[0].spec, stop_after=5))
    with pytest.raises(SweepError, match="was trained in group"):
        run_sweep(out, more, [0, 1, 2, 3], runs, group_size=1, log=lines.append)
    with pytest.raises(SweepError, match="another config"):
        run_sweep(out, build_config("paper"), [0], runs, log=lines.append)


def test_tiny_sweep_on_a_local_two_worker_ray_instance(tmp_path, capsys):
    """2 seeds x (stage1, stage2), 3 episodes each, as Ray tasks on a new 2-CPU instance: one
    group of one seed per CPU."""
    pytest.importorskip("ray")
    out = tmp_path / "sw"
    args = ["sweep", "--seeds", "0-1", "--runs", "stage1,stage2", "--out", str(out)]
    args += ["--episodes", "3", "--num-cpus", "2", "--eval-episodes", "2"]
    for s in TINY:
        args += ["--set", s]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "Ray" in text and "2 CPUs" in text and "2 group(s) of at most 1" in text
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["sessions"][-1]["mode"] == "ray"
    for seed in (0, 1):
        s1, s2 = out / f"seed_{seed}" / "stage1", out / f"seed_{seed}" / "stage2"
        for run_dir in (s1, s2):
            assert len(rows(run_dir / "episodes.csv")) == 3
            assert json.loads((run_dir / "run.json").read_text())["status"] == "done"
            assert json.loads((run_dir / "eval.json").read_text())["episodes"] == 2
        # stage 2 started from this seed's finished stage 1 (transfer, frozen opponent)
        info2 = json.loads((s2 / "run.json").read_text())
        assert info2["init_actor"] == str(s1 / "policy.pt") and info2["seed"] == seed
        assert (s1 / "policy.pt").stat().st_mtime <= (s2 / "config.toml").stat().st_mtime
        assert manifest["jobs"][f"seeds_{seed}/stage2"]["deps"] == [f"seeds_{seed}/stage1"]
    assert all(j["status"] == "done" for j in manifest["jobs"].values())
    # the same command again skips everything
    assert main(args) == 0
    assert "4 finished earlier, 0 to run" in capsys.readouterr().out


def test_cli_user_errors(tmp_path, capsys):
    for argv in (["--help"], ["sweep", "--help"], ["report", "--help"]):  # help renders
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
    assert "uavmj report" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:  # the train command's seed-range parser (argparse)
        main(["sweep", "--out", str(tmp_path), "--seeds", "x"])
    assert e.value.code == 2 and "uavmj sweep: error" in capsys.readouterr().err
    assert main(["sweep", "--out", str(tmp_path), "--runs", "stage3_transfer"]) == 2
    assert "add stage2" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "no seed_" in capsys.readouterr().err


# ----------------------------------------------------------------------------- report
T975 = {1: 12.706204736174705, 2: 4.302652729911275, 3: 3.182446305284263, 15: 2.131449545559776}

# stage, per-seed success sequences (40 episodes each)
SYNTH = {
    "stage1": ("stage1", {0: [0] * 10 + [1] * 30, 1: [0] * 20 + [1] * 20, 2: [0, 1] * 20}),
    "stage3_transfer": (
        "stage3",
        {0: [0] * 5 + [1] * 35, 1: [0] * 12 + [1] * 28, 2: [0] * 8 + [1, 1, 1, 0] * 8},
    ),
    "stage3_scratch": (
        "stage3",
        {0: [0] * 15 + [1] * 25, 1: [0] * 25 + [1] * 15, 2: [1, 0, 0] * 13 + [1]},
    ),
}


def write_synthetic_sweep(root: Path) -> None:
    for arm, (stage, by_seed) in SYNTH.items():
        for seed, seq in by_seed.items():
            d = root / f"seed_{seed}" / arm
            d.mkdir(parents=True)
            (d / "run.json").write_text(json.dumps({"stage": stage, "status": "done"}))
            with (d / "episodes.csv").open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["episode", "return", "success", "mean100_return", "success100"])
                for k, s in enumerate(seq):
                    window = seq[max(0, k - 99) : k + 1]
                    w.writerow([k, 10 * s, bool(s), 10 * sum(window) / len(window), 0.5])
    ev = root / "seed_1" / "stage3_transfer" / "eval.json"
    ev.write_text(json.dumps({"episodes": 50, "attacker_win_rate": 0.8, "defender_win_rate": 0.1}))
    ev = root / "seed_2" / "stage3_transfer" / "eval.json"
    ev.write_text(json.dumps({"episodes": 50, "attacker_win_rate": 0.6, "defender_win_rate": 0.3}))


def reference_threshold(seq, thr, w):
    for n in range(w, len(seq) + 1):
        if sum(seq[n - w : n]) / w >= thr:
            return n
    return None


def reference_stats(values, bounds=None):
    """Mean and t-interval; ``bounds``: the interval cut to the range a rate can take."""
    n = len(values)
    mean = sum(values) / n
    if n == 1:
        return mean, None
    s = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = T975[n - 1] * s / math.sqrt(n)
    lo, hi = mean - half, mean + half
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return mean, (lo, hi)


def test_report_on_a_synthetic_sweep(tmp_path, capsys):
    root = tmp_path / "sw"
    write_synthetic_sweep(root)
    thr, w = 0.8, 10
    assert main(["report", str(root), "--threshold", str(thr), "--window", str(w)]) == 0
    printed = capsys.readouterr().out
    rep = json.loads((root / "report.json").read_text())
    assert list(rep["arms"]) == ["stage1", "stage3_transfer", "stage3_scratch"]
    for arm, (_, by_seed) in SYNTH.items():
        a = rep["arms"][arm]
        finals = [sum(seq[-w:]) / w for seq in by_seed.values()]
        mean, (lo, hi) = reference_stats(finals, bounds=(0, 1))
        assert a["final_success"]["mean"] == pytest.approx(mean)
        assert a["final_success"]["ci95"] == pytest.approx([lo, hi])
        ett = [reference_threshold(seq, thr, w) for seq in by_seed.values()]
        reached = [x for x in ett if x is not None]
        assert a["episodes_to_threshold"]["reached"] == len(reached)
        assert a["episodes_to_threshold"]["values"] == reached
        m, ci = reference_stats(reached)
        assert a["episodes_to_threshold"]["mean"] == pytest.approx(m)
        assert a["episodes_to_threshold"]["ci95"] == (None if ci is None else pytest.approx(ci))
    # known by hand: stage1 seed 0 reaches 8/10 at episode 18, seed 2 (alternating) never
    assert rep["arms"]["stage1"]["per_seed"]["0"]["episodes_to_threshold"] == 18
    assert rep["arms"]["stage1"]["per_seed"]["2"]["episodes_to_threshold"] is None
    ev = rep["arms"]["stage3_transfer"]["eval_win_rate"]
    # two seeds: 0.7 +- 12.7 * 0.1 leaves [0, 1] on both sides, so the interval is all of it
    assert ev["mean"] == pytest.approx(0.7) and ev["ci95"] == pytest.approx([0.0, 1.0])
    assert ev["clipped"] is True
    assert rep["arms"]["stage1"]["eval_win_rate"] is None
    # paired transfer contrast
    c = rep["contrasts"]["stage3_transfer - stage3_scratch"]
    t, s = SYNTH["stage3_transfer"][1], SYNTH["stage3_scratch"][1]
    diffs = [sum(t[k][-w:]) / w - sum(s[k][-w:]) / w for k in (0, 1, 2)]
    mean, ci = reference_stats(diffs)
    assert c["final_success"]["mean"] == pytest.approx(mean)
    assert c["final_success"]["ci95"] == pytest.approx(ci)
    # outputs
    md = (root / "report.md").read_text()
    assert "| stage3_transfer | stage3 | 3 |" in md and "Paired by seed" in md
    assert "| stage3_transfer |" in printed
    for stage in ("stage1", "stage3"):
        png = root / f"curves_{stage}.png"
        assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"


# ----------------------------------------------------------------------------- the run's config
NINE_RAYS = ["--set", "lidar.n_rays=9", "--set", "attacker.max_speed_kmps=0.4"]


def test_bootstrap_interval_of_a_mean_of_seeds_that_learn_or_do_not():
    from scipy.stats import binom

    from uavmj.experiments.report import bootstrap_ci, mean_ci

    rates = [0.0] * 3 + [1.0] * 13  # 3 of 16 seeds never learn
    lo, hi = bootstrap_ci(rates)
    # a resample's mean is exactly Binomial(16, 13/16) / 16: its quantiles, to one lattice step
    ref_lo, ref_hi = binom.ppf([0.025, 0.975], 16, 13 / 16) / 16
    assert abs(lo - ref_lo) <= 1 / 16 + 1e-12 and abs(hi - ref_hi) <= 1 / 16 + 1e-12
    assert 0.0 <= lo < 13 / 16 < hi <= 1.0
    assert bootstrap_ci(rates) == [lo, hi]  # seeded: the same interval every time
    assert bootstrap_ci([0.5]) is None
    t = mean_ci(rates, bounds=(0, 1))
    mean, (t_lo, t_hi) = reference_stats(rates)
    assert t_hi > 1.0 and t["clipped"] is True and t["ci95"] == pytest.approx([t_lo, 1.0])
    inside = mean_ci([0.75, 0.8, 0.85], bounds=(0, 1))
    assert inside["clipped"] is False and inside["ci95"] == pytest.approx(
        list(reference_stats([0.75, 0.8, 0.85])[1])
    )
    two = mean_ci([0.0, 1.0], bounds=(0, 1))
    assert two["clipped"] is True and two["ci95"] == [0.0, 1.0]


def test_a_rows_over_seed_fields_come_from_its_cells():
    """``seed_row_stats``, the one builder of reproduce's, team's and defence's row statistics,
    against the t-interval written again and the outcome counts summed by hand."""
    from uavmj.experiments.report import bootstrap_ci, seed_row_stats

    cells = [
        {"rate": 0.75, "outcomes": {"success": 3, "timeout": 1}},
        {"rate": 0.5, "outcomes": {"success": 2, "collision": 2}},
        {"rate": 1.0, "outcomes": {"success": 4}},
    ]
    stats = seed_row_stats(cells)
    mean, ci = reference_stats([0.75, 0.5, 1.0], bounds=(0, 1))
    assert list(stats) == ["mean", "std", "ci95", "ci_method", "ci95_bootstrap", "outcomes"]
    assert stats["mean"] == pytest.approx(mean) and stats["ci95"] == pytest.approx(list(ci))
    assert stats["std"] == pytest.approx(0.25)
    assert stats["ci_method"] == "Student t over 3 seeds, cut to [0, 100]%"
    assert stats["ci95_bootstrap"] == bootstrap_ci([0.75, 0.5, 1.0])
    assert stats["outcomes"] == {"success": 9, "timeout": 1, "collision": 2}
    one = seed_row_stats(cells[:1])
    assert one["mean"] == 0.75 and one["std"] is None
    assert one["ci95"] is None and one["ci_method"] is None and one["ci95_bootstrap"] is None


def test_settings_reach_the_sweep_its_training_opponents_and_evaluations(tmp_path, capsys):
    """Nine rays and another top speed: stage2's frozen attacker (stage1's policy, 13 inputs)
    and each run's evaluation fly with the run's config."""
    out = tmp_path / "sw"
    argv = ["sweep", "--out", str(out), "--no-ray", "--runs", "stage1,stage2", "--episodes", "1"]
    argv += ["--eval-episodes", "2", *NINE_RAYS]
    for item in TINY:
        argv += ["--set", item]
    assert main(argv) == 0, capsys.readouterr().err
    for run in ("stage1", "stage2"):
        ev = json.loads((out / "seed_0" / run / "eval.json").read_text())
        assert ev["episodes"] == 2
    from uavmj.agents.policy import load_policy

    policy = load_policy(out / "seed_0" / "stage1")
    assert policy.obs_dim == 13 and policy.config["attacker"]["max_speed_kmps"] == 0.4


def test_settings_reach_train_and_curriculum_scripted_opponents(tmp_path, capsys):
    """``--attacker heuristic`` / ``--defender heuristic`` build the scripted opponent from the
    run's config (nine rays; it failed with an IndexError from the default config's pilot)."""
    for stage, flag in (("stage2", "--attacker"), ("stage3", "--defender")):
        out = tmp_path / stage
        argv = ["train", "--stage", stage, flag, "heuristic", "--out", str(out), "--episodes"]
        argv += ["1", "--no-progress", *NINE_RAYS, "--set", "sim.max_steps=5"]
        assert main(argv) == 0, capsys.readouterr().err
        assert json.loads((out / "run.json").read_text())["obs_dim"] == 13
    out = tmp_path / "cur"
    argv = ["curriculum", "--out", str(out), "--only", "stage1", "--episodes", "1"]
    argv += ["--no-progress", *NINE_RAYS, "--set", "sim.max_steps=5"]
    assert main(argv) == 0, capsys.readouterr().err
    assert json.loads((out / "stage1" / "run.json").read_text())["obs_dim"] == 13
