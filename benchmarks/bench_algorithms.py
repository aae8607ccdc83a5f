"""Update throughput of the stacked learners side by side: DDPG, TD3 and SAC for K seeds.

Each path does what the trainer does per env step once learning has started: a minibatch of
64 per seed from :class:`~uavmj.agents.stacked.StackedReplay`, one update of every seed and the
target updates that fall due (DDPG every ``c = 10`` env steps, TD3 with its delayed actor,
SAC every env step), Table 5 networks. The figure is seed-updates/s; every configuration is
timed once per round, rounds interleave all of them and the median over rounds is reported,
with each algorithm's ratio to DDPG measured in the same rounds.

``python -m uavmj.benchmarks.bench_algorithms [--k 16] [--seconds 2] [--rounds 3] [--threads 1]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from uavmj.agents.algorithms import ALGORITHMS
from uavmj.agents.stacked import StackedReplay
from uavmj.sim.config import Config

OBS, ACT, CAPACITY, BATCH = 11, 2, 20_000, 64


def make(name: str, k: int):
    """The stacked learner ``name`` of ``k`` seeds and a replay of random transitions."""
    cfg = Config()
    seeds = list(range(k))
    agent = ALGORITHMS[name].learner_class()(seeds, OBS, ACT, cfg)
    buf = StackedReplay(seeds, CAPACITY, (OBS,), (ACT,), learning_starts=1)
    rng = np.random.default_rng(0)
    for _ in range(2_000):
        buf.add(
            rng.normal(size=(k, OBS)),
            rng.uniform(-1, 1, (k, ACT)),
            rng.normal(size=k),
            np.ones(k),
            rng.normal(size=(k, OBS)),
        )
    ready = np.ones(k, bool)
    steps = np.zeros(k, np.int64)

    def step() -> None:
        agent.update(buf.sample(BATCH, ready), ready)
        steps[:] += 1
        agent.update_targets(ready, steps)

    return step


def timed(step, seconds: float) -> float:
    """Updates per second of ``step`` over about ``seconds`` (after a warm-up)."""
    for _ in range(5):
        step()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(10):
            step()
        n += 10
    return n / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, default=16, help="seeds per stack")
    parser.add_argument("--seconds", type=float, default=2.0, help="seconds per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (median)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--algos", default="ddpg,td3,sac", help="comma-separated")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    names = [a.strip() for a in args.algos.split(",") if a.strip()]
    steps = {name: make(name, args.k) for name in names}
    rates: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(args.rounds):
        for name in names:
            rates[name].append(timed(steps[name], args.seconds) * args.k)
    base = statistics.median(rates["ddpg"]) if "ddpg" in rates else None
    print(f"K = {args.k}, {args.threads} thread(s), {args.rounds} rounds (median, range)")
    print("| algorithm | seed-updates/s | range | / DDPG |")
    print("|---|---|---|---|")
    for name in names:
        med = statistics.median(rates[name])
        ratio = f"{med / base:.2f}" if base else "-"
        print(
            f"| {name} | {med:,.0f} | {min(rates[name]):,.0f}-{max(rates[name]):,.0f} | {ratio} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
