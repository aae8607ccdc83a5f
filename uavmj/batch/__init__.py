"""N worlds of one task stepped together: :mod:`uavmj.batch.env` (the batch),
:mod:`uavmj.batch.driver` (whole evaluations), :mod:`uavmj.batch.models` (its MuJoCo models and
packed dynamics), :mod:`uavmj.batch.rays` (its lidar), :mod:`uavmj.batch.worlds` (its per-world
arrays and snapshot), :mod:`uavmj.batch.actions` (the actions of a step).
"""

from uavmj.batch.driver import evaluate_batched, run_episodes
from uavmj.batch.env import RAY_BACKENDS, BatchEnv, BatchStep, CompactStep
from uavmj.sim.scenarios import episode_scenario

__all__ = [
    "RAY_BACKENDS",
    "BatchEnv",
    "BatchStep",
    "CompactStep",
    "episode_scenario",
    "evaluate_batched",
    "run_episodes",
]
