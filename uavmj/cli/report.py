"""``uavmj report SWEEP``: per arm, means and 95% intervals over the seeds of a sweep.

Example::

    uavmj report sweeps/paper10 --threshold 0.9

Writes ``report.md`` (also printed), ``report.json`` and the PNGs into ``--out`` (default: the
sweep folder); what they hold: :mod:`uavmj.experiments.report`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.agents.runlog import EPISODE_LOG_ROWS
from uavmj.cli.errors import check_in_paths, check_out_dir, int_in_range
from uavmj.experiments.report import write_report

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uavmj report``."""
    parser.add_argument("sweep", type=Path, help="sweep folder (uavmj sweep --out)")
    parser.add_argument(
        "--threshold", type=float, default=0.9, help="success share for episodes-to-threshold"
    )
    parser.add_argument(
        "--window",
        type=int_in_range(1, EPISODE_LOG_ROWS),
        default=100,
        help=f"episodes of the moving window (default 100; at most {EPISODE_LOG_ROWS:.0e}, the "
        "longest run)",
    )
    parser.add_argument("--out", type=Path, help="where to write (default: the sweep folder)")
    parser.add_argument("--no-plots", action="store_true", help="tables only")


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj report``; errors are reported by :func:`uavmj.cli.main` (one line, exit 2)."""
    check_in_paths({"sweep": args.sweep})
    check_out_dir(args.out, "--out")
    rep = write_report(
        args.sweep,
        args.out,
        threshold=args.threshold,
        window=args.window,
        plots=not args.no_plots,
    )
    print(rep["markdown"], end="")
    where = args.out or args.sweep
    print(
        f"wrote {where / 'report.md'}, {where / 'report.json'}"
        + (f" and {len(rep['figures'])} figure(s)" if rep["figures"] else "")
    )
    return 0
