"""Batched Monte Carlo throughput with one defender against several (docs/design.md §12).

    python -m benchmarks.bench_defenders [--n 2000] [--counts 1,3] [--tasks stage3,duel]
        [--models kinematic] [--repeat 3] [--json out.json]

Every row plays the same episodes (the same pre-sampled layouts, the scripted pilots on every
UAV) through :func:`uavmj.batch.run_episodes`, with ``defender.count`` set to each count in
turn; counts are interleaved within each repeat so that a change of the machine's load hits
them alike, and each row keeps its fastest repeat. An env-step is one world's control step,
whatever the number of UAVs in it, so the ratio to the one-defender row is the cost of the
extra defenders (their rays, kinematics, rules and policy rows). The target is at
least 0.5 for three defenders.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any

from uavmj.batch import episode_scenario, run_episodes
from uavmj.sim.atomic import atomic_write_text
from uavmj.sim.config import Config, replace
from uavmj.tasks.heuristics import OptimalRayPilot
from uavmj.tasks.stages import stage_spec

__all__ = ["bench_count", "format_report", "main", "run_suite"]

#: the ratio to one defender that three defenders should reach
TARGET_RATIO = 0.5


def _policies(task: str, config: Config) -> Any:
    spec = stage_spec(task)
    pilots = {side: OptimalRayPilot(side, config) for side in spec.flying}
    if spec.learner is not None:
        return pilots[spec.learner], pilots.get(spec.opponent)
    return pilots, None


def bench_count(task: str, model: str, count: int, layouts: list, *, nthread: int | None) -> dict:
    """One timed :func:`run_episodes` of ``len(layouts)`` episodes with ``count`` defenders."""
    config = replace(Config(), defender={"count": count}, sim={"model": model})
    policy, opponent = _policies(task, config)
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_episodes(
        task,
        policy,
        len(layouts),
        model=model,
        config=config,
        scenarios=layouts,
        opponent=opponent,
        progress=False,
        nthread=nthread,
    )
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "task": task,
        "model": model,
        "defenders": count,
        "episodes": len(layouts),
        "env_steps": res["env_steps"],
        "wall_seconds": wall,
        "env_steps_per_s": res["env_steps"] / wall,
        "cpu_us_per_env_step": 1e6 * cpu / res["env_steps"],
        "outcomes": {k: v for k, v in res["outcomes"].items() if v},
    }


def run_suite(
    n: int = 2000,
    counts: tuple[int, ...] = (1, 3),
    task_names: tuple[str, ...] = ("stage3", "duel"),
    models: tuple[str, ...] = ("kinematic",),
    repeat: int = 3,
    seed: int = 0,
    nthread: int | None = None,
) -> dict:
    """Every (task, model, count) row, the fastest of ``repeat`` interleaved runs."""
    base = Config()
    layouts = [episode_scenario(base, seed, k) for k in range(n)]  # sampled outside the timing
    rows: dict[tuple, dict] = {}
    for task in task_names:
        for model in models:
            bench_count(task, model, counts[0], layouts[: min(200, n)], nthread=nthread)  # warm
            for _ in range(repeat):
                for count in counts:
                    run = bench_count(task, model, count, layouts, nthread=nthread)
                    key = (task, model, count)
                    if key not in rows or run["env_steps_per_s"] > rows[key]["env_steps_per_s"]:
                        rows[key] = run
    out = list(rows.values())
    for r in out:
        one = rows.get((r["task"], r["model"], counts[0]))
        r["ratio_to_first"] = r["env_steps_per_s"] / one["env_steps_per_s"] if one else None
    return {
        "rows": out,
        "counts": list(counts),
        "repeat": repeat,
        "machine": {"cpus": len(os.sched_getaffinity(0)), "python": platform.python_version()},
    }


def format_report(results: dict) -> str:
    """The rows side by side: env-steps/s per count and the ratio to the first count."""
    counts = results["counts"]
    head = f"{'task':8s} {'model':10s}" + "".join(f" {f'{c} def. steps/s':>16s}" for c in counts)
    head += "".join(f" {f'{c}/{counts[0]}':>7s}" for c in counts[1:])
    lines = [head]
    by = {(r["task"], r["model"], r["defenders"]): r for r in results["rows"]}
    for task, model in dict.fromkeys((r["task"], r["model"]) for r in results["rows"]):
        line = f"{task:8s} {model:10s}"
        line += "".join(f" {by[(task, model, c)]['env_steps_per_s']:16.0f}" for c in counts)
        line += "".join(f" {by[(task, model, c)]['ratio_to_first']:7.2f}" for c in counts[1:])
        lines.append(line)
    if 3 in counts and counts[0] == 1:
        for model in dict.fromkeys(r["model"] for r in results["rows"]):
            three = [r for r in results["rows"] if r["defenders"] == 3 and r["model"] == model]
            worst = min(r["ratio_to_first"] for r in three)
            verdict = "met" if worst >= TARGET_RATIO else "NOT met"
            lines.append(
                f"3 defenders vs 1, {model}: worst ratio {worst:.3f} over "
                f"{', '.join(r['task'] for r in three)}, target {TARGET_RATIO}: {verdict}"
            )
    return "\n".join(lines)


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} must be a comma list of integers") from None


def _words(text: str) -> tuple[str, ...]:
    return tuple(w.strip() for w in text.split(",") if w.strip())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="episodes per row (default 2000)")
    parser.add_argument("--counts", type=_ints, default=(1, 3), help="defender counts (1,3)")
    parser.add_argument("--tasks", type=_words, default=("stage3", "duel"), help="stage3,duel")
    parser.add_argument("--models", type=_words, default=("kinematic",), help="kinematic")
    parser.add_argument("--repeat", type=int, default=3, help="runs per row, fastest kept")
    parser.add_argument("--seed", type=int, default=0, help="seed of the layouts")
    parser.add_argument("--nthread", type=int, default=None, help="MuJoCo threads (all CPUs)")
    parser.add_argument("--json", help="also write the results here (atomically)")
    args = parser.parse_args(argv)
    results = run_suite(
        args.n, args.counts, args.tasks, args.models, args.repeat, args.seed, args.nthread
    )
    print(format_report(results))
    if args.json:
        atomic_write_text(args.json, json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
