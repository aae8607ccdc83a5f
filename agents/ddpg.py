"""DDPG (paper section 3.4, Table 2 steps 9-12) for one learner: actor, critic, their targets.

Read side by side with ``maddpg.py``: the two files differ only in the critic, which here sees
the learner's own observation and action and there sees both sides'. Hyperparameters come from
:class:`uavmj.sim.config.DDPGConfig` (Table 5 by default); the episode loop, exploration schedule,
replay buffer and checkpoints live in ``training.py``, ``exploration.py``, ``buffer.py`` and
``checkpoint.py``.

One update on a minibatch ``(s, a, r, discount, s')``:

- critic (eq. 12-15): ``y = r + gamma * discount * Q'(s', mu'(s'))``, minimise ``(y - Q(s, a))^2``;
  ``discount`` is 0 on a terminal step (no bootstrap) and 1 on a time-limit truncation;
- actor (eq. 16-17): maximise ``Q(s, mu(s))``; with ``prior_weight = w > 0`` (not in the paper)
  minimise ``-Q(s, mu(s)) / mean|Q| + w * |mu(s) - pi_0(s)|^2`` instead, where ``pi_0`` is a
  scripted pilot (the lidar optimal-ray rule that the heading reward R_c already points to) and
  the Q term is scaled as in TD3+BC (Fujimoto & Gu 2021) so that ``w`` means the same whatever
  the size of the returns;
- targets (eq. 18): ``theta' <- tau theta + (1 - tau) theta'``, every ``target_update_every``
  environment steps (called by the training loop).
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from uavmj.agents.buffer import Batch
from uavmj.agents.networks import Actor, Critic, load_matching, make_adam, soft_update
from uavmj.sim.config import DDPGConfig

__all__ = ["DDPG", "NonFiniteError"]


class NonFiniteError(FloatingPointError):
    """A loss became NaN or inf; training stops before anything is written from this state."""


def check_finite(value: torch.Tensor, what: str, updates: int) -> None:
    """Raise :class:`NonFiniteError` naming ``what`` unless ``value`` is finite."""
    if not bool(torch.isfinite(value).all()):
        raise NonFiniteError(
            f"{what} is {value.item()} at update {updates}: stopping without writing a checkpoint "
            "(try lower learning rates, or check the rewards and observations for NaN/inf)"
        )


class DDPG:
    """One DDPG learner on observations ``(obs_dim,)`` and actions ``(act_dim,)`` in [-1, 1].

    Args:
        obs_dim: length of the learner's observation (11 in every stage).
        act_dim: length of the action (2: acceleration, turn rate).
        cfg: the hyperparameters (``config.ddpg``).
    """

    algo = "ddpg"

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        cfg: DDPGConfig,
        prior: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.cfg = cfg
        self.prior = prior  # pi_0: (B, obs_dim) -> (B, act_dim), used when cfg.prior_weight > 0
        if cfg.prior_weight > 0 and prior is None:
            raise ValueError("ddpg.prior_weight > 0 needs a prior policy (a scripted pilot)")
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.actor = Actor(obs_dim, act_dim, cfg.actor_hidden)
        self.critic = Critic(obs_dim, act_dim, cfg.critic_hidden)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = make_adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = make_adam(self.critic.parameters(), cfg.critic_lr)
        self.updates = 0

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action ``mu(s)``: ``(obs_dim,) -> (act_dim,)`` float32."""
        return self.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    def update(self, batch: Batch) -> dict[str, float]:
        """One critic and one actor gradient step on ``batch``; returns the losses."""
        cfg = self.cfg
        with torch.no_grad():
            next_q = self.critic_target(batch.next_obs, self.actor_target(batch.next_obs))
            y = batch.reward + cfg.gamma * batch.discount * next_q
        q = self.critic(batch.obs, batch.action)
        critic_loss = F.mse_loss(q, y)
        check_finite(critic_loss, "critic loss", self.updates)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        mu = self.actor(batch.obs)
        q_mu = self.critic(batch.obs, mu)
        if cfg.prior_weight > 0:
            target = torch.as_tensor(self.prior(batch.obs.numpy()), dtype=mu.dtype)
            scale = q_mu.abs().mean().detach().clamp_min(1e-6)
            actor_loss = -q_mu.mean() / scale + cfg.prior_weight * F.mse_loss(mu, target)
        else:
            actor_loss = -q_mu.mean()
        check_finite(actor_loss, "actor loss", self.updates)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        self.updates += 1
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item()}

    def update_targets(self) -> None:
        """Soft update (eq. 18) of both target networks with ``cfg.tau``."""
        soft_update(self.actor_target, self.actor, self.cfg.tau)
        soft_update(self.critic_target, self.critic, self.cfg.tau)

    def init_actor(
        self, state: dict[str, torch.Tensor], *, what: str, side: str | None = None
    ) -> None:
        """Transfer: start the actor and its target from saved actor weights (shape-checked)."""
        load_matching(self.actor, state, what=what)
        self.actor_target.load_state_dict(self.actor.state_dict())

    def exported_actors(self) -> dict[str, Actor]:
        """The actor(s) a policy export ships, keyed by side (``""``: the learner's side)."""
        return {"": self.actor}

    def modules(self) -> dict[str, torch.nn.Module]:
        """Every network by name, for checkpoints and the non-finite guard."""
        return {
            "actor": self.actor,
            "critic": self.critic,
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
        }

    def state_dict(self) -> dict:
        """Networks, optimisers and the update counter."""
        return {
            "nets": {k: m.state_dict() for k, m in self.modules().items()},
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (shape-checked)."""
        for k, m in self.modules().items():
            load_matching(m, state["nets"][k], what=f"checkpoint {k}")
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.updates = int(state["updates"])
