"""The outside anchor: gradient-step throughput of uavmj's stacked TD3 / SAC against
Stable-Baselines3's TD3 / SAC on :class:`uavmj.tasks.adapters.UavGymEnv`, on the same cores.

Both sides do pure updates on full replay buffers of random transitions (minibatch 64, Table 5
networks ``[128, 64]``, one torch thread a process), timed for ``--seconds`` after a warm-up:

* uavmj: ``--procs`` processes, each one stack of ``K / procs`` seeds (how ``uavmj train
  --seeds 0-15`` uses two cores); the figure is seed-updates/s summed over the processes;
* SB3: ``--procs`` processes, each one model (SB3 trains one seed a model) stepping
  ``model.train(gradient_steps=...)``; the figure is updates/s summed, i.e. seed-updates/s.

Needs the ``bench`` extra (``pip install -e ".[bench]"``).
``python -m uavmj.benchmarks.bench_sb3 [--algos td3,sac] [--k 16] [--procs 2] [--seconds 5]``
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import numpy as np
import torch

from uavmj.benchmarks.bench_algorithms import make, timed
from uavmj.tasks.adapters import UavGymEnv

try:  # the ``bench`` extra
    from stable_baselines3 import SAC, TD3
except ImportError:
    SAC = TD3 = None

BATCH, OBS, ACT = 64, 11, 2


def _uavmj_rate(args: tuple[str, int, float]) -> float:
    """Seed-updates/s of one stacked learner of ``k`` seeds, in this process."""
    torch.set_num_threads(1)
    name, k, seconds = args
    return timed(make(name, k), seconds) * k


def _sb3_rate(args: tuple[str, float]) -> float:
    """Updates/s of one SB3 model on a full buffer of random transitions, in this process."""
    torch.set_num_threads(1)
    name, seconds = args
    cls = {"td3": TD3, "sac": SAC}[name]
    env = UavGymEnv("stage1")
    model = cls(
        "MlpPolicy",
        env,
        batch_size=BATCH,
        buffer_size=20_000,
        learning_starts=0,
        policy_kwargs={"net_arch": [128, 64]},
        device="cpu",
        seed=0,
    )
    rng = np.random.default_rng(0)
    obs_dim = env.observation_space.shape[0]
    for _ in range(5_000):
        model.replay_buffer.add(
            rng.normal(size=(1, obs_dim)).astype(np.float32),
            rng.normal(size=(1, obs_dim)).astype(np.float32),
            rng.uniform(-1, 1, (1, ACT)).astype(np.float32),
            rng.normal(size=1).astype(np.float32),
            np.zeros(1),
            [{}],
        )
    model._setup_learn(total_timesteps=1)
    model.train(gradient_steps=20, batch_size=BATCH)  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        model.train(gradient_steps=50, batch_size=BATCH)
        n += 50
    return n / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", default="td3,sac")
    parser.add_argument("--k", type=int, default=16, help="uavmj seeds in all")
    parser.add_argument("--procs", type=int, default=2, help="processes (cores) per side")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--rounds", type=int, default=1, help="interleaved rounds")
    args = parser.parse_args(argv)
    if SAC is None:
        parser.error("needs stable-baselines3: pip install -e '.[bench]'")
    ctx = multiprocessing.get_context("spawn")
    print(f"{args.procs} processes a side, one torch thread each; uavmj K = {args.k} in all")
    print("| algorithm | round | uavmj seed-updates/s | SB3 seed-updates/s | ratio |")
    print("|---|---|---|---|---|")
    with ctx.Pool(args.procs) as pool:
        for r in range(args.rounds):
            for name in [a.strip() for a in args.algos.split(",") if a.strip()]:
                per = args.k // args.procs
                ours = sum(pool.map(_uavmj_rate, [(name, per, args.seconds)] * args.procs))
                sb3 = sum(pool.map(_sb3_rate, [(name, args.seconds)] * args.procs))
                print(f"| {name} | {r + 1} | {ours:,.0f} | {sb3:,.0f} | {ours / sb3:.1f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
