"""Where a folder of training runs stands (``uavmj status``, :mod:`uavmj.cli.status`).

A run is a folder with a ``run.json`` (written by every trainer); its ``episodes.csv`` is read for
the newest figures, since ``run.json`` is rewritten only at checkpoints. Runs are grouped by
name over the seeds of a multi-seed folder (``DIR/seed_<k>/<run>/``); group checkpoints
(``DIR/groups/``) are not runs and are skipped. Works on a curriculum, a sweep, a ``uavmj team``
folder or a single run.
"""

from __future__ import annotations

import os
import re
from collections import deque
from pathlib import Path

from uavmj.agents.runlog import read_episode_log, read_run_info
from uavmj.sim.fields import shown
from uavmj.sim.inputs import InputFileError

__all__ = [
    "StatusError",
    "duration_text",
    "folder_status",
    "last_logged_row",
    "last_logged_rows",
    "run_rows",
    "status_markdown",
    "time_left_s",
]


SEED_DIR = re.compile(r"^seed_\d+$")
#: Largest count (an episode count or a seed) a run.json may give: an int64.
MAX_COUNT = 2**63 - 1


class StatusError(ValueError):
    """The folder holds no training run (the message says which folder)."""


def last_logged_rows(log: Path, n: int) -> list[dict]:
    """The last ``n`` episode rows of a run log (``episodes.csv``), oldest first; [] without
    one. A row still being written (no episode number yet) is left out; a file that is not a
    bounded CSV text file raises :class:`~uavmj.sim.inputs.InputFileError`."""
    if not os.path.lexists(log):
        return []
    rows = read_episode_log(log)
    return list(deque((r for r in rows if (r.get("episode") or "").strip().isdigit()), maxlen=n))


def last_logged_row(log: Path) -> dict | None:
    """The last episode row of a run log (``episodes.csv``), or None without one."""
    rows = last_logged_rows(log, 1)
    return rows[-1] if rows else None


#: episodes of the recent pace that :func:`time_left_s` goes by
PACE_EPISODES = 100


def _pace_s(rows: list[dict]) -> float | None:
    """Seconds of training per episode over ``rows`` (the newest logged ones): from the first
    row's end to the last's, or from the start where there is one row."""
    walls = [(int(r["episode"]), _float(r.get("wall_s"))) for r in rows]
    walls = [(e, w) for e, w in walls if w is not None]
    if len(walls) >= 2 and walls[-1][0] > walls[0][0]:
        return (walls[-1][1] - walls[0][1]) / (walls[-1][0] - walls[0][0])
    return walls[-1][1] / (walls[-1][0] + 1) if walls else None


def _float(x) -> float | None:
    try:
        return float(x)
    except (TypeError, ValueError):
        return None


def _count(info: dict, key: str, path: Path) -> int | None:
    """``info[key]`` as a count in [0, :data:`MAX_COUNT`] (None when absent), else an error
    naming the file and the field."""
    value = info.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_COUNT:
        raise InputFileError(
            f"run file {path}: {key} = {shown(value)} must be an integer in [0, 2^63 - 1]"
        )
    return value


def run_rows(folder: Path) -> list[dict]:
    """One dict per run under ``folder``: ``name``, ``seed``, ``status``, ``episodes_done``,
    ``episodes`` (the run's budget), ``updates``, ``success100`` (last 100 episodes' success
    share), ``wall_s`` (training time so far, all sittings), ``pace_s`` (training seconds per
    episode over the last :data:`PACE_EPISODES` logged), ``path``; sorted by name, then seed."""
    folder = Path(folder)
    rows = []
    for info_file in sorted(folder.rglob("run.json")):
        rel = info_file.parent.relative_to(folder)
        if "groups" in rel.parts:
            continue
        info = read_run_info(info_file)
        recent = last_logged_rows(info_file.parent / "episodes.csv", PACE_EPISODES + 1)
        last = recent[-1] if recent else None
        done = int(last["episode"]) + 1 if last else _count(info, "episodes_done", info_file) or 0
        updates = _float(last.get("updates")) if last else _float(info.get("updates"))
        success = _float(last.get("success100")) if last else _float(info.get("success100"))
        wall = _float(last.get("wall_s")) if last else _float(info.get("wall_s"))
        seed = _count(info, "seed", info_file)
        run_dir = info_file.parent if rel.parts else folder
        # uavmj train --seeds writes DIR/seed_<k>/ itself: the run is DIR
        name = run_dir.parent.name if SEED_DIR.match(run_dir.name) else run_dir.name
        rows.append(
            {
                "name": name,
                "seed": seed,
                "status": str(info.get("status", "unknown")),
                "episodes_done": done,
                "episodes": _count(info, "episodes", info_file),
                "updates": None if updates is None else int(updates),
                "success100": success,
                "wall_s": wall,
                "pace_s": _pace_s(recent),
                "path": str(info_file.parent),
            }
        )
    rows.sort(key=lambda r: (r["name"], -1 if r["seed"] is None else r["seed"]))
    return rows


