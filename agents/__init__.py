"""PyTorch agents: replay buffer, DDPG, MADDPG, the transfer curriculum, checkpoints, policies.

=================  ==========================================================================
module             what it holds
=================  ==========================================================================
``buffer``         :class:`Batch`, the typed minibatch
``networks``       MLP builder, :class:`Actor`, :class:`Critic`, soft update, shape-checked load
``exploration``    eq. 10-11 noise and epsilon-random actions, their linear schedules
``ddpg``           :class:`DDPG` (paper section 3.4)
``maddpg``         :class:`MADDPG`: ``ddpg`` with centralised critics
``training``       :func:`train` one stage into a run directory (:class:`RunSpec`)
``trainer``        :class:`Trainer`: K seeds trained in lockstep in one batch (build, resume,
                   step, update, evaluate, checkpoint, export) behind :func:`train`
``stacked``        K learners as stacked weights: :class:`StackedDDPG`, ``StackedMADDPG``,
                   ``StackedReplay``, ``SeedAdam`` (``ddpg`` / ``maddpg`` are the eager
                   references they are tested against)
``curriculum``     the five runs of paper Table 1 plus MADDPG
``checkpoint``     atomic ``checkpoint.pt`` with everything needed to resume exactly
``files``          the checked torch files: a SHA-256 of every byte, finite tensors
``headers``        a policy's or checkpoint's header fields, checked before anything is built
``policy``         ``policy.pt`` export and :func:`load_policy` (path, run dir, ``shipped:NAME``,
                   ``heuristic:SIDE``)
``presets``        ``paper`` and ``tuned`` config overlays
``runlog``         ``episodes.csv`` / ``run.json`` writers and readers
=================  ==========================================================================

The names below are imported lazily, so that ``import uavmj.agents`` does not load torch.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "DDPG": "uavmj.agents.ddpg",
    "MADDPG": "uavmj.agents.maddpg",
    "Policy": "uavmj.agents.policy",
    "PolicyError": "uavmj.agents.policy",
    "export_policy": "uavmj.agents.policy",
    "load_policy": "uavmj.agents.policy",
    "Batch": "uavmj.agents.buffer",
    "RunSpec": "uavmj.agents.spec",
    "train": "uavmj.agents.training",
    "run_curriculum": "uavmj.agents.curriculum",
    "build_config": "uavmj.agents.presets",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'uavmj.agents' has no attribute {name!r}")
