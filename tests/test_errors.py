"""Bad inputs end every ``uavmj`` command with one line on stderr and exit 2 / 1 / 130.

A table of bad scenario files, policy files, config values and command-line arguments runs
through :func:`uavmj.cli.main`; a few also run as ``python -m uavmj`` to show that no traceback
reaches the terminal. Every row must fail before any long work.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from bad_files import make_bad_torch_files

import uavmj  # noqa: F401  (MUJOCO_GL=egl)
from uavmj.cli import main
from uavmj.sim.scenarios import ScenarioError

ROOT = Path(__file__).resolve().parents[1]
ATT = {"x": 2.5, "y": 2.5, "heading": 0.785, "speed": 0.17}

#: scenario file name -> its text
SCENARIOS = {
    "json.jsonl": '{"obstacles": []}\n{"obstacles": [[20, 30, 4]\n',
    "missing.jsonl": json.dumps({"attacker": ATT}) + "\n",
    "unknown.jsonl": '{"obstacle": [[20, 30, 4]]}\n',
    "mistyped.jsonl": '{"obstacles": "none"}\n',
    "nan.jsonl": '{"obstacles": [[20, NaN, 4]]}\n',
    "radius.jsonl": '{"obstacles": [[20, 30, 0]]}\n',
    "outside.jsonl": '{"obstacles": [[150, 30, 4]]}\n',
    "overlap.jsonl": '{"obstacles": [[40, 40, 5], [44, 40, 5]]}\n',
    "start_out.jsonl": json.dumps({"obstacles": [], "attacker": {**ATT, "x": -3.0}}) + "\n",
    "start_in.jsonl": json.dumps({"obstacles": [[3, 3, 4]], "attacker": ATT}) + "\n",
    "default_in.jsonl": '{"obstacles": [[3, 3, 4]]}\n',
    "speed.jsonl": json.dumps({"obstacles": [], "attacker": {**ATT, "speed": 3.4}}) + "\n",
    "speed03.jsonl": json.dumps({"obstacles": [], "attacker": {**ATT, "speed": 0.3}}) + "\n",
    "heading.jsonl": json.dumps({"obstacles": [], "attacker": {**ATT, "heading": "NE"}}) + "\n",
    "empty.jsonl": "\n\n",
}


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    """Bad inputs on disk: scenario files, policy files, configs, a plain file."""
    import torch

    from uavmj.agents.networks import Actor
    from uavmj.agents.policy import export_policy

    d = tmp_path_factory.mktemp("bad")
    for name, text in SCENARIOS.items():
        (d / name).write_text(text)
    torch.manual_seed(0)
    for name, side, obs in (
        ("att", "attacker", 11),
        ("def", "defender", 11),
        ("att9", "attacker", 13),
    ):
        export_policy(
            d / f"{name}.pt", Actor(obs, 2, (8,)), side=side, stage="stage1", algo="ddpg",
            config={"lidar": {"n_rays": obs - 4}}, episodes=1,
        )  # fmt: skip
    for name, side, obs, config in (  # memory (docs/design.md §3.12): 2 actions; a team of 3
        ("mem2", "attacker", 15, {"observation": {"previous_actions": 2}}),
        ("team3", "defender", 17, {"defender": {"count": 3}}),
    ):
        export_policy(
            d / f"{name}.pt", Actor(obs, 2, (8,)), side=side, stage="stage2", algo="ddpg",
            config={"lidar": {"n_rays": 7}, **config}, episodes=1,
        )  # fmt: skip
    good = (d / "att.pt").read_bytes()
    (d / "truncated.pt").write_bytes(good[: len(good) // 2])
    (d / "random.pt").write_bytes(os.urandom(2000))
    (d / "text.pt").write_text("this is not a policy\n")
    (d / "broken.toml").write_text("[lidar\nn_rays = 9\n")
    (d / "plain.txt").write_text("a file, not a folder\n")
    (d / "adir").mkdir()
    _special_files(d)
    (d / "outloop").symlink_to("outloop")  # a symlink loop
    make_bad_torch_files(d)
    _hostile_files(d)
    return d


DIGITS = "9" * 400  # converts to int, but no field's range holds it


def _special_files(d: Path) -> None:
    """Issue 29 classes 4-5: special files, parser limits, broken run folders and results."""
    os.mkfifo(d / "fifo.jsonl")  # a read would block for ever: it must be refused unopened
    (d / "zero.toml").symlink_to("/dev/zero")  # a read would never end
    (d / "loop.jsonl").symlink_to(d / "loop.toml")
    (d / "loop.toml").symlink_to(d / "loop.jsonl")
    (d / "dangling.jsonl").symlink_to(d / "gone.jsonl")
    (d / "binary.toml").write_bytes(b"\x8b\x1f" + bytes(range(256)))
    (d / "binary.jsonl").write_bytes(b'{"obstacles": []}\n\xff\xfe{}\n')
    (d / "digits400.toml").write_text(f"[ddpg]\nepisodes = {DIGITS}\n")
    (d / "digits5000.toml").write_text(f"[ddpg]\nepisodes = {'9' * 5000}\n")
    (d / "digits400.jsonl").write_text(f'{{"obstacles": [[20, {DIGITS}, 4]]}}\n')
    (d / "deep.jsonl").write_text("[" * 100 + "]" * 100 + "\n")  # 200 bytes, 100 levels
    (d / "deep100k.jsonl").write_text("[" * 100_000 + "]" * 100_000 + "\n")
    (d / "deep100k.json").write_text("[" * 100_000 + "]" * 100_000 + "\n")
    (d / "dup.jsonl").write_text('{"obstacles": [], "obstacles": [[20, 30, 4]]}\n')
    (d / "lines.jsonl").write_text('{"obstacles": []}\n' + "\n" * 100_000)  # 100,001 lines
    (d / "large.toml").write_text("# padding\n" * 110_000)  # 1.05 MiB
    many = [[10 + i % 8 * 10, 10 + i // 8 * 7, 0.5] for i in range(65)]
    (d / "many.jsonl").write_text(json.dumps({"obstacles": many}) + "\n")
    (d / "array.json").write_text("[1, 2]\n")
    (d / "badcount.json").write_text('{"episodes": 3, "outcomes": {"timeout": -1}}\n')
    cell = {"attacker_win_rate": 1.5, "attacker_win_ci95": [0.9, 1.0]}
    table = {"attackers": ["a"], "defenders": ["d"], "cells": {"a": {"d": cell}}}
    (d / "badcell.json").write_text(json.dumps({"tables": {"kinematic": table}}))
    good_log = "episode,success,mean100_return,success100\n0,1,0.5,1\n1,0,0.25,0.5\n"
    runs = {  # folder -> (episodes.csv, run.json); None: leave the file out
        "runs/binlog": (b"episode,success\n\x00\x9e\xff\n", b"{}"),
        "runs/bininfo": (good_log, os.urandom(64) + b"\xff"),
        "runs/array": (good_log, "[1, 2]"),
        "runs/badseed": (good_log, '{"seed": "zero"}'),
        "runs/textvalue": (good_log + "2,x,0.1,0.3\n", "{}"),
        "runs/loop_a": (good_log, '{"init_agent": "../loop_b"}'),
        "runs/loop_b": (good_log, '{"init_agent": "../loop_a"}'),
        "runs/fifolog": (None, "{}"),
        "sweep_bin/seed_0/stage1": (good_log, b"\x80" * 32),
        "sweep_eval/seed_0/stage1": (good_log, "{}"),
        "sweep_evalarr/seed_0/stage1": (good_log, "{}"),
    }
    for folder, (log, info) in runs.items():
        run = d / folder
        run.mkdir(parents=True)
        for name, data in (("episodes.csv", log), ("run.json", info)):
            if data is not None:
                path = run / name
                path.write_bytes(data) if isinstance(data, bytes) else path.write_text(data)
    os.mkfifo(d / "runs/fifolog/episodes.csv")
    (d / "sweep_eval/seed_0/stage1/eval.json").write_text('{"attacker_win_rate": "high"}')
    (d / "sweep_evalarr/seed_0/stage1/eval.json").write_text("[0.5]")


def _hostile_files(d: Path) -> None:
    """Hostile pass 2 (issue 29): curriculum folders whose run records are broken, a sweep
    manifest and a groups file that are not files uavmj wrote, lock files that are no files."""
    att, dfn = (d / "att.pt").read_bytes(), (d / "def.pt").read_bytes()
    files = {
        "stage1": ("policy.pt", att),
        "stage2": ("policy.pt", dfn),
        "stage3_transfer": ("policy.pt", att),
        "stage3_scratch": ("policy.pt", att),
    }
    for name, info in (("curr_bin", b"\xff\xfe{"), ("curr_arr", b"[1]"), ("curr_fifo", None)):
        for run, (policy, data) in files.items():
            folder = d / name / "seed_0" / run
            folder.mkdir(parents=True)
            (folder / policy).write_bytes(data)
            if info is None:
                os.mkfifo(folder / "run.json")  # a read would block for ever
            else:
                (folder / "run.json").write_bytes(info)
        maddpg = d / name / "seed_0" / "maddpg"
        maddpg.mkdir()
        (maddpg / "policy_attacker.pt").write_bytes(att)
        (maddpg / "policy_defender.pt").write_bytes(dfn)
        (maddpg / "run.json").write_bytes(info or b"{}")
    (d / "single" / "stage1").mkdir(parents=True)  # a one-seed curriculum, run.json torn
    (d / "single" / "stage1" / "run.json").write_text('{"seed": 0, "status": "do')
    good_log = "episode,success,mean100_return,success100\n0,1,0.5,1\n"
    for name, info in (("good", "{}"), ("groupseeds", '{"group": {"seeds": "0-7"}}'),
                       ("episodes_done", '{"episodes_done": "many"}'),
                       ("groupout", '{"group": {"out": 5, "seeds": [0]}}')):  # fmt: skip
        (d / "runs" / name).mkdir()
        (d / "runs" / name / "episodes.csv").write_text(good_log)
        (d / "runs" / name / "run.json").write_text(info)
    for name, manifest in (("sw_fifo", None), ("sw_array", "[1]"),
                           ("sw_jobs", '{"format": "uavmj-sweep", "jobs": []}')):  # fmt: skip
        (d / name).mkdir()
        if manifest is None:
            os.mkfifo(d / name / "sweep.json")
        else:
            (d / name / "sweep.json").write_text(manifest)
    (d / "grp_fifo").mkdir()
    os.mkfifo(d / "grp_fifo" / "groups.json")
    (d / "lock_fifo").mkdir()
    os.mkfifo(d / "lock_fifo" / ".uavmj.lock")
    (d / "lock_dir" / ".uavmj.lock").mkdir(parents=True)


# (argv with {d} for the folder and '' for an empty argument, exit status, fragments of the
# error line)
ROWS: list[tuple[str, int, tuple[str, ...]]] = [
    # ---- scenario files
    ("eval --scenarios {d}/json.jsonl", 2, ("json.jsonl:2", "not valid JSON")),
    ("eval --scenarios {d}/missing.jsonl", 2, ("missing.jsonl:1", "'obstacles' is missing")),
    ("eval --scenarios {d}/unknown.jsonl", 2, ("unknown field", "'obstacle'", "did you mean")),
    ("eval --scenarios {d}/mistyped.jsonl", 2, ("mistyped.jsonl:1", "'obstacles' must be a list")),
    ("eval --scenarios {d}/nan.jsonl", 2, ("obstacles[0]", "finite")),
    ("eval --scenarios {d}/radius.jsonl", 2, ("obstacles[0]", "radius")),
    ("eval --scenarios {d}/outside.jsonl", 2, ("outside.jsonl:1", "obstacles[0]", "arena")),
    ("eval --scenarios {d}/overlap.jsonl", 2, ("obstacles[1]", "overlaps", "allow_overlap")),
    ("eval --scenarios {d}/start_out.jsonl", 2, ("field 'attacker'", "not inside the arena")),
    ("eval --scenarios {d}/start_in.jsonl", 2, ("field 'attacker'", "inside 'obstacles[0]'")),
    ("eval --scenarios {d}/default_in.jsonl", 2, ("config's attacker start", "obstacles[0]")),
    ("eval --scenarios {d}/speed.jsonl", 2, ("'attacker'.speed", "max_speed_kmps")),
    (
        "eval --scenarios {d}/speed03.jsonl --set attacker.max_speed_kmps=0.25",
        2,
        ("'attacker'.speed = 0.3", "[0, 0.25]"),
    ),
    ("eval --scenarios {d}/heading.jsonl", 2, ("'attacker'", ".heading", "'NE'")),
    ("eval --scenarios {d}/empty.jsonl", 2, ("empty.jsonl", "no scenarios")),
    ("eval --scenarios {d}/nope.jsonl", 2, ("nope.jsonl", "does not exist")),
    ("render --quiet --scenarios {d}/overlap.jsonl", 2, ("overlap.jsonl:1", "overlaps")),
    (
        "crossplay --attackers heuristic --defenders heuristic --scenarios {d}/nan.jsonl",
        2,
        ("nan.jsonl:1", "finite"),
    ),
    # ---- policy files
    ("eval --attacker {d}/truncated.pt", 2, ("--attacker", "truncated.pt", "truncated")),
    ("eval --attacker {d}/random.pt", 2, ("random.pt", "unreadable", "expected a policy.pt")),
    ("eval --attacker {d}/text.pt", 2, ("text.pt", "unreadable", "expected a policy.pt")),
    ("eval --attacker {d}/def.pt", 2, ("--attacker", "flies the defender", "for the attacker")),
    ("eval --attacker {d}/att.pt --set lidar.n_rays=9", 2, ("length 11", "lidar.n_rays = 9")),
    ("eval --attacker {d}/att9.pt", 2, ("length 13", "lidar.n_rays = 9", "length 11")),
    ("eval --attacker {d}/nowhere.pt", 2, ("nowhere.pt", "does not exist")),
    ("eval --attacker shipped:nope", 2, ("--attacker", "no shipped policy 'nope'")),
    ("eval --attacker heuristic:defender", 2, ("--attacker", "flies the defender")),
    ("eval --attacker scripted:guard", 2, ("--attacker", "flies the defender")),
    ("eval --stage stage3 --defender scripted:pn:0", 2, ("--defender", "gain N", "[0.5, 20]")),
    ("eval --stage stage3 --defender scripted:gaurd", 2, ("--defender", "scripted:guard")),
    ("eval --set observation.radar=all", 2, ("observation.radar", "'defender'", "'both'")),
    (
        "eval --stage stage3 --defender {d}/def.pt --set lidar.n_rays=9 "
        "--set observation.radar=defender",
        2,
        ("--defender", "length 11", "of length 13 or 18", "observation.radar = 'defender'"),
    ),
    ("eval --stage stage3 --defender {d}/att.pt", 2, ("--defender", "flies the attacker")),
    ("eval --set observation.previous_actions=9", 2, ("observation.previous_actions", "[0, 8]")),
    (
        "eval --attacker {d}/mem2.pt",
        2,
        ("--attacker", "length 15", "observation.previous_actions = 2", "of length 11"),
    ),
    (
        "eval --stage stage3 --defender {d}/team3.pt --set defender.count=3 "
        "--set observation.previous_actions=3",
        2,
        ("--defender", "length 17", "previous_actions = 0)", "of length 11 or 17 or 23"),
    ),
    ("render --quiet --attacker {d}/text.pt", 2, ("--attacker", "unreadable")),
    ("crossplay --attackers a={d}/def.pt --defenders heuristic", 2, ("--attackers", "defender")),
    ("train --stage stage2 --attacker {d}/def.pt --out {d}/run1", 2, ("--attacker", "defender")),
    (
        "train --stage stage2 --attacker {d}/att.pt --set lidar.n_rays=9 --out {d}/run2",
        2,
        ("--attacker", "length 11", "lidar.n_rays = 9"),
    ),
    ("train --stage stage1 --init-actor {d}/random.pt --out {d}/run3", 2, ("--init-actor",)),
    (
        "train --stage stage1 --init-actor {d}/mem2.pt --out {d}/run4",
        2,
        ("--init-actor", "length 15", "of length 11", "observation.previous_actions = 0"),
    ),
    # ---- config values
    ("eval --set lidar.n_rays=1", 2, ("lidar.n_rays",)),
    ("eval --set lidar.rays=9", 2, ("lidar.rays",)),
    ("eval --set attacker.max_speed_kmps=fast", 2, ("attacker.max_speed_kmps",)),
    ("eval --set attacker.max_speed_kmps=-1", 2, ("attacker.max_speed_kmps",)),
    ("eval --config {d}/nope.toml", 2, ("nope.toml",)),
    ("eval --config {d}/broken.toml", 2, ("broken.toml",)),
    ("train --stage stage1 --set ddpg.gamma=2 --out {d}/run4", 2, ("ddpg.gamma",)),
    (
        "scenarios --n 3 --no-progress --out {d}/s.jsonl --set obstacles.region_x_km=[15,150]",
        2,
        ("layout 0", "centre outside the arena"),
    ),
    ("render --quiet --set sim.max_steps=0", 2, ("sim.max_steps",)),
    # ---- command-line arguments
    ("eval --stage stage9", 2, ("--stage", "stage9")),
    ("train --seeds 3-1 --out {d}/tr", 2, ("--seeds", "seed range", "3-1")),
    ("train --seeds 0-x --out {d}/tr", 2, ("--seeds", "0-x")),
    ("train --seeds 0 --seed 1 --out {d}/tr", 2, ("--seed", "not allowed")),
    ("curriculum --seeds ,, --out {d}/cu", 2, ("--seeds", "no seed")),
    ("eval --episodes 0", 2, ("--episodes", "0 must be at least 1")),
    ("arms --arm a=ppo:{d} --out {d}/arms", 2, ("--arm", "'ppo' is not one of")),
    ("arms --arm a --out {d}/arms", 2, ("--arm", "ID=ALGO:FOLDER")),
    ("arms --arm a=td3:{d}/none --out {d}/arms", 2, ("--arm", "is not a folder")),
    ("arms --arm a=td3:{d} --arm a=sac:{d} --out {d}/arms", 2, ("--arm", "repeat")),
    ("arms --arm a=td3:{d} --baseline b --out {d}/arms", 2, ("--baseline", "not an arm id")),
    ("train --stage duel --algo td3 --out {d}/duel3", 2, ("td3", "does not fit")),
    ("eval --episodes -5", 2, ("--episodes", "-5")),
    ("eval --stage stage1 --defender heuristic", 2, ("--defender", "no defender flies")),
    ("render --quiet --stage stage1 --defender heuristic", 2, ("--defender", "stage1")),
    ("render --quiet --episodes 0", 2, ("--episodes",)),
    ("train --stage stage1 --defender heuristic --out {d}/run5", 2, ("--defender", "stage1")),
    ("train --stage stage3 --attacker heuristic --out {d}/run6", 2, ("--attacker", "--defender")),
    ("train --episodes 0 --out {d}/run7", 2, ("--episodes",)),
    ("train --stage stage1 --out {d}/plain.txt", 2, ("--out", "plain.txt", "existing file")),
    ("train --stage stage1 --out {d}/plain.txt/run", 2, ("--out", "cannot be created")),
    ("curriculum --out {d}/plain.txt", 2, ("--out", "existing file")),
    ("curriculum --only stage9 --out {d}/cur", 2, ("--only", "stage9")),
    ("sweep --seeds 3-1 --out {d}/sw", 2, ("seed range", "3-1")),
    ("sweep --seeds a-b --out {d}/sw", 2, ("--seeds", "a-b")),
    ("sweep --seeds 0 --out {d}/plain.txt", 2, ("--out", "existing file")),
    ("eval --json {d}/adir", 2, ("--json", "is a directory")),
    ("eval --json {d}/plain.txt/x.json", 2, ("--json", "cannot be written")),
    ("crossplay --attackers a=heuristic,a=heuristic --defenders heuristic", 2, ("unique",)),
    ("crossplay --attackers heuristic --defenders heuristic --models fast", 2, ("--models",)),
    ("crossplay --attackers heuristic --defenders heuristic --episodes 0", 2, ("--episodes",)),
    ("scenarios --n 0 --out {d}/s.jsonl", 2, ("--n",)),
    ("plot outcomes {d}/plain.txt --out {d}/o.png", 2, ("plain.txt", "not a JSON file")),
    ("reproduce --episodes 0", 2, ("--episodes",)),
    ("reproduce --seeds 3-1", 2, ("--seeds", "backwards")),
    ("reproduce --no-train --runs {d}/none --out {d}/r", 2, ("none", "paper-recipe")),
    ("robustness --runs {d} --conditions fast", 2, ("--conditions", "lidar_noise_100m")),
    ("robustness --runs {d} --rows stage9", 2, ("--rows", "stage9", "stage3_transfer")),
    ("robustness --runs {d} --sim-to-sim-only", 2, ("--sim-to-sim-only", "--dynamic-runs")),
    ("robustness --shipped --dynamic-runs {d}", 2, ("--dynamic-runs", "--runs")),
    ("curriculum --out {d}/c --rounds 2", 2, ("--rounds", "[3, 12]")),
    ("curriculum --out {d}/c --rounds 6 --only round9_attacker", 2, ("round9_attacker",)),
    ("rounds --runs {d} --rounds 1", 2, ("--rounds", "[2, 12]")),
    ("curriculum --out {d}/c --pool", 2, ("--pool", "--rounds 4")),
    ("team --runs {d} --counts 0,1", 2, ("--counts",)),
    # ---- two writers (issue 29 class 1): {d}/held and {d}/held_seed/seed_1 are held by
    # another process (the held_folders fixture); each command is refused before it writes
    ("train --stage stage1 --episodes 2 --out {d}/held", 2, ("held is in use", "pid ")),
    ("train --stage stage1 --resume --out {d}/held", 2, ("held is in use", "pid ")),
    ("train --seeds 0-1 --procs 2 --out {d}/held", 2, ("held is in use", "pid ")),
    ("train --seeds 0-1 --procs 1 --out {d}/held_seed", 2, ("seed_1 is in use", "pid ")),
    ("curriculum --episodes 2 --out {d}/held", 2, ("held is in use", "another writer")),
    ("curriculum --seeds 0-1 --procs 2 --out {d}/held", 2, ("held is in use", "pid ")),
    ("sweep --seeds 0 --no-ray --out {d}/held", 2, ("held is in use", "pid ")),
    ("reproduce --shipped --out {d}/held", 2, ("held is in use", "pid ")),
    ("reproduce --seeds 0 --runs {d}/held --out {d}/rep", 2, ("held is in use", "pid ")),
    ("team --runs {d} --out {d}/held", 2, ("held is in use", "pid ")),
    ("rounds --runs {d} --rounds 4 --out {d}/held", 2, ("held is in use", "pid ")),
    ("robustness --shipped --out {d}/held", 2, ("held is in use", "pid ")),
    ("arms --arm a=td3:{d} --out {d}/held", 2, ("held is in use", "pid ")),
    # ---- --algo for sweep and reproduce (issue 28)
    ("sweep --algo ppo --out {d}/sw", 2, ("--algo", "'ppo' is not one of ddpg, td3, sac")),
    ("sweep --algo maddpg --out {d}/sw", 2, ("--algo", "trains both sides", "ddpg, td3, sac")),
    ("reproduce --algo ppo --out {d}/r", 2, ("--algo", "'ppo' is not one of ddpg, td3, sac")),
    ("reproduce --algo maddpg --out {d}/r", 2, ("--algo", "trains both sides")),
    ("reproduce --algo td3 --shipped --out {d}/r", 2, ("--algo td3", "--shipped")),
    ("reproduce --algo sac --finetune --out {d}/r", 2, ("--algo sac", "--finetune")),
    ("reproduce --algo td3 --ship --no-train --out {d}/r", 2, ("--algo td3", "--ship")),
    ("reproduce --algo td3 --no-train --runs {d}/none --out {d}/r", 2, ("td3 recipe's",)),
    # ---- error boundaries, special files and parser limits (issue 29 class 4-5)
    ("eval --scenarios {d}/fifo.jsonl", 2, ("scenario file", "fifo.jsonl", "FIFO", "regular")),
    ("eval --config {d}/zero.toml", 2, ("config file", "zero.toml", "character device")),
    ("eval --scenarios {d}/loop.jsonl", 2, ("loop.jsonl", "symlink loop")),
    ("eval --config {d}/loop.toml", 2, ("--config", "loop.toml", "symlink loop")),
    ("eval --scenarios {d}/dangling.jsonl", 2, ("symlink to", "gone.jsonl", "does not exist")),
    ("eval --config {d}/adir", 2, ("config file", "adir", "is a directory")),
    ("eval --config {d}/binary.toml", 2, ("binary.toml", "not UTF-8", "offset 0")),
    ("eval --scenarios {d}/binary.jsonl", 2, ("binary.jsonl:2", "not UTF-8")),
    ("eval --config {d}/digits400.toml", 2, ("ddpg.episodes", "400 digits", "[1, 1e+07]")),
    (f"eval --set ddpg.gamma={DIGITS}", 2, ("ddpg.gamma", "400 digits", "[0, 1]")),
    ("eval --config {d}/digits5000.toml", 2, ("digits5000.toml", "more than 4300 digits")),
    ("eval --scenarios {d}/digits400.jsonl", 2, ("'obstacles[0]'", "400 digits", "finite")),
    ("eval --scenarios {d}/deep.jsonl", 2, ("deep.jsonl:1", "nested more than 64")),
    ("eval --scenarios {d}/deep100k.jsonl", 2, ("deep100k.jsonl:1", "longer than 8 KiB")),
    ("eval --scenarios {d}/dup.jsonl", 2, ("dup.jsonl:1", "'obstacles' appears twice")),
    ("eval --scenarios {d}/many.jsonl", 2, ("many.jsonl:1", "65 obstacles", "at most 64")),
    ("eval --scenarios {d}/lines.jsonl", 2, ("lines.jsonl", "more than 100,000 lines")),
    ("eval --config {d}/large.toml", 2, ("large.toml", "1.05 MiB", "at most 1 MiB")),
    ("eval --bogus", 2, ("unrecognized arguments: --bogus", "see `uavmj eval --help`")),
    ("plot outcomes {d}/deep100k.json --out {d}/o.png", 2, ("deep100k.json", "more than 64")),
    ("plot outcomes {d}/fifo.jsonl --out {d}/o.png", 2, ("evaluation file", "FIFO")),
    ("plot outcomes {d}/zero.toml --out {d}/o.png", 2, ("zero.toml", "character device")),
    ("plot outcomes {d}/array.json --out {d}/o.png", 2, ("JSON array", "object is expected")),
    ("plot outcomes {d}/badcount.json --out {d}/o.png", 2, ("outcomes.timeout = -1", "count")),
    ("plot crossplay {d}/badcell.json --out {d}/o.png", 2, ("cells.a.d", "1.5", "[0, 1]")),
    ("plot crossplay {d}/plain.txt --out {d}/o.png", 2, ("plain.txt", "not a JSON file")),
    ("plot curves {d}/runs/binlog --out {d}/o.png", 2, ("binlog/episodes.csv", "UTF-8")),
    ("plot curves {d}/runs/array --out {d}/o.png", 2, ("array/run.json", "JSON array")),
    ("plot curves {d}/runs/textvalue --out {d}/o.png", 2, ("success = 'x'", "not a number")),
    ("plot curves {d}/runs/loop_a --out {d}/o.png", 2, ("init_agent", "leads back")),
    ("plot curves {d}/runs/fifolog --out {d}/o.png", 2, ("fifolog/episodes.csv", "FIFO")),
    ("plot curves {d}/runs --out {d}/o.png --zz", 2, ("--zz", "see `uavmj plot curves --help`")),
    ("status {d}/runs/bininfo", 2, ("bininfo/run.json", "not UTF-8")),
    ("status {d}/runs/binlog", 2, ("binlog/episodes.csv", "not UTF-8")),
    ("status {d}/runs/array", 2, ("array/run.json", "JSON array", "object is expected")),
    ("status {d}/runs/badseed", 2, ("badseed/run.json", "seed = 'zero'", "integer")),
    ("status {d}/runs/fifolog", 2, ("fifolog/episodes.csv", "FIFO")),
    ("report {d}/sweep_bin --no-plots", 2, ("stage1/run.json", "not UTF-8")),
    ("report {d}/sweep_eval --no-plots", 2, ("eval.json", "attacker_win_rate = 'high'", "[0, 1]")),
    ("report {d}/sweep_evalarr --no-plots", 2, ("eval.json", "JSON array")),
    ("status {d} --no-such-option", 2, ("unrecognized arguments: --no-such-option",)),
    # ---- arguments checked before work (issue 29 class 6)
    # output suffixes and outputs naming the same path as another option
    ("crossplay --attackers heuristic --defenders heuristic --png {d}/m.jpg", 2,
     ("--png", "m.jpg", ".png, .pdf or .svg", "'.jpg'")),
    ("crossplay --attackers heuristic --defenders heuristic --json {d}/m.txt", 2,
     ("--json", "must end in .json")),
    ("crossplay --attackers heuristic --defenders heuristic --md {d}/m.json", 2,
     ("--md", "must end in .md")),
    ("crossplay --attackers heuristic --defenders heuristic --json {d}/x.json --scenarios "
     "{d}/x.json", 2, ("--json and --scenarios both name", "x.json")),
    ("eval --scenarios {d}/s.json --json {d}/s.json", 2, ("--json and --scenarios both name",)),
    ("eval --json {d}/broken.json --config {d}/broken.json", 2, ("--json and --config",)),
    ("render --quiet --still {d}/frame.gif", 2, ("--still", ".png, .jpg or .jpeg")),
    ("render --quiet --out {d}/c.gif --still {d}/c.png --config {d}/c.png", 2,
     ("--still and --config both name",)),
    ("plot outcomes {d}/plain.txt --out {d}/o.jpg", 2, ("--out", "o.jpg", ".png")),
    ("plot outcomes {d}/r.png --out {d}/r.png", 2, ("--out and results 1 both name",)),
    ("scenarios --n 3 --out {d}/s.txt", 2, ("--out", ".jsonl or .ndjson")),
    ("status {d} --json {d}/status.md", 2, ("--json", "must end in .json")),
    ("reproduce --no-train --runs {d}/same --out {d}/same", 2, ("--out and --runs both name",)),
    ("team --runs {d} --out {d}", 2, ("--out and --runs both name",)),
    ("rounds --runs {d} --rounds 2 --out {d}", 2, ("--out and --runs",)),
    # seeds: non-negative and below 2**32 on every command
    ("eval --seed -1", 2, ("--seed", "-1 must be at least 0", "[0, 2**32)")),
    ("eval --seed 4294967296", 2, ("--seed", "at most 4294967295")),
    ("scenarios --n 2 --seed -1 --out {d}/s.jsonl", 2, ("--seed", "at least 0")),
    ("crossplay --attackers heuristic --defenders heuristic --seed -5", 2, ("--seed",)),
    ("render --quiet --seed -1", 2, ("--seed", "[0, 2**32)")),
    ("train --seed -1 --out {d}/t", 2, ("--seed",)),
    ("train --eval-seed -1 --out {d}/t", 2, ("--eval-seed",)),
    ("sweep --eval-seed 4294967296 --out {d}/sw", 2, ("--eval-seed", "at most")),
    ("reproduce --ship-seed -1", 2, ("--ship-seed",)),
    ("bench --seed -1", 2, ("--seed", "[0, 2**32)")),
    ("train --seeds 0,4294967296 --out {d}/t", 2, ("--seeds", "below 2**32")),
    ("curriculum --seeds 0-99999999 --out {d}/cu", 2, ("--seeds", "more than 1000")),
    # counts: episodes are 32-bit indices; memory and disk of this machine
    ("eval --episodes 4294967297", 2, ("--episodes", "at most 4294967296")),
    ("scenarios --n 100001 --out {d}/s.jsonl", 2, ("--n", "'100001'", "[1, 100000]")),
    ("robustness --shipped --episodes 4294967297 --out {d}/rb", 2, ("--episodes",)),
    ("eval --episodes 4294967296", 2, ("--episodes 4294967296", "of memory", "available")),
    ("crossplay --attackers heuristic --defenders heuristic --episodes 4294967296", 2,
     ("--episodes", "of memory")),
    ("train --seeds 0-999 --set ddpg.buffer_size=100000000 --out {d}/big", 2,
     ("1000 replay buffers", "ddpg.buffer_size = 100000000", "104 bytes", "of memory")),
    ("curriculum --seeds 0-999 --set ddpg.buffer_size=100000000 --out {d}/bigc", 2,
     ("maddpg", "of memory")),
    # path errors of every kind name their option
    ("eval --json {d}/outloop", 2, ("--json", "outloop", "symlink loop")),
    ("train --out {d}/outloop/run", 2, ("--out", "symlink loop")),
    ("crossplay --attackers heuristic --defenders heuristic --md {d}/" + "m" * 300 + ".md", 2,
     ("--md", "File name too long", "longest name has 303 bytes")),
    ("eval --scenarios {d}/outloop", 2, ("--scenarios", "outloop", "symlink loop")),
    ("train --init-actor {d}/outloop --out {d}/t", 2, ("--init-actor", "symlink loop")),
    ("status {d}/outloop", 2, ("folder", "symlink loop")),
    ("eval --config {d}/" + "c" * 300 + ".toml", 2, ("--config", "File name too long")),
    ("eval --address localhost:port", 2, ("--address", "is not an address")),
    ("render --quiet --fps nan", 2, ("--fps",)),
    ("curriculum --algo td3 --finetune --out {d}/cu", 2, ("--algo td3", "drop --finetune")),
    # ---- corrupt and non-finite files (issue 29 class 2-3)
    ("eval --attacker {d}/nan.pt", 2, ("--attacker", "nan.pt", "non-finite", "net.0.weight")),
    ("eval --attacker {d}/nan.pt --backend single", 2, ("nan.pt", "1 NaN/inf of 88 values")),
    ("render --quiet --attacker {d}/inf.pt", 2, ("--attacker", "inf.pt", "net.2.bias")),
    ("train --stage stage1 --init-actor {d}/nan.pt --out {d}/rn1", 2, ("--init-actor", "NaN")),
    ("train --stage stage2 --attacker {d}/inf.pt --out {d}/rn2", 2, ("--attacker", "non-finite")),
    ("train --stage stage3 --defender {d}/nan_def.pt --out {d}/rn3", 2, ("--defender", "NaN")),
    ("eval --stage stage3 --defender {d}/nan_def.pt", 2, ("--defender", "net.2.weight")),
    (
        "eval --stage stage3 --set defender.count=2 --defender {d}/team_nan",
        2,
        ("--defender", "policy_defender_1.pt", "non-finite"),
    ),
    ("crossplay --attackers a={d}/inf.pt --defenders heuristic", 2, ("--attackers", "inf.pt")),
    ("eval --attacker {d}/flip_data.pt", 2, ("flip_data.pt is damaged", "SHA-256 checksum")),
    ("eval --attacker {d}/flip_head.pt", 2, ("flip_head.pt is damaged", "SHA-256")),
    ("eval --attacker {d}/flip_end.pt", 2, ("flip_end.pt is damaged",)),
    ("eval --attacker {d}/obs_str.pt", 2, ("obs_str.pt", "obs_dim = '11'", "integer in [1, 98]")),
    ("eval --attacker {d}/obs_neg.pt", 2, ("obs_dim = -3", "[1, 98]")),
    ("eval --attacker {d}/obs_bool.pt", 2, ("obs_dim = True",)),
    ("eval --attacker {d}/obs_huge.pt", 2, ("obs_dim = 1000000000000",)),
    ("eval --attacker {d}/act3.pt", 2, ("act_dim = 3", "must be 2")),
    ("eval --attacker {d}/hidden_huge.pt", 2, ("hidden[0] = 100000", "[1, 4096]")),
    ("eval --attacker {d}/hidden_str.pt", 2, ("hidden = '128'", "list of widths")),
    ("eval --attacker {d}/hidden_empty.pt", 2, ("hidden = []", "non-empty")),
    ("eval --attacker {d}/hidden_float.pt", 2, ("hidden[0] = 8.5", "integer")),
    ("eval --attacker {d}/hidden_misfit.pt", 2, ("do not fit", "hidden [16]", "net.0.weight")),
    ("eval --attacker {d}/actor_list.pt", 2, ("actor = [1, 2, 3]", "must be a dict")),
    ("eval --attacker {d}/config_list.pt", 2, ("config = [1]", "must be a dict")),
    ("eval --attacker {d}/lidar_list.pt", 2, ("config.lidar = [7]", "must be a dict")),
    ("eval --attacker {d}/side_int.pt", 2, ("side = 5", "must be a string")),
    ("eval --attacker {d}/episodes_neg.pt", 2, ("episodes = -1", "of at least 0")),
    ("eval --attacker {d}/weights_int.pt", 2, ("net.0.weight holds torch.int32",)),
    ("eval --attacker {d}/ck_nan/checkpoint.pt", 2, ("ck_nan", "non-finite", "agent.nets")),
    (
        "eval --attacker {d}/ck_huge/checkpoint.pt",
        2,
        ("ck_huge", "ddpg.actor_hidden[0] = 100000", "[1, 4096]"),
    ),
    ("eval --attacker {d}/ck_flip/checkpoint.pt", 2, ("ck_flip", "is damaged", "SHA-256")),
    ("train --stage stage1 --resume --out {d}/ck_flip", 2, ("checkpoint", "is damaged")),
    (
        "train --stage stage1 --init-agent {d}/ck_flip --out {d}/rn4",
        2,
        ("--init-agent", "ck_flip", "is damaged"),
    ),
    # ---- uavmj defence (issue 30 part 5)
    ("defence --attacker heuristic --defender pn --out {d}/df", 2, ("--defender", "ID=SPEC")),
    ("defence --attacker heuristic --defender a=heuristic --defender a=scripted:pn --out {d}/df",
     2, ("--defender", "'a' repeats")),
    ("defence --stage stage1 --attacker heuristic --defender a=heuristic --out {d}/df", 2,
     ("--stage", "stage1")),
    # ---- hostile pass 2 (issue 29)
    # policy SPECs cut short or leaving their folder
    ("eval --attacker heuristic:", 2, ("--attacker heuristic:", "no pilot named after ':'")),
    ("eval --attacker scripted:", 2, ("--attacker scripted:", "scripted:attacker")),
    ("eval --stage stage3 --defender scripted:pn:", 2, ("--defender", "gain N", "[0.5, 20]")),
    ("crossplay --attackers a=heuristic: --defenders heuristic", 2, ("--attackers", "after ':'")),
    ("eval --attacker shipped:../policies/stage1_attacker", 2, ("not a path", "stage1_attacker")),
    ("eval --attacker shipped:/etc/passwd", 2, ("shipped policy '/etc/passwd'", "not a path")),
    # an empty value: argparse would take it as "." (the current folder) or as "all"
    ("train --out '' --episodes 2", 2, ("--out", "an empty value")),
    ("curriculum --only '' --out {d}/cu", 2, ("--only", "an empty value")),
    ("status ''", 2, ("argument folder", "an empty value")),
    ("eval --scenarios ''", 2, ("--scenarios", "an empty value")),
    ("crossplay --attackers heuristic --defenders heuristic --models ''", 2, ("--models",)),
    ("plot curves {d}/runs/good --out {d}/o.png --column ''", 2, ("--column", "empty value")),
    ("render --quiet --camera ''", 2, ("--camera", "an empty value")),
    # integers as TOML writes them: no hex, exponent or non-ASCII digits
    ("eval --seed 0x10", 2, ("--seed", "'0x10' is not an integer")),
    ("eval --seed \uff15", 2, ("--seed", "is not an integer")),
    ("train --seeds \uff15 --out {d}/t", 2, ("--seeds", "is not a seed or range")),
    ("eval --episodes 1e3", 2, ("--episodes", "'1e3'")),
    # files whose read fails (EIO), outputs nobody can create, a run's records as outputs
    ("eval --scenarios /proc/self/mem", 2, ("scenario file /proc/self/mem", "cannot be read")),
    ("eval --config /proc/self/mem", 2, ("config file /proc/self/mem", "cannot be read")),
    ("plot crossplay /proc/self/mem --out {d}/o.png", 2, ("/proc/self/mem", "cannot be read")),
    ("eval --json /proc/uavmj.json", 2, ("--json", "cannot be written")),
    ("scenarios --n 3 --out /proc/uavmj.jsonl", 2, ("--out", "cannot be written")),
    ("status {d}/runs/good --json {d}/runs/good/run.json", 2, ("--json", "record of the run")),
    ("eval --json {d}/runs/good/run.json", 2, ("--json", "good/run.json", "replace it")),
    ("crossplay --attackers heuristic --defenders heuristic --json {d}/sw_array/sweep.json", 2,
     ("--json", "the sweep.json record")),
    # run records of a curriculum, a sweep, a group: broken, of another type, not files
    ("reproduce --no-train --runs {d}/curr_bin --out {d}/rp", 2, ("curr_bin/seed_0/", "UTF-8")),
    ("reproduce --no-train --runs {d}/curr_arr --out {d}/rp", 2, ("run.json", "JSON array")),
    ("reproduce --no-train --runs {d}/curr_fifo --out {d}/rp", 2, ("run.json", "FIFO")),
    ("team --runs {d}/curr_bin --out {d}/tm --no-train", 2, ("stage2/run.json", "not UTF-8")),
    ("team --runs {d}/curr_fifo --out {d}/tm --no-train", 2, ("stage2/run.json", "FIFO")),
    ("robustness --runs {d}/curr_arr --out {d}/rb", 2, ("run.json", "JSON array")),
    ("arms --arm a=ddpg:{d}/single:stage1 --out {d}/ar", 2, ("single/stage1/run.json",
                                                              "not a JSON file")),
    ("status {d}/runs/groupseeds", 2, ("group.seeds = '0-7'", "a list of counts")),
    ("status {d}/runs/episodes_done", 2, ("episodes_done = 'many'", "a count")),
    ("status {d}/runs/groupout", 2, ("group.out = 5", "a string")),
    ("sweep --no-ray --seeds 0 --out {d}/sw_fifo", 2, ("sweep manifest", "FIFO")),
    ("sweep --no-ray --seeds 0 --out {d}/sw_array", 2, ("sweep.json", "JSON array")),
    ("sweep --no-ray --seeds 0 --out {d}/sw_jobs", 2, ("sweep.json", "jobs must be a JSON object")),
    ("train --seeds 0-1 --procs 1 --resume --out {d}/grp_fifo", 2, ("groups file", "FIFO")),
    ("train --episodes 1 --out {d}/lock_fifo", 2, ("lock file", "a FIFO or a device")),
    ("train --episodes 1 --out {d}/lock_dir", 2, ("lock file", "is a directory")),
    # bench: bounded options, its --json checked before the suite runs (minutes)
    ("bench --json {d}/adir", 2, ("--json", "is a directory")),
    ("bench --json {d}/bench.txt", 2, ("--json", "must end in .json")),
    ("bench --n 1000001", 2, ("--n", "[1, 1000000]")),
    ("bench --workers 0", 2, ("--workers", "[1, 1024]")),
    ("bench --nthread 0", 2, ("--nthread", "[1, 1024]")),
    ("bench --repeat 0", 2, ("--repeat", "[1, 100]")),
    ("bench --single-episodes -1", 2, ("--single-episodes", "[1, 1000]")),
    ("bench --ddpg-seconds nan", 2, ("--ddpg-seconds", "(0, 600]")),
    ("bench --ddpg-seconds inf", 2, ("--ddpg-seconds", "'inf'")),
    ("bench --ddpg-seconds -1", 2, ("--ddpg-seconds", "'-1'")),
    # render and report ranges
    ("render --quiet --antialias -1", 2, ("--antialias", "[0, 16]")),
    ("render --quiet --antialias 1000", 2, ("--antialias", "'1000'")),
    ("render --quiet --camera chase:nobody", 2, ("--camera", "chase needs one of")),
    ("render --quiet --camera side", 2, ("--camera 'side'", "top, chase:attacker")),
    ("render --quiet --fps 1e-9", 2, ("--fps", "[0.1, 1000]")),
    ("report {d}/sweep_eval --no-plots --window 10000001", 2, ("--window", "[1, 10000000]")),
]  # fmt: skip


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if "error:" in line]


@contextlib.contextmanager
def _time_limit(seconds: float):
    """A TimeoutError after ``seconds`` (SIGALRM interrupts a blocking open or read, PEP 475):
    a FIFO row that regressed into a blocking read fails instead of hanging the suite."""

    def expired(signum, frame):
        raise TimeoutError(f"the row ran past {seconds} s (a read that blocks?)")

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@pytest.mark.parametrize("row", ROWS, ids=[r[0][:60] for r in ROWS])
def test_bad_input_is_one_line_and_an_exit_status(files, capsys, row):
    argv, status, fragments = row
    args = ["" if a == "''" else a.replace("{d}", str(files)) for a in argv.split()]
    if args[0] == "eval":
        args += ["--quiet", "--episodes", "2"] if "--episodes" not in args else ["--quiet"]
    try:
        with _time_limit(30):
            rc = main(args)
    except SystemExit as e:  # argparse
        rc = e.code
    err = capsys.readouterr().err
    assert rc == status, err
    assert "Traceback" not in err
    lines = _error_lines(err)
    assert len(lines) == 1, err
    assert lines[0].startswith(f"uavmj {args[0]}: error: "), err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_table_is_wide():
    kinds = {"scenarios": 0, "policy": 0}
    for argv, _, _ in ROWS:
        kinds["scenarios"] += ".jsonl" in argv
        kinds["policy"] += ".pt" in argv or "shipped:" in argv or "heuristic:" in argv
    assert len(ROWS) >= 30 and kinds["scenarios"] >= 15 and kinds["policy"] >= 10


def test_rejected_input_writes_nothing(files, capsys):
    out = files / "result.json"
    args = ["eval", "--scenarios", str(files / "overlap.jsonl"), "--json", str(out), "--quiet"]
    assert main(args) == 2
    assert not out.exists()
    run = files / "never"
    assert main(["train", "--stage", "stage2", "--attacker", str(files / "def.pt"), "--out",
                 str(run), "--no-progress"]) == 2  # fmt: skip
    assert not run.exists()  # the bad opponent was found before the run folder was made
    crossplay_json = files / "cp.json"
    assert main(["crossplay", "--attackers", "heuristic", "--defenders", f"x={files}/text.pt",
                 "--json", str(crossplay_json), "--episodes", "2", "--quiet"]) == 2  # fmt: skip
    assert not crossplay_json.exists()
    capsys.readouterr()


def test_debug_shows_the_traceback_and_bugs_keep_theirs(files, monkeypatch, capsys):
    bad = ["eval", "--scenarios", str(files / "nan.jsonl"), "--quiet"]
    with pytest.raises(ScenarioError, match="finite"):
        main(["--debug", *bad])
    monkeypatch.setenv("UAVMJ_DEBUG", "1")
    with pytest.raises(ScenarioError):
        main(bad)
    monkeypatch.setenv("UAVMJ_DEBUG", "0")
    assert main(bad) == 2
    capsys.readouterr()

    import uavmj.cli.eval as evaluation

    def boom(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr(evaluation, "run", boom)
    with pytest.raises(RuntimeError, match="a bug"):  # not a project error: traceback kept
        main(["eval"])

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluation, "run", interrupted)
    assert main(["eval"]) == 130
    assert capsys.readouterr().err == "uavmj eval: error: interrupted\n"

    def disk_full(args):
        raise OSError(28, "No space left on device", "out.json")

    monkeypatch.setattr(evaluation, "run", disk_full)
    assert main(["eval"]) == 1
    assert capsys.readouterr().err == "uavmj eval: error: out.json: No space left on device\n"


def _uavmj(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "uavmj", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "UAVMJ_DEBUG": "", **(env or {})},
    )


def test_real_processes_print_no_traceback(files):
    for args, fragment in (
        (["eval", "--scenarios", str(files / "start_in.jsonl")], "inside 'obstacles[0]'"),
        (["eval", "--attacker", str(files / "def.pt"), "--quiet"], "flies the defender"),
        (["eval", "--set", "lidar.n_rays=99"], "lidar.n_rays"),
    ):
        r = _uavmj(*args)
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr
        assert r.stderr.count("\n") == 1 and r.stderr.startswith("uavmj eval: error: ")
        assert fragment in r.stderr
    r = _uavmj("eval", "--scenarios", str(files / "start_in.jsonl"), env={"UAVMJ_DEBUG": "1"})
    assert r.returncode != 0 and "Traceback" in r.stderr and "ScenarioError" in r.stderr


def test_help_imports_no_torch():
    code = """
