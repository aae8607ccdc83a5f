"""``uavmj eval``: Monte Carlo evaluation of a policy pair (:mod:`uavmj.experiments.evaluation`).

Episode ``k`` of an evaluation with seed ``s`` flies the layout sampled from ``(s, k)`` or, with
``--scenarios FILE``, line ``k`` of the file (cycling); ``--address`` runs the episodes as Ray
tasks. Prints the summary and writes it with ``--json``.
"""

from __future__ import annotations

import argparse

from uavmj.cli.errors import (
    JSON_SUFFIXES,
    UsageError,
    add_quiet,
    check_distinct,
    check_in_paths,
    check_memory,
    check_out_file,
    count_int,
    positive_int,
    seed_int,
    warn_slow_substeps,
)
from uavmj.experiments.distributed import check_address
from uavmj.experiments.evaluation import (
    BATCH_SIZE,
    EPISODE_BYTES,
    WORLD_BYTES,
    evaluate,
    memory_bytes,
)
from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.config import load_config
from uavmj.sim.stats import format_summary
from uavmj.tasks.stages import ALL_TASKS, stage_spec

__all__ = ["add_arguments", "check_defender", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``uavmj eval``."""
    p.add_argument("--stage", choices=ALL_TASKS, default="stage1")
    p.add_argument(
        "--attacker",
        default="heuristic",
        help="policy.pt path, run dir, shipped:NAME or heuristic (default)",
    )
    p.add_argument(
        "--defender",
        default=None,
        help="as --attacker (default heuristic); not for stage1, where no defender flies",
    )
    p.add_argument("--episodes", type=count_int, default=1000)
    p.add_argument(
        "--model",
        choices=("kinematic", "dynamic"),
        default=None,
        help="UAV model (default: the config's, kinematic)",
    )
    p.add_argument("--seed", type=seed_int, default=0, help="layout seed, in [0, 2**32)")
    p.add_argument("--scenarios", help="JSON-lines scenario file; episode k uses line k")
    p.add_argument("--config", help="TOML config file")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. sim.max_steps=300 (repeatable)",
    )
    p.add_argument("--backend", choices=("batch", "single"), default="batch")
    p.add_argument(
        "--batch-size",
        type=positive_int,
        default=BATCH_SIZE,
        help="worlds stepped together (memory grows with it)",
    )
    p.add_argument(
        "--address",
        help="Ray address (auto, ray://HOST:PORT, local): run the episodes as Ray tasks "
        "(pip install uavmj[ray])",
    )
    p.add_argument("--chunks", type=positive_int, help="number of Ray tasks (default: 4 per CPU)")
    p.add_argument("--json", help="write the result JSON here (atomically)")
    add_quiet(p)


def check_defender(stage: str, defender, flag: str = "--defender") -> None:
    """A :class:`~uavmj.cli.errors.UsageError` if ``defender`` is given for a stage without one."""
    if defender is not None and "defender" not in stage_spec(stage).flying:
        raise UsageError(f"{flag} {defender}: no defender flies in {stage} (only the attacker)")


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj eval``; errors are reported by :func:`uavmj.cli.main`."""
    check_in_paths({"--scenarios": args.scenarios, "--config": args.config,
                    "--attacker": args.attacker, "--defender": args.defender})  # fmt: skip
    check_defender(args.stage, args.defender)
    check_out_file(args.json, "--json", JSON_SUFFIXES)
    check_distinct({"--json": args.json}, {"--scenarios": args.scenarios, "--config": args.config})
    check_address(args.address)
    worlds = min(args.episodes, args.batch_size) if args.backend == "batch" else 1
    if not args.address:  # a cluster's memory is not this machine's
        check_memory(
            memory_bytes(args.episodes, worlds),
            f"--episodes {args.episodes} ({EPISODE_BYTES} B each kept) in batches of {worlds} "
            f"worlds ({WORLD_BYTES} B each)",
        )
    config = load_config(args.config, args.set)
    steps = args.episodes * config.sim.max_steps
    warn_slow_substeps(config, "eval", steps, args.model, worlds)
    result = evaluate(
        args.stage,
        attacker=args.attacker,
        defender=args.defender,
        episodes=args.episodes,
        model=args.model,
        seed=args.seed,
        scenarios=args.scenarios,
        config=config,
        backend=args.backend,
        batch_size=args.batch_size,
        progress=not args.quiet,
        address=args.address,
        chunks=args.chunks,
    )
    title = f"{args.stage} on the {result['model']} model: attacker {result['attacker']}"
    if result["defender"]:
        title += f" vs defender {result['defender']}"
    print(title)
    print(format_summary(result))
    if args.json:
        atomic_write_json(args.json, result)
        print(f"wrote {args.json}")
    return 0
