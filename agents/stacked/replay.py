"""K replay buffers in one tensor (:class:`StackedReplay`), each sampled from its own stream."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from uavmj.agents.buffer import Batch
from uavmj.agents.streams import splitmix64

__all__ = ["StackedReplay"]


class StackedReplay:
    """``K`` ring buffers of ``capacity`` transitions in one ``(K, capacity, F)`` float32 tensor.

    Each row packs ``obs, action, reward, discount, next_obs`` (flattened, in that order), so one
    ``index_select`` gathers a whole ``(K, B)`` minibatch. Sizes and insert positions are per seed
    (``(K,)`` NumPy arrays); seed ``k``'s indices are SplitMix64 outputs keyed by
    ``SeedSequence([seeds[k], 2])`` at seed ``k``'s own draw counter, which advances only when
    seed ``k`` is active, so its samples never depend on the other seeds.

    Args:
        seeds: one per buffer.
        capacity: transitions kept per seed (``cfg.buffer_size``).
        obs_shape, action_shape, reward_shape: one transition's shapes (MADDPG with ``n``
            agents: ``(n, obs_dim)``, ``(n, act_dim)``, ``(n,)``).
        discount_shape: ``()`` (default): one discount per transition, shared by its agents;
            ``(n,)``: one per agent (an agent out of the episode has 0 while the others go on).
        learning_starts: a seed is :attr:`ready` once it holds this many transitions (clamped to
            ``[1, capacity]``, as in ``training.py``: the paper's "buffer full" by default).
    """

    def __init__(
        self,
        seeds: Sequence[int],
        capacity: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...],
        *,
        reward_shape: tuple[int, ...] = (),
        discount_shape: tuple[int, ...] = (),
        learning_starts: int | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity = {capacity} must be at least 1")
        self.seeds = tuple(int(s) for s in seeds)
        self.k, self.capacity = len(self.seeds), int(capacity)
        self.shapes = {
            "obs": tuple(obs_shape),
            "action": tuple(action_shape),
            "reward": tuple(reward_shape),
            "discount": tuple(discount_shape),
            "next_obs": tuple(obs_shape),
        }
        widths = [int(np.prod(s, dtype=np.int64)) for s in self.shapes.values()]
        self._slices = dict(zip(self.shapes, np.cumsum([0, *widths]).tolist(), strict=False))
        self.width = sum(widths)
        self._width = dict(zip(self.shapes, widths, strict=True))
        self._data = torch.zeros(self.k, self.capacity, self.width)
        self._next = np.zeros(self.k, np.int64)
        self._size = np.zeros(self.k, np.int64)
        starts = self.capacity if learning_starts is None else learning_starts
        self.learning_starts = max(min(int(starts), self.capacity), 1)
        self._key = np.array(
            [np.random.SeedSequence([s, 2]).generate_state(1, np.uint64)[0] for s in self.seeds],
            dtype=np.uint64,
        )
        self._drawn = np.zeros(self.k, np.uint64)  # indices drawn so far, per seed
        self._row_base = torch.arange(self.k).unsqueeze(1) * self.capacity  # (K, 1)

    @property
    def sizes(self) -> np.ndarray:
        """``(K,)`` transitions stored per seed."""
        return self._size.copy()

    @property
    def ready(self) -> np.ndarray:
        """``(K,)`` bool: seeds holding at least ``learning_starts`` transitions (learning)."""
        return self._size >= self.learning_starts

    def add(self, obs, action, reward, discount, next_obs, mask: np.ndarray | None = None) -> None:
        """Store one transition per seed: arrays ``(K, *shape)``, the discount
        ``(K, *discount_shape)``; ``mask (K,)`` picks seeds."""
        k = self.k
        row = np.concatenate(
            [np.reshape(np.asarray(x, np.float32), (k, -1)) for x in (obs, action, reward)]
            + [np.reshape(np.asarray(discount, np.float32), (k, self._width["discount"]))]
            + [np.reshape(np.asarray(next_obs, np.float32), (k, -1))],
            axis=1,
        )
        if row.shape[1] != self.width:
            raise ValueError(f"a transition has {row.shape[1]} numbers, this buffer {self.width}")
        ks = np.arange(k) if mask is None else np.flatnonzero(mask)
        pos = self._next[ks]
        self._data[torch.from_numpy(ks), torch.from_numpy(pos)] = torch.from_numpy(row[ks])
        self._next[ks] = (pos + 1) % self.capacity
        self._size[ks] = np.minimum(self._size[ks] + 1, self.capacity)

    def indices(self, batch_size: int, active: np.ndarray | None = None) -> np.ndarray:
        """``(K, batch_size)`` int64 row indices, uniform over each seed's stored transitions.

        Only ``active`` seeds (default: :attr:`ready`) advance their draw counter; inactive
        seeds get indices too (into whatever they hold), for a loss that is masked anyway.
        """
        active = self.ready if active is None else np.asarray(active, bool)
        counter = self._drawn[:, None] + np.arange(batch_size, dtype=np.uint64)
        z = splitmix64(self._key[:, None], counter)
        idx = z % np.maximum(self._size, 1).astype(np.uint64)[:, None]
        self._drawn += active.astype(np.uint64) * np.uint64(batch_size)
        return idx.astype(np.int64)

    def gather(self, idx: np.ndarray | torch.Tensor) -> Batch:
        """The transitions at ``idx (K, B)`` as a :class:`Batch` of ``(K, B, *shape)`` tensors."""
        idx = torch.as_tensor(idx, dtype=torch.int64)
        k, b = idx.shape
        rows = self._data.view(-1, self.width).index_select(0, (idx + self._row_base).view(-1))
        rows = rows.view(k, b, self.width)
        out = {}
        for name, shape in self.shapes.items():
            lo = self._slices[name]
            out[name] = rows[..., lo : lo + self._width[name]].reshape(k, b, *shape)
        return Batch(**out)

    def sample(self, batch_size: int, active: np.ndarray | None = None) -> Batch:
        """``batch_size`` transitions per seed, ``(K, batch_size, *shape)``; see :meth:`indices`."""
        return self.gather(self.indices(batch_size, active))

    def state_dict(self) -> dict:
        """Contents ``(K, capacity, F)``, write positions, sizes and draw counters (checkpoints)."""
        return {
            "seeds": list(self.seeds),
            "data": self._data,
            "next": torch.from_numpy(self._next.copy()),
            "size": torch.from_numpy(self._size.copy()),
            "drawn": torch.from_numpy(self._drawn.astype(np.int64)),
        }

    def load_state_dict(
        self, state: dict, rows: Sequence[int] | None = None, *, draws: bool = True
    ) -> None:
        """Restore :meth:`state_dict`; ``rows[k]`` picks the saved seed row of buffer ``k``
        (default: the same seeds in the same order); ``draws=False`` keeps this buffer's own
        draw counters (fine-tuning continues the transitions, not the sampling stream)."""
        if rows is None:
            if list(state["seeds"]) != list(self.seeds):
                raise ValueError(f"replay of seeds {state['seeds']}, this one {list(self.seeds)}")
            rows = list(range(self.k))
        data = state["data"]
        if tuple(data.shape[1:]) != (self.capacity, self.width):
            raise ValueError(
                f"replay of {data.shape[1]} x {data.shape[2]} (capacity x numbers), this one "
                f"{self.capacity} x {self.width}"
            )
        idx = torch.as_tensor(list(rows), dtype=torch.int64)
        self._data.copy_(data.index_select(0, idx))
        self._next = state["next"].numpy()[list(rows)].copy()
        self._size = state["size"].numpy()[list(rows)].copy()
        if draws:
            self._drawn = state["drawn"].numpy()[list(rows)].astype(np.uint64)
