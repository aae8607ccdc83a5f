"""``uavmj team`` (issue 17, part 6) on a tiny real 2-seed curriculum: the runs it trains and
what each trained against, its cells against evaluations made directly, the cache, the CLI's
errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import set_flags

from uavmj.agents.policy import TeamPolicy, load_policy
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.protocol import trained_against
from uavmj.experiments.reproduce import RESULTS_SEED
from uavmj.experiments.team import (
    DEFAULT_KINDS,
    adopt_rounds,
    team_cells,
    team_experiment,
    team_runs,
)

SEEDS = (0, 2)
COUNTS = (1, 2)
EPISODES = 16
#: evaluation episodes long enough to end before the timeout (the training ones are 40 steps)
LONG = ("sim.max_steps=400",)


@pytest.fixture(scope="module")
def curriculum(tmp_path_factory):
    from uavmj.cli import main

    runs = tmp_path_factory.mktemp("curriculum")
    only = "stage1,stage2,stage3_transfer"
    args = ["curriculum", "--seeds", "0,2", "--procs", "1", "--out", str(runs), "--episodes",
            "3", "--only", only, "--no-progress", *set_flags()]  # fmt: skip
    assert main(args) == 0
    return runs


@pytest.fixture(scope="module")
def trained(curriculum, tmp_path_factory):
    from uavmj.cli import main

    runs = curriculum
    out = tmp_path_factory.mktemp("team")
    args = ["team", "--runs", str(runs), "--out", str(out), "--counts", "1,2", "--procs", "2",
            "--eval-episodes", "4", "--quiet"]  # fmt: skip
    assert main(args) == 0
    return runs, out


def test_the_runs_and_what_each_trained_against(trained):
    runs, out = trained
    names = [r.name for r in team_runs(COUNTS)]
    assert names == [
        "team1_shared", "team2_shared", "team2_maddpg",
        "attacker_vs_pursuit1", "attacker_vs_shared1",
        "attacker_vs_pursuit2", "attacker_vs_flown2", "attacker_vs_shared2", "attacker_vs_maddpg2",
    ]  # fmt: skip
    groups = json.loads((out / "groups.json").read_text())["groups"]
    assert [g["seeds"] for g in groups] == [[0], [2]]
    for s in SEEDS:
        d, c = out / f"seed_{s}", runs / f"seed_{s}"
        attacker = load_policy(c / "stage3_transfer" / "policy.pt")
        for name in ("team1_shared", "team2_shared", "team2_maddpg"):
            info = json.loads((d / name / "run.json").read_text())
            assert info["stage"] == "stage4" and info["episodes"] == 3
            assert trained_against(d / name)["param_hash"] == attacker.param_hash()
            assert info["init_actor"] == str(c / "stage2" / "policy.pt")
        team = load_policy(d / "team2_maddpg")
        assert isinstance(team, TeamPolicy) and list(team) == ["defender_0", "defender_1"]
        against = {
            "attacker_vs_shared2": load_policy(d / "team2_shared" / "policy.pt").param_hash(),
            "attacker_vs_maddpg2": team.param_hash(),
            "attacker_vs_flown2": load_policy(c / "stage2" / "policy.pt").param_hash(),
        }
        for name, h in against.items():
            info = json.loads((d / name / "run.json").read_text())
            assert info["stage"] == "stage3" and trained_against(d / name)["param_hash"] == h
            assert info["init_actor"] == str(c / "stage3_transfer" / "policy.pt")
        cfg = json.loads((d / "attacker_vs_maddpg2" / "run.json").read_text())
        assert cfg["uavs"] == ["attacker"]
        assert "count = 2" in (d / "attacker_vs_maddpg2" / "config.toml").read_text()


@pytest.fixture(scope="module")
def result(trained):
    runs, out = trained
    return team_experiment(
        runs, out, counts=COUNTS, overrides=LONG, eval_episodes=EPISODES, skip_training=True,
        progress=False,
    )  # fmt: skip


def test_cells_equal_direct_evaluations(trained, result):
    runs, out = trained
    from uavmj.sim.config import apply_overrides, load_config

    rows = {(r["kind"], r["count"], r["attacker"]): r for r in result["rows"]}
    assert list(rows) == team_cells(COUNTS) and result["overrides"] == list(LONG)
    assert {k for k, _, _ in rows} == set(DEFAULT_KINDS)
    for s in SEEDS:
        c, d = runs / f"seed_{s}", out / f"seed_{s}"
        base = load_config(c / "stage3_transfer" / "config.toml")
        ref_cases = {
            ("pursuit", 2, "stage3"): (c / "stage3_transfer", "heuristic"),
            ("flown", 1, "retrained"): (c / "stage3_transfer", str(c / "stage2" / "policy.pt")),
            ("flown", 2, "retrained"): (d / "attacker_vs_flown2", str(c / "stage2" / "policy.pt")),
            ("maddpg", 2, "retrained"): (d / "attacker_vs_maddpg2", str(d / "team2_maddpg")),
            ("shared", 1, "stage3"): (c / "stage3_transfer", str(d / "team1_shared")),
        }
        for (kind, n, att), (a_dir, defender) in ref_cases.items():
            cfg = apply_overrides(base, [*LONG, f"defender.count={n}"])
            ref = evaluate("stage3", attacker=str(a_dir / "policy.pt"), defender=defender,
                           episodes=EPISODES, seed=RESULTS_SEED, config=cfg)  # fmt: skip
            cell = next(x for x in rows[(kind, n, att)]["per_seed"] if x["seed"] == s)
            assert cell["rate"] == ref["attacker_win_rate"]
            assert cell["interceptions"] == ref["interceptions"]
    # not all timeouts: the long episodes end, the defenders intercept in some
    assert sum(sum(r["interceptions"]) for r in result["rows"]) > 0
    for r in result["rows"]:
        rates = [x["rate"] for x in r["per_seed"]]
        assert r["mean"] == pytest.approx(np.mean(rates)) and r["seeds"] == list(SEEDS)
        assert sum(r["outcomes"].values()) == EPISODES * len(SEEDS)
        assert len(r["interceptions"]) == r["count"]


def test_paired_differences_are_seed_by_seed(result):
    rows = {r["id"]: r for r in result["rows"]}
    pairs = {(d["a"], d["b"]): d for d in result["paired"]}
    # per attacker: N = 1 flown - pursuit, shared - flown; N = 2 those and maddpg - flown,
    # maddpg - shared; 2 defenders minus 1 for pursuit, flown, shared; the retrained minus the
    # stage-3 attacker for every team but the one flown defender (which it trained against)
    assert len(pairs) == 2 * (2 + 4 + 3) + 6
    assert ("flown1_vs_retrained_attacker", "flown1_vs_stage3_attacker") not in pairs
    assert ("maddpg2_vs_retrained_attacker", "maddpg2_vs_stage3_attacker") in pairs
    for a, b in (("shared2_vs_stage3_attacker", "flown2_vs_stage3_attacker"),
                 ("maddpg2_vs_retrained_attacker", "shared2_vs_retrained_attacker"),
                 ("pursuit2_vs_stage3_attacker", "pursuit1_vs_stage3_attacker"),
                 ("flown1_vs_retrained_attacker", "pursuit1_vs_retrained_attacker")):  # fmt: skip
        assert (a, b) in pairs
    for (a, b), d in pairs.items():
        ra = {c["seed"]: c["rate"] for c in rows[a]["per_seed"]}
        rb = {c["seed"]: c["rate"] for c in rows[b]["per_seed"]}
        assert d["per_seed"] == {s: ra[s] - rb[s] for s in SEEDS}
        assert d["mean"] == pytest.approx(np.mean([ra[s] - rb[s] for s in SEEDS]))


def test_cached_cells_follow_the_settings(trained, result):
    runs, out = trained
    cache = out / "evals" / "maddpg2_retrained" / "seed_2.json"
    stamp = cache.stat().st_mtime_ns
    again = team_experiment(runs, out, counts=COUNTS, overrides=LONG, eval_episodes=EPISODES,
                            skip_training=True, progress=False)  # fmt: skip
    assert again["rows"] == result["rows"] and cache.stat().st_mtime_ns == stamp
    other = team_experiment(runs, out, counts=(2,), kinds=("maddpg",), eval_episodes=EPISODES,
                            skip_training=True, progress=False)  # fmt: skip
    assert cache.stat().st_mtime_ns != stamp  # other settings (max_steps 40): evaluated again
    assert [r["id"] for r in other["rows"]] == [
        "maddpg2_vs_stage3_attacker", "maddpg2_vs_retrained_attacker"
    ]  # fmt: skip
    md = (out / "team.md").read_text()
    assert "MADDPG" in md and "N = 2" in md and (out / "team.png").stat().st_size > 1000


def test_no_train_leaves_out_the_cells_of_unfinished_runs(trained, result, tmp_path):
    """``--no-train`` on an experiment still training: a run that has not finished (its
    policies exported at a checkpoint) gives no cell; the rest are the finished table's."""
    import shutil

    runs, out = trained
    part = tmp_path / "team"
    shutil.copytree(out, part)
    info = part / "seed_2" / "attacker_vs_maddpg2" / "run.json"
    info.write_text(json.dumps({**json.loads(info.read_text()), "status": "running"}))
    shutil.rmtree(part / "seed_0" / "team2_shared")
    got = team_experiment(runs, part, counts=COUNTS, overrides=LONG, eval_episodes=EPISODES,
                          skip_training=True, progress=False)  # fmt: skip
    gone = {"maddpg2_vs_retrained_attacker", "shared2_vs_stage3_attacker",
            "shared2_vs_retrained_attacker"}  # fmt: skip
    assert [r for r in got["rows"]] == [r for r in result["rows"] if r["id"] not in gone]
    assert {x["id"]: x["unfinished_runs"] for x in got["not_trained"]} == {
        "shared2_vs_stage3_attacker": ["seed_0/team2_shared"],
        "shared2_vs_retrained_attacker": ["seed_0/team2_shared"],
        "maddpg2_vs_retrained_attacker": ["seed_2/attacker_vs_maddpg2"],
    }
    md = (part / "team.md").read_text()
    assert md.count("not trained yet") == 3
    assert "(runs unfinished in some seed): attacker_vs_maddpg2, team2_shared." in md
    assert result["not_trained"] == []


