"""K independent DDPG / MADDPG learners as one set of stacked weights, for K-seed training.

Every network, optimiser state and replay buffer of ``K`` seeds lives in one tensor with a leading
*member* axis: ``M = K`` members for DDPG (one learner per seed) and ``M = n K`` for MADDPG with
``n`` agents (member ``m = n k + i`` for agent ``i`` of seed ``k``; the duel has ``n = 2``).
The members never mix; docs/design.md §10 gives the argument and the numerics (a 1-seed stack
reproduces the eager :class:`DDPG` bit for bit, the eager :class:`MADDPG` to float32 rounding;
a seed's run is bitwise the same in any stack of the same size).

:class:`StackedDDPG` and :class:`StackedMADDPG` differ only in ``_critic_loss`` /
``_actor_loss`` (own obs and action vs. every agent's), as ``ddpg.py`` and ``maddpg.py`` do.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from uavmj.agents.buffer import Batch
from uavmj.agents.ddpg import DDPG
from uavmj.agents.maddpg import MADDPG, SIDES, check_sides
from uavmj.agents.stacked.learner import StackedLearner, eager_built
from uavmj.agents.stacked.networks import StackedActor, StackedCritic
from uavmj.sim.config import Config, DDPGConfig, UavConfig

__all__ = ["StackedDDPG", "StackedMADDPG"]


class _DDPGFamily(StackedLearner):
    """One actor and one critic per member, a critic step then an actor step per update."""

    def _eager(self) -> list:
        raise NotImplementedError

    def _build(self) -> None:
        eager = self._eager()
        a0, c0 = self._actors(eager[0])[0], self._critics(eager[0])[0]
        self.actor = StackedActor(self.members, a0.obs_dim, a0.act_dim, a0.hidden)
        self.critic = StackedCritic(self.members, c0.obs_dim, c0.act_dim, c0.hidden)
        self._load_members(self.actor, [[a.net for a in self._actors(e)] for e in eager])
        self._load_members(self.critic, [[c.net for c in self._critics(e)] for e in eager])
        self.actor_target = self._frozen_copy(self.actor)
        self.critic_target = self._frozen_copy(self.critic)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.actor_opt = self._adam(self.actor_params, self.cfg.actor_lr)
        self.critic_opt = self._adam(self.critic_params, self.cfg.critic_lr)

    def _step(self, batch: Batch, weight: torch.Tensor, active: np.ndarray) -> dict:
        critic_loss = self._critic_loss(batch)
        self._descend(critic_loss, weight, self.critic_params, self.critic_opt, active)
        actor_loss = self._actor_loss(batch)
        self._descend(actor_loss, weight, self.actor_params, self.actor_opt, active)
        return {"critic_loss": critic_loss, "actor_loss": actor_loss}


class StackedDDPG(_DDPGFamily):
    """``K`` :class:`DDPG` learners, one per seed; batches ``(K, B, ...)`` from
    :class:`StackedReplay` with ``obs_shape = (obs_dim,)``.

    Args:
        seeds: seed ``k`` starts from ``DDPG`` built after ``torch.manual_seed(seeds[k])``.
        obs_dim, act_dim, cfg, prior: as for :class:`DDPG` (``prior``: ``(n, obs_dim) ->
            (n, act_dim)``, used when ``cfg.prior_weight > 0``).
        optimizer: one of :data:`OPTIMIZERS`.
    """

    sides = ("",)

    def __init__(
        self,
        seeds: Sequence[int],
        obs_dim: int,
        act_dim: int,
        cfg: Config | DDPGConfig,
        prior: Callable[[np.ndarray], np.ndarray] | None = None,
        *,
        uavs: Sequence[UavConfig] = (),
        optimizer: str = "fused",
    ) -> None:
        self.prior = prior
        super().__init__(seeds, obs_dim, act_dim, cfg, uavs=uavs, optimizer=optimizer)

    def _eager(self) -> list:
        o, a, cfg, prior = self.obs_dim, self.act_dim, self.cfg, self.prior
        return [eager_built(s, lambda: DDPG(o, a, cfg, prior=prior)) for s in self.seeds]

    @staticmethod
    def _actors(agent: DDPG) -> list:
        return [agent.actor]

    @staticmethod
    def _critics(agent: DDPG) -> list:
        return [agent.critic]

    def _critic_loss(self, batch: Batch) -> torch.Tensor:
        """``(K,)``: ``mean_B (y - Q(s, a))^2`` with ``y = r + gamma d Q'(s', mu'(s'))``."""
        with torch.no_grad():
            next_q = self.critic_target(batch.next_obs, self.actor_target(batch.next_obs))
            y = batch.reward + self.cfg.gamma * batch.discount * next_q
        q = self.critic(batch.obs, batch.action)
        return (q - y).square().mean(1)

    def _actor_loss(self, batch: Batch) -> torch.Tensor:
        """``(K,)``: ``-mean_B Q(s, mu(s))``, or the TD3+BC form with ``prior_weight > 0``."""
        mu = self.actor(batch.obs)
        q_mu = self.critic(batch.obs, mu)
        w = self.cfg.prior_weight
        if w <= 0:
            return -q_mu.mean(1)
        obs = batch.obs.reshape(-1, self.obs_dim).numpy()
        target = torch.as_tensor(self.prior(obs), dtype=mu.dtype).reshape(mu.shape)
        scale = q_mu.abs().mean(1).detach().clamp_min(1e-6)
        return -q_mu.mean(1) / scale + w * (mu - target).square().mean((1, 2))


class StackedMADDPG(_DDPGFamily):
    """``K`` :class:`MADDPG` teams of ``n = len(sides)`` agents, one per seed: ``M = n K``
    members, ``m = n k + i`` for agent ``i`` of seed ``k`` (the duel: ``n = 2``, attacker and
    defender).

    Batches come from :class:`StackedReplay` with ``obs_shape = (n, obs_dim)``,
    ``action_shape = (n, act_dim)``, ``reward_shape = (n,)`` and ``discount_shape`` ``()``
    (shared, discount ``(K, B)``) or ``(n,)`` (per agent, ``(K, B, n)``). Each member's critic
    sees every agent's observation and action (``[n obs + n act, 128, 64, 1]``).

    Args:
        seeds: seed ``k`` starts from ``MADDPG(..., sides=sides)`` built after
            ``torch.manual_seed(seeds[k])``.
        obs_dim, act_dim, cfg, sides: as for :class:`MADDPG` (default: the duel's :data:`SIDES`).
        optimizer: one of :data:`OPTIMIZERS`.
    """

    sides = SIDES  # the default; each instance holds its own

    def __init__(
        self,
        seeds: Sequence[int],
        obs_dim: int,
        act_dim: int,
        cfg: Config | DDPGConfig,
        *,
        sides: Sequence[str] = SIDES,
        uavs: Sequence[UavConfig] = (),
        optimizer: str = "fused",
    ) -> None:
        self.sides = check_sides(sides)  # read by the base class
        n = len(self.sides)
        uavs = tuple(uavs) or (Config().attacker,) * n
        super().__init__(seeds, obs_dim, act_dim, cfg, uavs=uavs, optimizer=optimizer)
        # (1, n, 1, n, 1): agent i's actor action replaces slot i of the joint action
        self._own = torch.eye(n, dtype=torch.bool).view(1, n, 1, n, 1)

    def _eager(self) -> list:
        o, a, cfg, sides = self.obs_dim, self.act_dim, self.cfg, self.sides
        return [eager_built(s, lambda: MADDPG(o, a, cfg, sides=sides)) for s in self.seeds]

    @staticmethod
    def _actors(agent: MADDPG) -> list:
        return agent.actors

    @staticmethod
    def _critics(agent: MADDPG) -> list:
        return agent.critics

    def _per_side(self, x: torch.Tensor) -> torch.Tensor:
        """``(K, B, n, d) -> (n K, B, d)``: each member's own slice (member ``n k + i``)."""
        k, b, n, d = x.shape
        return x.transpose(1, 2).reshape(k * n, b, d)

    def _joint(self, x: torch.Tensor) -> torch.Tensor:
        """``(K, B, n, d) -> (n K, B, n d)``: every agent's slice, the same for the n members."""
        k, b, n, d = x.shape
        return x.reshape(k, 1, b, n * d).expand(k, n, b, n * d).reshape(k * n, b, n * d)

    def _critic_loss(self, batch: Batch) -> torch.Tensor:
        """``(n K,)``: ``mean_B (y_i - Q_i(s, a))^2``, ``y_i = r_i + gamma d_i Q_i'(s', mu'(s'))``
        with ``d_i`` the shared discount ``(K, B)`` or agent ``i``'s of ``(K, B, n)``."""
        k, b, n, _ = batch.obs.shape
        with torch.no_grad():
            next_act = self.actor_target(self._per_side(batch.next_obs))  # (nK, B, act)
            next_act = next_act.view(k, n, b, -1).transpose(1, 2)  # (K, B, n, act)
            next_q = self.critic_target(self._joint(batch.next_obs), self._joint(next_act))
            reward = batch.reward.transpose(1, 2).reshape(k * n, b)
            if batch.discount.dim() == 3:  # per agent, (K, B, n): member order, as the reward
                discount = batch.discount.transpose(1, 2).reshape(k * n, b)
            else:  # shared, (K, B)
                discount = batch.discount.repeat_interleave(n, dim=0)
            y = reward + self.cfg.gamma * discount * next_q
        q = self.critic(self._joint(batch.obs), self._joint(batch.action))
        return (q - y).square().mean(1)

    def _actor_loss(self, batch: Batch) -> torch.Tensor:
        """``(n K,)``: ``-mean_B Q_i(s, a with a_i replaced by mu_i(s_i))``."""
        k, b, n, _ = batch.obs.shape
        mu = self.actor(self._per_side(batch.obs)).view(k, n, b, 1, -1)  # agent i's own action
        stored = batch.action.unsqueeze(1)  # (K, 1, B, n, act)
        joint = torch.where(self._own, mu, stored).reshape(k * n, b, -1)  # (nK, B, n act)
        return -self.critic(self._joint(batch.obs), joint).mean(1)
