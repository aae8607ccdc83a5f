"""The actions of a batch step: the learners' as given, checked; the frozen policies' flown."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from uavmj.tasks.rules import policy_input

__all__ = ["Policy", "check_finite", "fly_policies", "learner_actions"]

Policy = Callable[[np.ndarray], np.ndarray]


def learner_actions(
    actions: Any,
    task_name: str,
    learner: str | None,
    learners: tuple[str, ...],
    ids: np.ndarray,
    n_worlds: int,
) -> dict[str, np.ndarray]:
    """``{uav: (B, 2)}`` rows of the learners for the active worlds ``ids`` (``B`` of them).

    ``actions``: the learner's ``(B, 2)`` or ``(n_worlds, 2)`` rows, or a dict ``{uav: rows}``
    (required without a single ``learner``); several learning defenders also take their
    side's ``(B, N, 2)`` rows under ``learner``.

    Raises:
      ValueError: a learner's actions are missing or of another shape.
    """
    nb = len(ids)
    if not isinstance(actions, Mapping):
        if learner is None:
            raise ValueError(
                f"task {task_name!r} has learners {list(learners)}: "
                "pass actions as a dict {uav: (B, 2) array}"
            )
        actions = {learner: actions}
    if len(learners) > 1 and learner in actions:  # (B, N, 2): every defender
        rows = np.asarray(actions[learner], dtype=float)
        n = len(learners)
        if rows.shape[1:] != (n, 2):
            raise ValueError(
                f"{learner} actions have shape {rows.shape}: expected ({nb}, {n}, 2) "
                f"or ({n_worlds}, {n}, 2), a row per defender"
            )
        actions = {u: rows[:, i] for i, u in enumerate(learners)}
    out = {}
    for u in learners:
        if u not in actions:
            raise ValueError(f"actions lack {u!r}: need {list(learners)}")
        a = np.asarray(actions[u], dtype=float)
        if a.ndim == 1 and nb == 1:
            a = a[None]
        if a.shape == (n_worlds, 2) and nb != n_worlds:
            a = a[ids]
        if a.shape != (nb, 2):
            raise ValueError(
                f"{u} actions have shape {a.shape}: expected ({nb}, 2) for the active "
                f"worlds or ({n_worlds}, 2)"
            )
        out[u] = a
    return out


def check_finite(actions: Mapping[str, np.ndarray], ids: np.ndarray) -> None:
    """Raise ValueError naming the worlds ``ids`` (rows) where an action is not finite."""
    for u, a in actions.items():
        if not np.isfinite(a).all():
            rows = ids[~np.isfinite(a).all(axis=1)]
            raise ValueError(f"{u} actions are not finite in worlds {rows[:5].tolist()}")


def fly_policies(
    policies: Mapping[str, Policy],
    obs: Mapping[str, np.ndarray],
    state_size: int,
    radar: Callable[[], Mapping[str, np.ndarray]] | None = None,
) -> dict[str, np.ndarray]:
    """Actions ``{uav: (B, 2)}`` of frozen policies on the UAVs' observations ``{uav: (B, n)}``.

    UAVs that share a policy (the N defenders of a side) are flown by one call on their rows
    stacked; each policy gets its ``obs_dim`` first numbers of an observation, or the
    ``state_size``-number state, a radar pilot its state and its radar numbers ``{uav: (B,
    5)}`` of ``radar()`` (called once, only for a radar pilot;
    :func:`uavmj.tasks.rules.policy_input`, docs/design.md §3.10).
    """
    view: dict[str, Mapping[str, np.ndarray]] = {}

    def radar_of(u: str) -> np.ndarray | None:
        if radar is None:
            return None
        if not view:
            view["rows"] = radar()
        return view["rows"].get(u)

    groups: dict[int, list[str]] = {}
    for u, p in policies.items():
        groups.setdefault(id(p), []).append(u)
    out = {}
    for uavs in groups.values():
        policy = policies[uavs[0]]
        rows = [
            np.ascontiguousarray(policy_input(policy, obs[u], state_size, lambda u=u: radar_of(u)))
            for u in uavs
        ]
        x = rows[0] if len(rows) == 1 else np.concatenate(rows)
        a = np.asarray(policy(x), dtype=float).reshape(len(x), 2)
        nb = len(rows[0])
        for i, u in enumerate(uavs):
            out[u] = a[i * nb : (i + 1) * nb]
    return out