def test_team_cli_errors(tmp_path, capsys):
    from uavmj.cli import main

    # a curriculum without its stage-3 runs: one line, and no grouping recorded for --out
    (tmp_path / "half" / "seed_0" / "stage2").mkdir(parents=True)
    (tmp_path / "half" / "seed_1").mkdir()
    out = tmp_path / "t"
    assert main(["team", "--runs", str(tmp_path / "half"), "--out", str(out), "--procs", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stage2/run.json is missing: the run has not started" in err[0]
    assert not (out / "groups.json").exists()

    assert main(["team", "--runs", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "--runs" in capsys.readouterr().err
    for flag, bad in (("--counts", "1,5"), ("--kinds", "pursuit,magic"), ("--counts", "2,2")):
        assert main(["team", "--runs", str(tmp_path), flag, bad, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and flag in err[0]


def test_rounds_4_and_5_are_the_one_defender_team_runs(tmp_path):
    """``team1_shared`` and ``attacker_vs_shared1`` are the curriculum's rounds 4 and 5: trained
    by ``uavmj team`` itself they come out bit for bit as the rounds; where the curriculum has
    the rounds, they are copied in and not trained again."""
    import shutil

    from uavmj.agents.training import train
    from uavmj.cli import main

    runs = tmp_path / "curriculum"
    only = "stage1,stage2,stage3_transfer,round4_defender,round5_attacker"
    args = ["curriculum", "--seeds", "1", "--procs", "1", "--out", str(runs), "--episodes", "3",
            "--rounds", "5", "--only", only, "--no-progress", *set_flags()]  # fmt: skip
    assert main(args) == 0
    bare = tmp_path / "bare"  # the same curriculum without its rounds
    shutil.copytree(runs, bare, ignore=shutil.ignore_patterns("round*"))
    trained = {}

    def record(spec):
        trained[(spec.out.parent.parent.name, spec.name)] = r = train(spec)
        return r

    for src in (runs, bare):
        team_experiment(src, tmp_path / f"team_{src.name}", counts=(1,), kinds=("shared",),
                        eval_episodes=2, train_fn=record, progress=False)  # fmt: skip
    pairs = {"team1_shared": "round4_defender", "attacker_vs_shared1": "round5_attacker"}
    for name, round_name in pairs.items():
        assert trained[("team_curriculum", name)].session_episodes == 0  # copied, skipped
        assert trained[("team_bare", name)].session_episodes == 3  # trained here
        same = (runs / "seed_1" / round_name / "policy.pt").read_bytes()
        for team in ("team_curriculum", "team_bare"):
            assert (tmp_path / team / "seed_1" / name / "policy.pt").read_bytes() == same
    # kept without these copies (results/runs/team6), --no-train copies them in again
    kept = tmp_path / "kept"
    shutil.copytree(tmp_path / "team_curriculum", kept)
    for name in pairs:
        shutil.rmtree(kept / "seed_1" / name)
    shutil.rmtree(kept / "evals")
    got = team_experiment(runs, kept, counts=(1,), kinds=("shared",), eval_episodes=2,
                          skip_training=True, progress=False)  # fmt: skip
    assert got["not_trained"] == []
    assert [r["id"] for r in got["rows"]] == [
        "shared1_vs_stage3_attacker", "shared1_vs_retrained_attacker"
    ]  # fmt: skip
    for name, round_name in pairs.items():
        same = (runs / "seed_1" / round_name / "policy.pt").read_bytes()
        assert (kept / "seed_1" / name / "policy.pt").read_bytes() == same


def test_team_refuses_replay_buffers_that_do_not_fit_before_training(trained, tmp_path, capsys):
    """The team runs' replay buffers (2 seeds x ddpg.buffer_size transitions) are estimated
    before any run trains: under an address-space limit of what is mapped plus 1 GiB, a
    buffer of 1e7 transitions a seed is refused in one line with the estimate, nothing
    written."""
    import resource

    from uavmj.cli import main

    runs, _ = trained
    out = tmp_path / "big"
    with open("/proc/self/status") as f:
        mapped = next(int(x.split()[1]) * 1024 for x in f if x.startswith("VmSize:"))
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (mapped + (1 << 30), hard))
    try:
        big = "ddpg.buffer_size=10000000"
        rc = main(["team", "--runs", str(runs), "--out", str(out), "--counts", "1",
                   "--kinds", "pursuit", "--set", big, "--quiet"])  # fmt: skip
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("uavmj team: error: 2 replay buffers of ddpg.buffer_size = 10000000")
    assert "of memory" in err[0] and "ulimit -v" in err[0]
    assert not (out / "groups").exists()


def test_radar_guards_and_a_td3_team(curriculum, tmp_path):
    """``--kinds guard,pn`` fly the scripted radar defenders on every defender and retrain the
    attacker against the guard; ``--algo td3`` trains the shared team and the attackers with
    TD3 (MADDPG untouched); with the radar on, every cell equals an evaluation made directly."""
    from uavmj.sim.config import apply_overrides, load_config
    from uavmj.tasks.guidance import scripted_defender

    runs = curriculum
    out = tmp_path / "radar"
    radar = (*LONG, "observation.radar=defender")
    assert [r.name for r in team_runs((1, 2), ("guard", "pn", "shared"), "td3")] == [
        "team1_shared", "team2_shared",
        "attacker_vs_guard1", "attacker_vs_pn1", "attacker_vs_shared1",
        "attacker_vs_guard2", "attacker_vs_pn2", "attacker_vs_shared2",
    ]  # fmt: skip
    kinds = ("guard", "shared")
    got = team_experiment(runs, out, counts=(1, 2), kinds=kinds, algo="td3", overrides=radar,
                          eval_episodes=EPISODES, progress=False)  # fmt: skip
    assert got["algo"] == "td3" and [r["id"] for r in got["rows"]] == [
        f"{k}{n}_vs_{a}_attacker" for k in kinds for n in (1, 2) for a in ("stage3", "retrained")
    ]
    guard = scripted_defender("guard").param_hash()
    for s in SEEDS:
        d, c = out / f"seed_{s}", runs / f"seed_{s}"
        for name in ("team1_shared", "team2_shared", "attacker_vs_guard1", "attacker_vs_shared2"):
            info = json.loads((d / name / "run.json").read_text())
            assert info["algo"] == "td3", name
            assert 'radar = "defender"' in (d / name / "config.toml").read_text()
        for n in (1, 2):
            assert trained_against(d / f"attacker_vs_guard{n}")["param_hash"] == guard
        base = load_config(c / "stage3_transfer" / "config.toml")
        for (n, a_file, defender) in (
            (1, c / "stage3_transfer" / "policy.pt", "scripted:guard"),
            (2, d / "attacker_vs_guard2" / "policy.pt", "scripted:guard"),
            (1, d / "attacker_vs_shared1" / "policy.pt", str(d / "team1_shared")),
        ):  # fmt: skip
            cfg = apply_overrides(base, [*radar, f"defender.count={n}"])
            ref = evaluate("stage3", attacker=str(a_file), defender=defender,
                           episodes=EPISODES, seed=RESULTS_SEED, config=cfg)  # fmt: skip
            kind = "guard" if defender.startswith("scripted") else "shared"
            att = "stage3" if a_file.parent.name == "stage3_transfer" else "retrained"
            row = next(r for r in got["rows"] if r["id"] == f"{kind}{n}_vs_{att}_attacker")
            cell = next(x for x in row["per_seed"] if x["seed"] == s)
            assert cell["rate"] == ref["attacker_win_rate"], (kind, n, att)
            assert cell["policies"]["defenders"] == (
                "scripted:guard" if kind == "guard" else cell["policies"]["defenders"]
            )
    pairs = {(p["a"], p["b"]) for p in got["paired"]}
    assert ("shared1_vs_stage3_attacker", "guard1_vs_stage3_attacker") in pairs
    assert "scripted intercept-point guards" in (out / "team.md").read_text()
    assert "shared-parameter TD3" in (out / "team.md").read_text()


def test_rounds_of_another_algorithm_are_not_adopted(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    src = runs / "seed_0" / "round4_defender"
    src.mkdir(parents=True)
    (src / "run.json").write_text(json.dumps({"status": "done", "algo": "ddpg", "seed": 0}))
    assert adopt_rounds(runs, out, [0], algo="td3") == []
    assert adopt_rounds(runs, out, [0], algo="ddpg") == ["seed_0/team1_shared"]
