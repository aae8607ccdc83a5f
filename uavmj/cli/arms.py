"""``uavmj arms``: learning arms compared over seeds on stage 1, under the protocol.

Example (issue 28's stage-1 arms on seeds 6-15; the paper arm is k10's stage 1)::

    uavmj arms --arm ddpg_paper=ddpg:sweeps/k10:stage1 \\
        --arm ddpg_tuned=ddpg:sweeps/alg/stage1_ddpg_tuned \\
        --arm td3=td3:sweeps/alg/stage1_td3 --arm sac=sac:sweeps/alg/stage1_sac \\
        --baseline ddpg_paper --out results/algorithms

Each ``--arm ID=ALGO:FOLDER[:RUN]`` names a folder of ``seed_<k>/`` run folders (``RUN``: the
run inside each, for a curriculum folder). Every seed's last ``policy.pt`` flies the same
results layouts; ``OUT/results.json`` and ``OUT/profile.png`` hold the rows
(:mod:`uavmj.experiments.arms`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.agents.algorithms import ALGORITHMS
from uavmj.cli.errors import UsageError, add_quiet, check_distinct, check_out_dir, int_in_range
from uavmj.experiments.arms import LAYOUTS, compare_arms
from uavmj.experiments.fmt import pct

__all__ = ["add_arm_argument", "add_arguments", "parse_arm", "parse_arms", "run"]


def parse_arm(text: str) -> dict:
    """``ID=ALGO:FOLDER[:RUN]`` -> ``{"id", "algo", "folder", "run"}``; a :class:`UsageError`
    names what is wrong."""
    arm_id, eq, rest = text.partition("=")
    parts = rest.split(":")
    if not eq or not arm_id or len(parts) not in (2, 3) or not all(parts[:2]):
        raise UsageError(f"--arm {text!r}: give ID=ALGO:FOLDER or ID=ALGO:FOLDER:RUN, see --help")
    algo, folder = parts[0], Path(parts[1])
    if algo not in ALGORITHMS:
        raise UsageError(f"--arm {text!r}: algo {algo!r} is not one of {', '.join(ALGORITHMS)}")
    if not folder.is_dir():
        raise UsageError(f"--arm {text!r}: {folder} is not a folder")
    return {
        "id": arm_id,
        "algo": algo,
        "folder": folder,
        "run": parts[2] if len(parts) > 2 else None,
    }


def add_arm_argument(parser: argparse.ArgumentParser) -> None:
    """``--arm ID=ALGO:FOLDER[:RUN]``, repeatable (``arms`` and ``loops``)."""
    parser.add_argument(
        "--arm",
        action="append",
        required=True,
        metavar="ID=ALGO:FOLDER[:RUN]",
        help="an arm: its id, its algorithm and its folder of seed_<k>/ runs (repeatable)",
    )


def parse_arms(texts: list[str]) -> list[dict]:
    """Every ``--arm``, parsed (:func:`parse_arm`), their ids distinct."""
    arms = [parse_arm(a) for a in texts]
    ids = [a["id"] for a in arms]
    if len(set(ids)) != len(ids):
        raise UsageError(f"--arm: the ids {ids} repeat; give each arm its own")
    return arms


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_arm_argument(parser)
    parser.add_argument("--baseline", help="the arm the probability of improvement is against")
    parser.add_argument(
        "--episodes",
        type=int_in_range(1, 10**6),
        default=10_000,
        help="results layouts per seed (default 10000)",
    )
    parser.add_argument(
        "--layouts",
        choices=LAYOUTS,
        default="results",
        help="results (what is reported, default) or selection: the selection stream, to pick "
        "an arm without looking at the results layouts",
    )
    parser.add_argument("--out", required=True, type=Path, help="results folder")
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    arms = parse_arms(args.arm)
    ids = [a["id"] for a in arms]
    if args.baseline is not None and args.baseline not in ids:
        raise UsageError(f"--baseline {args.baseline!r} is not an arm id: one of {', '.join(ids)}")
    check_out_dir(args.out, "--out")
    check_distinct({"--out": args.out}, {f"--arm {a['id']}": a["folder"] for a in arms})
    res = compare_arms(
        arms,
        args.out,
        episodes=args.episodes,
        baseline=args.baseline,
        layouts=args.layouts,
        progress=not args.quiet,
    )
    for row in res["rows"]:
        line = f"{row['id']} ({row['algo']}, {len(row['seeds'])} seeds): mean {pct(row['mean'])}"
        line += f", IQM {pct(row['iqm'])}, below 90%: {row['dead_or_weak']}"
        if "p_improvement" in row:
            line += f", P(improvement over {args.baseline}) {row['p_improvement']:.2f}"
        print(line)
    print(f"wrote {args.out / 'results.json'} and {args.out / 'profile.png'}")
    return 0