import contextlib, io, sys
from uavmj.cli import COMMANDS, build_parser
parser = build_parser()
for argv in [["--help"]] + [[name, "--help"] for name in COMMANDS]:
    with contextlib.redirect_stdout(io.StringIO()) as out, contextlib.suppress(SystemExit):
        parser.parse_args(argv)
    assert "usage:" in out.getvalue(), argv
heavy = [m for m in ("torch", "ray", "matplotlib") if m in sys.modules]
assert not heavy, heavy
print("ok")
"""
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
    r = _uavmj("--help")
    assert r.returncode == 0 and "--debug" in r.stdout


def test_curriculum_help_lists_the_run_names():
    from uavmj.agents.curriculum import ALL_RUN_NAMES
    from uavmj.cli.curriculum import RUN_NAMES_HELP

    assert RUN_NAMES_HELP == ALL_RUN_NAMES


def test_every_progress_bar_is_switched_off_by_both_spellings():
    """``--quiet`` and ``--no-progress`` mean the same on every command that shows a bar."""
    import contextlib
    import io

    from uavmj.cli import COMMANDS, build_parser

    parser = build_parser()
    with_bar = []
    for name in COMMANDS:
        with contextlib.redirect_stdout(io.StringIO()) as out, contextlib.suppress(SystemExit):
            parser.parse_args([name, "--help"])
        text = out.getvalue()
        if "--quiet" in text or "--no-progress" in text:
            with_bar.append(name)
            assert "--quiet" in text and "--no-progress" in text, name
    assert {"train", "curriculum", "eval", "render", "team", "reproduce"} <= set(with_bar)
    for flag in ("--quiet", "--no-progress"):
        assert parser.parse_args(["curriculum", "--out", "x", flag]).no_progress
        assert parser.parse_args(["eval", flag]).quiet
    assert not parser.parse_args(["curriculum", "--out", "x"]).no_progress


def test_every_error_the_exit_table_names_exists():
    """The exit-status table names classes by module path: a moved class must move there too."""
    import importlib

    from uavmj.cli import errors

    for name in sorted(errors._BAD_INPUT | errors._FAILURE):
        module, _, cls = name.rpartition(".")
        obj = getattr(importlib.import_module(module), cls, None)
        assert isinstance(obj, type) and issubclass(obj, Exception), name
        assert f"{obj.__module__}.{obj.__qualname__}" == name, name


#: a process that holds the folders of its arguments until its stdin closes
_HOLDER = """
import sys
from uavmj.sim.locks import folder_locks
with folder_locks(sys.argv[1:]):
    print("held", flush=True)
    sys.stdin.read()
