"""``python -m benchmarks`` / ``uavmj bench``: the throughput suite, printed side by side.

Stage-1 Monte Carlo episodes with the scripted attacker on the same layouts: the vectorised NumPy
reference, ``uavmj.batch`` on the kinematic and the dynamic model, the single-env dm_control loop
(timed on a few episodes, extrapolated), peak memory, and the DDPG update rate. ``--json PATH``
writes the results too. See :mod:`benchmarks.bench_batch`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from uavmj.sim.atomic import atomic_write_text
from uavmj.sim.fields import decimal_int
from uavmj.sim.layouts import SEED_LIMIT

from .bench_batch import format_report, run_suite

MODELS = ("kinematic", "dynamic")
#: the most episodes a path may fly: 100 times the default (10,000), about an hour a path here;
#: the NumPy reference holds every episode's state at once
MAX_N = 1_000_000
#: the most threads (``--workers``, ``--nthread``) and interleaved runs (``--repeat``): far past
#: any machine's CPUs; a typo of 100000 would start that many threads
MAX_THREADS, MAX_REPEAT = 1024, 100
#: the most single-env episodes and seconds of DDPG updates timed (the defaults: 3 and 3 s)
MAX_SINGLE_EPISODES, MAX_DDPG_SECONDS = 1000, 600.0


def _int_in(lo: int, hi: int, what: str = "an integer", span: str = ""):
    """argparse ``type=``: a decimal integer in ``[lo, hi]`` (a bad value is argparse's
    one-line error naming the option)."""

    def parse(text: str) -> int:
        try:
            value = decimal_int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(
                f"{value} is not allowed: {what} in {span or f'[{lo}, {hi}]'}"
            )
        return value

    return parse


_positive = _int_in(1, MAX_N)
_seed = _int_in(0, SEED_LIMIT - 1, "a seed is an integer", "[0, 2**32)")


def _seconds(text: str) -> float:
    """argparse ``type=``: seconds of DDPG updates, a number in ``(0, MAX_DDPG_SECONDS]``."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= MAX_DDPG_SECONDS:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not allowed: a number of seconds in (0, {MAX_DDPG_SECONDS:g}]"
        )
    return value


def model_list(text: str) -> tuple[str, ...]:
    """argparse ``type=``: ``kinematic,dynamic`` -> the UAV models, each one of :data:`MODELS`."""
    models = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in models if m not in MODELS]
    if bad or not models:
        raise argparse.ArgumentTypeError(
            f"{text!r}: unknown model(s) {', '.join(map(repr, bad)) or '(none given)'}; a comma "
            f"list of {', '.join(MODELS)}"
        )
    return models


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--n",
        type=_positive,
        default=None,
        help=f"episodes per path, at most {MAX_N:,} (default 10000; --quick: 500)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="small run: 500 episodes, 1 single-env episode"
    )
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write results")
    parser.add_argument("--seed", type=_seed, default=0, help="seed of the layouts, in [0, 2**32)")
    parser.add_argument(
        "--models",
        type=model_list,
        default=MODELS,
        help="comma-separated UAV models for the batch and single-env paths",
    )
    parser.add_argument(
        "--single-episodes",
        type=_int_in(1, MAX_SINGLE_EPISODES),
        default=None,
        help="episodes timed in the single env",
    )
    parser.add_argument(
        "--ddpg-seconds", type=_seconds, default=None, help="seconds of DDPG updates to time"
    )
    parser.add_argument(
        "--repeat",
        type=_int_in(1, MAX_REPEAT),
        default=1,
        help="interleaved runs of the NumPy and batch paths; the fastest of each is reported",
    )
    parser.add_argument(
        "--workers", type=_int_in(1, MAX_THREADS), default=None, help="uavmj.batch worker threads"
    )
    parser.add_argument(
        "--nthread", type=_int_in(1, MAX_THREADS), default=None, help="CPU threads for uavmj.batch"
    )
    parser.add_argument(
        "--rays", default="ray", choices=("ray", "sensor"), help="uavmj.batch ray backend"
    )


def run(args: argparse.Namespace) -> int:
    n = args.n if args.n is not None else (500 if args.quick else 10_000)
    models = args.models  # checked by argparse (model_list)
    results = run_suite(
        n,
        quick=args.quick,
        seed=args.seed,
        single_episodes=args.single_episodes,
        ddpg_seconds=args.ddpg_seconds,
        workers=args.workers,
        nthread=args.nthread,
        rays=args.rays,
        models=models,
        repeat=args.repeat,
        log=lambda msg: print(msg, file=sys.stderr, flush=True),
    )
    print(format_report(results))
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(results, indent=2) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
