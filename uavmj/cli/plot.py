"""``uavmj plot``: training curves, outcome bars and cross-play matrices as PNGs.

``uavmj plot curves RUN_DIR... --out curves.png``, ``uavmj plot outcomes EVAL.json... --out``,
``uavmj plot crossplay CROSSPLAY.json --out`` (:mod:`uavmj.experiments.plots`).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from uavmj.cli.errors import (
    FIGURE_SUFFIXES,
    check_distinct,
    check_in_paths,
    check_out_file,
)
from uavmj.experiments.plots import (
    plot_crossplay,
    plot_curves,
    plot_outcomes,
    read_crossplay,
    read_outcomes,
)

__all__ = ["add_arguments", "run"]


def _labelled(items: Sequence[str]) -> list[tuple[str, str]]:
    out = []
    for item in items:
        label, sep, path = item.partition("=")
        out.append((label, path) if sep else (Path(item).name or item, item))
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The subcommands and options of ``uavmj plot``."""
    sub = p.add_subparsers(dest="kind", required=True)
    c = sub.add_parser("curves", help="training curves from run directories (LABEL=DIR or DIR)")
    c.add_argument("runs", nargs="+")
    c.add_argument("--column", default="mean100_return")
    o = sub.add_parser("outcomes", help="outcome bars from eval JSON files (LABEL=FILE or FILE)")
    o.add_argument("results", nargs="+")
    x = sub.add_parser("crossplay", help="cross-play matrix from a crossplay JSON")
    x.add_argument("table")
    for s in (c, o, x):
        s.add_argument("--out", required=True, help="PNG path")
        s.add_argument("--title")


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj plot``; errors are reported by :func:`uavmj.cli.main`."""
    check_out_file(args.out, "--out", FIGURE_SUFFIXES)
    inputs = {"curves": "runs", "outcomes": "results", "crossplay": "table"}[args.kind]
    given = getattr(args, inputs)
    given = [path for _, path in _labelled(given)] if isinstance(given, list) else [given]
    check_in_paths({f"{inputs} {i + 1}": p for i, p in enumerate(given)})
    check_distinct({"--out": args.out}, {f"{inputs} {i + 1}": p for i, p in enumerate(given)})
    if args.kind == "curves":
        path = plot_curves(_labelled(args.runs), args.out, column=args.column, title=args.title)
    elif args.kind == "outcomes":
        results = [(label, read_outcomes(f)) for label, f in _labelled(args.results)]
        path = plot_outcomes(results, args.out, title=args.title)
    else:
        tables = read_crossplay(args.table)
        for model, table in tables.items():
            out = Path(args.out)
            if len(tables) > 1:
                out = out.with_name(f"{out.stem}_{model}{out.suffix}")
            path = plot_crossplay(table, out, title=args.title)
            print(f"wrote {path}")
        return 0
    print(f"wrote {path}")
    return 0
