"""``uavmj defence``: what a defender's losses are made of (issue 30, part 5).

Example (the defenders of the stage-3 table, against the shipped stage-3 attacker)::

    uavmj defence --stage stage3 --attacker shipped:stage3_transfer_attacker \\
        --defender pursuit=heuristic --defender ddpg=shipped:stage2_defender \\
        --defender guard=scripted:guard --defender pn=scripted:pn --out results/defence/anatomy

Every defender flies the same first ``--episodes`` results layouts in the single task;
``OUT/defence.json`` holds per defender how the attacker's wins end (the early end, the target
reached, a defender's crash), where the interceptions happen (the attacker's distance from the
target's centre) and the near misses (:mod:`uavmj.experiments.defence`).

The defence block of the results (issue 30, part 3; :mod:`uavmj.experiments.defence_rows`)::

    uavmj defence --runs sweeps/R10 --team sweeps/R10team --out results/defence

reads a curriculum whose stage 2 trained with the radar and the ``uavmj team --kinds
shared,guard,pn --set observation.radar=defender`` experiment on it, evaluates the radar
stage-2 defender on ``--episodes`` results layouts (default 10,000) and writes
``OUT/results.json`` and ``OUT/results.md`` with the rows, the paired contrasts and the targets.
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
    int_in_range,
)
from uavmj.experiments.defence import loss_anatomy
from uavmj.experiments.defence_rows import defence_results
from uavmj.experiments.fmt import pct
from uavmj.tasks.stages import STAGES

__all__ = ["add_arguments", "run"]

#: the stages with a defender and an attacker to judge against
DUEL_STAGES = tuple(s for s in STAGES if s != "stage1")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stage", choices=DUEL_STAGES, default="stage3")
    parser.add_argument("--attacker", help="the frozen attacker's SPEC")
    parser.add_argument(
        "--defender",
        action="append",
        metavar="ID=SPEC",
        help="a defender: its id and SPEC (repeatable)",
    )
    parser.add_argument(
        "--runs",
        type=Path,
        help="the defence block instead: a curriculum whose stage 2 trained with the radar",
    )
    parser.add_argument(
        "--team", type=Path, help="with --runs: the radar uavmj team experiment on it"
    )
    parser.add_argument(
        "--episodes",
        type=int_in_range(1, 100_000),
        help="results layouts per defender (default 300; with --runs 10000)",
    )
    parser.add_argument("--out", required=True, type=Path, help="results folder")
    add_quiet(parser)


def _defenders(texts: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for text in texts:
        name, eq, spec = text.partition("=")
        if not eq or not name or not spec:
            raise UsageError(f"--defender {text!r}: give ID=SPEC, see --help")
        if name in out:
            raise UsageError(f"--defender: the id {name!r} repeats; give each defender its own")
        out[name] = spec
    return out


def _block(args: argparse.Namespace) -> int:
    if args.attacker or args.defender:
        raise UsageError("--runs builds the defence block: leave out --attacker and --defender")
    if args.team is None:
        raise UsageError("--runs needs --team: the uavmj team experiment on that curriculum")
    check_in_paths({"--runs": args.runs, "--team": args.team})
    check_out_dir(args.out, "--out")
    check_distinct({"--out": args.out}, {"--runs": args.runs, "--team": args.team})
    for flag, path in (("--runs", args.runs), ("--team", args.team)):
        if not path.is_dir():
            raise UsageError(f"{flag} {path}: no such folder")
    res = defence_results(args.runs, args.team, args.out, episodes=args.episodes or 10_000,
                          progress=not args.quiet)  # fmt: skip
    print((args.out / "results.md").read_text(), end="")
    print(f"wrote {args.out / 'results.json'} ({len(res['rows'])} rows)")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.runs is not None:
        return _block(args)
    if args.team is not None:
        raise UsageError("--team goes with --runs (the defence block)")
    if not args.attacker or not args.defender:
        raise UsageError(
            "give --attacker and --defender ID=SPEC (what the losses are made of), or --runs "
            "and --team (the defence block)"
        )
    defenders = _defenders(args.defender)
    check_out_dir(args.out, "--out")
    res = loss_anatomy(
        args.stage,
        args.attacker,
        defenders,
        args.out,
        episodes=args.episodes or 300,
        progress=not args.quiet,
    )
    for row in res["rows"]:
        wins = row["attacker_wins"]
        q = row["intercept_to_target_km"]
        where = f"; median interception {q['0.5']:.1f} km from the target" if q else ""
        print(
            f"{row['id']}: defender wins {pct(row['defender_win_rate'])}; attacker wins by the "
            f"early end {wins['attacker_passed_defender']}, target reached "
            f"{wins['target_reached']}, defender crashes "
            f"{wins['defender_hit_obstacle'] + wins['defender_out_of_bounds']}; near misses "
            f"{row['near_misses']}{where}"
        )
    print(f"wrote {args.out / 'defence.json'}")
    return 0
