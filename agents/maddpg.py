"""MADDPG (Lowe et al. 2017): per agent an actor and a centralised critic.

Read side by side with ``ddpg.py``: the only difference is the critic. Each of the ``n`` agents
(``sides``: the duel's two, attacker and defender, by default; or a team, e.g. N defenders)
keeps its own actor ``mu_i(s_i)`` on its own observation (the same [obs, 128, 64, 2] network as
DDPG), but its critic ``Q_i(s_1, ..., s_n, a_1, ..., a_n)`` sees every agent's observation and
action ([n obs + n act, 128, 64, 1]). Hyperparameters, exploration, buffer and loop are shared
with DDPG.

One update on a minibatch ``(s, a, r, discount, s')`` of ``B`` transitions with
``s (B, n, obs_dim)``, ``a (B, n, act_dim)``, ``r (B, n)`` and ``discount`` either ``(B,)``
(shared: the episode ended for everyone, as in the duel) or ``(B, n)`` (per agent: an agent out
of the episode, e.g. a crashed defender, has 0 while its team-mates go on), for each agent ``i``:

- critic: ``y_i = r_i + gamma * discount_i * Q_i'(s', mu_1'(s_1'), ..., mu_n'(s_n'))``, minimise
  ``(y_i - Q_i(s, a))^2``;
- actor: maximise ``Q_i(s, a with a_i replaced by mu_i(s_i))``;
- targets: soft update with ``tau`` every ``target_update_every`` environment steps.

Agent ``i``'s steps read only its own networks, the batch and the target actions (computed once
before any step), so the agents are independent within an update: ``stacked.py`` runs them all
at once.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from uavmj.agents.buffer import Batch
from uavmj.agents.ddpg import check_finite
from uavmj.agents.networks import Actor, Critic, load_matching, make_adam, soft_update
from uavmj.sim.config import DDPGConfig

__all__ = ["MADDPG", "SIDES", "check_sides"]

#: the duel's agents (the default ``sides``): index of each in the stacked observation, action
#: and reward arrays
SIDES = ("attacker", "defender")


def check_sides(sides: Sequence[str]) -> tuple[str, ...]:
    """``sides`` as a tuple of at least two distinct names (ValueError otherwise)."""
    if isinstance(sides, str):
        raise ValueError(f"sides = {sides!r}: a sequence of agent names, not one string")
    out = tuple(str(s) for s in sides)
    if len(out) < 2 or len(set(out)) != len(out):
        raise ValueError(f"MADDPG needs at least two distinct agent names, got sides = {out}")
    return out


class MADDPG:
    """``n = len(sides)`` learners, one per agent; observations ``(n, obs_dim)``, actions
    ``(n, act_dim)``.

    Args:
        obs_dim: length of one agent's observation (11 in the duel).
        act_dim: length of one agent's action (2).
        cfg: the hyperparameters (``config.ddpg``), shared by every agent.
        sides: the agents' names, in the order of the stacked arrays (default :data:`SIDES`,
            the duel); at least two, distinct.
    """

    algo = "maddpg"

    def __init__(
        self, obs_dim: int, act_dim: int, cfg: DDPGConfig, sides: Sequence[str] = SIDES
    ) -> None:
        self.cfg = cfg
        self.sides = check_sides(sides)
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        n = len(self.sides)
        self.actors = [Actor(obs_dim, act_dim, cfg.actor_hidden) for _ in self.sides]
        self.critics = [Critic(n * obs_dim, n * act_dim, cfg.critic_hidden) for _ in self.sides]
        self.actor_targets = [copy.deepcopy(m).requires_grad_(False) for m in self.actors]
        self.critic_targets = [copy.deepcopy(m).requires_grad_(False) for m in self.critics]
        self.actor_opts = [make_adam(m.parameters(), cfg.actor_lr) for m in self.actors]
        self.critic_opts = [make_adam(m.parameters(), cfg.critic_lr) for m in self.critics]
        self.updates = 0

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Every agent's deterministic action: ``(n, obs_dim) -> (n, act_dim)`` float32."""
        obs_t = torch.as_tensor(obs, dtype=torch.float32)
        return torch.stack([mu(obs_t[i]) for i, mu in enumerate(self.actors)]).numpy()

    def update(self, batch: Batch) -> dict[str, float]:
        """One critic and one actor gradient step per agent on ``batch``; returns the losses
        (``{side}_critic_loss``, ``{side}_actor_loss``).

        ``batch.discount`` is ``(B,)`` (shared) or ``(B, n)`` (per agent).
        """
        cfg = self.cfg
        b, n = batch.obs.shape[0], len(self.sides)
        per_agent = batch.discount.dim() == 2
        if batch.discount.shape not in ((b,), (b, n)):
            shape = tuple(batch.discount.shape)
            raise ValueError(f"discount of shape {shape}, need ({b},) or ({b}, {n})")
        obs_all = batch.obs.reshape(b, -1)
        next_obs_all = batch.next_obs.reshape(b, -1)
        with torch.no_grad():
            next_act_all = torch.cat(
                [mu(batch.next_obs[:, i]) for i, mu in enumerate(self.actor_targets)], dim=-1
            )
        out = {}
        for i, side in enumerate(self.sides):
            discount = batch.discount[:, i] if per_agent else batch.discount
            with torch.no_grad():
                next_q = self.critic_targets[i](next_obs_all, next_act_all)
                y = batch.reward[:, i] + cfg.gamma * discount * next_q
            q = self.critics[i](obs_all, batch.action.reshape(b, -1))
            critic_loss = F.mse_loss(q, y)
            check_finite(critic_loss, f"{side} critic loss", self.updates)
            self.critic_opts[i].zero_grad(set_to_none=True)
            critic_loss.backward()
            self.critic_opts[i].step()

            actions = [batch.action[:, j] for j in range(n)]
            actions[i] = self.actors[i](batch.obs[:, i])
            actor_loss = -self.critics[i](obs_all, torch.cat(actions, dim=-1)).mean()
            check_finite(actor_loss, f"{side} actor loss", self.updates)
            self.actor_opts[i].zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opts[i].step()
            out[f"{side}_critic_loss"] = critic_loss.item()
            out[f"{side}_actor_loss"] = actor_loss.item()

        self.updates += 1
        return out

    def update_targets(self) -> None:
        """Soft update (eq. 18) of every target network with ``cfg.tau``."""
        for i in range(len(self.sides)):
            soft_update(self.actor_targets[i], self.actors[i], self.cfg.tau)
            soft_update(self.critic_targets[i], self.critics[i], self.cfg.tau)

    def init_actor(self, state: dict[str, torch.Tensor], *, what: str, side: str) -> None:
        """Transfer: start ``side``'s actor and its target from saved actor weights."""
        i = self.sides.index(side)
        load_matching(self.actors[i], state, what=what)
        self.actor_targets[i].load_state_dict(self.actors[i].state_dict())

    def exported_actors(self) -> dict[str, Actor]:
        """The actors a policy export ships, keyed by agent name."""
        return dict(zip(self.sides, self.actors, strict=True))

    def modules(self) -> dict[str, torch.nn.Module]:
        """Every network by name, for checkpoints and the non-finite guard."""
        out = {}
        for i, side in enumerate(self.sides):
            out[f"{side}_actor"] = self.actors[i]
            out[f"{side}_critic"] = self.critics[i]
            out[f"{side}_actor_target"] = self.actor_targets[i]
            out[f"{side}_critic_target"] = self.critic_targets[i]
        return out

    def state_dict(self) -> dict:
        """Networks, optimisers and the update counter."""
        return {
            "nets": {k: m.state_dict() for k, m in self.modules().items()},
            "actor_opts": [o.state_dict() for o in self.actor_opts],
            "critic_opts": [o.state_dict() for o in self.critic_opts],
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (shape-checked)."""
        for k, m in self.modules().items():
            load_matching(m, state["nets"][k], what=f"checkpoint {k}")
        for o, s in zip(self.actor_opts, state["actor_opts"], strict=True):
            o.load_state_dict(s)
        for o, s in zip(self.critic_opts, state["critic_opts"], strict=True):
            o.load_state_dict(s)
        self.updates = int(state["updates"])
