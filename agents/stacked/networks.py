"""Stacked networks: ``n`` independent MLPs as ``(n, in, out)`` weights, one ``baddbmm`` a layer.

A linear layer is ``torch.baddbmm(b, x, W)`` with ``W (n, in, out)``, ``b (n, 1, out)``,
``x (n, B, in)``, so one update of all members costs a handful of batched matrix products
instead of ``n`` Python updates (``benchmarks/bench_train.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

__all__ = [
    "StackedActor",
    "StackedCritic",
    "StackedGaussianActor",
    "StackedMLP",
    "StackedPolicy",
    "StackedTwinCritic",
]


class StackedMLP(nn.Module):
    """``n`` independent MLPs ``sizes[0] -> ... -> sizes[-1]`` (ReLU between layers).

    Weights are ``(n, in, out)``, biases ``(n, 1, out)``;
    ``forward``: ``(n, B, in) -> (n, B, out)``.
    """

    def __init__(self, n: int, sizes: Sequence[int]) -> None:
        super().__init__()
        self.n, self.sizes = int(n), tuple(int(s) for s in sizes)
        pairs = list(zip(self.sizes[:-1], self.sizes[1:], strict=True))
        self.weights = nn.ParameterList(nn.Parameter(torch.zeros(n, i, o)) for i, o in pairs)
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(n, 1, o)) for _, o in pairs)
        self._layers = tuple(zip(self.weights, self.biases, strict=True))  # no module lookups
        #: member indices ``(n',)`` the forward pass runs on (a gathered sub-stack), or None
        self.select: torch.Tensor | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self._layers) - 1
        sel = self.select
        for i, (w, b) in enumerate(self._layers):
            if sel is not None:
                w, b = w.index_select(0, sel), b.index_select(0, sel)
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

    def select_members(self, members: torch.Tensor | None) -> None:
        """Compute on the members ``members (n',)`` only (a gathered sub-stack); None: all."""
        self.select = members

    @torch.no_grad()
    def load_member(self, m: int, net: nn.Sequential) -> None:
        """Copy the eager ``net`` (``mlp(sizes)``: ``nn.Linear`` layers) into member ``m``; a
        net whose last layer has fewer outputs fills the first ones (a mean head)."""
        linears = [layer for layer in net if isinstance(layer, nn.Linear)]
        for (w, b), lin in zip(self._layers, linears, strict=True):
            out = lin.weight.shape[0]
            w[m, :, :out].copy_(lin.weight.T)
            b[m, 0, :out].copy_(lin.bias)

    @torch.no_grad()
    def store_member(self, m: int, net: nn.Sequential) -> None:
        """Copy member ``m`` into the eager ``net`` (the inverse of :meth:`load_member`)."""
        linears = [layer for layer in net if isinstance(layer, nn.Linear)]
        for (w, b), lin in zip(self._layers, linears, strict=True):
            out = lin.weight.shape[0]
            lin.weight.copy_(w[m, :, :out].T)
            lin.bias.copy_(b[m, 0, :out])


class StackedActor(StackedMLP):
    """``n`` actors ``mu(s)``: ``(n, B, obs_dim) -> (n, B, act_dim)`` in [-1, 1] (tanh)."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__(n, [obs_dim, *hidden, act_dim])
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(super().forward(obs))


class StackedCritic(StackedMLP):
    """``n`` critics ``Q(s, a)``: ``(n, B, obs_dim), (n, B, act_dim) -> (n, B)``."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__(n, [obs_dim + act_dim, *hidden, 1])
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(hidden)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return super().forward(torch.cat([obs, action], dim=-1)).squeeze(-1)


class StackedTwinCritic(StackedCritic):
    """Two critics per member, ``Q_1`` and ``Q_2`` (TD3, SAC), as one stack of ``2 n``:
    twin ``j`` of member ``m`` is stack member ``j n + m``.

    ``forward``: ``(n, B, obs_dim), (n, B, act_dim) -> (2, n, B)``.
    """

    twins = 2

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__(2 * n, obs_dim, act_dim, hidden)
        self.pairs = int(n)

    def select_members(self, members: torch.Tensor | None) -> None:
        self.select = None if members is None else torch.cat([members, members + self.pairs])

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, action], dim=-1)
        q = StackedMLP.forward(self, torch.cat([x, x], dim=0)).squeeze(-1)
        return q.view(2, -1, q.shape[-1])

    def load_twin(self, m: int, j: int, net: nn.Sequential) -> None:
        """Twin ``j`` of member ``m`` from an eager critic net."""
        self.load_member(j * self.pairs + m, net)


class StackedGaussianActor(StackedMLP):
    """``n`` tanh-squashed Gaussian actors (SAC): the net gives a mean and a log std per action
    component; ``forward`` is the deterministic action ``tanh(mean)``.

    ``distribution``: ``(n, B, obs_dim) -> mean, log_std``, each ``(n, B, act_dim)``, the log
    std squashed into ``[log_std_min, log_std_max]``. An eager :class:`Actor` loads into and
    stores from the mean head (:meth:`load_member`).
    """

    def __init__(
        self,
        n: int,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        log_std_range: tuple[float, float] = (-5.0, 2.0),
    ) -> None:
        super().__init__(n, [obs_dim, *hidden, 2 * act_dim])
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(hidden)
        self.log_std_range = (float(log_std_range[0]), float(log_std_range[1]))

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = super().forward(obs)
        mean, raw = out[..., : self.act_dim], out[..., self.act_dim :]
        lo, hi = self.log_std_range
        return mean, lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(super().forward(obs)[..., : self.act_dim])


class StackedPolicy:
    """K frozen actors (one per seed) called as one stacked batch.

    ``policy(obs, rows)``: ``obs (B, obs_dim)`` states of the worlds whose seed indices are
    ``rows (B,)`` (distinct) -> ``(B, act_dim)`` float64 actions of each row's own actor.
    """

    def __init__(self, actors: Sequence[nn.Module]) -> None:
        a0 = actors[0]
        self.k, self.obs_dim = len(actors), a0.obs_dim
        self.actor = StackedActor(self.k, a0.obs_dim, a0.act_dim, a0.hidden).requires_grad_(False)
        for k, a in enumerate(actors):
            self.actor.load_member(k, a.net)
        self._x = torch.zeros(self.k, 1, a0.obs_dim)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        idx = torch.from_numpy(np.asarray(rows, np.int64))
        self._x[idx, 0] = torch.from_numpy(np.asarray(obs, np.float32))
        return self.actor(self._x)[idx, 0].numpy().astype(np.float64)
