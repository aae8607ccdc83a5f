"""Bad inputs end every ``uavmj`` command with one line on stderr and exit 2 / 1 / 130.

A table of bad scenario files, policy files, config values and command-line arguments runs
through :func:`uavmj.cli.main`; a few also run as ``python -m uavmj`` to show that no traceback
reaches the terminal. Every row must fail before any long work.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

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
    good = (d / "att.pt").read_bytes()
    (d / "truncated.pt").write_bytes(good[: len(good) // 2])
    (d / "random.pt").write_bytes(os.urandom(2000))
    (d / "text.pt").write_text("this is not a policy\n")
    (d / "broken.toml").write_text("[lidar\nn_rays = 9\n")
    (d / "plain.txt").write_text("a file, not a folder\n")
    (d / "adir").mkdir()
    return d


# (argv with {d} for the folder, exit status, fragments of the error line)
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
    ("render --quiet --attacker {d}/text.pt", 2, ("--attacker", "unreadable")),
    ("crossplay --attackers a={d}/def.pt --defenders heuristic", 2, ("--attackers", "defender")),
    ("train --stage stage2 --attacker {d}/def.pt --out {d}/run1", 2, ("--attacker", "defender")),
    (
        "train --stage stage2 --attacker {d}/att.pt --set lidar.n_rays=9 --out {d}/run2",
        2,
        ("--attacker", "length 11", "lidar.n_rays = 9"),
    ),
    ("train --stage stage1 --init-actor {d}/random.pt --out {d}/run3", 2, ("--init-actor",)),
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
]


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if "error:" in line]


@pytest.mark.parametrize("row", ROWS, ids=[r[0][:60] for r in ROWS])
def test_bad_input_is_one_line_and_an_exit_status(files, capsys, row):
    argv, status, fragments = row
    args = [a.replace("{d}", str(files)) for a in argv.split()]
    if args[0] == "eval":
        args += ["--quiet", "--episodes", "2"] if "--episodes" not in args else ["--quiet"]
    try:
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
