"""K seeds as several processes (uavmj.experiments.groups): ``--procs 2`` gives every seed the
results of ``--procs 1``; the layout (OUT/seed_<k>/, OUT/groups/<group>/, OUT/groups.json); one
progress bar over all groups; ``kill -9`` of the whole process group and ``--resume``; a child's
error stops the run with the usual one-line error; the ``--procs`` checks; the curriculum's
layout; and ``uavmj bench --models`` through argparse's one-line error.

Tiny settings as in test_multiseed.py; each ``--procs 2`` run spawns two processes, whose
start (imports) is most of its time. 16 seeds, so that the groups are of 8: torch's fused CPU
Adam rounds an element differently in a full block of 8 than in a shorter tail, so the output
layers' biases (2 and 1 numbers per seed) of stacks of 2 or 4 seeds differ from those of 8 or
16 in the last bits (docs/design.md §10); stacks of 8 and 16 are bitwise alike.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import shutil
from pathlib import Path

import pytest
import torch
from helpers import kill_9_when, start_uavmj

from uavmj.agents.checkpoint import load_checkpoint
from uavmj.agents.curriculum import curriculum_specs
from uavmj.agents.policy import load_policy
from uavmj.cli import main
from uavmj.experiments.groups import group_specs
from uavmj.experiments.seeds import GroupError, plan_groups, read_groups, split_seeds
from uavmj.sim.config import Config, apply_overrides

SMALL = [
    "sim.max_steps=30",
    "ddpg.buffer_size=150",
    "ddpg.learning_starts=60",
    "ddpg.batch_size=16",
    "ddpg.checkpoint_every=3",
]
EPISODES = 9
SEEDS = tuple(range(16))
GROUPS = ("seeds_0-7", "seeds_8-15")


def _train(out: Path, *extra: str, progress: bool = False) -> list[str]:
    sets = [x for kv in SMALL for x in ("--set", kv)]
    return [
        "train",
        "--stage",
        "stage1",
        "--seeds",
        "0-15",
        "--out",
        str(out),
        "--episodes",
        str(EPISODES),
        "--eval-every",
        "3",
        "--eval-episodes",
        "3",
        *sets,
        *([] if progress else ["--no-progress"]),
        *extra,
    ]


def rows(path: Path, drop=("wall_s",)) -> list[dict]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def nets(path: Path, seed: int) -> dict[str, torch.Tensor]:
    """Seed ``seed``'s slice of the stacked networks and Adam moments of a group checkpoint."""
    ck = load_checkpoint(path)
    i = list(ck["seeds"]).index(seed)
    st = ck["agent"]["stacked"]
    out = {f"{n}.{k}": t[i] for n, sd in st["nets"].items() for k, t in sd.items()}
    for opt in ("actor_opt", "critic_opt"):
        for j, t in enumerate(st[opt]["exp_avg"] + st[opt]["exp_avg_sq"]):
            out[f"{opt}.{j}"] = t[i]
    return out


def assert_same_seeds(a: Path, b: Path, b_checkpoint) -> None:
    """Every seed of run ``a`` (one process, ``a/checkpoint.pt``) equals run ``b``'s: episode
    and evaluation logs, policies, bitwise weights (``b_checkpoint(seed)``: its checkpoint)."""
    for seed in SEEDS:
        da, db = a / f"seed_{seed}", b / f"seed_{seed}"
        ra = rows(da / "episodes.csv")
        assert [int(r["episode"]) for r in ra] == list(range(EPISODES))
        assert ra == rows(db / "episodes.csv"), seed
        assert rows(da / "evals.csv") == rows(db / "evals.csv")
        for name in ("policy.pt", "policy_best.pt"):
            assert load_policy(da / name).param_hash() == load_policy(db / name).param_hash()
        wa, wb = nets(a / "checkpoint.pt", seed), nets(b_checkpoint(seed), seed)
        assert all(torch.equal(wa[k], wb[k]) for k in wa), seed


