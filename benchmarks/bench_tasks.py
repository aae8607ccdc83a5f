"""Env-steps/s of every task on both models in a plain single-environment dm_control loop.

    python -m benchmarks.bench_tasks [--steps 3000] [--json out.json]

The learner and the frozen opponents are the scripted pilots, so the figure is the simulator's
(task + physics + lidar + rules), not a network's.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from uavmj import tasks
from uavmj.tasks.heuristics import optimal_heading_attacker, pure_pursuit_defender


def steps_per_second(name: str, model: str, n_steps: int, seed: int = 0) -> dict:
    env = tasks.load(name, model=model, seed=seed)
    cfg = env.task.config
    pilots = {"attacker": optimal_heading_attacker(cfg), "defender": pure_pursuit_defender(cfg)}
    learner = env.task.learner

    def act(ts):
        if learner:
            return pilots[learner](ts.observation["state"])
        return {u: pilots[u](ts.observation[f"{u}_state"]) for u in env.task.learners}

    ts = env.reset()
    steps = episodes = 0
    start = time.perf_counter()
    while steps < n_steps:
        ts = env.step(act(ts))
        steps += 1
        if ts.last():
            episodes += 1
            ts = env.reset()
    wall = time.perf_counter() - start
    return {
        "task": name,
        "model": model,
        "env_steps": steps,
        "episodes": episodes,
        "wall_seconds": wall,
        "env_steps_per_s": steps / wall,
        "us_per_step": 1e6 * wall / steps,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="env steps per task and model")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    rows = [
        steps_per_second(n, m, args.steps)
        for n in tasks.ALL_TASKS
        for m in ("kinematic", "dynamic")
    ]
    print(f"{'task':8s} {'model':10s} {'steps/s':>9s} {'us/step':>9s}")
    for r in rows:
        print(
            f"{r['task']:8s} {r['model']:10s} {r['env_steps_per_s']:9.0f} {r['us_per_step']:9.1f}"
        )
    by = {(r["task"], r["model"]): r["env_steps_per_s"] for r in rows}
    for n in tasks.ALL_TASKS:
        print(f"dynamic/kinematic {n}: {by[(n, 'dynamic')] / by[(n, 'kinematic')]:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "numpy": np.__version__}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
