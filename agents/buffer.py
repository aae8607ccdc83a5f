"""A pre-allocated replay buffer with uniform sampling and typed batches (DDPG and MADDPG).

The buffer stores NumPy arrays of fixed shape and hands out :class:`Batch` named tuples of
``torch.float32`` tensors: the one place where stored time steps become tensors. DDPG stores
``obs (obs_dim,)``, ``action (act_dim,)`` and a scalar reward; MADDPG stores both sides at once:
``obs (2, obs_dim)``, ``action (2, act_dim)``, ``reward (2,)``. The discount is always a scalar
per transition: 0 on a terminal step (no bootstrap), 1 otherwise (including time-limit
truncation, which bootstraps).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

__all__ = ["Batch", "ReplayBuffer"]


class Batch(NamedTuple):
    """A minibatch of ``n`` transitions; shapes ``(n, *field_shape)``, all float32 tensors."""

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    discount: torch.Tensor
    next_obs: torch.Tensor


_FIELDS = Batch._fields


class ReplayBuffer:
    """A ring buffer of ``capacity`` transitions with its own seeded NumPy generator.

    Args:
        capacity: the most transitions kept; the oldest is overwritten when full.
        obs_shape: shape of one observation, e.g. ``(11,)`` or ``(2, 11)``.
        action_shape: shape of one action, e.g. ``(2,)`` or ``(2, 2)``.
        reward_shape: ``()`` for one learner, ``(2,)`` for MADDPG's two sides.
        seed: seeds the sampling generator.
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...],
        *,
        reward_shape: tuple[int, ...] = (),
        seed: int | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity = {capacity} must be at least 1")
        self.capacity = int(capacity)
        self.shapes = {
            "obs": tuple(obs_shape),
            "action": tuple(action_shape),
            "reward": tuple(reward_shape),
            "discount": (),
            "next_obs": tuple(obs_shape),
        }
        self._data = {k: np.zeros((self.capacity, *s), np.float32) for k, s in self.shapes.items()}
        self._next = 0  # index the next transition is written to
        self._size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self._size

    @property
    def full(self) -> bool:
        """True once ``capacity`` transitions have been stored."""
        return self._size == self.capacity

    def add(self, obs, action, reward, discount, next_obs) -> None:
        """Store one transition (array-likes of the shapes given at construction)."""
        i = self._next
        d = self._data
        d["obs"][i] = obs
        d["action"][i] = action
        d["reward"][i] = reward
        d["discount"][i] = discount
        d["next_obs"][i] = next_obs
        self._next = (i + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement, as float32 tensors."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self._size, size=batch_size)
        return Batch(*(torch.from_numpy(self._data[k][idx]) for k in _FIELDS))

    def state_dict(self) -> dict:
        """The stored transitions (only the filled part), the write position and the RNG state.

        Everything is a tensor or a plain Python value, so that ``torch.load(weights_only=True)``
        reads it back.
        """
        n = self._size
        return {
            "capacity": self.capacity,
            "shapes": {k: list(s) for k, s in self.shapes.items()},
            "size": n,
            "next": self._next,
            "data": {k: torch.from_numpy(v[:n].copy()) for k, v in self._data.items()},
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; the capacity and shapes must match this buffer's."""
        shapes = {k: tuple(s) for k, s in state["shapes"].items()}
        if state["capacity"] != self.capacity or shapes != self.shapes:
            raise ValueError(
                f"replay buffer mismatch: saved capacity {state['capacity']} shapes {shapes}, "
                f"this buffer capacity {self.capacity} shapes {self.shapes}"
            )
        n = int(state["size"])
        for k, v in state["data"].items():
            self._data[k][:n] = v.numpy()
            self._data[k][n:] = 0.0
        self._size = n
        self._next = int(state["next"])
        self.rng.bit_generator.state = state["rng"]
