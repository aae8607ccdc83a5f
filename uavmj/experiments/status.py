"""Where a folder of training runs stands (``uavmj status``, :mod:`uavmj.cli.status`).

A run is a folder with a ``run.json`` (written by every trainer); its ``episodes.csv`` is read for
the newest figures, since ``run.json`` is rewritten only at checkpoints. Runs are grouped by
name over the seeds of a multi-seed folder (``DIR/seed_<k>/<run>/``); group checkpoints
(``DIR/groups/``) are not runs and are skipped. Works on a curriculum, a sweep, a ``uavmj team``
folder or a single run.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

__all__ = ["StatusError", "folder_status", "last_logged_row", "run_rows", "status_markdown"]


SEED_DIR = re.compile(r"^seed_\d+$")


class StatusError(ValueError):
    """The folder holds no training run (the message says which folder)."""


def last_logged_row(log: Path) -> dict | None:
    """The last episode row of a run log (``episodes.csv``), or None without one."""
    if not log.is_file():
        return None
    with log.open(newline="") as f:
        last = None
        for row in csv.DictReader(f):
            if row.get("episode", "").strip().isdigit():
                last = row
    return last


def _float(x) -> float | None:
    try:
        return float(x)
    except (TypeError, ValueError):
        return None


def run_rows(folder: Path) -> list[dict]:
    """One dict per run under ``folder``: ``name``, ``seed``, ``status``, ``episodes_done``,
    ``episodes`` (the run's budget), ``updates``, ``success100`` (last 100 episodes' success
    share), ``path``; sorted by name, then seed."""
    folder = Path(folder)
    rows = []
    for info_file in sorted(folder.rglob("run.json")):
        rel = info_file.parent.relative_to(folder)
        if "groups" in rel.parts:
            continue
        try:
            info = json.loads(info_file.read_text())
        except ValueError:
            info = {}
        last = last_logged_row(info_file.parent / "episodes.csv")
        done = int(last["episode"]) + 1 if last else int(info.get("episodes_done") or 0)
        updates = _float(last.get("updates")) if last else _float(info.get("updates"))
        success = _float(last.get("success100")) if last else _float(info.get("success100"))
        seed = info.get("seed")
        run_dir = info_file.parent if rel.parts else folder
        # uavmj train --seeds writes DIR/seed_<k>/ itself: the run is DIR
        name = run_dir.parent.name if SEED_DIR.match(run_dir.name) else run_dir.name
        rows.append(
            {
                "name": name,
                "seed": None if seed is None else int(seed),
                "status": info.get("status", "unknown"),
                "episodes_done": done,
                "episodes": info.get("episodes"),
                "updates": None if updates is None else int(updates),
                "success100": success,
                "path": str(info_file.parent),
            }
        )
    rows.sort(key=lambda r: (r["name"], -1 if r["seed"] is None else r["seed"]))
    return rows


def folder_status(folder: Path) -> list[dict]:
    """Per run name, over its seeds: ``name``, ``seeds``, ``done`` (seeds whose status is done),
    ``episodes_min``/``episodes_max`` (episodes done), ``episodes`` (budget),
    ``success100_mean``, ``no_updates`` (seeds whose run made none yet) and ``runs``."""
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
                "runs": runs,
            }
        )
    return out


def _seeds_text(seeds: list) -> str:
    return ", ".join("-" if s is None else str(s) for s in seeds) or "-"


def status_markdown(summary: list[dict]) -> str:
    """``folder_status`` as a Markdown table, one line per run name."""
    lines = [
        "| run | seeds | done | episodes done (budget) | last-100 success (mean) | "
        "seeds without updates |",
        "|---|---|---|---|---|---|",
    ]
    for s in summary:
        lo, hi = s["episodes_min"], s["episodes_max"]
        eps = f"{lo}" if lo == hi else f"{lo}-{hi}"
        budget = "?" if s["episodes"] is None else str(s["episodes"])
        succ = "-" if s["success100_mean"] is None else f"{100 * s['success100_mean']:.0f}%"
        lines.append(
            f"| {s['name']} | {len(s['seeds'])} | {s['done']}/{len(s['seeds'])} | "
            f"{eps} ({budget}) | {succ} | {_seeds_text(s['no_updates'])} |"
        )
    return "\n".join(lines) + "\n"
