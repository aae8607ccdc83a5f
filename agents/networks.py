"""Networks and helpers shared by DDPG and MADDPG: the MLP builder, actor, critic, soft update.

Sizes are paper section 5.1: actor ``[obs, 128, 64, act]`` with ReLU and a tanh output (the
actions are normalised to [-1, 1], so the "maximum action limit" is 1); critic
``[obs + act, 128, 64, 1]`` with ReLU. MADDPG's centralised critic is the same :class:`Critic`
over both sides' observations and actions.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import nn

__all__ = [
    "Actor",
    "Critic",
    "ShapeMismatchError",
    "hard_update",
    "load_matching",
    "make_adam",
    "mlp",
    "param_hash",
    "shape_problems",
    "soft_update",
    "widen_inputs",
]


class ShapeMismatchError(ValueError):
    """Saved weights do not fit a network; the message lists every differing tensor."""


def mlp(sizes: Sequence[int], *, activation: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers ``sizes[0] -> sizes[1] -> ... -> sizes[-1]``, ``activation`` between them."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Deterministic policy ``mu(s)``: ``(n, obs_dim) -> (n, act_dim)`` in [-1, 1]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(hidden)
        self.net = mlp([self.obs_dim, *self.hidden, self.act_dim])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class Critic(nn.Module):
    """Action value ``Q(s, a)``: ``(n, obs_dim), (n, act_dim) -> (n,)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(hidden)
        self.net = mlp([self.obs_dim + self.act_dim, *self.hidden, 1])

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, action], dim=-1)).squeeze(-1)


def make_adam(params, lr: float) -> torch.optim.Adam:
    """Adam, fused where this torch build has it (about 15% faster for these tiny nets)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Paper eq. 18: ``target <- tau * source + (1 - tau) * target``, parameter by parameter."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.lerp_(s, tau)


@torch.no_grad()
def hard_update(target: nn.Module, source: nn.Module) -> None:
    """Copy ``source``'s parameters into ``target``."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.copy_(s)


def param_hash(module: nn.Module) -> str:
    """SHA-256 of every parameter's name, shape and bytes: equal iff the weights are equal."""
    h = hashlib.sha256()
    for name, t in module.state_dict().items():
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def shape_problems(own: dict[str, torch.Tensor], state: Any) -> list[str]:
    """What keeps ``state`` from loading into a module whose state dict is ``own`` (a
    ``meta``-device module's works: shapes only): each non-tensor, not floating-point or
    differently shaped entry, then each unexpected and each missing one; empty if it fits."""
    if not isinstance(state, Mapping):
        return [f"the weights are a {type(state).__name__}, not a dict of tensors"]
    wrong, missing = [], []
    for k in own:
        if k not in state:
            missing.append(f"missing {k} (expected shape {tuple(own[k].shape)})")
        elif not isinstance(state[k], torch.Tensor):
            wrong.append(f"{k} is a {type(state[k]).__name__}, not a tensor")
        elif not state[k].is_floating_point():
            wrong.append(f"{k} holds {state[k].dtype}, not floating-point numbers")
        elif tuple(state[k].shape) != tuple(own[k].shape):
            wrong.append(
                f"{k}: saved shape {tuple(state[k].shape)}, network needs {tuple(own[k].shape)}"
            )
    unexpected = []
    for k in state:
        if k not in own:
            shape = tuple(state[k].shape) if isinstance(state[k], torch.Tensor) else None
            unexpected.append(f"unexpected {k}" + (f" (shape {shape})" if shape else ""))
    # an unexpected name often explains the missing ones (another network's, or a placeholder)
    problems = wrong + unexpected + missing
    return problems


def load_matching(module: nn.Module, state: dict[str, torch.Tensor], *, what: str) -> None:
    """Load ``state`` into ``module`` after checking every tensor's name and shape.

    Raises :class:`ShapeMismatchError` naming ``what`` and each missing, unexpected or
    differently shaped tensor (e.g. an 11-input actor loaded into a 22-input network).
    """
    problems = shape_problems(module.state_dict(), state)
    if problems:
        more = f"; and {len(problems) - 6} more" if len(problems) > 6 else ""
        raise ShapeMismatchError(f"cannot load {what}: " + "; ".join(problems[:6]) + more)
    module.load_state_dict(state)


@torch.no_grad()
def widen_inputs(actor: Actor, obs_dim: int) -> Actor:
    """``actor`` taking ``obs_dim >= actor.obs_dim`` inputs: the same weights on the first
    ``actor.obs_dim`` numbers and zero weights on the rest, so it acts exactly as ``actor``
    whatever the extra numbers are (a one-defender policy starting a team learner whose
    observation adds its team-mates, docs/design.md §12)."""
    if obs_dim < actor.obs_dim:
        raise ShapeMismatchError(
            f"an actor of {actor.obs_dim} inputs cannot start one of {obs_dim} (fewer inputs)"
        )
    wide = Actor(obs_dim, actor.act_dim, actor.hidden)
    state = {k: v.clone() for k, v in actor.state_dict().items()}
    first = "net.0.weight"
    w = torch.zeros(state[first].shape[0], obs_dim, dtype=state[first].dtype)
    w[:, : actor.obs_dim] = state[first]
    state[first] = w
    wide.load_state_dict(state)
    return wide
