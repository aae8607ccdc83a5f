"""``uavmj curriculum``: the five runs of the transfer curriculum under one directory.

Example::

    uavmj curriculum --out runs/ --episodes 1500 --preset paper

Runs ``stage1``, ``stage2``, ``stage3_transfer``, ``stage3_scratch`` and ``maddpg`` in order
(see :mod:`uavmj.agents.curriculum`); each resumes from its checkpoint if present and is skipped
if finished, so the same command continues an interrupted curriculum.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavmj.agents.curriculum import ALL_RUN_NAMES, run_curriculum
from uavmj.cli.train import (
    USER_ERRORS,
    add_common_arguments,
    config_from_args,
    eval_options,
    report,
)

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="parent directory of the runs")
    parser.add_argument(
        "--only",
        metavar="NAMES",
        help="comma-separated subset of " + ", ".join(ALL_RUN_NAMES) + " (their inputs must exist)",
    )
    parser.add_argument(
        "--finetune",
        action="store_true",
        help="after the five runs, fine-tune stage1 and both stage3 runs (how the shipped "
        "policies were made; see uavmj.agents.curriculum)",
    )
    add_common_arguments(parser, resume=False)


def run(args: argparse.Namespace) -> int:
    only = tuple(x.strip() for x in args.only.split(",")) if args.only else None
    try:
        config = config_from_args(args)
        run_curriculum(
            args.out,
            config,
            seed=args.seed,
            only=only,
            finetune=args.finetune,
            on_result=lambda name, result: print(f"[{name}] " + report(result), flush=True),
            threads=args.threads,
            progress=not args.no_progress,
            tensorboard=args.tensorboard,
            preset=args.preset,
            **eval_options(args),
        )
    except USER_ERRORS as e:
        print(f"uavmj curriculum: error: {e}", file=sys.stderr)
        return 2
    return 0
