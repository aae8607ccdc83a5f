"""``uavmj reproduce``: the paper's results table over training seeds, beside the paper's.

Without ``--shipped`` it trains the curriculum for ``--seeds`` (default 0-9) into
``--runs/seed_<k>/`` exactly as ``uavmj curriculum --seeds`` does (one group of seeds per CPU,
``--procs N``: N groups, each one process; the group checkpoints in ``RUNS/groups/<group>/``,
the grouping in ``RUNS/groups.json``; rerunning the same command resumes), or, with
``--no-train``, evaluates what is there; with ``--shipped`` it flies the policies in
``uavmj/assets/policies`` (one seed's). Every row is evaluated for every seed on the same
``--episodes`` results layouts; ``results.json``, ``results.md`` and the figures go to
``--out``. ``--ship`` then copies the representative seed's policies (the median
seed of stage-3 transfer, or ``--ship-seed``) with their provenance into the package's
``assets/policies`` (:mod:`uavmj.experiments.reproduce` and :mod:`uavmj.experiments.ship`, the
protocol in :mod:`uavmj.experiments.protocol`).

``--algo td3`` (or any one-side algorithm of the registry) reads a curriculum whose stages 1-3
that algorithm trained (``uavmj sweep --algo td3``; the duel stays MADDPG's) and writes its
rows as the block "beyond: td3 recipe" (ids ``td3_stage1``, ...) into ``--out``: give it an
``--out`` of its own, beside the paper's ``results/``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uavmj.agents.algorithms import default_algorithm
from uavmj.agents.curriculum import curriculum_specs
from uavmj.agents.presets import build_config
from uavmj.cli.curriculum import curriculum_groups
from uavmj.cli.errors import (
    UsageError,
    add_quiet,
    check_distinct,
    check_in_paths,
    check_out_dir,
    count_int,
    positive_int,
    seed_int,
)
from uavmj.cli.train import add_algo_argument, check_resources, report, seed_range
from uavmj.experiments.groups import GroupRunner
from uavmj.experiments.reproduce import DEFAULT_SEEDS, reproduce
from uavmj.experiments.ship import representative_seed, ship

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``uavmj reproduce``."""
    p.add_argument("--shipped", action="store_true", help="fly the shipped policies (one seed)")
    p.add_argument(
        "--runs", default="runs/reproduce", help="multi-seed curriculum folder (seed_<k>/<run>/)"
    )
    p.add_argument("--out", default="results", help="results directory")
    p.add_argument(
        "--seeds",
        type=seed_range,
        default=None,
        metavar="RANGE",
        help="training seeds (default 0-9 when training; all of --runs with --no-train)",
    )
    p.add_argument(
        "--episodes",
        type=count_int,
        default=10_000,
        help="Monte Carlo episodes per row and seed",
    )
    p.add_argument(
        "--train-episodes", type=positive_int, default=None, help="episodes per training run"
    )
    p.add_argument("--preset", choices=("paper", "tuned"), default="paper")
    add_algo_argument(p)
    p.add_argument("--model", choices=("kinematic", "dynamic"), default=None)
    p.add_argument(
        "--no-train",
        action="store_true",
        help="evaluate the curriculum already in --runs without training",
    )
    p.add_argument(
        "--finetune",
        action="store_true",
        help="also train the fine-tuning runs (the 'beyond the paper' rows)",
    )
    p.add_argument(
        "--ship",
        action="store_true",
        help="copy one seed's policies of --runs, with provenance, into assets/policies",
    )
    p.add_argument(
        "--ship-seed",
        type=seed_int,
        default=None,
        help="the seed --ship copies (default: the median seed of stage-3 transfer)",
    )
    p.add_argument(
        "--procs",
        type=positive_int,
        metavar="N",
        help="when training: cut the seeds into N groups, each trained by its own process, as "
        "uavmj curriculum --procs does (default: one per CPU, at most one per seed; 1: all in "
        "this process); a resume keeps the grouping it was begun with (RUNS/groups.json)",
    )
    add_quiet(p)


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj reproduce``; errors are reported by :func:`uavmj.cli.main`."""
    train = not args.shipped and not args.no_train
    if args.algo != default_algorithm(False):
        clash = [f for f, on in (("--shipped", args.shipped), ("--finetune", args.finetune),
                                 ("--ship", args.ship)) if on]  # fmt: skip
        if clash:
            raise UsageError(
                f"--algo {args.algo} does not go with {clash[0]}: the shipped policies and the "
                f"fine-tuning runs are the paper recipe's ({default_algorithm(False)})"
            )
    if args.procs is not None and not train:
        flag = "--shipped" if args.shipped else "--no-train"
        raise UsageError(f"--procs {args.procs} trains: it does not go with {flag}")
    check_out_dir(args.out, "--out")
    check_in_paths({"--runs": args.runs})
    if not args.shipped:
        check_out_dir(args.runs, "--runs")
        check_distinct({"--out": args.out}, {"--runs": args.runs})
    train_fn = None
    if train:
        seeds = args.seeds if args.seeds is not None else DEFAULT_SEEDS
        config = build_config(args.preset, episodes=args.train_episodes)
        specs = curriculum_specs(
            Path(args.runs), config, seeds=tuple(seeds), finetune=args.finetune
        )
        check_resources(specs, Path(args.runs), "reproduce")
        train_fn = GroupRunner(args.runs, curriculum_groups(Path(args.runs), seeds, args.procs))
    result = reproduce(
        Path(args.out),
        shipped=args.shipped,
        runs=Path(args.runs),
        episodes=args.episodes,
        seeds=args.seeds,
        model=args.model,
        preset=args.preset,
        train_episodes=args.train_episodes,
        train=not args.no_train,
        finetune=args.finetune,
        progress=not args.quiet,
        train_fn=train_fn,
        on_result=lambda name, r: print(f"[{name}] " + report(r), flush=True),
        algo=args.algo,
    )
    if args.ship and not args.shipped:
        seed = args.ship_seed if args.ship_seed is not None else representative_seed(result)
        written = ship(Path(args.runs), seed=seed)
        print(f"shipped seed {seed}'s {len(written)} policies to {written[0].parent}")
    print(f"wrote {Path(args.out) / 'results.md'}")
    print(json.dumps({r["id"]: round(100 * r["mean"], 2) for r in result["rows"]}))
    return 0
