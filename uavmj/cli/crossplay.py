"""``uavmj crossplay``: the attacker win-rate matrix of attackers against defenders.

``uavmj crossplay --attackers A1,A2 --defenders D1,D2 --episodes 1000 [--models kinematic,dynamic]``

Each entry is ``LABEL=SPEC`` or a SPEC (path, run directory, ``shipped:NAME``, ``heuristic``);
the matrix is :func:`uavmj.experiments.crossplay.crossplay`, once per ``--models`` entry.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.cli.errors import (
    FIGURE_SUFFIXES,
    JSON_SUFFIXES,
    MD_SUFFIXES,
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
from uavmj.experiments.crossplay import crossplay, markdown_table
from uavmj.experiments.distributed import check_address
from uavmj.experiments.evaluation import BATCH_SIZE, EPISODE_BYTES, WORLD_BYTES, memory_bytes
from uavmj.experiments.plots import plot_crossplay
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.config import load_config

__all__ = ["add_arguments", "parse_entries", "run"]


def parse_entries(text: str | list[str], flag: str = "crossplay") -> list[tuple[str, str]]:
    """``"a=x.pt,b=heuristic"`` -> ``[("a", "x.pt"), ("b", "heuristic")]`` (labels optional);
    a :class:`~uavmj.cli.errors.UsageError` (a ValueError) for none or repeated labels."""
    items = text.split(",") if isinstance(text, str) else list(text)
    out = []
    for item in items:
        item = item.strip()
        if not item:
            continue
        label, sep, spec = item.partition("=")
        if sep and not (label.strip() and spec.strip()):
            raise UsageError(f"{flag}: {item!r} needs LABEL=SPEC with both parts")
        out.append((label.strip(), spec.strip()) if sep else (item, item))
    if not out:
        raise UsageError(f"{flag}: crossplay needs at least one attacker and one defender")
    labels = [label for label, _ in out]
    if len(set(labels)) != len(labels):
        raise UsageError(f"{flag}: crossplay labels must be unique, got {labels}")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``uavmj crossplay``."""
    p.add_argument("--attackers", required=True, help="comma list of LABEL=SPEC or SPEC")
    p.add_argument("--defenders", required=True, help="comma list of LABEL=SPEC or SPEC")
    p.add_argument("--episodes", type=count_int, default=1000, help="episodes per cell")
    p.add_argument(
        "--models",
        default=None,
        help="comma list of UAV models, e.g. kinematic,dynamic (default: config's)",
    )
    p.add_argument("--stage", choices=("duel", "stage3", "stage2"), default="duel")
    p.add_argument("--seed", type=seed_int, default=0, help="layout seed, in [0, 2**32)")
    p.add_argument("--scenarios", help="JSON-lines scenario file; episode k uses line k")
    p.add_argument("--config", help="TOML config file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--backend", choices=("batch", "single"), default="batch")
    p.add_argument(
        "--address",
        help="Ray address (local, auto, ray://HOST:PORT): each cell's episodes run as Ray tasks",
    )
    p.add_argument("--chunks", type=positive_int, help="Ray tasks per cell")
    p.add_argument("--json", help="write the matrices here")
    p.add_argument("--md", help="write markdown tables here")
    p.add_argument("--png", help="write the matrix figure here (one per model: suffixed)")
    add_quiet(p)


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj crossplay``; errors are reported by :func:`uavmj.cli.main`."""
    outputs = {"--json": args.json, "--md": args.md, "--png": args.png}
    for flag, suffixes in (("--json", JSON_SUFFIXES), ("--md", MD_SUFFIXES)):
        check_out_file(outputs[flag], flag, suffixes)
    check_out_file(args.png, "--png", FIGURE_SUFFIXES)
    check_distinct(outputs, {"--scenarios": args.scenarios, "--config": args.config})
    attackers = parse_entries(args.attackers, "--attackers")
    defenders = parse_entries(args.defenders, "--defenders")
    check_in_paths({"--scenarios": args.scenarios, "--config": args.config,
                    **{f"--attackers {label}": spec for label, spec in attackers},
                    **{f"--defenders {label}": spec for label, spec in defenders}})  # fmt: skip
    models = [m.strip() for m in args.models.split(",") if m.strip()] if args.models else [None]
    bad = [m for m in models if m not in (None, "kinematic", "dynamic")]
    if bad or not models:
        raise UsageError(f"--models {args.models}: each one of kinematic, dynamic")
    check_address(args.address)
    worlds = min(args.episodes, BATCH_SIZE) if args.backend == "batch" else 1
    if not args.address:  # a cluster's memory is not this machine's; the cells run in turn
        check_memory(
            memory_bytes(args.episodes, worlds),
            f"--episodes {args.episodes} a cell ({EPISODE_BYTES} B each kept) in batches of "
            f"{worlds} worlds ({WORLD_BYTES} B each)",
        )
    config = load_config(args.config, args.set)
    steps = len(attackers) * len(defenders) * args.episodes * config.sim.max_steps
    for model in dict.fromkeys(models):
        warn_slow_substeps(config, "crossplay", steps, model, worlds)
    tables = {}
    for model in models:
        t = crossplay(
            attackers,
            defenders,
            episodes=args.episodes,
            model=model,
            seed=args.seed,
            scenarios=args.scenarios,
            stage=args.stage,
            config=config,
            backend=args.backend,
            progress=not args.quiet,
            address=args.address,
            chunks=args.chunks,
        )
        tables[t["model"]] = t
        print(f"\n{t['stage']} on the {t['model']} model, {args.episodes} episodes per cell")
        print(markdown_table(t))
    if args.json:
        atomic_write_json(args.json, {"tables": tables})
    if args.md:
        text = "\n\n".join(f"### {m} model\n\n{markdown_table(t)}" for m, t in tables.items())
        atomic_write_text(args.md, text + "\n")
    if args.png:
        for m, t in tables.items():
            path = Path(args.png)
            if len(tables) > 1:
                path = path.with_name(f"{path.stem}_{m}{path.suffix}")
            plot_crossplay(t, path, title=f"attacker win rate ({m} model)")
    return 0
