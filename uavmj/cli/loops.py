"""``uavmj loops``: why stage-1 attackers time out: loops, turns away, detours.

Example (the stage-1 arms of issue 28)::

    uavmj loops --arm ddpg_paper=ddpg:sweeps/k10:stage1 --arm td3=td3:sweeps/alg/stage1_td3 \\
        --episodes 1000 --traces 50 --out results/algorithms/loops

Each seed's last ``policy.pt`` flies ``--episodes`` results layouts; up to ``--traces`` of its
timeouts are flown again step by step and classified (:mod:`uavmj.experiments.loops`).
``OUT/loops.json`` holds the counts per seed and per arm, ``OUT/loops.png`` a few of the lost
episodes of each arm.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.cli.arms import add_arm_argument, parse_arms
from uavmj.cli.errors import add_quiet, check_out_dir, int_in_range
from uavmj.experiments.loops import write_loop_study

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_arm_argument(parser)
    parser.add_argument(
        "--episodes",
        type=int_in_range(1, 10**5),
        default=1000,
        help="results layouts flown per seed (default 1000)",
    )
    parser.add_argument(
        "--traces",
        type=int_in_range(1, 10**4),
        default=50,
        help="timeouts per seed flown again step by step (default 50)",
    )
    parser.add_argument("--out", required=True, type=Path, help="results folder")
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    arms = parse_arms(args.arm)
    check_out_dir(args.out, "--out")
    res = write_loop_study(
        arms, args.out, episodes=args.episodes, traces=args.traces, progress=not args.quiet
    )
    for arm in res["arms"]:
        c, n = arm["classes"], max(arm["traced"], 1)
        print(
            f"{arm['id']}: {arm['timeouts']} timeouts in {arm['episodes']} episodes; of "
            f"{arm['traced']} traced: loop {c['loop'] / n:.0%}, turned away "
            f"{c['turned_away'] / n:.0%}, detour {c['detour'] / n:.0%}; the scripted pilot "
            f"wins {arm['pilot_wins_traced'] / n:.0%} of those layouts"
        )
    print(f"wrote {args.out / 'loops.json'} and {args.out / 'loops.png'}")
    return 0
