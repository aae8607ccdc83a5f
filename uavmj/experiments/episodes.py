"""Episodes played headless and rendered from their recorded states (used by ``uavmj render``).

Each episode is played first (fast) with its physics state recorded at every control step; a
chosen episode is then rendered from those states, one frame per step plus the initial state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from uavmj import tasks
from uavmj.render.renderer import render_frame
from uavmj.render.trails import TrailRecorder
from uavmj.tasks.stages import stage_spec
from uavmj.tasks.task import learner_actions

__all__ = ["EpisodeRecord", "make_env", "play_episode", "render_record"]


@dataclass
class EpisodeRecord:
    """One played episode: the physics state at every control step (initial state first)."""

    index: int
    states: list[np.ndarray] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    outcome: str | None = None

    @property
    def steps(self) -> int:
        return len(self.states) - 1


def make_env(
    stage: str,
    *,
    policies: dict[str, Callable],
    model: str | None = None,
    seed: int | None = 0,
    scenario=None,
    config=None,
):
    """The dm_control environment of ``stage`` with the frozen opponent's policy plugged in."""
    side = stage_spec(stage).opponent
    opponent = policies.get(side) if side is not None else None
    return tasks.load(
        stage, model=model, seed=seed, scenario=scenario, config=config, opponent=opponent
    )


def play_episode(
    env,
    stage: str,
    policies: dict[str, Callable],
    index: int = 0,
    on_step: Callable | None = None,
) -> EpisodeRecord:
    """Play one episode headless, recording the physics state after reset and every step;
    ``on_step(physics)``, if given, is called at each of those states."""
    physics = env.physics
    ts = env.reset()
    rec = EpisodeRecord(index)
    rec.states.append(physics.get_state().copy())
    rec.times.append(float(physics.data.time))
    if on_step is not None:
        on_step(physics)
    while not ts.last():
        ts = env.step(learner_actions(env.task, ts.observation, policies))
        rec.states.append(physics.get_state().copy())
        rec.times.append(float(physics.data.time))
        if on_step is not None:
            on_step(physics)
    rec.outcome = env.task.outcome
    return rec


def render_record(
    physics,
    record: EpisodeRecord,
    *,
    width: int,
    height: int,
    camera: str = "top",
    hud: bool = True,
    options=None,
    frames: bool = True,
    on_frame: Callable[[np.ndarray], None] | None = None,
    progress=None,
) -> np.ndarray:
    """Replay ``record`` on ``physics`` (which still holds that episode's layout) and render.

    Calls ``on_frame(frame)`` for every step (initial state first) if ``frames``; returns the
    final frame with the full trails and the outcome in the HUD. Leaves ``physics`` in the
    episode's final state.
    """
    trails = TrailRecorder()
    last = None
    n = len(record.states)
    for k, (state, t) in enumerate(zip(record.states, record.times, strict=True)):
        physics.set_state(state)
        physics.data.time = t
        physics.update_sensors()
        if k == 0:
            trails.reset(physics)
        else:
            trails.record(physics)
        final = k == n - 1
        if final:
            trails.finish(record.outcome)
        if frames or final:
            last = render_frame(
                physics,
                trails,
                width=width,
                height=height,
                camera=camera,
                hud=hud,
                options=options,
            )
            if frames and on_frame is not None:
                on_frame(last)
        if progress is not None:
            progress.update(1)
    return last
