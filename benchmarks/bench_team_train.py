"""Training throughput of a defender team against one defender.

    python -m benchmarks.bench_team_train [--seeds 8] [--episodes 12] [--repeat 2] [--json P]

Every row is the multi-seed trainer end to end (:func:`uavmj.agents.training.train`: env, noise,
replay, updates, logs, checkpoints) on stage 4 against the scripted attacker, K seeds in one
process on one torch thread, learning from the start (``learning_starts = 64``), 300-step
episodes: one defender with DDPG (the paper's learner), N = 3 defenders with shared-parameter
DDPG, and N = 3 with MADDPG. Rows are interleaved within each repeat and each keeps its fastest
repeat, so that the machine's load hits them alike. Figures: seed env-steps/s (an env-step is
one world's control step, whatever the number of defenders), seed-updates/s (one update per env
step of a seed; MADDPG's update trains N actors and N critics) and the ratio of env-steps/s to
the one-defender row.

Measured here (2 cores, both busy with a 16-seed training sweep; torch 2.13 CPU, 2026-12-15,
``--seeds 8 --episodes 8 --repeat 2``): one defender 1,174 seed env-steps/s (1,120
seed-updates/s); three defenders with shared DDPG 1,111 (0.95 of one defender: the update is the
same size, N transitions go into the buffer per step); three with MADDPG 681 (0.58: each
update trains three actors and three critics over the joint observations).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from uavmj.agents.training import RunSpec, train
from uavmj.sim.atomic import atomic_write_text
from uavmj.sim.config import Config, apply_overrides

__all__ = ["ROWS", "bench_row", "format_report", "main", "run_suite"]

#: (label, defender.count, algo)
ROWS = (("1 defender, DDPG", 1, "ddpg"), ("3, shared DDPG", 3, "ddpg"), ("3, MADDPG", 3, "maddpg"))


def bench_row(count: int, algo: str, seeds: int, episodes: int) -> dict:
    """One timed training run of ``seeds`` seeds (fresh directory)."""
    cfg = apply_overrides(
        Config(),
        [
            f"defender.count={count}",
            f"ddpg.episodes={episodes}",
            "ddpg.learning_starts=64",
            "ddpg.buffer_size=100000",
            "sim.max_steps=300",
        ],
    )
    with tempfile.TemporaryDirectory() as tmp:
        spec = RunSpec(
            "stage4",
            Path(tmp) / "run",
            cfg,
            algo=algo,
            seeds=tuple(range(seeds)),
            progress=False,
        )
        t0 = time.perf_counter()
        r = train(spec)
        wall = time.perf_counter() - t0
    return {
        "defenders": count,
        "algo": algo,
        "seeds": seeds,
        "episodes": episodes,
        "wall_s": wall,
        "seed_env_steps_per_s": r.env_steps / wall,
        "seed_updates_per_s": r.updates / wall,
    }


def run_suite(seeds: int = 8, episodes: int = 12, repeat: int = 2) -> dict:
    """Every row of :data:`ROWS`, the fastest of ``repeat`` interleaved runs."""
    best: dict[str, dict] = {}
    for _ in range(repeat):
        for label, count, algo in ROWS:
            r = bench_row(count, algo, seeds, episodes)
            if label not in best or r["wall_s"] < best[label]["wall_s"]:
                best[label] = {"label": label, **r}
    first = best[ROWS[0][0]]["seed_env_steps_per_s"]
    rows = [
        dict(best[label], ratio=best[label]["seed_env_steps_per_s"] / first) for label, *_ in ROWS
    ]
    return {"rows": rows, "repeat": repeat}


def format_report(res: dict) -> str:
    lines = [f"{'row':18s} {'seed env-steps/s':>17s} {'seed-updates/s':>15s} {'ratio':>6s}"]
    for r in res["rows"]:
        lines.append(
            f"{r['label']:18s} {r['seed_env_steps_per_s']:17.0f} {r['seed_updates_per_s']:15.0f} "
            f"{r['ratio']:6.2f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=8, help="seeds per run (default 8)")
    p.add_argument("--episodes", type=int, default=12, help="episodes per seed (default 12)")
    p.add_argument("--repeat", type=int, default=2, help="runs per row, fastest kept")
    p.add_argument("--json", help="also write the results here (atomically)")
    args = p.parse_args(argv)
    res = run_suite(args.seeds, args.episodes, args.repeat)
    print(format_report(res))
    if args.json:
        atomic_write_text(args.json, json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
