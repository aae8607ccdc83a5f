"""The per-seed counters of a K-seed run, in one record the loop, the checkpoint and the logs
share."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["SeedCounters"]


@dataclass
class SeedCounters:
    """Every per-seed counter of a run of ``K`` seeds, ``(K,)`` unless stated."""

    done_eps: np.ndarray
    """episodes completed"""
    env_steps: np.ndarray
    """env steps, all sessions"""
    scenario_index: np.ndarray
    """the next line of a scenario file"""
    pool_choice: np.ndarray
    """the pool member the running episode faces"""
    ep_step: np.ndarray
    """steps of the running episode"""
    ep_return: np.ndarray
    """``(K, L)`` its return so far, per learner row"""
    ep_updates: np.ndarray
    """updates in it"""
    loss_sum: dict[str, torch.Tensor]
    """each logged update number's sum over them, ``(K,)`` or ``(K, n)`` for n agents"""

    @classmethod
    def zeros(
        cls, k: int, lanes: int, loss_shape: tuple[int, ...], loss_names: tuple[str, ...]
    ) -> SeedCounters:
        """All zero for ``k`` seeds of ``lanes`` learner rows."""
        return cls(
            done_eps=np.zeros(k, np.int64),
            env_steps=np.zeros(k, np.int64),
            scenario_index=np.zeros(k, np.int64),
            pool_choice=np.zeros(k, np.int64),
            ep_step=np.zeros(k, np.int64),
            ep_return=np.zeros((k, lanes)),
            ep_updates=np.zeros(k, np.int64),
            loss_sum={key: torch.zeros(loss_shape) for key in loss_names},
        )

    def begin(self, rows: np.ndarray) -> None:
        """The seeds ``rows`` start an episode: its sums go back to zero."""
        self.ep_step[rows] = 0
        self.ep_return[rows] = 0.0
        self.ep_updates[rows] = 0
        for v in self.loss_sum.values():
            v[torch.from_numpy(np.asarray(rows, np.int64))] = 0.0

    def episode_state(self) -> dict:
        """The checkpoint's ``trainer`` block: where each seed stands in its running episode."""
        return {
            "done_eps": torch.from_numpy(self.done_eps.copy()),
            "ep_step": torch.from_numpy(self.ep_step.copy()),
            "ep_return": torch.from_numpy(self.ep_return.copy()),
            "ep_updates": torch.from_numpy(self.ep_updates.copy()),
            "loss_sum": {key: v.clone() for key, v in self.loss_sum.items()},
        }

    def load_episode_state(self, tr: dict) -> None:
        """Restore :meth:`episode_state`."""
        self.done_eps[:] = tr["done_eps"].numpy()
        self.ep_step[:] = tr["ep_step"].numpy()
        self.ep_return[:] = tr["ep_return"].numpy()
        self.ep_updates[:] = tr["ep_updates"].numpy()
        for key, v in self.loss_sum.items():
            v[:] = tr["loss_sum"][key]
