"""The action-history part of the observations (docs/design.md §3.12): a UAV's own last k
actions, the memory option ``observation.previous_actions`` (default 0: none).

A UAV's history is ``(..., 2 k)``: ``[a_{t-1}, a_{t-2}, ..., a_{t-k}]``, the latest first,
each action clipped to [-1, 1] as the action scaling clips it (acceleration, turn rate), zeros
before the first step. Every flying UAV keeps its own, the learners' and the frozen
opponents' alike, so that a frozen policy trained with memory reads its own past actions. It
sits after the state and the radar numbers and before a defender's team part
(:func:`own_part`), so that a memoryless policy reads a prefix of a memory observation.

The single task (:class:`uavmj.tasks.task.UavTask`) keeps one ``(2 k,)`` array per UAV, the
batch (:class:`uavmj.batch.BatchEnv`) one ``(B, 2 k)`` array per UAV in its active rows; both
push through :func:`push_action` and compose through :func:`own_part`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from uavmj.sim.config import Config

__all__ = ["ACTION_FIELDS", "history_size", "new_history", "own_part", "push_action", "push_rows"]

#: Numbers per remembered action: (acceleration, turn rate), each in [-1, 1]
ACTION_FIELDS = 2


def history_size(config: Config) -> int:
    """Numbers of a UAV's action history: ``2 observation.previous_actions`` (0: no memory)."""
    return ACTION_FIELDS * int(config.observation.previous_actions)


def new_history(config: Config, shape: tuple[int, ...] = ()) -> np.ndarray:
    """An episode's first history: zeros ``shape + (2 k,)``."""
    return np.zeros(tuple(shape) + (history_size(config),))


def push_action(history: np.ndarray, action: np.ndarray) -> np.ndarray:
    """The history ``(..., 2 k)`` after ``action`` ``(..., 2)``: the clipped action first, the
    oldest dropped (a new array; ``history`` itself when ``k = 0``)."""
    n = history.shape[-1]
    if n == 0:
        return history
    a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
    return np.concatenate([a, history[..., : n - ACTION_FIELDS]], axis=-1)


def push_rows(
    history: Mapping[str, np.ndarray],
    actions: Mapping[str, np.ndarray],
    flying: Mapping[str, np.ndarray],
) -> dict[str, np.ndarray]:
    """The batch's histories ``{uav: (B, 2 k)}`` after one step of ``actions`` ``{uav: (B,
    2)}``; a UAV of ``flying`` (``{defender: (B,) bool}``, before the step) keeps its history
    where it did not fly, as the single task pushes only the UAVs it commands. Empty stays
    empty (no memory)."""
    out = {}
    for u, h in history.items():
        new = push_action(h, actions[u])
        out[u] = np.where(flying[u][:, None], new, h) if u in flying else new
    return out


def own_part(
    state: np.ndarray, radar: np.ndarray | None = None, history: np.ndarray | None = None
) -> np.ndarray:
    """A UAV's own numbers ``(..., n)``: its state, then its radar numbers (§3.10) and its
    action history where it has them; ``state`` itself when it has neither, so that the
    default observations are the arrays they always were."""
    parts = [p for p in (radar, history) if p is not None and p.shape[-1]]
    return np.concatenate([state, *parts], axis=-1) if parts else state