def group_checkpoint(out: Path):
    return lambda seed: out / "groups" / GROUPS[seed // 8] / "checkpoint.pt"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same 16-seed run in one process and as 2 processes (with the parent's bar)."""
    root = tmp_path_factory.mktemp("groups")
    assert main(_train(root / "one", "--procs", "1")) == 0
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        assert main(_train(root / "two", "--procs", "2", progress=True)) == 0
    return root / "one", root / "two", (err.getvalue(), out.getvalue())


def test_two_processes_give_each_seed_the_one_process_result(runs):
    one, two, _ = runs
    assert_same_seeds(one, two, group_checkpoint(two))


def test_layout_of_a_two_process_run(runs):
    one, two, _ = runs
    assert not (two / "checkpoint.pt").exists() and not (one / "groups.json").exists()
    assert sorted(p.name for p in (two / "groups").iterdir()) == list(GROUPS)
    for i, g in enumerate(GROUPS):
        ck = load_checkpoint(two / "groups" / g / "checkpoint.pt")
        assert list(ck["seeds"]) == list(range(8 * i, 8 * i + 8)) and ck["episode"] == EPISODES
    assert read_groups(two) == [SEEDS[:8], SEEDS[8:]]
    data = json.loads((two / "groups.json").read_text())
    assert data["procs"] == 2 and [g["name"] for g in data["groups"]] == list(GROUPS)
    files = {"config.toml", "episodes.csv", "evals.csv", "policy.pt", "policy_best.pt", "run.json"}
    for seed in SEEDS:
        assert {p.name for p in (two / f"seed_{seed}").iterdir()} == files
        ia = json.loads((one / f"seed_{seed}" / "run.json").read_text())
        ib = json.loads((two / f"seed_{seed}" / "run.json").read_text())
        assert ia.keys() == ib.keys() and (ia["status"], ib["status"]) == ("done", "done")
        assert ib["group"]["out"] == str(two / "groups" / GROUPS[seed // 8])
        assert (one / f"seed_{seed}" / "config.toml").read_text() == (
            two / f"seed_{seed}" / "config.toml"
        ).read_text()


def test_one_progress_bar_over_all_groups(runs):
    _, _, (err, out) = runs
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    n = len(SEEDS) * EPISODES
    assert "two (16 seeds, 2 processes):" in last and f"{n}/{n}" in last, err
    assert "seed-upd/s=" in last
    assert err.count("processes)") == err.count("two (16 seeds, 2 processes):")  # one bar
    # the children's evaluation lines come through the parent (on stdout, as tqdm.write's)
    assert "[two/seeds_8-15 seed 11] episode 6:" in out
    assert "(16 seeds in 2 processes; idle at the end" in out


def test_resume_with_another_grouping_is_refused(runs, capsys):
    one, two, _ = runs
    for out, extra, fragment in (
        (two, ["--procs", "1"], "was begun with --procs 2"),
        (one, ["--procs", "2"], "was begun with --procs 1"),
    ):
        assert main([*_train(out, *extra), "--resume"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("uavmj train: error: ") and fragment in err and "\n" not in err
    args = _train(two, "--resume")
    args[args.index("0-15")] = "0-14"
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "holds a run of --seeds 0-15 in 2 processes" in err and "--seeds 0-14" in err
    assert main(_train(two, "--procs", "2")) == 2  # no --resume: refused
    assert "already holds a run" in capsys.readouterr().err


def test_kill_9_of_the_process_group_and_resume_matches(runs, tmp_path):
    one, _, _ = runs
    out = tmp_path / "killed"
    proc = start_uavmj(*_train(out, "--procs", "2"), new_session=True)
    cks = [out / "groups" / g / "checkpoint.pt" for g in GROUPS]
    logs = [out / f"seed_{k}" / "episodes.csv" for k in SEEDS]

    def mid_run() -> bool:  # both groups past a checkpoint, a seed well before its end
        if not all(p.exists() for p in cks):
            return False
        return min(len(p.read_text().splitlines()) - 1 for p in logs) < EPISODES - 2

    kill_9_when(proc, mid_run, 180, group=True)
    assert min(load_checkpoint(p)["episode"] for p in cks) < EPISODES
    assert main([*_train(out), "--resume"]) == 0  # the recorded grouping
    assert_same_seeds(one, out, group_checkpoint(out))


def test_an_error_in_one_process_stops_the_run_with_one_line(runs, tmp_path, capsys):
    _, two, _ = runs
    out = tmp_path / "damaged"
    shutil.copytree(two, out)
    # seeds_8-15 goes on for 300 more episodes, seeds_0-7 cannot load its checkpoint
    bad = out / "groups" / GROUPS[0] / "checkpoint.pt"
    bad.write_bytes(b"not a checkpoint")
    args = _train(out, "--resume", "--extend")
    args[args.index(str(EPISODES))] = str(EPISODES + 300)
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"uavmj train: error: checkpoint {bad} is unreadable") and "\n" not in err
    # the other process was stopped long before its end
    assert len(rows(out / "seed_15" / "episodes.csv")) < EPISODES + 300


def test_procs_is_checked(tmp_path, capsys):
    for extra, fragment in (
        (["--procs", "17"], "--procs 17 is out of range: allowed 1 to 16"),
        (["--procs", "0"], "argument --procs: 0 must be at least 1"),
    ):
        try:
            rc = main(_train(tmp_path / "x", *extra))
        except SystemExit as e:  # argparse
            rc = e.code
        err = capsys.readouterr().err
        lines = [x for x in err.splitlines() if "error:" in x]
        assert rc == 2 and len(lines) == 1 and lines[0].startswith("uavmj train: error: ")
        assert fragment in lines[0], lines[0]
    assert main(["train", "--seed", "1", "--procs", "2", "--out", str(tmp_path / "y")]) == 2
    assert "--procs 2 needs --seeds" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_plan_default_one_group_per_cpu(tmp_path, monkeypatch):
    import uavmj.experiments.seeds as seeds

    monkeypatch.setattr(seeds, "available_cpus", lambda: 2)
    assert plan_groups(tmp_path, range(16)) == [tuple(range(8)), tuple(range(8, 16))]
    assert plan_groups(tmp_path, [3]) == [(3,)]  # never more groups than seeds
    assert split_seeds([5, 1, 3, 7, 9], 4) == [(1, 3), (5,), (7,), (9,)]
    (tmp_path / "checkpoint.pt").write_bytes(b"")
    assert plan_groups(tmp_path, range(4), one_process=[tmp_path / "checkpoint.pt"]) == [
        (0, 1, 2, 3)
    ]
    with pytest.raises(GroupError, match="--procs 1"):
        plan_groups(tmp_path, range(4), 2, one_process=[tmp_path / "checkpoint.pt"])


def test_curriculum_groups_layout(tmp_path):
    """Each curriculum run of a group goes to OUT/groups/<group>/<run>/, the seeds' runs stay in
    OUT/seed_<k>/<run>/, a fine-tuning run continues its own group's checkpoint."""
    cfg = apply_overrides(Config(), ["ddpg.episodes=3"])
    specs = {s.name: s for s in curriculum_specs(tmp_path, cfg, seeds=(0, 1, 2), finetune=True)}
    subs = group_specs(specs["stage1_finetune"], [(0, 1), (2,)], tmp_path)
    assert [s.out for s in subs] == [
        tmp_path / "groups" / g / "stage1_finetune" for g in ("seeds_0-1", "seeds_2")
    ]
    assert [s.init_agent for s in subs] == [
        tmp_path / "groups" / g / "stage1" for g in ("seeds_0-1", "seeds_2")
    ]
    s2 = group_specs(specs["stage2"], [(0, 1), (2,)], tmp_path)[1]
    assert s2.seed_dirs() == [tmp_path / "seed_2" / "stage2"] and s2.seeds == (2,)
    assert s2.opponent == str(tmp_path / "seed_{seed}" / "stage1" / "policy.pt")
    # per-seed lists (opponent, each pool member) are cut to each group's seeds
    listed = dataclasses.replace(
        specs["stage2"], opponent=["a0", "a1", "a2"], opponent_pool=(["b0", "b1", "b2"], "c")
    )
    subs = group_specs(listed, [(0, 1), (2,)], tmp_path)
    assert [(s.opponent, s.opponent_pool) for s in subs] == [
        (["a0", "a1"], (["b0", "b1"], "c")),
        (["a2"], (["b2"], "c")),
    ]


def test_curriculum_in_two_processes(tmp_path, capsys):
    sets = [x for kv in SMALL for x in ("--set", kv)]
    args = ["curriculum", "--seeds", "0-1", "--out", str(tmp_path), "--episodes", "2", *sets]
    assert main([*args, "--no-progress", "--only", "stage1", "--procs", "2"]) == 0
    assert "(2 seeds in 2 processes;" in capsys.readouterr().out
    for k in (0, 1):
        assert len(rows(tmp_path / f"seed_{k}" / "stage1" / "episodes.csv")) == 2
        ck = load_checkpoint(tmp_path / "groups" / f"seeds_{k}" / "stage1" / "checkpoint.pt")
        assert list(ck["seeds"]) == [k]
    assert read_groups(tmp_path) == [(0,), (1,)]
    assert main([*args, "--no-progress", "--only", "stage1", "--procs", "1"]) == 2
    assert "was begun with --procs 2" in capsys.readouterr().err


def test_bench_models_is_a_one_line_argparse_error(capsys):
    with pytest.raises(SystemExit) as e:
        main(["bench", "--models", "kinematic,fast"])
    assert e.value.code == 2
    lines = [x for x in capsys.readouterr().err.splitlines() if "error:" in x]
    assert len(lines) == 1 and lines[0].startswith("uavmj bench: error: argument --models: ")
    assert "'fast'" in lines[0] and "kinematic, dynamic" in lines[0]
