"""``uavmj robustness``: the policies under slower actuators and a noisy lidar, and sim-to-sim.

Examples::

    uavmj robustness --shipped --out results/robustness
    uavmj robustness --runs sweeps/paper16 --episodes 2000 --out results/robustness
    uavmj robustness --runs sweeps/paper16 --dynamic-runs sweeps/dynamic5 --out results/s2s

The conditions and rows are those of :mod:`uavmj.experiments.robustness`; every cell flies the
results layouts of ``uavmj reproduce`` and is cached under ``--out``, so an interrupted call
resumes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.cli.errors import (
    UsageError,
    add_quiet,
    check_distinct,
    check_in_paths,
    check_out_dir,
    count_int,
)
from uavmj.experiments.robustness import CONDITIONS, ROBUST_ROWS, robustness, sim_to_sim

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``uavmj robustness``."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--shipped", action="store_true", help="the shipped policies (one seed)")
    src.add_argument("--runs", type=Path, help="a multi-seed curriculum folder (seed_<k>/<run>/)")
    p.add_argument(
        "--dynamic-runs",
        type=Path,
        help="with --runs (trained on the kinematic model): a curriculum trained on the dynamic "
        "model; writes the sim-to-sim table too",
    )
    p.add_argument(
        "--sim-to-sim-only",
        action="store_true",
        help="with --dynamic-runs: write only the sim-to-sim table, not the robustness one",
    )
    p.add_argument("--out", type=Path, default=Path("results/robustness"))
    p.add_argument("--episodes", type=count_int, default=2000, help="episodes per cell, seed")
    p.add_argument(
        "--conditions",
        metavar="NAMES",
        help="comma-separated subset of " + ", ".join(c.name for c in CONDITIONS),
    )
    p.add_argument(
        "--rows",
        metavar="NAMES",
        help="comma-separated subset of the rows " + ", ".join(ROBUST_ROWS) + " (default all)",
    )
    add_quiet(p)


def _subset(flag: str, text: str, allowed) -> tuple[str, ...]:
    """The comma-separated names of ``text``, each one of ``allowed`` (else a usage error)."""
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        raise UsageError(
            f"{flag} {text}: unknown {', '.join(unknown) or '(none given)'};"
            f" one of {', '.join(allowed)}"
        )
    return names


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj robustness``; errors are reported by :func:`uavmj.cli.main`."""
    check_in_paths({"--runs": args.runs, "--dynamic-runs": args.dynamic_runs})
    check_out_dir(args.out, "--out")
    check_distinct({"--out": args.out}, {"--runs": args.runs, "--dynamic-runs": args.dynamic_runs})
    known = {c.name: c for c in CONDITIONS}
    conditions = CONDITIONS
    if args.conditions:
        conditions = tuple(known[n] for n in _subset("--conditions", args.conditions, known))
    rows = _subset("--rows", args.rows, ROBUST_ROWS) if args.rows else ROBUST_ROWS
    if args.dynamic_runs is not None and args.runs is None:
        raise UsageError("--dynamic-runs needs --runs (the kinematic-trained curriculum)")
    if args.sim_to_sim_only and args.dynamic_runs is None:
        raise UsageError("--sim-to-sim-only needs --dynamic-runs (and --runs)")
    if not args.sim_to_sim_only:
        robustness(
            args.out,
            runs=args.runs,
            episodes=args.episodes,
            conditions=conditions,
            rows=rows,
            progress=not args.quiet,
        )
        print(f"wrote {args.out / 'robustness.md'}")
    if args.dynamic_runs is not None:
        sim_to_sim(
            args.out,
            kinematic_runs=args.runs,
            dynamic_runs=args.dynamic_runs,
            episodes=args.episodes,
            rows=rows,
            progress=not args.quiet,
        )
        print(f"wrote {args.out / 'sim_to_sim.md'}")
    return 0
