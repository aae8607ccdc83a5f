"""Helpers of the stacked-learner tests (``test_stacked.py``, ``test_team_learners.py``): one
torch thread, a stack's member as an eager network, every tensor of a member, the largest
weight difference."""

from __future__ import annotations

import copy

import pytest
import torch


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread in every test of a module that imports this (the bitwise claims)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def max_diff(a: torch.nn.Module, b: torch.nn.Module) -> float:
    return max(
        (p - q).abs().max().item() for p, q in zip(a.parameters(), b.parameters(), strict=True)
    )


def member_net(stack, eager_net: torch.nn.Module, m: int) -> torch.nn.Module:
    """A copy of ``eager_net`` holding ``stack``'s member ``m``."""
    net = copy.deepcopy(eager_net)
    stack.store_member(m, net.net)
    return net


def member_params(agent, m: int) -> list[torch.Tensor]:
    """Every tensor of member ``m``: networks, targets and Adam moments."""
    out = []
    for mod in agent.modules().values():
        out += [p[m].clone() for p in mod.parameters()]
    for opt in (agent.actor_opt, agent.critic_opt):
        out += [x[m].clone() for x in opt.exp_avg + opt.exp_avg_sq]
    return out


# ----------------------------------------------------------------------- K=1 equals eager
