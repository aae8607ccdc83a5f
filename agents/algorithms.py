"""The registry of learning algorithms: the one place that names them (torch-free).

The trainer, the command line, config validation and the curriculum read :data:`ALGORITHMS`;
a new algorithm is one :func:`register` call with a stacked learner that follows
:class:`uavmj.agents.stacked.learner.Learner` (docs/design.md §10).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "algorithm",
    "default_algorithm",
    "register",
    "single_algorithms",
]


@dataclass(frozen=True)
class Algorithm:
    """One learning algorithm as the trainer sees it."""

    name: str
    """the ``--algo`` value, also recorded in run.json, checkpoints and policy files"""
    joint: bool
    """True: one transition holds every agent's observation and action (centralised critics:
    MADDPG); False: one learner per seed whose transitions are one UAV's (DDPG, TD3, SAC)"""
    learner: str
    """``module:Class`` of the stacked learner, imported when a run starts (it loads torch)"""
    section: str
    """the config section of the algorithm's own keys (the shared ones are in ``ddpg``)"""
    losses: tuple[str, ...]
    """the per-update numbers its learner returns, logged per episode as columns"""
    summary: str
    """one line for ``--help`` and the docs"""

    def learner_class(self) -> type:
        """The stacked learner class (imports torch)."""
        module, _, name = self.learner.partition(":")
        return getattr(importlib.import_module(module), name)

    def learning_starts(self, config: Any) -> int:
        """Transitions stored before updates begin: the algorithm section's own key, else
        ``ddpg.learning_starts``."""
        own = getattr(config, self.section, None)
        return int(getattr(own, "learning_starts", config.ddpg.learning_starts))


ALGORITHMS: dict[str, Algorithm] = {}


def register(algo: Algorithm) -> Algorithm:
    """Add ``algo`` to :data:`ALGORITHMS` (its name must be new); returns it."""
    if algo.name in ALGORITHMS:
        raise ValueError(f"algorithm {algo.name!r} is registered already")
    ALGORITHMS[algo.name] = algo
    return algo


def algorithm(name: str) -> Algorithm:
    """The registered algorithm ``name``; a :class:`ValueError` lists the choices."""
    try:
        return ALGORITHMS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"algo = {name!r} is not allowed: one of {', '.join(map(repr, ALGORITHMS))}"
        ) from None


def default_algorithm(joint: bool) -> str:
    """The paper's algorithm: ``ddpg`` for one learning side, ``maddpg`` for both."""
    return _DEFAULTS[joint]


def single_algorithms() -> tuple[str, ...]:
    """The algorithms that train one side (stages 1-4; shared-parameter defender teams)."""
    return tuple(a.name for a in ALGORITHMS.values() if not a.joint)


_STACKED = "uavmj.agents.stacked"
_DDPG_LOSSES = ("critic_loss", "actor_loss")

register(
    Algorithm(
        "ddpg",
        joint=False,
        learner=f"{_STACKED}.ddpg:StackedDDPG",
        section="ddpg",
        losses=_DDPG_LOSSES,
        summary="DDPG, the paper's learner (section 3.4, Table 5)",
    )
)
register(
    Algorithm(
        "maddpg",
        joint=True,
        learner=f"{_STACKED}.ddpg:StackedMADDPG",
        section="ddpg",
        losses=_DDPG_LOSSES,
        summary="MADDPG: DDPG with centralised critics over every agent (the paper's duel)",
    )
)
register(
    Algorithm(
        "td3",
        joint=False,
        learner=f"{_STACKED}.td3:StackedTD3",
        section="td3",
        losses=_DDPG_LOSSES,
        summary="TD3: twin critics, target-policy smoothing, a delayed actor",
    )
)
register(
    Algorithm(
        "sac",
        joint=False,
        learner=f"{_STACKED}.sac:StackedSAC",
        section="sac",
        losses=("critic_loss", "actor_loss", "temperature_loss", "temperature"),
        summary="SAC: a tanh-Gaussian actor, twin critics and a learned temperature",
    )
)

_DEFAULTS = {False: "ddpg", True: "maddpg"}
