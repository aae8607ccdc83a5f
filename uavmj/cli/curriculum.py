"""``uavmj curriculum``: the five runs of the transfer curriculum under one directory.

Example::

    uavmj curriculum --out runs/ --episodes 1500 --preset paper

Runs ``stage1``, ``stage2``, ``stage3_transfer``, ``stage3_scratch`` and ``maddpg`` in order
(see :mod:`uavmj.agents.curriculum`); each resumes from its checkpoint if present and is skipped
if finished, so the same command continues an interrupted curriculum. ``--seeds 0-9`` trains
every run for all seeds into ``OUT/seed_<k>/<run>/``, as one group of seeds per CPU (``--procs
N``: N groups), each group one process (:mod:`uavmj.experiments.groups`): the group checkpoints
in ``OUT/groups/<group>/<run>/``, the grouping in ``OUT/groups.json``. With one group
(``--procs 1``) the checkpoints are ``OUT/groups/<run>/``; a curriculum keeps the grouping it
was begun with.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.agents.algorithms import algorithm, default_algorithm, single_algorithms
from uavmj.agents.curriculum import (
    ALL_RUN_NAMES,
    MAX_ROUNDS,
    curriculum_specs,
    run_curriculum,
    run_names,
)
from uavmj.cli.errors import UsageError, check_in_paths, check_out_dir, exit_status, int_in_range
from uavmj.cli.train import (
    add_common_arguments,
    check_resources,
    config_from_args,
    eval_options,
    report,
    seed_groups_of,
)
from uavmj.experiments.groups import GroupRunner
from uavmj.experiments.seeds import plan_groups

__all__ = ["RUN_NAMES_HELP", "add_arguments", "curriculum_groups", "run"]

#: the run names --only accepts (uavmj.agents.curriculum imports no torch at its top)
RUN_NAMES_HELP = ALL_RUN_NAMES


def one_process_files(out: str | Path, rounds: int = 3) -> list[Path]:
    """The group checkpoints of a curriculum begun in one process (``out/groups/<run>/``)."""
    names = ALL_RUN_NAMES + run_names(rounds=rounds) + run_names(rounds=rounds, pool=True)
    return [Path(out) / "groups" / name / "checkpoint.pt" for name in names]


def curriculum_groups(
    out: Path, seeds: tuple[int, ...], procs: int | None, *, rounds: int = 3
) -> list[tuple[int, ...]]:
    """The groups of seeds a curriculum of ``seeds`` in ``out`` is trained in, as ``uavmj
    curriculum`` plans them (:func:`uavmj.experiments.seeds.plan_groups`): the recorded
    grouping (``out/groups.json``), one group for a curriculum begun in one process, else
    ``procs`` groups (default one per CPU)."""
    return plan_groups(out, seeds, procs, one_process=one_process_files(out, rounds))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="parent directory of the runs")
    parser.add_argument(
        "--only",
        metavar="NAMES",
        help="comma-separated subset of "
        + ", ".join(RUN_NAMES_HELP)
        + " (their inputs must exist)",
    )
    parser.add_argument(
        "--algo",
        choices=single_algorithms(),
        default=default_algorithm(False),
        help="the algorithm of the one-side runs (stages 1-3 and the rounds; the duel is "
        f"{default_algorithm(True)}'s): "
        + "; ".join(f"{algorithm(a).name}: {algorithm(a).summary}" for a in single_algorithms())
        + f" (default {default_algorithm(False)})",
    )
    parser.add_argument(
        "--finetune",
        action="store_true",
        help="after the five runs, fine-tune stage1 and both stage3 runs (how the shipped "
        "policies were made; see uavmj.agents.curriculum)",
    )
    parser.add_argument(
        "--rounds",
        type=int_in_range(3, MAX_ROUNDS),
        default=3,
        metavar="R",
        help="alternating rounds (paper abstract): past stage 3 (round 3), round 4 retrains the "
        "defender against the stage-3 attacker (from the stage-2 defender), round 5 the "
        "attacker against that defender, ...: runs round4_defender, round5_attacker, ... "
        f"(default 3: the paper's curriculum; at most {MAX_ROUNDS})",
    )
    parser.add_argument(
        "--pool",
        action="store_true",
        help="with --rounds: every episode of a round past stage 3 faces one of all earlier "
        "rounds' opponents, drawn uniformly (runs round4_defender_pool, ...)",
    )
    add_common_arguments(parser, resume=False)
    parser.add_argument(
        "--extend",
        action="store_true",
        help="accept a changed ddpg.episodes (--episodes) for runs that resume: epsilon and "
        "sigma then decay over the new length (each new schedule is printed)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the curriculum; errors are reported by :func:`uavmj.cli.main` (one line, exit 2 / 1)."""
    if args.pool and args.rounds <= 3:
        raise UsageError(
            f"--pool needs --rounds 4 or more (got --rounds {args.rounds}): the pools are of "
            "the rounds past stage 3"
        )
    only = tuple(x.strip() for x in args.only.split(",") if x.strip()) if args.only else None
    if only is not None:
        names = run_names(finetune=args.finetune, rounds=args.rounds, pool=args.pool)
        unknown = [n for n in only if n not in names]
        if unknown or not only:
            raise UsageError(
                f"--only {args.only}: unknown run(s) {', '.join(unknown) or '(none given)'}; "
                f"one of {', '.join(names)}"
                + ("" if args.finetune else " (the *_finetune runs need --finetune)")
            )
    check_out_dir(args.out, "--out")
    check_in_paths({"--config": args.config})
    config = config_from_args(args)
    groups = seed_groups_of(args, one_process_files(args.out, args.rounds))
    try:
        specs = curriculum_specs(
            args.out,
            config,
            seed=args.seed,
            seeds=args.seeds,
            finetune=args.finetune,
            rounds=args.rounds,
            pool=args.pool,
            algo=args.algo,
        )
    except ValueError as e:
        if exit_status(e) is None:  # a plain ValueError: an --algo the runs do not take
            raise UsageError(f"--algo {args.algo}: {e}") from None
        raise
    check_resources([s for s in specs if only is None or s.name in only], args.out, "curriculum")
    run_curriculum(
        args.out,
        config,
        seed=args.seed,
        seeds=args.seeds,
        only=only,
        finetune=args.finetune,
        rounds=args.rounds,
        pool=args.pool,
        algo=args.algo,
        train_fn=GroupRunner(args.out, groups),
        on_result=lambda name, result: print(f"[{name}] " + report(result), flush=True),
        threads=args.threads,
        progress=not args.no_progress,
        tensorboard=args.tensorboard,
        preset=args.preset,
        extend=args.extend,
        **eval_options(args),
    )
    return 0
