"""K independent TD3 learners (Fujimoto, van Hoof & Meger 2018) as stacked weights.

Read beside ``ddpg.py``: the differences are the algorithm's three changes and nothing else.

- twin critics ``Q_1, Q_2`` and the smaller of their targets:
  ``y = r + gamma d min_j Q_j'(s', clip(mu'(s') + clip(eps, -c, c), -1, 1))``,
  ``eps ~ N(0, td3.target_noise^2)`` (target-policy smoothing), ``c = td3.target_noise_clip``;
  the critic loss is the sum of both twins' squared errors;
- the actor (``-Q_1(s, mu(s))``) and every target move only on every ``td3.policy_delay``-th
  update of a seed (its own update count), the targets by ``ddpg.tau``;
- exploration is ``clip(mu(s) + N(0, td3.exploration_noise^2), -1, 1)``, the same
  counter-based streams as DDPG's noise with epsilon 0.

The smoothing noise of seed ``k``'s ``u``-th update is drawn from the counter-based stream
``(seed, 4)`` at ``u``, so it depends on nothing but the seed and its update count.
"""

from __future__ import annotations

import numpy as np
import torch

from uavmj.agents.buffer import Batch
from uavmj.agents.networks import Actor, Critic
from uavmj.agents.stacked.learner import UPDATE_STREAM, StackedLearner, eager_built, update_normals
from uavmj.agents.stacked.networks import StackedActor, StackedTwinCritic
from uavmj.agents.streams import seed_key

__all__ = ["StackedTD3"]


class StackedTD3(StackedLearner):
    """``K`` TD3 learners, one per seed; batches ``(K, B, ...)`` as for :class:`StackedDDPG`.

    Args:
        seeds: seed ``k`` starts from an actor and two critics built, in that order, after
            ``torch.manual_seed(seeds[k])``.
        obs_dim, act_dim: one UAV's observation and action lengths.
        config: the whole config (``ddpg`` shared numbers, ``td3`` its own).
        uavs, optimizer: as for :class:`StackedLearner`.
    """

    sides = ("",)

    def _build(self) -> None:
        self.td3 = self.config.td3
        self._keys = np.array([seed_key(s, UPDATE_STREAM) for s in self.seeds], np.uint64)
        self._last_actor_loss = torch.zeros(self.members)
        cfg, o, a = self.cfg, self.obs_dim, self.act_dim

        def build():
            return (
                Actor(o, a, cfg.actor_hidden),
                Critic(o, a, cfg.critic_hidden),
                Critic(o, a, cfg.critic_hidden),
            )

        eager = [eager_built(s, build) for s in self.seeds]
        self.actor = StackedActor(self.members, o, a, cfg.actor_hidden)
        self.critic = StackedTwinCritic(self.members, o, a, cfg.critic_hidden)
        for k, (actor, q1, q2) in enumerate(eager):
            self.actor.load_member(k, actor.net)
            self.critic.load_twin(k, 0, q1.net)
            self.critic.load_twin(k, 1, q2.net)
        self.actor_target = self._frozen_copy(self.actor)
        self.critic_target = self._frozen_copy(self.critic)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.actor_opt = self._adam(self.actor_params, cfg.actor_lr)
        self.critic_opt = self._adam(self.critic_params, cfg.critic_lr, 2 * self.members)

    def _critic_loss(self, batch: Batch) -> torch.Tensor:
        """``(M',)``: both twins' ``mean_B (Q_j(s, a) - y)^2``, summed."""
        rows = self._computed_rows()
        with torch.no_grad():
            eps = update_normals(self._keys[rows], self.updates[rows], batch.action.shape[1:])
            eps = (eps * self.td3.target_noise).clamp(
                -self.td3.target_noise_clip, self.td3.target_noise_clip
            )
            next_act = (self.actor_target(batch.next_obs) + eps).clamp(-1.0, 1.0)
            next_q = self.critic_target(batch.next_obs, next_act).min(0).values
            y = batch.reward + self.cfg.gamma * batch.discount * next_q
        q = self.critic(batch.obs, batch.action)  # (2, M', B)
        return (q - y).square().mean(2).sum(0)

    def _actor_loss(self, batch: Batch) -> torch.Tensor:
        """``(M',)``: ``-mean_B Q_1(s, mu(s))``."""
        return -self.critic(batch.obs, self.actor(batch.obs))[0].mean(1)

    def _step(self, batch: Batch, weight: torch.Tensor, active: np.ndarray) -> dict:
        critic_loss = self._critic_loss(batch)
        twins = np.concatenate([active, active])  # the critic stack holds 2 M members
        self._descend(critic_loss, weight, self.critic_params, self.critic_opt, twins)

        # the delayed actor: seeds whose update (counted from 1) is a multiple of the delay
        delayed = (self.updates + 1) % self.td3.policy_delay == 0
        actor_active = active & delayed
        rows = self._computed_rows()
        computed = torch.from_numpy(actor_active[rows].astype(np.float32))
        actor_loss = self._last_actor_loss[torch.from_numpy(rows)]
        if actor_active.any():
            loss = self._actor_loss(batch)
            self._descend(loss, weight * computed, self.actor_params, self.actor_opt, actor_active)
            actor_loss = torch.where(computed > 0, loss.detach(), actor_loss)
            self._last_actor_loss[torch.from_numpy(rows)] = actor_loss
            self._soft_update(actor_active)
        return {"critic_loss": critic_loss, "actor_loss": actor_loss}

    def target_due(self, ready: np.ndarray, env_steps: np.ndarray) -> np.ndarray:
        """None due after an env step: TD3's targets move with its delayed actor steps."""
        return np.zeros(self.k, bool)

    def explore(
        self, obs: np.ndarray, rows: np.ndarray, episodes: np.ndarray, steps: np.ndarray
    ) -> np.ndarray:
        """``clip(mu(s) + N(0, td3.exploration_noise^2), -1, 1)`` per row."""
        mu = self._act_rows(obs, rows)
        sig = np.full(mu.shape[:2], self.td3.exploration_noise)
        return self.noise(rows, mu, episodes, steps, np.zeros(mu.shape[:2]), sig)

    def exploration_at(self, episode: int) -> list[tuple[float, float]]:
        return [(0.0, float(self.td3.exploration_noise))] * len(self.uav_cfgs)

    def _extra_state(self) -> dict:
        return {"last_actor_loss": self._last_actor_loss.clone()}

    def _load_extra_state(self, state: dict) -> None:
        if "last_actor_loss" in state:
            self._last_actor_loss = state["last_actor_loss"].clone()
