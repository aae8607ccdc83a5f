""":func:`train`: one stage of the curriculum (paper Table 2) for one seed or K seeds at once.

:func:`train` runs one stage of the curriculum (paper Table 2) into a run directory::

    out/config.toml      the full config of the run (preset, file and overrides applied)
    out/run.json         stage, algo, seed, opponent, transfer source, git revision, status, speed
    out/episodes.csv     one row per episode (see :mod:`uavmj.agents.runlog`)
    out/checkpoint.pt    everything needed to continue exactly (:mod:`uavmj.agents.checkpoint`)
    out/policy.pt        the learner's actor (``policy_attacker.pt`` / ``policy_defender.pt``
                         for MADDPG), see :mod:`uavmj.agents.policy`

Reproducibility: seed ``s``'s layout of episode ``k`` is
:func:`uavmj.sim.scenarios.training_scenario` ``(s, k)``, its exploration noise is counter-based
on ``(s, k, step)`` and its replay sampling on its own draw counter; networks, optimisers,
buffers and counters are checkpointed at episode boundaries. A run resumed from the checkpoint
of episode ``k`` is therefore bit-identical to an uninterrupted one; the position in a
multi-line scenario file is checkpointed too. A resume must use the checkpoint's config; only
``ddpg.episodes`` may change, and only with ``extend`` (``--extend``), since the epsilon and
sigma schedules decay over it.

The run itself is :class:`uavmj.agents.trainer.Trainer`: K seeds in lockstep (K = 1 for ``seed``).
"""

from __future__ import annotations

from uavmj.agents.spec import (
    BEST_POLICY,
    WINDOW,
    RunResult,
    RunSpec,
    episode_seed,
    policy_paths,
)

__all__ = [
    "BEST_POLICY",
    "WINDOW",
    "RunResult",
    "RunSpec",
    "episode_seed",
    "policy_paths",
    "train",
]


def train(spec: RunSpec) -> RunResult:
    """Train one stage into ``spec.out``; see the module docstring. Returns a summary."""
    # the trainer loads torch (and imports this module): only when a run starts
    from uavmj.agents.trainer import Trainer

    return Trainer(spec).run()
