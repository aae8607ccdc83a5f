"""The compact arrays of :class:`~uavmj.batch.env.BatchEnv`: one row per active world."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from uavmj.tasks.rules import REWARD_TERMS

__all__ = ["ActiveWorlds"]


@dataclasses.dataclass(eq=False)
class ActiveWorlds:
    """The running worlds' arrays, rows in world-id order (``B`` rows; ``U`` columns are the
    UAVs in ``active_uavs`` order).

    Every array has the same rows, so that dropping finished worlds (:meth:`take`) and adding
    started ones (:meth:`merge`) treat them all alike. ``heading``, ``speed`` and ``state`` are
    readouts of the poses, refreshed after every change of the poses.
    """

    ids: np.ndarray  # (B,) int32 world ids
    steps: np.ndarray  # (B,) int64 steps of the episode so far
    mocap: np.ndarray  # (B, n_obstacles, 3) the sensing model's obstacle bodies
    obstacles: np.ndarray  # (B, n_obstacles, 3) x, y, radius (km)
    qpos: np.ndarray  # (B, U, 3) x, y, yaw
    qvel: np.ndarray  # (B, U, 3) their rates
    heading: np.ndarray  # (B, U) the wrapped yaws (rad)
    speed: np.ndarray  # (B, U) km/s
    goal_distance: np.ndarray  # (B, U) km, at the last step (the progress reward's base)
    returns: np.ndarray  # (B, U) episode sums of the rewards
    terms: dict[str, np.ndarray]  # reward term -> (B, U) its episode sums
    state: dict[str, np.ndarray]  # uav -> (B, 11) the rules' state
    obs: dict[str, np.ndarray]  # uav -> (B, n) observation (a crashed defender's frozen)
    alive: dict[str, np.ndarray]  # defender -> (B,) bool: still flying
    act: np.ndarray | None = None  # (B, U) thrust activations (dynamic model only)
    warm: np.ndarray | None = None  # (B, U, 3) qacc warm starts (dynamic model only)

    @classmethod
    def zeros(
        cls,
        n: int,
        n_uav: int,
        n_obstacles: int,
        state_size: int,
        obs_size: Mapping[str, int],
        defenders: Sequence[str],
        dynamic: bool,
        alive: bool = False,
    ) -> ActiveWorlds:
        """``n`` rows of zeros (ids 0, defenders ``alive``); the dynamic model's arrays only
        when ``dynamic``."""
        return cls(
            ids=np.zeros(n, dtype=np.int32),
            steps=np.zeros(n, dtype=np.int64),
            mocap=np.zeros((n, n_obstacles, 3)),
            obstacles=np.zeros((n, n_obstacles, 3)),
            qpos=np.zeros((n, n_uav, 3)),
            qvel=np.zeros((n, n_uav, 3)),
            heading=np.zeros((n, n_uav)),
            speed=np.zeros((n, n_uav)),
            goal_distance=np.zeros((n, n_uav)),
            returns=np.zeros((n, n_uav)),
            terms={t: np.zeros((n, n_uav)) for t in REWARD_TERMS},
            state={u: np.zeros((n, state_size)) for u in obs_size},
            obs={u: np.zeros((n, size)) for u, size in obs_size.items()},
            alive={d: np.full(n, alive) for d in defenders},
            act=np.zeros((n, n_uav)) if dynamic else None,
            warm=np.zeros((n, n_uav, 3)) if dynamic else None,
        )

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, rows: np.ndarray) -> ActiveWorlds:
        """The rows ``rows`` (a boolean mask or indices) of every array."""
        return self._map(lambda a: a[rows])

    def merge(self, new: ActiveWorlds) -> tuple[ActiveWorlds, np.ndarray]:
        """These rows and ``new``'s, in world-id order; and which rows are ``new``'s."""
        order = np.argsort(np.concatenate([self.ids, new.ids]), kind="stable")
        merged = self._map(lambda a, b: np.concatenate([a, b])[order], new)
        return merged, order >= len(self)

    def _map(self, f: Any, other: ActiveWorlds | None = None) -> ActiveWorlds:
        """Apply ``f`` to every array (with ``other``'s matching one as a second argument)."""
        out = {}
        for field in dataclasses.fields(self):
            a = getattr(self, field.name)
            b = None if other is None else getattr(other, field.name)
            if a is None:
                out[field.name] = None
            elif isinstance(a, dict):
                out[field.name] = {k: f(v) if b is None else f(v, b[k]) for k, v in a.items()}
            else:
                out[field.name] = f(a) if b is None else f(a, b)
        return ActiveWorlds(**out)