def folder_status(folder: Path) -> list[dict]:
    """Per run name, over its seeds: ``name``, ``seeds``, ``done`` (seeds whose status is done),
    ``episodes_min``/``episodes_max`` (episodes done), ``episodes`` (budget),
    ``success100_mean``, ``no_updates`` (seeds whose run made none yet), ``wall_s`` (the
    longest training time so far), ``left_s`` (:func:`time_left_s`) and ``runs``."""
    rows = run_rows(folder)
    if not rows:
        raise StatusError(f"{folder} holds no training run (no run.json below it)")
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["name"], []).append(r)
    out = []
    for name, runs in by.items():
        succ = [r["success100"] for r in runs if r["success100"] is not None]
        budgets = {r["episodes"] for r in runs if r["episodes"] is not None}
        out.append(
            {
                "name": name,
                "seeds": [r["seed"] for r in runs],
                "done": sum(r["status"] == "done" for r in runs),
                "episodes_min": min(r["episodes_done"] for r in runs),
                "episodes_max": max(r["episodes_done"] for r in runs),
                "episodes": budgets.pop() if len(budgets) == 1 else None,
                "success100_mean": sum(succ) / len(succ) if succ else None,
                "no_updates": [r["seed"] for r in runs if r["updates"] == 0],
                "wall_s": max((r["wall_s"] for r in runs if r["wall_s"] is not None), default=None),
                "left_s": time_left_s(runs),
                "runs": runs,
            }
        )
    return out


def time_left_s(runs: list[dict]) -> float | None:
    """A rough estimate of the training time left, s: 0 when every run is done, else the most
    over the unfinished runs of ``pace_s * (episodes - done)``, each at its own recent pace (the
    seeds of one group train together, so the slowest decides; episodes grow longer as a
    policy learns to survive, so this tends to be low early on). None while an unfinished run
    has no pace or no budget to go by."""
    left = 0.0
    for r in runs:
        if r["status"] == "done":
            continue
        if r["pace_s"] is None or r["episodes"] is None:
            return None
        left = max(left, r["pace_s"] * max(0, int(r["episodes"]) - r["episodes_done"]))
    return left


def duration_text(seconds: float | None) -> str:
    """``3 h 05 min``, ``12 min``, ``40 s`` or ``-`` (None)."""
    if seconds is None:
        return "-"
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    h, m = divmod(round(s / 60), 60)
    return f"{h} h {m:02d} min" if h else f"{m} min"


def _seeds_text(seeds: list) -> str:
    return ", ".join("-" if s is None else str(s) for s in seeds) or "-"


def status_markdown(summary: list[dict]) -> str:
    """``folder_status`` as a Markdown table, one line per run name."""
    lines = [
        "| run | seeds | done | episodes done (budget) | last-100 success (mean) | "
        "seeds without updates | training time | left (estimate) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lo, hi = s["episodes_min"], s["episodes_max"]
        eps = f"{lo}" if lo == hi else f"{lo}-{hi}"
        budget = "?" if s["episodes"] is None else str(s["episodes"])
        succ = "-" if s["success100_mean"] is None else f"{100 * s['success100_mean']:.0f}%"
        left = "done" if s["done"] == len(s["seeds"]) else duration_text(s["left_s"])
        lines.append(
            f"| {s['name']} | {len(s['seeds'])} | {s['done']}/{len(s['seeds'])} | "
            f"{eps} ({budget}) | {succ} | {_seeds_text(s['no_updates'])} | "
            f"{duration_text(s['wall_s'])} | {left} |"
        )
    return "\n".join(lines) + "\n"
