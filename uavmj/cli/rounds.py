"""``uavmj rounds``: the round x round win-rate matrix of alternating rounds.

Example::

    uavmj curriculum --seeds 0-9 --rounds 6 --out runs/rounds
    uavmj rounds --runs runs/rounds --rounds 6 --out results/rounds

Every round's policy against every round of the other side, for every seed, on the results
layouts (:mod:`uavmj.experiments.rounds`); cells are cached under ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.agents.curriculum import MAX_ROUNDS
from uavmj.cli.errors import (
    add_quiet,
    check_distinct,
    check_in_paths,
    check_out_dir,
    count_int,
    int_in_range,
)
from uavmj.experiments.rounds import round_matrix

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``uavmj rounds``."""
    p.add_argument("--runs", type=Path, required=True, help="curriculum folder of the rounds")
    p.add_argument(
        "--rounds",
        type=int_in_range(2, MAX_ROUNDS),
        required=True,
        metavar="R",
        help="rounds to compare",
    )
    p.add_argument(
        "--pool",
        action="store_true",
        help="the rounds trained with --pool (round4_defender_pool...)",
    )
    p.add_argument("--out", type=Path, default=Path("results/rounds"))
    p.add_argument("--episodes", type=count_int, default=2000, help="episodes per cell, seed")
    add_quiet(p)


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj rounds``; errors are reported by :func:`uavmj.cli.main`."""
    check_in_paths({"--runs": args.runs})
    check_out_dir(args.out, "--out")
    check_distinct({"--out": args.out}, {"--runs": args.runs})
    round_matrix(
        args.out,
        runs=args.runs,
        rounds=args.rounds,
        pool=args.pool,
        episodes=args.episodes,
        progress=not args.quiet,
    )
    print(f"wrote {args.out / 'rounds.md'} and {args.out / 'rounds.png'}")
    return 0
