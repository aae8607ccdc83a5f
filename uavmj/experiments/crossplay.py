"""Cross-play: the attacker win rate of every attacker against every defender (paper Fig. 13).

``uavmj crossplay --attackers A1,A2 --defenders D1,D2 --episodes 1000 [--models kinematic,dynamic]``

Each entry is ``LABEL=SPEC`` or a SPEC (path, run directory, ``shipped:NAME``, ``heuristic``).
Every cell flies the same layouts (episode k from ``(seed, k)`` or scenario line k), in the
``duel`` task by default (both policies deterministic; the attacker's lidar sees the defender as
in stage 3). With several ``--models`` the matrix is computed on each, which gives the
kinematic <-> dynamic table of policies trained on one model and flown on the other.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.cli.errors import UsageError, check_out_file, positive_int
from uavmj.experiments.evaluation import evaluate
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.config import Config, load_config, replace
from uavmj.sim.scenarios import load_scenarios

__all__ = ["crossplay", "markdown_table", "parse_entries"]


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


def crossplay(
    attackers: list[tuple[str, str]],
    defenders: list[tuple[str, str]],
    *,
    episodes: int = 1000,
    model: str | None = None,
    seed: int = 0,
    scenarios: str | Path | None = None,
    stage: str = "duel",
    config=None,
    backend: str = "batch",
    progress: bool = False,
    address: str | None = None,
    chunks: int | None = None,
) -> dict:
    """The matrix ``cells[attacker][defender]`` of evaluation summaries (see ``evaluate``).

    With ``address`` each cell's episodes run as Ray tasks
    (:mod:`uavmj.experiments.distributed`). Every policy and the scenario file are checked
    against the run's config before the first cell runs."""
    run_config = config if config is not None else Config()
    if model is not None and model != run_config.sim.model:
        run_config = replace(run_config, sim={"model": model})
    if isinstance(scenarios, (str, Path)):
        load_scenarios(scenarios, run_config)
    from uavmj.agents.policy import resolve_policy  # torch: only when the command runs

    for side, entries in (("attacker", attackers), ("defender", defenders)):
        for _label, spec in entries:
            resolve_policy(spec, side, run_config, flag=f"--{side}s")
    cells: dict[str, dict[str, dict]] = {}
    for a_label, a_spec in attackers:
        cells[a_label] = {}
        for d_label, d_spec in defenders:
            r = evaluate(
                stage,
                attacker=a_spec,
                defender=d_spec,
                episodes=episodes,
                model=model,
                seed=seed,
                scenarios=scenarios,
                config=config,
                backend=backend,
                progress=progress,
                address=address,
                chunks=chunks,
            )
            r.pop("episode_outcomes", None)
            cells[a_label][d_label] = r
    any_cell = next(iter(next(iter(cells.values())).values()))
    return {
        "stage": stage,
        "model": any_cell["model"],
        "episodes": episodes,
        "seed": seed,
        "scenarios": str(scenarios) if scenarios else None,
        "attackers": [a for a, _ in attackers],
        "defenders": [d for d, _ in defenders],
        "specs": {**{a: s for a, s in attackers}, **{d: s for d, s in defenders}},
        "cells": cells,
    }


def markdown_table(table: dict) -> str:
    """Rows attackers, columns defenders: attacker win rate and its 95% interval."""
    defs = table["defenders"]
    head = "| attacker \\ defender | " + " | ".join(defs) + " |"
    lines = [head, "|" + "---|" * (len(defs) + 1)]
    for a in table["attackers"]:
        row = []
        for d in defs:
            c = table["cells"][a][d]
            lo, hi = c["attacker_win_ci95"]
            row.append(f"{100 * c['attacker_win_rate']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]")
        lines.append(f"| {a} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--attackers", required=True, help="comma list of LABEL=SPEC or SPEC")
    p.add_argument("--defenders", required=True, help="comma list of LABEL=SPEC or SPEC")
    p.add_argument("--episodes", type=positive_int, default=1000, help="episodes per cell")
    p.add_argument(
        "--models",
        default=None,
        help="comma list of UAV models, e.g. kinematic,dynamic (default: config's)",
    )
    p.add_argument("--stage", choices=("duel", "stage3", "stage2"), default="duel")
    p.add_argument("--seed", type=int, default=0)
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
    p.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj crossplay``; errors are reported by :func:`uavmj.cli.main`."""
    for flag, path in (("--json", args.json), ("--md", args.md), ("--png", args.png)):
        check_out_file(path, flag)
    attackers = parse_entries(args.attackers, "--attackers")
    defenders = parse_entries(args.defenders, "--defenders")
    models = [m.strip() for m in args.models.split(",") if m.strip()] if args.models else [None]
    bad = [m for m in models if m not in (None, "kinematic", "dynamic")]
    if bad or not models:
        raise UsageError(f"--models {args.models}: each one of kinematic, dynamic")
    config = load_config(args.config, args.set)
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
        from uavmj.experiments.plots import plot_crossplay

        for m, t in tables.items():
            path = Path(args.png)
            if len(tables) > 1:
                path = path.with_name(f"{path.stem}_{m}{path.suffix}")
            plot_crossplay(t, path, title=f"attacker win rate ({m} model)")
    return 0
