"""K learners of K seeds as stacked weights: networks, the per-seed Adam, the replay, the learners.

=================  ==========================================================================
module             what it holds
=================  ==========================================================================
``networks``       :class:`StackedMLP` and its actors and critics (twin, Gaussian),
                   :class:`StackedPolicy` (K frozen actors as one opponent)
``adam``           :class:`SeedAdam`: Adam with a step count per member
``replay``         :class:`StackedReplay`: K ring buffers in one tensor
``learner``        the :class:`Learner` protocol the trainer talks to, :class:`StackedLearner`
``ddpg``           :class:`StackedDDPG`, :class:`StackedMADDPG`
``td3``            :class:`StackedTD3`
``sac``            :class:`StackedSAC`
=================  ==========================================================================
"""

from uavmj.agents.stacked.adam import OPTIMIZERS, SeedAdam
from uavmj.agents.stacked.ddpg import StackedDDPG, StackedMADDPG
from uavmj.agents.stacked.learner import Learner, StackedLearner
from uavmj.agents.stacked.networks import (
    StackedActor,
    StackedCritic,
    StackedGaussianActor,
    StackedMLP,
    StackedPolicy,
    StackedTwinCritic,
)
from uavmj.agents.stacked.replay import StackedReplay

__all__ = [
    "OPTIMIZERS",
    "Learner",
    "SeedAdam",
    "StackedActor",
    "StackedCritic",
    "StackedDDPG",
    "StackedGaussianActor",
    "StackedLearner",
    "StackedMADDPG",
    "StackedMLP",
    "StackedPolicy",
    "StackedReplay",
    "StackedTwinCritic",
]
