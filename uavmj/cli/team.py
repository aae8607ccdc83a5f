"""``uavmj team``: several defenders against one attacker, over the seeds of a curriculum.

Example::

    uavmj curriculum --seeds 0-7 --out runs/c8          # stage2, stage3_transfer per seed
    uavmj team --runs runs/c8 --counts 1,2,3 --out results/team

Trains (or resumes, or skips when done) the defender teams of shared-parameter DDPG and MADDPG
and the attackers retrained against every team, each seed's from its own curriculum policies,
with the curriculum's settings (``RUNS/seed_<k>/stage3_transfer/config.toml``), then evaluates
the attacker's win rate against pursuit, 1v1-flown and team-trained defenders for each team
size on the results layouts (:mod:`uavmj.experiments.team`). ``--no-train`` only evaluates
what has finished training, and lists the cells whose runs have not (``not_trained``).
Writes ``OUT/team.json``, ``OUT/team.md`` and ``OUT/team.png``.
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
    positive_int,
)
from uavmj.cli.train import add_algo_argument, check_resources, seed_range
from uavmj.experiments.groups import GroupRunner
from uavmj.experiments.protocol import seed_dirs
from uavmj.experiments.seeds import plan_groups
from uavmj.experiments.team_kinds import DEFAULT_KINDS, KINDS, SCRIPTED
from uavmj.sim.names import MAX_DEFENDERS

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``uavmj team``."""
    p.add_argument("--runs", type=Path, required=True, help="multi-seed curriculum folder")
    p.add_argument("--out", type=Path, default=Path("results/team"))
    p.add_argument("--seeds", type=seed_range, metavar="RANGE", help="default: all in --runs")
    p.add_argument(
        "--counts",
        default="1,2,3",
        metavar="N,N",
        help=f"team sizes, each 1 to {MAX_DEFENDERS} (default 1,2,3)",
    )
    p.add_argument(
        "--kinds",
        default=",".join(DEFAULT_KINDS),
        metavar="K,K",
        help="defender teams, a subset of "
        + ", ".join(KINDS)
        + f" (default {','.join(DEFAULT_KINDS)}; "
        + ", ".join(f"{k}: {v}" for k, v in SCRIPTED.items() if k != "pursuit")
        + " on every defender)",
    )
    add_algo_argument(
        p, "the shared teams and the retrained attackers (the maddpg teams stay MADDPG's)"
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        metavar="N",
        help="training episodes of every run (default: the curriculum's ddpg.episodes)",
    )
    p.add_argument(
        "--eval-episodes", type=count_int, default=2000, help="results layouts per cell, seed"
    )
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override a setting of the curriculum's config (repeatable)",
    )
    p.add_argument(
        "--no-train",
        action="store_true",
        help="only evaluate the finished runs (cells of unfinished runs are listed, not flown)",
    )
    p.add_argument(
        "--procs",
        type=positive_int,
        metavar="N",
        help="groups of seeds, one process each (default: one per CPU)",
    )
    add_quiet(p)


def _list(text: str, flag: str, allowed) -> list:
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in allowed]
    if bad or not items or len(set(items)) != len(items):
        raise UsageError(
            f"{flag} {text}: give distinct values from " + ", ".join(str(a) for a in allowed)
        )
    return items


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj team``; errors are reported by :func:`uavmj.cli.main`."""
    # torch loads with uavmj.experiments.team: only when the command runs, not for --help
    from uavmj.experiments.team import team_experiment, team_runs

    counts = [
        int(x)
        for x in _list(args.counts, "--counts", [str(n) for n in range(1, MAX_DEFENDERS + 1)])
    ]
    kinds = _list(args.kinds, "--kinds", KINDS)
    check_in_paths({"--runs": args.runs})
    check_out_dir(args.out, "--out")
    check_distinct({"--out": args.out}, {"--runs": args.runs})
    if not args.runs.is_dir():
        raise UsageError(f"--runs {args.runs}: no such folder (a uavmj curriculum --seeds run)")
    seeds = list(args.seeds) if args.seeds else sorted(seed_dirs(args.runs))
    overrides = list(args.set)
    if args.episodes is not None:
        overrides.append(f"ddpg.episodes={args.episodes}")
    options = {}
    if not args.no_train:
        names = [r.name for r in team_runs(counts, kinds, args.algo)]
        one = [args.out / "groups" / n / "checkpoint.pt" for n in names]
        groups = plan_groups(args.out, seeds, args.procs, one_process=one)
        options["train_fn"] = GroupRunner(args.out, groups)
        options["check_specs"] = lambda specs: check_resources(specs, args.out, "team")
    result = team_experiment(
        args.runs,
        args.out,
        seeds=seeds,
        counts=counts,
        kinds=kinds,
        algo=args.algo,
        overrides=overrides,
        eval_episodes=args.eval_episodes,
        skip_training=args.no_train,
        progress=not args.quiet,
        **options,
    )
    if result.get("stopped"):
        print("stopped before every run finished: run the same command to resume")
        return 1
    print((args.out / "team.md").read_text(), end="")
    print(f"wrote {args.out / 'team.json'}, {args.out / 'team.md'} and {args.out / 'team.png'}")
    return 0
