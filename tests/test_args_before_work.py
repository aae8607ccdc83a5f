"""Arguments are checked before any work (issue 29 class 6): nothing runs, nothing is written.

The one-line rows are in ``tests/test_errors.py``; here the refusals are shown to come before the
work (the runner is replaced by one that fails if called), the memory and disk estimates are
compared with hand values and a real replay buffer, a memory refusal comes under a real
``ulimit -v``, a Ray address that does not answer fails within the stated time, an unknown
``MUJOCO_GL`` is one line from a real process, and a slow substep warns and goes on.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import uavmj  # noqa: F401  (MUJOCO_GL=egl)
from uavmj.cli import errors, main
from uavmj.experiments import distributed

ROOT = Path(__file__).resolve().parents[1]


def _fail(*args, **kwargs):
    raise AssertionError("the work started before the arguments were checked")


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as e:  # argparse
        return int(e.code)


def test_crossplay_refuses_a_bad_png_before_any_episode(tmp_path, monkeypatch, capsys):
    import uavmj.cli.crossplay as cli_crossplay

    monkeypatch.setattr(cli_crossplay, "crossplay", _fail)
    out = tmp_path / "cp.json"
    base = ["crossplay", "--attackers", "heuristic", "--defenders", "heuristic", "--quiet"]
    t0 = time.perf_counter()
    assert main([*base, "--json", str(out), "--png", str(tmp_path / "m.jpg")]) == 2
    assert main([*base, "--json", str(out), "--md", str(tmp_path / "m.md"),
                 "--png", str(tmp_path / "x" / "m.png"), "--scenarios", str(out)]) == 2  # fmt: skip
    assert time.perf_counter() - t0 < 5
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("uavmj crossplay: error: --png") and "'.jpg'" in err[0]
    assert "--json and --scenarios both name" in err[1]
    assert list(tmp_path.iterdir()) == []  # no JSON, no Markdown, no folder


def test_eval_and_scenarios_refuse_before_running(tmp_path, monkeypatch, capsys):
    import uavmj.cli.eval as cli_eval
    import uavmj.cli.scenarios as cli_scenarios

    monkeypatch.setattr(cli_eval, "evaluate", _fail)
    monkeypatch.setattr(cli_scenarios, "write_scenarios", _fail)
    monkeypatch.setattr(errors, "available_memory", lambda: (10**6, "a test's budget"))
    # 10**6 bytes / (750 bytes an episode + 5500 a world, all in one batch): 160 episodes fit
    with pytest.raises(AssertionError, match="the work started"):
        main(["eval", "--episodes", "160", "--quiet"])
    for argv in (
        ["eval", "--json", str(tmp_path / "r.txt")],
        ["eval", "--episodes", "161"],
        ["eval", "--seed", "-1"],
        ["scenarios", "--n", "3", "--out", str(tmp_path / "s.json")],
    ):
        assert _run([*argv, "--quiet"]) == 2, argv
    err = capsys.readouterr().err
    assert (
        "about 1.0 MiB of memory, but this machine has 1.0 MiB available (a test's budget)" in err
    )
    monkeypatch.setattr(errors, "available_disk", lambda path: 1000)
    # a line of the paper's layouts is about 426 bytes: 2 lines fit in 1000 bytes, 3 do not
    assert main(["scenarios", "--n", "3", "--out", str(tmp_path / "s.jsonl")]) == 2
    err = capsys.readouterr().err
    assert re.search(
        r"--n 3: the layouts, 4[23]\d bytes a line .* need about 1[23]\d\d bytes of disk", err
    )
    assert "has 1000 bytes free" in err
    assert list(tmp_path.iterdir()) == []


def test_replay_estimate_is_the_trainers_buffer(tmp_path):
    """:meth:`RunSpec.replay_bytes` against the buffer a real trainer allocates."""
    from uavmj.agents.spec import RunSpec
    from uavmj.agents.trainer import Trainer
    from uavmj.sim.config import Config, apply_overrides

    small = apply_overrides(Config(), ["ddpg.buffer_size=40"])
    team = apply_overrides(small, ["defender.count=3"])
    cases = [
        ("stage1", "ddpg", small, (0, 1), 2 * 11 + 2 + 1 + 1),  # obs, act, reward, discount, next
        ("duel", "maddpg", small, (3,), 2 * (2 * 11 + 2 + 1) + 1),  # both agents, one discount
        ("stage2", "ddpg", team, (0,), None),
        ("stage2", "maddpg", team, (0, 1, 2), None),
    ]
    for stage, algo, cfg, seeds, width in cases:
        spec = RunSpec(stage, tmp_path / f"{stage}_{algo}", cfg, algo=algo, seeds=seeds,
                       progress=False)  # fmt: skip
        trainer = Trainer(spec)
        trainer.build()
        data = trainer.buffer._data
        assert spec.replay_bytes() == data.numel() * data.element_size(), (stage, algo)
        if width is not None:  # and the hand count of the numbers of a transition
            assert spec.replay_bytes() == len(seeds) * 40 * width * 4


def test_training_refused_with_the_estimate(tmp_path, monkeypatch, capsys):
    import uavmj.cli.train as cli_train

    monkeypatch.setattr(cli_train, "train", _fail)
    monkeypatch.setattr(cli_train, "train_groups", _fail)
    need = 4 * 100_000 * 104  # 4 seeds x the paper's buffer x 26 float32
    monkeypatch.setattr(errors, "available_memory", lambda: (need - 1, "a test's budget"))
    out = tmp_path / "run"
    argv = ["train", "--stage", "stage1", "--seeds", "0-3", "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "4 replay buffers of ddpg.buffer_size = 100000 transitions" in err
    assert "104 bytes a transition" in err and "about 39.7 MiB of memory" in err
    monkeypatch.setattr(errors, "available_memory", lambda: (need, "a test's budget"))
    # memory fits: the disk is next, 4 checkpoints of the buffers plus one atomic copy
    monkeypatch.setattr(errors, "available_disk", lambda path: 2 * need - 1)
    assert main(argv) == 2
    assert "the checkpoints of 1 run (each holds its replay) need about" in capsys.readouterr().err
    assert not out.exists()


def test_memory_refusal_under_a_real_ulimit(tmp_path):
    """An address-space limit below one seed's buffer (10**8 x 104 bytes = 9.7 GiB) refuses the
    run with the estimate, although the machine's memory might hold it."""
    out = tmp_path / "run"
    cmd = (
        f"ulimit -v {8 * 1024**2} && exec {sys.executable} -m uavmj train --stage stage1 "
        f"--set ddpg.buffer_size=100000000 --out {out} --no-progress"
    )
    t0 = time.perf_counter()
    r = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=120,
                       cwd=ROOT, env={**os.environ, "UAVMJ_DEBUG": ""})  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "1 replay buffer of ddpg.buffer_size = 100000000" in r.stderr
    assert "9.7 GiB of memory" in r.stderr and "ulimit -v of 8.0 GiB" in r.stderr
    assert time.perf_counter() - t0 < 60 and not out.exists()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_ray_address_that_does_not_answer_fails_in_time(monkeypatch, capsys):
    port = _closed_port()  # bound and released: nothing listens there now
    t0 = time.perf_counter()
    with pytest.raises(distributed.RayAddressError, match="Connection refused"):
        distributed.check_address(f"ray://127.0.0.1:{port}")
    assert time.perf_counter() - t0 < 1
    # a listener whose accept queue is full drops new connections: no answer at all
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(0)
        host, busy = listener.getsockname()
        fillers = []
        for _ in range(4):  # fill the queue (its length is the backlog + 1 on Linux)
            c = socket.socket()
            c.setblocking(False)
            c.connect_ex((host, busy))
            fillers.append(c)
        time.sleep(0.2)
        t0 = time.perf_counter()
        with pytest.raises(distributed.RayAddressError, match="no answer after"):
            distributed.check_address(f"{host}:{busy}", timeout=0.5)
        waited = time.perf_counter() - t0
        for c in fillers:
            c.close()
    assert 0.4 < waited < 2.5
    # the command line: before any work, within the stated timeout
    import uavmj.cli.eval as cli_eval

    monkeypatch.setattr(cli_eval, "evaluate", _fail)
    t0 = time.perf_counter()
    assert main(["eval", "--address", f"127.0.0.1:{port}", "--quiet"]) == 2
    assert time.perf_counter() - t0 < distributed.CONNECT_TIMEOUT_S
    assert f"--address 127.0.0.1:{port}: no Ray cluster answers" in capsys.readouterr().err


