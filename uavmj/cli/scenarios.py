"""``uavmj scenarios``: sample obstacle layouts into a scenario file (JSON lines).

    uavmj scenarios --n 10000 --seed 0 --out layouts.jsonl [--config file.toml] [--set key=value]

Layout ``k`` is drawn from one generator, ``numpy.random.default_rng(seed)``, after layouts
``0 .. k-1``: the same seed and config give the same file. Each line is
``{"obstacles": [[x_km, y_km, r_km], ...]}``; the UAVs start where the config says.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uavmj.cli.errors import (
    SCENARIO_SUFFIXES,
    UsageError,
    add_quiet,
    check_disk,
    check_distinct,
    check_in_paths,
    check_out_file,
    int_in_range,
    seed_int,
)
from uavmj.sim.atomic import atomic_write
from uavmj.sim.config import load_config
from uavmj.sim.scenarios import MAX_SCENARIOS, sample_scenario, validate_scenario

__all__ = ["add_arguments", "line_bytes", "run", "write_scenarios"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--n",
        type=int_in_range(1, MAX_SCENARIOS),
        required=True,
        metavar="N",
        help=f"number of layouts, 1 to {MAX_SCENARIOS:,} (the most lines a scenario file may "
        "hold, so that uavmj reads every file it writes)",
    )
    parser.add_argument(
        "--seed", type=seed_int, default=0, help="sampling seed, in [0, 2**32) (default 0)"
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="FILE.jsonl", help="output (.jsonl, .ndjson)"
    )
    parser.add_argument("--config", metavar="FILE.toml", help="TOML file of config sections")
    parser.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one key, e.g. --set obstacles.min_gap_km=1 (repeatable)",
    )
    add_quiet(parser, dest="no_progress")


def write_scenarios(config, n: int, seed: int, out: Path, progress: bool = True) -> Path:
    """Sample ``n`` layouts with ``default_rng(seed)`` and write them to ``out`` atomically.

    Each layout is checked against ``config`` (:func:`~uavmj.sim.scenarios.validate_scenario`),
    so that a config whose obstacle region leaves the arena fails before the file is written.
    """
    rng = np.random.default_rng(seed)

    def write(f) -> None:
        for k in tqdm(range(n), desc="layouts", unit="layout", disable=not progress):
            sc = validate_scenario(sample_scenario(config, rng), config, f"layout {k}")
            line = json.dumps(sc.to_dict()) + "\n"
            f.write(line.encode())

    return atomic_write(out, write)


def line_bytes(config, seed: int, n: int = 32) -> float:
    """Mean bytes of a line of a scenario file of ``config`` (``n`` layouts of ``seed`` sampled
    and written as :func:`write_scenarios` writes them)."""
    rng = np.random.default_rng(seed)
    return float(
        np.mean([len(json.dumps(sample_scenario(config, rng).to_dict())) + 1 for _ in range(n)])
    )


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.n <= MAX_SCENARIOS:  # a caller that built its own Namespace
        raise UsageError(f"--n = {args.n} is not allowed: an integer in [1, {MAX_SCENARIOS}]")
    check_out_file(args.out, "--out", SCENARIO_SUFFIXES)
    check_in_paths({"--config": args.config})
    check_distinct({"--out": args.out}, {"--config": args.config})
    config = load_config(args.config, args.set)
    per_line = line_bytes(config, args.seed, min(args.n, 32))
    check_disk(
        round(per_line * args.n),
        args.out,
        f"--n {args.n}: the layouts, {per_line:.0f} bytes a line (the first {min(args.n, 32)})",
    )
    path = write_scenarios(config, args.n, args.seed, args.out, not args.no_progress)
    print(f"wrote {args.n} layouts to {path}")
    return 0
