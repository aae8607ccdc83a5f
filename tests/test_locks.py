"""One writer per folder (:mod:`uavmj.sim.locks`, issue 29 class 1): a second writer is refused
in one line naming the folder and the holder's pid, a dead holder's lock is taken over with a
note, nested locks of one thread do not wait on themselves, and two real ``uavmj train``
processes on one folder leave one whole episode log."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from helpers import set_flags

import uavmj  # noqa: F401  (MUJOCO_GL=egl)
from uavmj.sim.locks import LOCK_FILE, FolderLockedError, folder_lock, read_holder

ROOT = Path(__file__).resolve().parents[1]
#: short episodes and no updates (the replay never fills): a run costs little beyond imports
QUICK = ("sim.max_steps=40", "ddpg.buffer_size=400", "ddpg.learning_starts=400")

#: a child that holds the folders of its arguments until its stdin closes
HOLDER = """
import sys
from uavmj.sim.locks import folder_locks
with folder_locks(sys.argv[1:]):
    print("held", flush=True)
    sys.stdin.read()
"""


def hold_in_child(*folders: Path) -> subprocess.Popen:
    """A process holding ``folders`` (released when its stdin closes, or when it is killed)."""
    p = subprocess.Popen(
        [sys.executable, "-c", HOLDER, *map(str, folders)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert p.stdout.readline() == "held\n"
    return p


def in_other_thread(fn):
    """``fn()``'s exception (or None) when run in another thread."""
    caught = []

    def run():
        try:
            fn()
        except BaseException as e:
            caught.append(e)

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return caught[0] if caught else None


def test_lock_is_reentrant_per_thread_and_leaves_nothing(tmp_path):
    folder = tmp_path / "new" / "run"
    with folder_lock(folder):
        rec = read_holder(folder)
        assert rec["pid"] == os.getpid() and rec["host"]
        with folder_lock(folder):  # the command line and the library take the same folder
            assert (folder / LOCK_FILE).is_file()
        assert (folder / LOCK_FILE).is_file()  # still held by the outer block
        err = in_other_thread(lambda: folder_lock(folder).__enter__())
        assert isinstance(err, FolderLockedError)
        assert str(folder) in str(err) and f"pid {os.getpid()}" in str(err)
        with folder_lock(folder / "stage1"):  # a sub-folder is a lock of its own
            pass
    assert not folder.exists()  # made for the lock, nothing written: removed again
    with folder_lock(folder):
        (folder / "episodes.csv").write_text("episode\n")
    assert sorted(p.name for p in folder.iterdir()) == ["episodes.csv"]


def test_another_process_is_refused_and_a_dead_holder_is_taken_over(tmp_path, capsys):
    folder = tmp_path / "run"
    child = hold_in_child(folder)
    try:
        with pytest.raises(FolderLockedError) as e, folder_lock(folder):
            pass
        assert f"{folder} is in use" in str(e.value) and f"pid {child.pid}" in str(e.value)
        assert read_holder(folder)["pid"] == child.pid  # the refusal changed nothing
    finally:
        child.kill()  # SIGKILL: the kernel drops its flock, its record stays
        child.wait()
    assert child.returncode == -signal.SIGKILL
    assert read_holder(folder)["pid"] == child.pid
    capsys.readouterr()
    with folder_lock(folder):
        assert read_holder(folder)["pid"] == os.getpid()
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("uavmj: note: ")
    assert str(folder) in err[0] and f"pid {child.pid}" in err[0] and "taking over" in err[0]
    with folder_lock(folder):  # a clean release leaves no record: no note
        pass
    assert capsys.readouterr().err == ""
    # a lock file copied in with its folder (rsync of a running run): nobody holds it
    rec = {"pid": child.pid, "host": "elsewhere", "started": "2026-01-01T00:00:00+0000"}
    (folder / LOCK_FILE).write_text(json.dumps(rec))
    with folder_lock(folder):
        pass
    (err,) = capsys.readouterr().err.splitlines()
    assert f"pid {child.pid} on elsewhere, since 2026-01-01" in err and "taking over" in err


def test_curriculum_stages_hold_their_folders_inside_the_curriculum(tmp_path):
    """Nesting in one process: the curriculum holds its folder, its stage's trainer the group
    folder and each seed's folder; nothing waits on itself, and another writer is refused."""
    from uavmj.agents.curriculum import run_curriculum
    from uavmj.sim.config import load_config

    seen = {}

    def probe(stats):
        if seen:
            return
        for f in (tmp_path, tmp_path / "groups" / "stage1", tmp_path / "seed_1" / "stage1"):
            seen[f] = in_other_thread(lambda f=f: folder_lock(f).__enter__())

    cfg = load_config(None, [*QUICK, "ddpg.episodes=2"])
    res = run_curriculum(
        tmp_path, cfg, seeds=(0, 1), only=("stage1",), progress=False, on_progress=probe
    )
    assert res["stage1"].done and len(seen) == 3
    for f, err in seen.items():
        assert isinstance(err, FolderLockedError) and str(f) in str(err), (f, err)
    assert not list(tmp_path.rglob(LOCK_FILE))  # all released


def _race(argv: list[str]) -> tuple[subprocess.CompletedProcess, subprocess.CompletedProcess]:
    """Start ``python -m uavmj ARGV`` twice at once; (the winner, the refused one)."""
    cmd = [sys.executable, "-m", "uavmj", *argv]
    env = {**os.environ, "UAVMJ_DEBUG": ""}
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        for _ in range(2)
    ]
    done = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        done.append((p.pid, subprocess.CompletedProcess(cmd, p.returncode, out, err)))
    codes = sorted(r.returncode for _, r in done)
    assert codes == [0, 2], [r.stderr for _, r in done]
    (win_pid, win), (_, lost) = sorted(done, key=lambda x: x[1].returncode)
    lines = lost.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("uavmj train: error: "), lost.stderr
    assert f"{argv[argv.index('--out') + 1]} is in use" in lines[0], lines[0]
    assert f"pid {win_pid} " in lines[0], (win_pid, lines[0])
    assert lost.stdout == "" and "Traceback" not in lost.stderr
    return win, lost


def _episodes(path: Path) -> list[int]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][0] == "episode"
    assert sum(r[0] == "episode" for r in rows) == 1  # one header
    return [int(r[0]) for r in rows[1:]]


def test_two_train_processes_on_one_folder_one_is_refused_and_the_log_is_whole(tmp_path):
    out = tmp_path / "run"
    small = [*set_flags(QUICK), "--no-progress"]
    fresh = ["train", "--stage", "stage1", "--episodes", "6", "--out", str(out), *small]
    win, _ = _race(fresh)
    assert "6 episodes" in win.stdout
    assert _episodes(out / "episodes.csv") == list(range(6))
    more = ["train", "--stage", "stage1", "--episodes", "9", "--extend", "--resume"]
    win, _ = _race([*more, "--out", str(out), *small])
    assert "resuming" in win.stdout and "9 episodes" in win.stdout
    assert _episodes(out / "episodes.csv") == list(range(9))
    assert not (out / LOCK_FILE).exists()
