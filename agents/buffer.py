"""The minibatch the learners update on: :class:`Batch`, a named tuple of float32 tensors.

:class:`uavmj.agents.stacked.StackedReplay` stores the transitions and hands these out: the one
place where stored time steps become tensors. The discount is 0 on a terminal step (no
bootstrap) and 1 otherwise, a time-limit truncation included.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["Batch"]


class Batch(NamedTuple):
    """A minibatch of ``n`` transitions; shapes ``(n, *field_shape)``, all float32 tensors."""

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    discount: torch.Tensor
    next_obs: torch.Tensor