def test_unknown_mujoco_gl_is_one_line_listing_the_backends():
    r = subprocess.run([sys.executable, "-m", "uavmj", "eval", "--episodes", "1"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT,
                       env={**os.environ, "MUJOCO_GL": "vulkan", "UAVMJ_DEBUG": ""})  # fmt: skip
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1, r.stderr
    line = r.stderr.strip()
    assert line.startswith("uavmj eval: error: MUJOCO_GL='vulkan' is not a GL backend")
    assert "egl, osmesa, glfw" in line and "available here: " in line
    # the available ones are those whose library this machine has
    import ctypes.util

    assert ("egl" in line.split("available here: ")[1]) == bool(ctypes.util.find_library("EGL"))


def test_a_slow_substep_warns_with_its_cost_and_the_run_goes_on(tmp_path, capsys):
    from uavmj.sim.config import Config, apply_overrides

    slow = apply_overrides(Config(), ["sim.sim_dt_s=0.00001"])  # the 1e-5 s
    assert not errors.warn_slow_substeps(slow, "eval", 2, "kinematic")  # no substeps there
    assert not errors.warn_slow_substeps(Config(), "eval", 2, "dynamic")  # the default's 5
    assert capsys.readouterr().err == ""
    # 1000 episodes of up to 500 steps, 1000 worlds at once: 1e5 substeps of 1.3 + 0.028 us
    assert errors.warn_slow_substeps(slow, "eval", 1000 * 500, "dynamic", worlds=1000)
    line = capsys.readouterr().err
    assert line.count("\n") == 1 and "100000 physics substeps per 1-s control step" in line
    assert "about 0.1 s per control step and world, up to 18.4 h for the 500000" in line
    # a real run of 2000 substeps a step, one world: 5 steps of 2000 x (1.3 + 28) us = 0.29 s
    argv = ["eval", "--episodes", "1", "--quiet", "--model", "dynamic",
            "--set", "sim.max_steps=5", "--set", "sim.sim_dt_s=0.0005"]  # fmt: skip
    assert main([*argv, "--json", str(tmp_path / "r.json")]) == 0
    wall = json.loads((tmp_path / "r.json").read_text())["wall_seconds"]  # the episodes' time
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if "warning:" in line]
    assert len(warnings) == 1 and warnings[0].startswith("uavmj eval: warning: sim.sim_dt_s = ")
    assert "up to 0.3 s for the 5 control steps asked" in warnings[0]
    assert "1 episodes" in captured.out  # it ran
    assert 0.29 / 5 < wall < 0.29 * 10  # the estimate is of the right order


def test_largest_seed_runs_and_the_next_is_refused(capsys):
    from uavmj.sim.layouts import SEED_LIMIT, layout_entropy

    assert main(["eval", "--episodes", "1", "--quiet", "--seed", str(SEED_LIMIT - 1)]) == 0
    assert layout_entropy("results", SEED_LIMIT - 1, 0) == [SEED_LIMIT - 1, 0]
    with pytest.raises(ValueError):  # one more would be two entropy words
        layout_entropy("results", SEED_LIMIT, 0)
    assert _run(["eval", "--episodes", "1", "--quiet", "--seed", str(SEED_LIMIT)]) == 2
    assert "at most 4294967295" in capsys.readouterr().err
