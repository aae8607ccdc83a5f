"""``uavmj reproduce``: the paper's results table, rebuilt from our policies, beside the paper's.

Without ``--shipped`` it first runs the whole curriculum into ``--runs``; with ``--shipped`` it
uses the policies in ``uavmj/assets/policies``. Then it evaluates every row with ``--episodes``
Monte Carlo episodes and writes ``results.json``, ``results.md`` and the figures into ``--out``.
``--ship`` copies a finished curriculum's policies into the package's ``assets/policies``
(:mod:`uavmj.experiments.reproduce`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uavmj.cli.errors import check_out_dir, positive_int
from uavmj.experiments.reproduce import SHIPPED, reproduce, ship

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``uavmj reproduce``."""
    p.add_argument("--shipped", action="store_true", help="reuse the shipped policies")
    p.add_argument("--runs", default="runs/reproduce", help="curriculum directory (trained)")
    p.add_argument("--out", default="results", help="results directory")
    p.add_argument(
        "--episodes", type=positive_int, default=10_000, help="Monte Carlo episodes per row"
    )
    p.add_argument(
        "--train-episodes", type=positive_int, default=None, help="episodes per training run"
    )
    p.add_argument("--preset", choices=("paper", "tuned"), default="paper")
    p.add_argument("--model", choices=("kinematic", "dynamic"), default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--no-train",
        action="store_true",
        help="evaluate the curriculum already in --runs without training",
    )
    p.add_argument(
        "--ship",
        action="store_true",
        help="copy the trained policies of --runs into the package's assets/policies",
    )
    p.add_argument(
        "--no-finetune",
        action="store_true",
        help="train the five curriculum runs only (the shipped policies were fine-tuned after "
        "them: uavmj curriculum --finetune)",
    )
    p.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj reproduce``; errors are reported by :func:`uavmj.cli.main`."""
    check_out_dir(args.out, "--out")
    if not args.shipped:
        check_out_dir(args.runs, "--runs")
    result = reproduce(
        Path(args.out),
        shipped=args.shipped,
        runs=Path(args.runs),
        episodes=args.episodes,
        seed=args.seed,
        model=args.model,
        preset=args.preset,
        train_episodes=args.train_episodes,
        train=not args.no_train,
        finetune=not args.no_finetune,
        progress=not args.quiet,
    )
    if args.ship and not args.shipped:
        per_policy = {}
        for row in result["rows"]:
            for key in ("attacker", "defender"):
                name = row[key]
                if name in SHIPPED and SHIPPED[name][2] == row["side"]:
                    per_policy.setdefault(name, row["evaluation"])
        written = ship(Path(args.runs), evaluations=per_policy)
        print(f"shipped {len(written)} policies to {written[0].parent}")
    print(f"wrote {Path(args.out) / 'results.md'}")
    print(json.dumps({r["id"]: round(100 * r["rate"], 2) for r in result["rows"]}))
    return 0
