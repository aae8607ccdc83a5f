"""``uavmj status``: where the training runs under a folder stand.

Example::

    uavmj status sweeps/p16
    uavmj status sweeps/team8 --seeds

One line per run name over its seeds (episodes done against the budget, finished seeds, the
last-100 success share, seeds whose run has made no update yet, training time so far and a
rough estimate of the time left); ``--seeds`` adds one line per seed and run; ``--json`` writes
it all (:mod:`uavmj.experiments.status`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.cli.errors import JSON_SUFFIXES, UsageError, check_in_paths, check_out_file
from uavmj.experiments.status import duration_text, folder_status, status_markdown
from uavmj.sim.atomic import atomic_write_json

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``uavmj status``."""
    p.add_argument("folder", type=Path, help="a curriculum, sweep, team folder or one run")
    p.add_argument("--seeds", action="store_true", help="also one line per seed and run")
    p.add_argument("--json", type=Path, help="write the status here")


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj status``; errors are reported by :func:`uavmj.cli.main`."""
    check_in_paths({"folder": args.folder})
    if not args.folder.is_dir():
        raise UsageError(f"folder: {args.folder} is not a folder")
    check_out_file(args.json, "--json", JSON_SUFFIXES)
    summary = folder_status(args.folder)
    print(status_markdown(summary), end="")
    if args.seeds:
        print()
        print(
            "| run | seed | status | episodes done | updates | last-100 success | training time |"
        )
        print("|---|---|---|---|---|---|---|")
        for s in summary:
            for r in s["runs"]:
                succ = "-" if r["success100"] is None else f"{100 * r['success100']:.0f}%"
                print(
                    f"| {r['name']} | {r['seed']} | {r['status']} | {r['episodes_done']}"
                    f"/{r['episodes'] or '?'} | {r['updates'] if r['updates'] is not None else '-'}"
                    f" | {succ} | {duration_text(r['wall_s'])} |"
                )
    if args.json:
        atomic_write_json(args.json, {"folder": str(args.folder), "runs": summary})
        print(f"wrote {args.json}")
    return 0
