"""MADDPG (Lowe et al. 2017) on the duel: per side an actor and a centralised critic.

Read side by side with ``ddpg.py``: the only difference is the critic. Each side ``i`` keeps its
own actor ``mu_i(s_i)`` on its own observation (the same [obs, 128, 64, 2] network as DDPG), but
its critic ``Q_i(s_1, s_2, a_1, a_2)`` sees both observations and both actions
([2 obs + 2 act, 128, 64, 1]). Hyperparameters, exploration, buffer and loop are shared with DDPG.

One update on a minibatch ``(s, a, r, discount, s')`` with ``s (n, 2, obs_dim)``,
``a (n, 2, act_dim)``, ``r (n, 2)``, for each side ``i``:

- critic: ``y_i = r_i + gamma * discount * Q_i'(s', mu_1'(s_1'), mu_2'(s_2'))``, minimise
  ``(y_i - Q_i(s, a))^2``;
- actor: maximise ``Q_i(s, a with a_i replaced by mu_i(s_i))``;
- targets: soft update with ``tau`` every ``target_update_every`` environment steps.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F

from uavmj.agents.buffer import Batch
from uavmj.agents.ddpg import check_finite
from uavmj.agents.networks import Actor, Critic, load_matching, make_adam, soft_update
from uavmj.sim.config import DDPGConfig

__all__ = ["MADDPG", "SIDES"]

#: index of each side in the stacked observation, action and reward arrays
SIDES = ("attacker", "defender")


class MADDPG:
    """Two learners, one per side; observations ``(2, obs_dim)``, actions ``(2, act_dim)``.

    Args:
        obs_dim: length of one side's observation (11).
        act_dim: length of one side's action (2).
        cfg: the hyperparameters (``config.ddpg``), shared by both sides.
    """

    algo = "maddpg"

    def __init__(self, obs_dim: int, act_dim: int, cfg: DDPGConfig) -> None:
        self.cfg = cfg
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        n = len(SIDES)
        self.actors = [Actor(obs_dim, act_dim, cfg.actor_hidden) for _ in SIDES]
        self.critics = [Critic(n * obs_dim, n * act_dim, cfg.critic_hidden) for _ in SIDES]
        self.actor_targets = [copy.deepcopy(m).requires_grad_(False) for m in self.actors]
        self.critic_targets = [copy.deepcopy(m).requires_grad_(False) for m in self.critics]
        self.actor_opts = [make_adam(m.parameters(), cfg.actor_lr) for m in self.actors]
        self.critic_opts = [make_adam(m.parameters(), cfg.critic_lr) for m in self.critics]
        self.updates = 0

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Both deterministic actions: ``(2, obs_dim) -> (2, act_dim)`` float32."""
        obs_t = torch.as_tensor(obs, dtype=torch.float32)
        return torch.stack([mu(obs_t[i]) for i, mu in enumerate(self.actors)]).numpy()

    def update(self, batch: Batch) -> dict[str, float]:
        """One critic and one actor gradient step per side on ``batch``; returns the losses."""
        cfg = self.cfg
        n = batch.obs.shape[0]
        obs_all = batch.obs.reshape(n, -1)
        next_obs_all = batch.next_obs.reshape(n, -1)
        with torch.no_grad():
            next_act_all = torch.cat(
                [mu(batch.next_obs[:, i]) for i, mu in enumerate(self.actor_targets)], dim=-1
            )
        out = {}
        for i, side in enumerate(SIDES):
            with torch.no_grad():
                next_q = self.critic_targets[i](next_obs_all, next_act_all)
                y = batch.reward[:, i] + cfg.gamma * batch.discount * next_q
            q = self.critics[i](obs_all, batch.action.reshape(n, -1))
            critic_loss = F.mse_loss(q, y)
            check_finite(critic_loss, f"{side} critic loss", self.updates)
            self.critic_opts[i].zero_grad(set_to_none=True)
            critic_loss.backward()
            self.critic_opts[i].step()

            actions = [batch.action[:, j] for j in range(len(SIDES))]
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
        for i in range(len(SIDES)):
            soft_update(self.actor_targets[i], self.actors[i], self.cfg.tau)
            soft_update(self.critic_targets[i], self.critics[i], self.cfg.tau)

    def init_actor(self, state: dict[str, torch.Tensor], *, what: str, side: str) -> None:
        """Transfer: start ``side``'s actor and its target from saved actor weights."""
        i = SIDES.index(side)
        load_matching(self.actors[i], state, what=what)
        self.actor_targets[i].load_state_dict(self.actors[i].state_dict())

    def exported_actors(self) -> dict[str, Actor]:
        """The actors a policy export ships, keyed by side."""
        return dict(zip(SIDES, self.actors, strict=True))

    def modules(self) -> dict[str, torch.nn.Module]:
        """Every network by name, for checkpoints and the non-finite guard."""
        out = {}
        for i, side in enumerate(SIDES):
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