"""


@pytest.fixture(scope="module", autouse=True)
def held_folders(files):
    """The two-writer rows' folders, held by another process for this module's tests."""
    held = [files / "held", files / "held_seed" / "seed_1"]
    p = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, *map(str, held)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert p.stdout.readline() == "held\n"
    yield p.pid
    p.stdin.close()
    assert p.wait(timeout=30) == 0


def test_a_refused_writer_names_the_holder_and_leaves_the_folders_as_they_were(
    files, held_folders, capsys
):
    before = sorted(str(p.relative_to(files)) for p in files.rglob("*"))
    argv = ["train", "--seeds", "0-1", "--procs", "1", "--out", str(files / "held_seed")]
    assert main(argv) == 2
    line = capsys.readouterr().err.strip()
    assert f"{files / 'held_seed' / 'seed_1'} is in use" in line and f"pid {held_folders} " in line
    assert main(["reproduce", "--seeds", "0", "--runs", str(files / "held"), "--out",
                 str(files / "rep")]) == 2  # fmt: skip
    assert f"pid {held_folders} " in capsys.readouterr().err
    assert sorted(str(p.relative_to(files)) for p in files.rglob("*")) == before
    # the table's refused writers (train, --resume, curriculum, sweep, ...) wrote nothing either
    assert [p.name for p in (files / "held").iterdir()] == [".uavmj.lock"]


def test_argparse_errors_of_every_command_are_one_line(capsys):
    """No usage block: the one line names the bad option and the command's --help, on the
    root parser and every subparser (plot's kinds too)."""
    from uavmj.cli import COMMANDS

    commands = [[name] for name in COMMANDS] + [["plot", k] for k in ("curves", "outcomes")]
    for words in [[], *commands]:
        with pytest.raises(SystemExit) as e:
            main([*words, "--no-such-option"])
        err = capsys.readouterr().err
        assert e.value.code == 2, (words, err)
        head = " ".join(["uavmj", *words[:1]])
        assert err.count("\n") == 1 and err.startswith(f"{head}: error: "), (words, err)
        assert "--no-such-option" in err and "usage:" not in err, (words, err)
        assert err.rstrip().endswith(f"see `{' '.join(['uavmj', *words])} --help`"), err
    with pytest.raises(SystemExit):
        main(["eval", "--episodes", "many"])
    err = capsys.readouterr().err
    assert err.startswith("uavmj eval: error: argument --episodes: 'many' is not an integer")


def test_special_files_end_in_a_real_process_in_bounded_time_and_memory(files):
    """A FIFO and /dev/zero, read by a real process under a 3 GiB address-space ulimit and a
    timeout: one line each, no traceback, nothing hangs or fills memory."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    for args, fragment in (
        (["eval", "--quiet", "--scenarios", str(files / "fifo.jsonl")], "FIFO"),
        (["eval", "--quiet", "--config", str(files / "zero.toml")], "character device"),
        (["status", str(files / "runs" / "fifolog")], "FIFO"),
    ):
        r = subprocess.run(
            [sys.executable, "-m", "uavmj", *args],
            capture_output=True, text=True, timeout=60, cwd=ROOT, preexec_fn=limit,
            env={**os.environ, "UAVMJ_DEBUG": ""},
        )  # fmt: skip
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert "Traceback" not in r.stderr and fragment in r.stderr, r.stderr


def test_the_longest_scenario_line_fits_the_line_bound(tmp_path):
    """The line bound holds the longest line uavmj writes: MAX_OBSTACLES obstacles and every
    start, each number at its longest repr; one obstacle more is refused by name."""
    from uavmj.sim import names
    from uavmj.sim.scenarios import SCENARIO_LINE_LIMIT, load_scenarios

    longest = -9999.123456789012  # the obstacle region's bound, with 17 significant digits
    start = {"x": longest, "y": longest, "heading": 6.283185307179586, "speed": 0.3400000000000001}
    line = {"obstacles": [[longest, longest, 999.1234567890123]] * names.MAX_OBSTACLES,
            "attacker": start, "defenders": [start] * names.MAX_DEFENDERS}  # fmt: skip
    text = json.dumps(line) + "\n"
    assert 4000 < len(text) < SCENARIO_LINE_LIMIT
    (tmp_path / "long.jsonl").write_text(text)
    (sc,) = load_scenarios(tmp_path / "long.jsonl")  # no config: the arena is not checked
    assert sc.obstacles.shape == (names.MAX_OBSTACLES, 3) and len(sc.defenders) == 4
    line["obstacles"].append([0.0, 0.0, 1.0])
    (tmp_path / "more.jsonl").write_text(json.dumps(line) + "\n")
    with pytest.raises(ScenarioError, match="65 obstacles; at most 64"):
        load_scenarios(tmp_path / "more.jsonl")


def test_a_torn_last_row_is_left_out_and_a_short_row_is_named(tmp_path):
    """A run killed while appending a row leaves it without its newline: readers (status,
    report, plot) leave it out, and a resume drops it even where its episode number was cut
    short ("1" of "12"), instead of keeping a one-field row; a short row inside is an error."""
    from uavmj.agents.runlog import EpisodeLog, read_episode_log
    from uavmj.experiments.report import read_run
    from uavmj.experiments.status import run_rows
    from uavmj.sim.inputs import InputFileError

    run = tmp_path / "run"
    run.mkdir()
    head = "episode,success,mean100_return,success100\r\n"
    rows = [f"{k},{k % 2},{k / 10},{(k + 1) // 2 / (k + 1)}\r\n" for k in range(12)]
    log = run / "episodes.csv"
    log.write_text(head + "".join(rows) + "1", newline="")  # row 12 torn after its "1"
    (run / "run.json").write_text('{"status": "running", "episodes": 20}')
    assert [r["episode"] for r in read_episode_log(log)] == [str(k) for k in range(12)]
    (row,) = run_rows(run)
    assert row["episodes_done"] == 12 and row["success100"] == pytest.approx(6 / 12)
    assert read_run(run)["successes"] == [bool(k % 2) for k in range(12)]
    EpisodeLog(log, resume_from=12).close()  # a resume from the checkpoint at episode 12
    assert log.read_bytes().decode() == head + "".join(rows)
    log.write_text(head + rows[0] + "1,0\r\n" + rows[2], newline="")
    with pytest.raises(InputFileError, match=r"episodes.csv:3: a row of 2 fields, but the header "
                       r"has 4"):  # fmt: skip
        list(read_episode_log(log))


def test_mujoco_gl_in_capitals_or_with_blanks_is_the_backend_mujoco_reads():
    """dm_control compares ``MUJOCO_GL`` as written: ``" EGL"`` would end its import in a
    traceback; uavmj writes it as ``egl``, and leaves a name it does not know as it is (the
    one-line error names it)."""
    code = "import os, uavmj; print(repr(os.environ['MUJOCO_GL']))"
    for given, seen in ((" EGL", "'egl'"), ("OSMesa", "'osmesa'"), ("eg l", "'eg l'")):
        env = {**os.environ, "MUJOCO_GL": given}
        r = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
        )
        assert r.returncode == 0 and r.stdout.strip() == seen, (given, r.stdout, r.stderr)
