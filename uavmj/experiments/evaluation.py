"""Monte Carlo evaluation of a policy pair (the library of ``uavmj eval``, :mod:`uavmj.cli.eval`).

Episode ``k`` of an evaluation with seed ``s`` flies the layout sampled from
``numpy.random.default_rng([s, k])`` or, with ``--scenarios FILE``, line ``k`` of the file
(cycling), so that every policy pair meets the same layouts and the outcome of an episode does not
depend on how the episodes are split into batches or chunks. Actors run deterministically.

Two backends run the same rules: ``batch`` (default; all worlds stepped together, one batched
actor call per step, :mod:`uavmj.batch`) and ``single`` (one dm_control environment, episode after
episode; the reference the batch is tested against).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uavmj import tasks
from uavmj.batch import evaluate_batched
from uavmj.experiments.distributed import (
    _absolute_spec,
    chunk_bounds,
    cluster_cpus,
    map_ray,
    ray_session,
)
from uavmj.sim.config import Config, replace
from uavmj.sim.scenarios import Scenario, episode_scenario, load_scenarios, validate_scenario
from uavmj.sim.stats import summarize
from uavmj.tasks.stages import stage_spec
from uavmj.tasks.task import learner_actions

Policy = Callable[[np.ndarray], np.ndarray]

#: worlds the batch backend steps together by default (``uavmj eval --batch-size``)
BATCH_SIZE = 10_000
#: bytes an evaluation keeps per episode until it ends (its layout, outcome and length):
#: tracemalloc measured 750 for the paper's 9 obstacles (1,000 and 3,000 stage-1 episodes)
EPISODE_BYTES = 750
#: bytes of one world of the batch backend while it flies: the peak RSS of 4,000 episodes in
#: batches of 4,000 less that in batches of 100, over 3,900 worlds (5.0 kB kinematic, 5.3 kB
#: dynamic)
WORLD_BYTES = 5500


def memory_bytes(episodes: int, worlds: int) -> int:
    """About the memory of an evaluation of ``episodes`` episodes, ``worlds`` flown at once."""
    return EPISODE_BYTES * episodes + WORLD_BYTES * worlds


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

    Returns ``{"outcomes": [...], "lengths": [...], "env_steps": int, "interceptors": [...]}``,
    one entry per scenario (the intercepting defender's index, -1 otherwise). A side's policy
    flies every UAV of that side, each on its own observation (docs/design.md §12).
    """
    side = stage_spec(stage).opponent
    opponent = policies[side] if side is not None else None
    env = tasks.load(stage, model=None, config=config, scenario=scenarios, opponent=opponent)
    outcomes, lengths, interceptors = [], [], []
    bar = _bar(len(scenarios), progress, "episodes")
    for _ in scenarios:
        ts = env.reset()
        while not ts.last():
            ts = env.step(learner_actions(env.task, ts.observation, policies))
        outcomes.append(env.task.outcome)
        lengths.append(env.task.steps)
        interceptors.append(-1 if env.task.interceptor is None else int(env.task.interceptor))
        bar.update(1)
    bar.close()
    return {
        "outcomes": outcomes,
        "lengths": lengths,
        "env_steps": int(sum(lengths)),
        "interceptors": interceptors,
    }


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
    batch_size: int = BATCH_SIZE,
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
        "interceptors": [i for p in parts for i in p.get("interceptors", [])],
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
    batch_size: int = BATCH_SIZE,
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
        instance): the episodes run as ``chunks`` Ray tasks (:func:`run_chunked`) and merge
        into the same result as a local run.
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
    n_def = config.defender.count
    hits = np.asarray(raw.get("interceptors", []), np.int64)
    return summarize(
        counts,
        mean_episode_length=float(lengths.mean()),
        wall_seconds=wall,
        env_steps=raw["env_steps"],
        # interceptions by defender index (docs/design.md §12)
        interceptions=[int((hits == i).sum()) for i in range(n_def)]
        if len(hits) and "defender" in spec.flying
        else None,
        stage=stage,
        model=config.sim.model,
        seed=seed,
        scenarios=str(scenarios) if isinstance(scenarios, (str, Path)) else None,
        backend=backend,
        attacker=str(attacker or "heuristic"),
        defender=str(defender or "heuristic") if "defender" in spec.flying else None,
        episode_outcomes=list(raw["outcomes"]) if len(raw["outcomes"]) <= 100_000 else None,
    )


def run_chunked(
    stage: str,
    attacker,
    defender,
    episodes: int,
    *,
    address: str | None,
    chunks: int | None = None,
    progress: bool = False,
    num_cpus: int | None = None,
    **run_kwargs,
) -> dict:
    """:func:`run_episodes` over ``episodes`` split into Ray tasks
    (:func:`uavmj.experiments.distributed.map_ray`), merged.

    The merged ``{"outcomes", "lengths", "env_steps"}`` equals one local
    ``run_episodes(stage, attacker, defender, 0, episodes, ...)``: episode ``k``'s outcome depends
    only on ``k`` (see the module docstring), whatever the chunking.

    Args:
        stage, attacker, defender: as :func:`run_episodes` (SPEC strings are resolved inside
            each worker).
        episodes: number of episodes.
        address: see :mod:`uavmj.experiments.distributed` (``"local"`` starts a local instance).
        chunks: number of tasks (default 4 per CPU of the cluster, at most ``episodes``).
        progress: a progress bar over episodes, advanced as chunks finish.
        num_cpus: CPUs of a new local instance.
        run_kwargs: ``config``, ``seed``, ``scenarios``, ``backend``, ``batch_size``.
    """
    attacker, defender = _absolute_spec(attacker), _absolute_spec(defender)
    run_kwargs.pop("progress", None)
    with ray_session(address, num_cpus=num_cpus) as ray:
        n = chunks if chunks is not None else 4 * cluster_cpus(ray)
        bounds = chunk_bounds(episodes, n)
        bar = tqdm(total=episodes, disable=not progress, unit="episodes", dynamic_ncols=True)
        try:
            parts = map_ray(
                run_episodes,
                [dict(start=s, count=c) for s, c in bounds],
                shared=dict(stage=stage, attacker=attacker, defender=defender, **run_kwargs),
                address=address,
                on_result=lambda i, _: bar.update(bounds[i][1]),
            )
        finally:
            bar.close()
    return merge_raw(parts)
