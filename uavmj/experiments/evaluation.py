"""Monte Carlo evaluation of a policy pair: ``uavmj eval``.

Episode ``k`` of an evaluation with seed ``s`` flies the layout sampled from
``numpy.random.default_rng([s, k])`` or, with ``--scenarios FILE``, line ``k`` of the file
(cycling), so that every policy pair meets the same layouts and the outcome of an episode does not
depend on how the episodes are split into batches or chunks. Actors run deterministically.

Two backends run the same rules: ``batch`` (default; all worlds stepped together, one batched
actor call per step, :mod:`uavmj.batch`) and ``single`` (one dm_control environment, episode after
episode; the reference the batch is tested against).
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uavmj import tasks
from uavmj.batch import evaluate_batched
from uavmj.cli.errors import UsageError, check_out_file, positive_int
from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.config import Config, load_config, replace
from uavmj.sim.scenarios import Scenario, episode_scenario, load_scenarios, validate_scenario
from uavmj.sim.stats import format_summary, summarize
from uavmj.tasks.stages import ALL_TASKS, stage_spec

Policy = Callable[[np.ndarray], np.ndarray]


def episode_scenarios(
    config: Config, seed: int, start: int, count: int, scenarios: list[Scenario] | None = None
) -> list[Scenario]:
    """Scenarios of episodes ``start .. start + count - 1`` (see the module docstring)."""
    if scenarios:
        return [scenarios[k % len(scenarios)] for k in range(start, start + count)]
    return [episode_scenario(config, seed, k) for k in range(start, start + count)]


def resolve_spec(spec: str | Policy | None, side: str, config: Config | None = None) -> Policy:
    """A frozen policy for ``side`` from a SPEC, for a run with ``config``: a path, run
    directory, ``shipped:NAME``, ``heuristic`` (this side's scripted pilot, built from
    ``config``) or ``heuristic:SIDE``; callables pass (:func:`uavmj.agents.policy.resolve_policy`).
    """
    # torch loads with uavmj.agents.policy: only when a policy is resolved, not for --help
    from uavmj.agents.policy import resolve_policy

    return resolve_policy(spec, side, config)


def _policies(stage: str, attacker, defender, config: Config | None = None) -> dict[str, Policy]:
    specs = {"attacker": attacker, "defender": defender}
    return {u: resolve_spec(specs[u], u, config) for u in stage_spec(stage).flying}


def run_single(
    stage: str,
    policies: dict[str, Policy],
    scenarios: list[Scenario],
    *,
    config: Config,
    progress: bool = False,
) -> dict:
    """Episodes one after another in the dm_control task (the reference backend).

    Returns ``{"outcomes": [...], "lengths": [...], "env_steps": int}``, one entry per scenario.
    """
    side = stage_spec(stage).opponent
    opponent = policies[side] if side is not None else None
    env = tasks.load(stage, model=None, config=config, scenario=scenarios, opponent=opponent)
    learners = env.task.learners
    outcomes, lengths = [], []
    bar = _bar(len(scenarios), progress, "episodes")
    for _ in scenarios:
        ts = env.reset()
        while not ts.last():
            if env.task.learner:
                action = policies[env.task.learner](ts.observation["state"])
            else:
                action = {u: policies[u](ts.observation[f"{u}_state"]) for u in learners}
            ts = env.step(action)
        outcomes.append(env.task.outcome)
        lengths.append(env.task.steps)
        bar.update(1)
    bar.close()
    return {"outcomes": outcomes, "lengths": lengths, "env_steps": int(sum(lengths))}


def _bar(total: int, enabled: bool, unit: str):
    return tqdm(total=total, disable=not enabled, unit=unit, dynamic_ncols=True)


def run_episodes(
    stage: str,
    attacker,
    defender,
    start: int,
    count: int,
    *,
    config: Config,
    seed: int = 0,
    scenarios: list[Scenario] | None = None,
    backend: str = "batch",
    batch_size: int = 10_000,
    progress: bool = False,
) -> dict:
    """Raw results of episodes ``start .. start + count - 1``: the unit of work of a chunk.

    The outcome of episode k depends only on (stage, policies, config, seed or scenario line k),
    never on ``start``/``count``, so chunked runs merge into the unchunked result.

    Returns:
      ``{"outcomes": [label, ...], "lengths": [steps, ...], "env_steps": int}`` in episode order.
    """
    policies = _policies(stage, attacker, defender, config)
    layouts = episode_scenarios(config, seed, start, count, scenarios)
    if backend == "single":
        return run_single(stage, policies, layouts, config=config, progress=progress)
    if backend == "batch":
        return evaluate_batched(
            stage, policies, layouts, config=config, batch_size=batch_size, progress=progress
        )
    raise ValueError(f"backend = {backend!r} is not allowed: 'batch' or 'single'")


def merge_raw(parts: list[dict]) -> dict:
    """Concatenate chunk results (given in episode order)."""
    return {
        "outcomes": [o for p in parts for o in p["outcomes"]],
        "lengths": [n for p in parts for n in p["lengths"]],
        "env_steps": int(sum(p["env_steps"] for p in parts)),
    }


def evaluate(
    stage: str,
    *,
    attacker=None,
    defender=None,
    episodes: int = 1000,
    model: str | None = None,
    seed: int = 0,
    scenarios: str | Path | list[Scenario] | None = None,
    config: Config | None = None,
    backend: str = "batch",
    batch_size: int = 10_000,
    progress: bool = False,
    address: str | None = None,
    chunks: int | None = None,
) -> dict:
    """Evaluate a policy pair on ``stage``; returns :func:`uavmj.sim.stats.summarize`'s summary.

    Args:
      stage: ``stage1`` (attacker alone), ``stage2`` / ``stage3`` (the attacker's lidar does not
        / does see the defender), ``duel``.
      attacker, defender: SPECs (see :func:`resolve_spec`); default the scripted pilots.
      episodes: number of episodes.
      model: ``kinematic`` or ``dynamic`` (default ``config.sim.model``).
      seed: layout seed (ignored for layouts when ``scenarios`` is given).
      scenarios: a JSON-lines scenario file (or a list of scenarios); episode k uses line k,
        cycling. Every line is checked against ``config`` before any episode runs.
      backend: ``batch`` or ``single``.
      address: a Ray address (``auto``, ``ray://host:port``, or ``local`` for a new local
        instance): the episodes run as ``chunks`` Ray tasks
        (:mod:`uavmj.experiments.distributed`) and merge into the same result as a local run.
    """
    spec = stage_spec(stage)
    if episodes < 1:
        raise ValueError(f"episodes = {episodes} must be >= 1")
    config = config or Config()
    if model is not None and model != config.sim.model:
        config = replace(config, sim={"model": model})
    if backend not in ("batch", "single"):
        raise ValueError(f"backend = {backend!r} is not allowed: 'batch' or 'single'")
    file_scenarios = None
    if isinstance(scenarios, (str, Path)):
        file_scenarios = load_scenarios(scenarios, config)
    elif scenarios:
        file_scenarios = [
            validate_scenario(sc, config, f"scenario {k}") for k, sc in enumerate(scenarios)
        ]
    _policies(stage, attacker, defender, config)  # fail fast on a bad spec, before any work
    start = time.perf_counter()
    kwargs = dict(
        config=config,
        seed=seed,
        scenarios=file_scenarios,
        backend=backend,
        batch_size=batch_size,
    )
    if address:
        from uavmj.experiments.distributed import run_chunked

        raw = run_chunked(
            stage,
            attacker,
            defender,
            episodes,
            address=address,
            chunks=chunks,
            progress=progress,
            **kwargs,
        )
    else:
        raw = run_episodes(stage, attacker, defender, 0, episodes, progress=progress, **kwargs)
    wall = time.perf_counter() - start
    counts = Counter(raw["outcomes"])
    lengths = np.asarray(raw["lengths"], dtype=float)
    return summarize(
        counts,
        mean_episode_length=float(lengths.mean()),
        wall_seconds=wall,
        env_steps=raw["env_steps"],
        stage=stage,
        model=config.sim.model,
        seed=seed,
        scenarios=str(scenarios) if isinstance(scenarios, (str, Path)) else None,
        backend=backend,
        attacker=str(attacker or "heuristic"),
        defender=str(defender or "heuristic") if "defender" in spec.flying else None,
        episode_outcomes=list(raw["outcomes"]) if len(raw["outcomes"]) <= 100_000 else None,
    )


# ---------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stage", choices=ALL_TASKS, default="stage1")
    p.add_argument(
        "--attacker",
        default="heuristic",
        help="policy.pt path, run dir, shipped:NAME or heuristic (default)",
    )
    p.add_argument(
        "--defender",
        default=None,
        help="as --attacker (default heuristic); not for stage1, where no defender flies",
    )
    p.add_argument("--episodes", type=positive_int, default=1000)
    p.add_argument(
        "--model",
        choices=("kinematic", "dynamic"),
        default=None,
        help="UAV model (default: the config's, kinematic)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenarios", help="JSON-lines scenario file; episode k uses line k")
    p.add_argument("--config", help="TOML config file")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. sim.max_steps=300 (repeatable)",
    )
    p.add_argument("--backend", choices=("batch", "single"), default="batch")
    p.add_argument(
        "--batch-size",
        type=positive_int,
        default=10_000,
        help="worlds stepped together (memory grows with it)",
    )
    p.add_argument(
        "--address",
        help="Ray address (auto, ray://HOST:PORT, local): run the episodes as Ray tasks "
        "(pip install uavmj[ray])",
    )
    p.add_argument("--chunks", type=positive_int, help="number of Ray tasks (default: 4 per CPU)")
    p.add_argument("--json", help="write the result JSON here (atomically)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def check_defender(stage: str, defender, flag: str = "--defender") -> None:
    """A :class:`~uavmj.cli.errors.UsageError` if ``defender`` is given for a stage without one."""
    if defender is not None and "defender" not in stage_spec(stage).flying:
        raise UsageError(f"{flag} {defender}: no defender flies in {stage} (only the attacker)")


def run(args: argparse.Namespace) -> int:
    check_defender(args.stage, args.defender)
    check_out_file(args.json, "--json")
    config = load_config(args.config, args.set)
    result = evaluate(
        args.stage,
        attacker=args.attacker,
        defender=args.defender,
        episodes=args.episodes,
        model=args.model,
        seed=args.seed,
        scenarios=args.scenarios,
        config=config,
        backend=args.backend,
        batch_size=args.batch_size,
        progress=not args.quiet,
        address=args.address,
        chunks=args.chunks,
    )
    title = f"{args.stage} on the {result['model']} model: attacker {result['attacker']}"
    if result["defender"]:
        title += f" vs defender {result['defender']}"
    print(title)
    print(format_summary(result))
    if args.json:
        atomic_write_json(args.json, result)
        print(f"wrote {args.json}")
    return 0
