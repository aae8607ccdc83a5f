"""N worlds of one task stepped together (see :mod:`uavmj.batch.env`)."""

from uavmj.batch.env import (
    RAY_BACKENDS,
    BatchEnv,
    BatchStep,
    episode_scenario,
    evaluate_batched,
    run_episodes,
)

__all__ = [
    "RAY_BACKENDS",
    "BatchEnv",
    "BatchStep",
    "episode_scenario",
    "evaluate_batched",
    "run_episodes",
]
