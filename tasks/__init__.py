"""dm_control tasks of the curriculum (paper Table 1) and the duel; registry and adapters.

>>> from uavmj import tasks
>>> env = tasks.load("stage1", model="kinematic", seed=0)
>>> ts = env.reset(); ts.observation["state"].shape
(11,)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from dm_control.rl import control

from uavmj.sim.config import Config, replace
from uavmj.sim.physics import make_physics
from uavmj.tasks.heuristics import HEURISTICS, OptimalRayPilot
from uavmj.tasks.stages import ALL_TASKS, STAGES, StageError, StageSpec, stage_spec
from uavmj.tasks.task import STATE_SIZE, ScenarioLike, ScenarioSource, UavTask, make_environment

__all__ = [
    "ALL_TASKS",
    "STAGES",
    "STATE_SIZE",
    "StageError",
    "StageSpec",
    "UavTask",
    "load",
    "make_task",
    "stage_spec",
]


def make_task(
    name: str,
    *,
    config: Config,
    seed=None,
    scenario: ScenarioLike = None,
    opponent: Callable | None = None,
) -> UavTask:
    """The :class:`UavTask` of ``name`` (see :func:`load`)."""
    spec = stage_spec(name)
    opponents = {}
    if spec.opponent is not None and isinstance(opponent, Mapping):
        # one policy per opponent UAV (the defenders of a MADDPG team, docs/design.md §12)
        need = spec.opponent_uavs(config.defender.count)
        if sorted(opponent) != sorted(need):
            raise ValueError(
                f"the {spec.opponent} team flies {sorted(opponent)}, this world has "
                f"{list(need)} (defender.count = {config.defender.count})"
            )
        opponents.update(opponent)
    elif spec.opponent is not None:
        opponents[spec.opponent] = (
            opponent if opponent is not None else HEURISTICS[spec.opponent](config)
        )
    elif opponent is not None:
        raise ValueError(f"task {name!r} takes no opponent: every UAV in it learns or is absent")
    return UavTask(
        config=config,
        stage=spec,
        opponents=opponents,
        scenarios=ScenarioSource(scenario, config),
        random=seed,
    )


def load(
    name: str,
    *,
    model: str | None = "kinematic",
    seed=None,
    scenario: ScenarioLike | Path = None,
    config: Config | None = None,
    opponent: Callable | None = None,
) -> control.Environment:
    """A dm_control ``Environment`` for task ``name`` (one of :data:`ALL_TASKS`).

    Args:
      name: ``stage1``, ``stage2``, ``stage3`` or ``duel``.
      model: ``"kinematic"`` or ``"dynamic"``; ``None`` keeps ``config.sim.model``.
      seed: seed of the task's random layouts (int, ``RandomState`` or None).
      scenario: a scenario dict (one line of a scenario file), a :class:`Scenario`, a list of
        them, or a path to a JSON-lines file whose lines are used in turn; None samples layouts.
      config: settings (default: the paper's).
      opponent: frozen policy of the other UAV in stage2 (the attacker) and stage3 (the
        defender); default the scripted pilot of :mod:`uavmj.tasks.heuristics`.
    """
    config = config or Config()
    if model is not None and model != config.sim.model:
        config = replace(config, sim={"model": model})
    task = make_task(name, config=config, seed=seed, scenario=scenario, opponent=opponent)
    physics = make_physics(config, radii_km=task.scenarios.radii_km(config))
    return make_environment(task, physics)


__all__ += ["OptimalRayPilot", "HEURISTICS"]
