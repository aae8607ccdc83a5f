"""Training checkpoints: everything needed to continue a run exactly, written atomically.

A checkpoint (``checkpoint.pt``) is a ``torch.save`` dict readable with ``weights_only=True``::

    {"format": "uavmj-checkpoint", "version": 2,
     "algo", "stage", "learner",          # what run it belongs to (checked on resume)
     "obs_dim", "act_dim", "seeds",       # (and "seed" for a one-seed run)
     "opponent_hash",                     # the frozen opponents' weights (one per seed)
     "episode",                           # episodes every seed completed (the slowest's)
     "trainer": {"done_eps", "ep_step",   # (K,) per seed: episodes done, step of the running
                 "ep_return", "ep_updates",   # episode, its (K, L) return and update count,
                 "loss_sum"},             # its loss sums (absent: written at a barrier)
     "env": {name: tensor},               # BatchEnv.get_state(): the running worlds mid-episode
     "env_steps",                         # (K,) environment steps so far per seed
     "agent": {...},                      # stacked networks, targets, SeedAdam, (K,) updates
     "buffer": {...},                     # StackedReplay: (K, M, F) rows, positions, draws
     "rng": {},                           # empty: every stream is counter-based
     "history": [...],                    # per seed: last-100 windows
     "wall_s": float,                     # training time so far, s
     "config": {...},                     # the run's config (a resume must match it)
     "best": [{"episode", "win_rate"}],   # per seed: the best noise-free evaluation so far
     "scenario_index": [int]}             # per seed: the next line of a scenario file

It is written with :func:`uavmj.sim.atomic.atomic_write`, so a ``kill -9`` leaves either the
previous or the new file, never half of one, and ends in the SHA-256 of its bytes
(:func:`uavmj.agents.files.write_checked`, docs/design.md §9). A truncated, random, foreign or
changed file, a non-finite tensor, a header field of the wrong type, or a file of another run
raises :class:`CheckpointError` naming the file, what it is and what was expected.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavmj.agents.files import read_versioned, write_checked
from uavmj.agents.headers import check_checkpoint_header

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "capture_rng",
    "check_belongs",
    "describe_run",
    "init_agent_file",
    "load_checkpoint",
    "restore_rng",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "uavmj-checkpoint"
CHECKPOINT_VERSION = 2  # 2: the K-seed group checkpoint (stacked networks and replay)
_REQUIRED = ("algo", "stage", "episode", "env_steps", "agent", "buffer", "rng", "history")


class CheckpointError(ValueError):
    """A checkpoint is missing, truncated, foreign, or belongs to another run."""


def _random_state_to_dict(rs: np.random.RandomState) -> dict:
    name, keys, pos, has_gauss, cached = rs.get_state(legacy=True)
    return {
        "name": name,
        "keys": torch.from_numpy(keys.astype(np.int64)),
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached": float(cached),
    }


def _random_state_from_dict(rs: np.random.RandomState, d: dict) -> None:
    keys = d["keys"].numpy().astype(np.uint32)
    rs.set_state((d["name"], keys, d["pos"], d["has_gauss"], d["cached"]))


def capture_rng(task_random: np.random.RandomState | None = None) -> dict:
    """The global Python, NumPy and torch RNG states, and the task's ``RandomState``."""
    out: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": _random_state_to_dict(np.random.mtrand._rand),
        "torch": torch.get_rng_state(),
    }
    if task_random is not None:
        out["task"] = _random_state_to_dict(task_random)
    return out


def restore_rng(state: dict, task_random: np.random.RandomState | None = None) -> None:
    """Inverse of :func:`capture_rng`."""
    random.setstate(state["python"])
    _random_state_from_dict(np.random.mtrand._rand, state["numpy"])
    torch.set_rng_state(state["torch"])
    if task_random is not None and "task" in state:
        _random_state_from_dict(task_random, state["task"])


def save_checkpoint(path: str | Path, payload: dict) -> Path:
    """Write ``payload`` (the keys of the module docstring) atomically with the format header."""
    data = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **payload}
    return write_checked(path, data)


def load_checkpoint(path: str | Path, *, expect: dict[str, Any] | None = None) -> dict:
    """Read a checkpoint and check it belongs to the run described by ``expect``.

    Args:
        path: the ``checkpoint.pt`` file.
        expect: keys that must match, e.g. ``{"algo": "ddpg", "stage": "stage2", "obs_dim": 11}``.

    Raises:
        CheckpointError: missing, truncated or not a torch file, not a uavmj checkpoint, another
            version, or a mismatch with ``expect``; the message says what the file is and what
            was expected.
    """
    wanted = f"; expected {describe_run(expect)}" if expect else ""

    def check(path: Path, data: dict) -> None:
        check_checkpoint_header(path, data, CheckpointError)
        check_belongs(path, data, expect or {})

    return read_versioned(
        path,
        what="checkpoint",
        fmt=CHECKPOINT_FORMAT,
        version=CHECKPOINT_VERSION,
        required=_REQUIRED,
        error=CheckpointError,
        unreadable_hint=f"{wanted}; delete it or the run directory to start over",
        format_hints={
            "uavmj-policy": " (a policy export: start a new run from it with --init-actor, "
            "or resume from the run's checkpoint.pt)"
        },
        damaged_hint=f": it changed after it was written{wanted}; delete it or the run "
        "directory to start over",
        check=check,
    )


def check_belongs(path: str | Path, data: dict, expect: dict[str, Any]) -> None:
    """Raise :class:`CheckpointError` unless the loaded checkpoint ``data`` of ``path`` has
    every key of ``expect`` (the run resuming it) at the same value."""
    wanted = f"; expected {describe_run(expect)}" if expect else ""
    for key, want in expect.items():
        if data.get(key) != want:
            raise CheckpointError(
                f"checkpoint {path} belongs to another run: {key} = {data.get(key)!r}, "
                f"this run has {key} = {want!r} (the file is {describe_run(data)}{wanted})"
            )


def init_agent_file(spec: str | Path) -> tuple[Path, int | None]:
    """The checkpoint a fine-tuning start (``init_agent``) names, and the one seed it takes:
    a ``checkpoint.pt``, a run or group folder holding one (None: its seeds), or a group's
    ``seed_<k>`` folder (``k``: the group's checkpoint, seed ``k`` only)."""
    path = Path(spec)
    if path.is_dir():
        if (path / "checkpoint.pt").is_file():
            return path / "checkpoint.pt", None
        if path.name.startswith("seed_") and (path.parent / "checkpoint.pt").is_file():
            seed = path.name[len("seed_") :]
            if seed.isdigit():
                return path.parent / "checkpoint.pt", int(seed)
        return path / "checkpoint.pt", None
    return path, None


def describe_run(d: dict[str, Any]) -> str:
    """``"a ddpg stage1 checkpoint (attacker, seed 0, episode 12)"`` from a checkpoint's keys
    (or the keys a run expects)."""
    what = " ".join(str(d[k]) for k in ("algo", "stage") if d.get(k) is not None)
    details = [str(d["learner"])] if d.get("learner") else []
    details += [f"{k} {d[k]}" for k in ("seed", "episode") if d.get(k) is not None]
    if d.get("seed") is None and d.get("seeds") is not None:
        details.insert(len(details) - (d.get("episode") is not None), f"seeds {list(d['seeds'])}")
    return f"a {what or 'uavmj'} checkpoint" + (f" ({', '.join(details)})" if details else "")
