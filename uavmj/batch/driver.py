"""Whole evaluations on :class:`~uavmj.batch.env.BatchEnv`: episodes in batches, outcomes counted.

>>> from uavmj.batch import run_episodes
>>> from uavmj.tasks.heuristics import optimal_heading_attacker
>>> res = run_episodes("stage1", optimal_heading_attacker(), 100, seed=0, progress=False)
>>> sum(res["outcomes"].values())
100
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from tqdm import tqdm

from uavmj.batch.actions import Policy, fly_policies
from uavmj.batch.env import BatchEnv, default_threads
from uavmj.sim import names
from uavmj.sim.config import Config
from uavmj.sim.outcomes import OUTCOMES, RUNNING
from uavmj.sim.scenarios import Scenario
from uavmj.tasks.stages import stage_spec

__all__ = ["evaluate_batched", "run_episodes", "thread_safe"]

#: Worlds a worker of run_episodes should have at least before a second worker is used.
_MIN_WORKER_BATCH = 1000


def thread_safe(policy: Any) -> bool:
    """Whether ``policy`` may be called from several threads at once: it says so with a
    ``thread_safe = True`` attribute (uavmj's :class:`~uavmj.agents.policy.Policy` and
    ``TeamPolicy``, the scripted pilots of :mod:`uavmj.tasks.heuristics`), or it is a mapping
    of such policies, or None (the task's own pilots). Anything else is not assumed to be: a
    Stable-Baselines3 model's ``predict`` is not."""
    if policy is None:
        return True
    if isinstance(policy, Mapping):
        return all(thread_safe(p) for p in policy.values())
    return getattr(policy, "thread_safe", False) is True


def _policies(env: BatchEnv, policy: Any) -> dict[str, Policy]:
    """A policy per learner UAV: a dict may be keyed by UAV or by side (a side's policy flies
    each of its UAVs, §12); a lone callable flies every UAV of the one learning side."""
    if isinstance(policy, Mapping):
        missing = [u for u in env.learners if u not in policy and names.side(u) not in policy]
        if missing:
            raise ValueError(
                f"policies lack {missing}: task {env.task_name!r} needs {list(env.learners)}"
            )
        return {u: policy[u] if u in policy else policy[names.side(u)] for u in env.learners}
    if env.learner is None:
        raise ValueError(
            f"task {env.task_name!r} has learners {list(env.learners)}: pass a dict of policies"
        )
    return dict.fromkeys(env.learners, policy)


def run_episodes(
    task_name: str,
    policy: Policy | Mapping[str, Policy],
    n_episodes: int,
    *,
    model: str | None = "kinematic",
    config: Config | None = None,
    seed: int = 0,
    scenarios: Any = None,
    opponent: Callable | None = None,
    batch_size: int | None = None,
    progress: bool = True,
    nthread: int | None = None,
    workers: int | None = None,
    rays: str = "ray",
    pack: int | None = None,
) -> dict[str, Any]:
    """Run ``n_episodes`` episodes of ``task_name`` in batches and count the outcomes.

    Episode ``e`` plays scenario ``e % len(scenarios)`` or the layout sampled from
    ``(seed, e)``, whatever the batch size and worker count, so every policy pair meets the same
    layouts.

    Args:
      policy: a callable ``(B, 11) -> (B, 2)`` for the learner, called once per step on the
        active worlds of a worker's batch, or ``{uav or side: callable}`` (required in the
        duel). Every UAV of a side flies its side's policy, one call on all their rows; a
        policy gets the first ``obs_dim`` numbers of each observation when it has that
        attribute, else the 11-number state (:func:`uavmj.batch.actions.fly_policies`), so a
        one-defender policy flies each of ``defender.count`` defenders (docs/design.md §12).
      batch_size: worlds stepped together, over all workers (default ``min(n_episodes, 10000)``).
      nthread: CPU threads in all (default: the CPUs this process may use).
      workers: Python threads, each stepping its own :class:`BatchEnv` of ``batch_size /
        workers`` worlds with ``nthread / workers`` MuJoCo threads, so that numpy work and
        MuJoCo work of different worlds overlap (default 2 when there are 2 CPUs and at least
        2000 worlds, else 1). Several workers call the policies and the opponent from several
        threads at once, so they are used only when every one of them declares itself
        thread-safe (:func:`thread_safe`: a ``thread_safe = True`` attribute, as uavmj's
        policies and scripted pilots have); with any other callable (a Stable-Baselines3
        model's ``predict``, a plain function) the run takes one worker, whatever ``workers``
        says. A callable of your own that is safe to call concurrently (numpy functions and
        torch modules in ``no_grad`` are) may set ``f.thread_safe = True``. The result's
        ``workers`` is the number used.
      Other arguments as :class:`BatchEnv`.

    Returns:
      dict with ``task``, ``model``, ``n_episodes``, ``outcomes`` (label -> count, every label of
      :data:`uavmj.sim.outcomes.OUTCOMES`), ``outcome_codes`` ``(n,)``, ``interceptors``
      ``(n,)`` (the intercepting defender's index, -1 otherwise), ``lengths`` ``(n,)``,
      ``returns`` (uav -> ``(n,)``), ``env_steps`` (sum of lengths), ``wall_seconds``,
      ``env_steps_per_s``, ``batch_size``, ``workers`` and ``mujoco_seconds`` (``physics`` and
      ``rays``: wall seconds inside MuJoCo's C calls, summed over the workers, whose threads
      ran ``workers * wall_seconds`` in all).
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes = {n_episodes} must be >= 1")
    t_start = time.perf_counter()
    nthread = int(nthread or default_threads())
    size = min(int(batch_size or 10_000), n_episodes)
    if workers is None:
        # a second worker pays when each has enough worlds to amortise its per-step overhead
        workers = min(nthread, 2) if size >= 2 * _MIN_WORKER_BATCH else 1
    if not (thread_safe(policy) and thread_safe(opponent)):
        workers = 1  # called from one thread only
    workers = max(1, min(int(workers), size))
    per_worker = -(-size // workers)
    envs = [
        BatchEnv(
            task_name,
            per_worker,
            model=model,
            config=config,
            seed=seed,
            scenarios=scenarios,
            opponent=opponent,
            nthread=max(1, nthread // workers),
            rays=rays,
            pack=pack,
        )
        for _ in range(workers)
    ]
    policies = _policies(envs[0], policy)
    codes = np.full(n_episodes, RUNNING, dtype=np.int64)
    interceptors = np.full(n_episodes, -1, dtype=np.int64)
    lengths = np.zeros(n_episodes, dtype=np.int64)
    returns = {u: np.zeros(n_episodes) for u in envs[0].active_uavs}
    chunks = [
        np.arange(start, min(start + per_worker, n_episodes))
        for start in range(0, n_episodes, per_worker)
    ]
    bar = None
    if progress:
        bar = tqdm(total=n_episodes, unit="ep", file=sys.stderr, desc=task_name)

    lock = threading.Lock()

    state_size = 4 + envs[0].config.lidar.n_rays

    def work(w: int) -> None:
        env = envs[w]
        for eps in chunks[w::workers]:
            env.reset(eps)
            while env.n_active:
                before = env.n_active
                env.step_compact(fly_policies(policies, env.states(), state_size, env.radar_view))
                if bar is not None:
                    with lock:
                        bar.update(before - env.n_active)
            nb = len(eps)
            codes[eps] = env.outcome[:nb]
            interceptors[eps] = env.interceptor[:nb]
            lengths[eps] = env.steps[:nb]
            for u in env.active_uavs:
                returns[u][eps] = env.returns[u][:nb]

    if workers == 1:
        work(0)
    else:
        with ThreadPoolExecutor(workers) as pool:
            for f in [pool.submit(work, w) for w in range(workers)]:
                f.result()
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_start
    env_steps = int(lengths.sum())
    return {
        "task": task_name,
        "model": envs[0].model_name,
        "n_episodes": int(n_episodes),
        "outcomes": {name: int(np.sum(codes == i)) for i, name in enumerate(OUTCOMES)},
        "outcome_codes": codes,
        "interceptors": interceptors,
        "lengths": lengths,
        "returns": returns,
        "env_steps": env_steps,
        "wall_seconds": wall,
        "env_steps_per_s": env_steps / wall if wall > 0 else math.inf,
        "batch_size": size,
        "workers": workers,
        "mujoco_seconds": {
            k: float(sum(env.mujoco_seconds[k] for env in envs)) for k in envs[0].mujoco_seconds
        },
    }


def evaluate_batched(
    stage: str,
    policies: Mapping[str, Policy],
    layouts: Sequence[Scenario],
    *,
    config: Config,
    batch_size: int = 10_000,
    progress: bool = False,
    workers: int | None = None,
    nthread: int | None = None,
) -> dict[str, Any]:
    """The batch backend of :func:`uavmj.experiments.evaluation.run_episodes`: episode ``k`` flies
    ``layouts[k]``; ``policies`` has a policy per UAV of the stage (in stage 2 the attacker's and
    in stage 3 the defender's is the frozen opponent). The model is ``config.sim.model``. A
    side's policy flies every UAV of that side (all ``defender.count`` defenders, each on its
    own observation, docs/design.md §12).

    Returns ``{"outcomes": [label, ...], "lengths": [steps, ...], "env_steps": int}`` in
    episode order (the shape of the single backend's result; :func:`run_episodes` also gives
    the interceptors).
    """
    spec = stage_spec(stage)
    opponent = policies[spec.opponent] if spec.opponent else None
    learners = {}
    for u in spec.learners:  # a team (a mapping by UAV name) flies each defender its own way
        p = policies[u]
        learners.update(p if isinstance(p, Mapping) else {u: p})
    res = run_episodes(
        stage,
        learners,
        len(layouts),
        model=None,
        config=config,
        scenarios=list(layouts),
        opponent=opponent,
        batch_size=batch_size,
        progress=progress,
        workers=workers,
        nthread=nthread,
    )
    return {
        "outcomes": [OUTCOMES[c] for c in res["outcome_codes"]],
        "lengths": [int(n) for n in res["lengths"]],
        "env_steps": int(res["env_steps"]),
        "interceptors": [int(i) for i in res["interceptors"]],
    }
