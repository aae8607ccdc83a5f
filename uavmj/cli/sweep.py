"""``uavmj sweep``: the curriculum over many seeds, each (group of seeds, run) a Ray task.

Example::

    uavmj sweep --seeds 0-9 --runs curriculum --out sweeps/paper10 --preset paper
    uavmj sweep --seeds 0,3,5 --runs stage1,stage2 --out sweeps/s12 --address auto
    uavmj sweep --seeds 6-15 --algo td3 --out sweeps/td3_10    # stages 1-3 by TD3

Groups (one per CPU by default, ``--group-size N`` to cap them), scheduling and the folder
layout: :mod:`uavmj.experiments.sweep_plan`; running and resuming: :mod:`uavmj.experiments.sweep`.
Exit status 1 when a job of the requested seeds and runs did not finish.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavmj.agents.curriculum import curriculum_specs
from uavmj.agents.presets import build_config
from uavmj.cli.errors import (
    MAX_EPISODES,
    check_in_paths,
    check_out_dir,
    int_in_range,
    positive_int,
    seed_int,
)
from uavmj.cli.train import add_algo_argument, add_config_arguments, check_resources, seed_range
from uavmj.experiments.distributed import check_address
from uavmj.experiments.seeds import SweepError
from uavmj.experiments.sweep import run_sweep
from uavmj.experiments.sweep_plan import DEFAULT_EVAL_SEED, parse_runs

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uavmj sweep``."""
    parser.add_argument("--out", required=True, type=Path, help="sweep folder, e.g. sweeps/NAME")
    parser.add_argument(
        "--seeds",
        type=seed_range,
        default=(0,),
        help="seeds: 0-9, 0,3,5, 4 or a mixture (default 0)",
    )
    parser.add_argument(
        "--runs",
        default="curriculum",
        help="'curriculum' (all five runs) or a comma list of stage1, stage2, stage3_transfer, "
        "stage3_scratch, maddpg (default curriculum)",
    )
    add_algo_argument(parser)
    r = parser.add_argument_group("where the jobs run")
    r.add_argument(
        "--address",
        help="Ray cluster: auto, ray://HOST:PORT or HOST:PORT (default: a new local instance "
        "sized to this machine)",
    )
    r.add_argument(
        "--num-cpus",
        type=positive_int,
        help="CPUs of the local instance, one group of seeds each (default: this machine's)",
    )
    r.add_argument(
        "--no-ray", action="store_true", help="run the jobs one after another in this process"
    )
    r.add_argument(
        "--group-size",
        type=positive_int,
        metavar="N",
        help="at most N seeds per group, each group one task per run trained in one process "
        "(default: the seeds split evenly over the CPUs, or the size the folder recorded)",
    )
    add_config_arguments(parser)
    e = parser.add_argument_group("evaluation of each run after training")
    e.add_argument(
        "--eval-episodes",
        type=int_in_range(0, MAX_EPISODES),
        default=0,
        metavar="N",
        help="Monte Carlo episodes per run into its eval.json (default 0: none)",
    )
    e.add_argument(
        "--eval-seed",
        type=seed_int,
        default=DEFAULT_EVAL_SEED,
        help=f"layout seed of every evaluation (default {DEFAULT_EVAL_SEED})",
    )
    e.add_argument(
        "--eval-backend", choices=("single", "batch"), default="batch", help="default batch"
    )


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj sweep``; errors are reported by :func:`uavmj.cli.main` (one line, exit 2/1)."""
    seeds = list(args.seeds)
    runs = parse_runs(args.runs)
    if args.no_ray and args.address:
        raise SweepError("--no-ray and --address exclude each other")
    check_out_dir(args.out, "--out")
    check_in_paths({"--config": args.config})
    check_address(args.address)
    config = build_config(
        args.preset, args.config, args.set, model=args.model, episodes=args.episodes
    )
    specs = [s for s in curriculum_specs(args.out, config, seeds=tuple(seeds)) if s.name in runs]
    check_resources(specs, args.out, "sweep", memory=not args.address)
    manifest = run_sweep(
        args.out,
        config,
        seeds,
        runs,
        preset=args.preset,
        algo=args.algo,
        address=args.address,
        use_ray=False if args.no_ray else None,
        num_cpus=args.num_cpus,
        group_size=args.group_size,
        eval_episodes=args.eval_episodes,
        eval_seed=args.eval_seed,
        eval_backend=args.eval_backend,
        log=lambda line: print(line, flush=True),
    )
    wanted = manifest["sessions"][-1]["planned"]
    bad = {k: manifest["jobs"][k] for k in wanted if manifest["jobs"][k].get("status") != "done"}
    for key, job in sorted(bad.items()):
        print(f"  {key}: {job.get('status')} {job.get('error', '')}".rstrip(), file=sys.stderr)
    return 1 if bad else 0
