"""Deterministic evaluation during training, and the best policy so far.

With ``RunSpec.eval_every = N`` the trainer (:meth:`uavmj.agents.trainer.Trainer.evaluate`)
stops every ``N`` episodes (at a checkpoint) and flies the current actor, without exploration
noise, on ``eval_episodes`` held-out layouts of the *selection* stream of ``eval_seed``
(:func:`uavmj.sim.layouts.selection_scenario`: disjoint by construction from the training
layouts and from the results layouts of ``uavmj eval`` / ``uavmj reproduce``, so that a
selected actor is never judged on the layouts it was selected on) against the run's frozen
opponent, all worlds batched
(:func:`uavmj.batch.run_episodes`). Each evaluation is a row of ``evals.csv``::

    episode, env_steps, win_rate, ci95_lo, ci95_hi, mean_length, <outcome counts>, best

and the actor with the highest win rate so far is exported as ``policy_best.pt`` (ties keep the
earlier one). Why: a deterministic DDPG actor's win rate moves by points between checkpoints
while the noisy training success hardly shows it, so the last actor is not the best one.

The evaluation draws nothing from the run's random streams, so a run with evaluations trains
exactly as one without, and a resumed run exactly as an uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from uavmj.batch import run_episodes
from uavmj.sim.config import Config
from uavmj.sim.layouts import selection_scenario
from uavmj.sim.stats import summarize
from uavmj.tasks.stages import stage_spec

__all__ = ["actor_policy", "evaluate_actors", "win_side"]


def actor_policy(actor: torch.nn.Module):
    """A batched policy ``(B, obs_dim) -> (B, act_dim)`` float64 of a torch actor (no noise)."""

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            return actor(x).numpy().astype(np.float64)

    policy.obs_dim = actor.obs_dim  # a team learner reads its team-mates' numbers too
    policy.thread_safe = True  # torch inference on an actor nothing changes meanwhile
    return policy


def win_side(stage: str) -> str:
    """Whose win rate judges a run of ``stage``: the stage table's judged side."""
    return stage_spec(stage).judged_side


def evaluate_actors(
    stage: str,
    actors: Mapping[str, torch.nn.Module],
    *,
    config: Config,
    opponent: Any,
    episodes: int,
    seed: int,
) -> dict[str, Any]:
    """Fly ``actors`` (``{side: actor}``, the learning sides of ``stage``) deterministically.

    Args:
        stage: ``stage1`` ... ``duel``.
        actors: the learners' actors.
        config: the run's config (its ``sim.model`` is used).
        opponent: the frozen opponent policy, or None for the task's scripted pilot.
        episodes: number of episodes (selection layouts ``0 .. episodes - 1`` of ``seed``).
        seed: selection-layout seed.

    Returns:
        ``{"win_rate", "ci95_lo", "ci95_hi", "mean_length", "outcomes": {label: count}}`` where
        the win rate is :func:`win_side`'s.
    """
    policies = {side: actor_policy(a) for side, a in actors.items()}
    res = run_episodes(
        stage,
        policies,
        int(episodes),
        model=None,
        config=config,
        scenarios=[selection_scenario(config, seed, k) for k in range(int(episodes))],
        opponent=opponent,
        progress=False,
    )
    summary = summarize(
        res["outcomes"],
        mean_episode_length=float(np.mean(res["lengths"])),
        wall_seconds=res["wall_seconds"],
        env_steps=res["env_steps"],
    )
    side = win_side(stage)
    lo, hi = summary[f"{side}_win_ci95"]
    return {
        "win_rate": summary[f"{side}_win_rate"],
        "ci95_lo": lo,
        "ci95_hi": hi,
        "mean_length": summary["mean_episode_length"],
        "outcomes": summary["outcomes"],
    }
