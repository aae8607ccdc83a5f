"""Shared test helpers: run ``python -m uavmj`` in a subprocess and ``kill -9`` it mid-run.

Imported by the tests as ``from helpers import ...`` (pytest puts ``tests/`` on ``sys.path``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

#: tiny real-task settings (``section.key=value``): short episodes, a small buffer and early
#: learning, so that a few hundred updates take seconds
SMALL = (
    "sim.max_steps=40",
    "ddpg.buffer_size=150",
    "ddpg.learning_starts=60",
    "ddpg.batch_size=16",
    "ddpg.checkpoint_every=3",
)


def set_flags(overrides=SMALL) -> list[str]:
    """``--set KEY=VALUE`` flags of ``overrides`` for the command line."""
    return [x for kv in overrides for x in ("--set", kv)]


def start_uavmj(*argv: str, new_session: bool = False) -> subprocess.Popen:
    """``python -m uavmj ARGV`` in the background, its stderr kept for the failure message.
    ``new_session``: its own process group, so that :func:`kill_9_when` can kill the
    processes it spawns with it."""
    return subprocess.Popen(
        [sys.executable, "-m", "uavmj", *argv],
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=new_session,
    )


def kill_9_when(
    proc: subprocess.Popen,
    ready: Callable[[], bool],
    timeout: float,
    *,
    group: bool = False,
    poll: float = 0.01,
) -> None:
    """Poll ``ready()`` until it is true, then SIGKILL ``proc`` (``group``: its whole process
    group, see :func:`start_uavmj`); fail with its stderr unless it was killed mid-run (it
    ended first, or ``ready`` stayed false for ``timeout`` seconds)."""
    deadline = time.time() + timeout
    fired = False
    while time.time() < deadline and proc.poll() is None:
        if ready():
            with contextlib.suppress(ProcessLookupError):
                if group:
                    os.killpg(proc.pid, signal.SIGKILL)
                else:
                    proc.send_signal(signal.SIGKILL)
            fired = True
            break
        time.sleep(poll)
    if not fired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL) if group else proc.kill()
    rc = proc.wait()
    err = proc.stderr.read().decode() if proc.stderr else ""
    assert fired and rc == -signal.SIGKILL, f"not killed mid-run (exit {rc}):\n{err}"
    if group:  # the children die with the group: wait until none is left running
        end = time.time() + 10
        while time.time() < end and _running_in_group(proc.pid):
            time.sleep(0.05)


def _running_in_group(pgid: int) -> bool:
    """Whether a process of process group ``pgid`` is still running (not a zombie)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                return True
    return False
