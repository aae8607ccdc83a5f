"""K independent SAC learners (Haarnoja et al. 2018, learned temperature) as stacked weights.

Read beside ``td3.py``: the same twin critics and soft targets, and instead of a deterministic
actor with added noise a tanh-squashed Gaussian actor and an entropy temperature per seed:

- the action is ``a = tanh(u)``, ``u = mean(s) + std(s) eps``, ``eps ~ N(0, I)``, with
  ``log pi(a|s) = sum_j [log N(u_j; mean_j, std_j) - log(1 - tanh(u_j)^2)]``;
- critic: ``y = r + gamma d (min_j Q_j'(s', a') - alpha log pi(a'|s'))``, ``a' ~ pi(s')``;
- actor: minimise ``mean_B (alpha log pi(a|s) - min_j Q_j(s, a))``, ``a ~ pi(s)`` (the
  reparameterised sample);
- temperature: minimise ``-mean_B log(alpha) (log pi(a|s) + H)`` with the target entropy
  ``H = sac.target_entropy_per_dim * dim(A)`` (-dim(A) by default); ``alpha`` starts at
  ``sac.init_temperature``;
- the critics' targets move by ``ddpg.tau`` every ``sac.target_update_every`` env steps; SAC has
  no actor target. The deterministic actor (evaluation, export, frozen opponents) is
  ``tanh(mean(s))``.

Every ``eps`` comes from counter-based streams: the two samples of seed ``k``'s ``u``-th update
from ``(seed, 4)`` at ``u``, the exploring action of (episode, step) from ``(seed, 6)``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from uavmj.agents.buffer import Batch
from uavmj.agents.networks import Critic, mlp
from uavmj.agents.stacked.learner import UPDATE_STREAM, StackedLearner, eager_built, update_normals
from uavmj.agents.stacked.networks import StackedGaussianActor, StackedTwinCritic
from uavmj.agents.streams import normals, seed_key

__all__ = ["StackedSAC", "squashed_log_prob"]

#: stream of the exploring actions
EXPLORE_STREAM = 6
_LOG_2PI = math.log(2.0 * math.pi)


def squashed_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """``log pi(tanh(u))`` of the Gaussian ``(mean, exp(log_std))`` sample ``u``, summed over the
    last axis; ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u))`` (stable for large u)."""
    gauss = -0.5 * ((u - mean) / log_std.exp()).square() - log_std - 0.5 * _LOG_2PI
    correction = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    return (gauss - correction).sum(-1)


class StackedSAC(StackedLearner):
    """``K`` SAC learners, one per seed; batches ``(K, B, ...)`` as for :class:`StackedDDPG`.

    Args:
        seeds: seed ``k`` starts from an actor net ``[obs, *hidden, 2 act]`` and two critics
            built, in that order, after ``torch.manual_seed(seeds[k])``.
        obs_dim, act_dim: one UAV's observation and action lengths.
        config: the whole config (``ddpg`` shared numbers, ``sac`` its own).
        uavs, optimizer: as for :class:`StackedLearner`.
    """

    sides = ("",)
    loss_names = ("critic_loss", "actor_loss", "temperature_loss", "temperature")

    def _build(self) -> None:
        self.sac = self.config.sac
        self._keys = np.array([seed_key(s, UPDATE_STREAM) for s in self.seeds], np.uint64)
        self._explore_keys = np.array([seed_key(s, EXPLORE_STREAM) for s in self.seeds], np.uint64)
        self.target_entropy = self.sac.target_entropy_per_dim * self.act_dim
        cfg, o, a = self.cfg, self.obs_dim, self.act_dim

        def build():
            return (
                mlp([o, *cfg.actor_hidden, 2 * a]),
                Critic(o, a, cfg.critic_hidden),
                Critic(o, a, cfg.critic_hidden),
            )

        eager = [eager_built(s, build) for s in self.seeds]
        lo, hi = self.sac.log_std_min, self.sac.log_std_max
        self.actor = StackedGaussianActor(self.members, o, a, cfg.actor_hidden, (lo, hi))
        self.critic = StackedTwinCritic(self.members, o, a, cfg.critic_hidden)
        for k, (actor, q1, q2) in enumerate(eager):
            self.actor.load_member(k, actor)
            self.critic.load_twin(k, 0, q1.net)
            self.critic.load_twin(k, 1, q2.net)
        self.critic_target = self._frozen_copy(self.critic)
        self.log_alpha = torch.full(
            (self.members, 1, 1), math.log(self.sac.init_temperature), requires_grad=True
        )
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.actor_opt = self._adam(self.actor_params, cfg.actor_lr)
        self.critic_opt = self._adam(self.critic_params, cfg.critic_lr, 2 * self.members)
        self.temperature_opt = self._adam([self.log_alpha], self.sac.temperature_lr)

    def _online_modules(self) -> list:
        return [self.critic]

    def _target_modules(self) -> list:
        return [self.critic_target]

    def modules(self) -> dict:
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target}

    def optimizers(self) -> dict:
        return {
            "actor_opt": self.actor_opt,
            "critic_opt": self.critic_opt,
            "temperature_opt": self.temperature_opt,
        }

    def target_due(self, ready: np.ndarray, env_steps: np.ndarray) -> np.ndarray:
        return ready & (env_steps % self.sac.target_update_every == 0)

    # ---------------------------------------------------------------- the update
    def _sample(self, obs: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(a, log pi(a|s))``: ``(M', B, act)``, ``(M', B)`` for the noise ``eps``."""
        mean, log_std = self.actor.distribution(obs)
        u = mean + log_std.exp() * eps
        return torch.tanh(u), squashed_log_prob(u, mean, log_std)

    def _alpha(self) -> torch.Tensor:
        """``(M', 1)`` the computed members' temperatures (detached)."""
        log_alpha = self.log_alpha.detach().view(-1, 1)
        return log_alpha.exp() if self._rows is None else log_alpha[self._rows].exp()

    def _noise(self, batch: Batch, draw: int) -> torch.Tensor:
        rows = self._computed_rows()
        return update_normals(
            self._keys[rows], self.updates[rows], batch.action.shape[1:], draw=draw, draws=2
        )

    def _critic_loss(self, batch: Batch, alpha: torch.Tensor) -> torch.Tensor:
        """``(M',)``: both twins' ``mean_B (Q_j(s, a) - y)^2``, summed."""
        with torch.no_grad():
            next_act, next_logp = self._sample(batch.next_obs, self._noise(batch, 0))
            next_q = self.critic_target(batch.next_obs, next_act).min(0).values
            soft = next_q - alpha * next_logp
            y = batch.reward + self.cfg.gamma * batch.discount * soft
        q = self.critic(batch.obs, batch.action)
        return (q - y).square().mean(2).sum(0)

    def _step(self, batch: Batch, weight: torch.Tensor, active: np.ndarray) -> dict:
        alpha = self._alpha()
        critic_loss = self._critic_loss(batch, alpha)
        twins = np.concatenate([active, active])
        self._descend(critic_loss, weight, self.critic_params, self.critic_opt, twins)

        act, logp = self._sample(batch.obs, self._noise(batch, 1))
        q = self.critic(batch.obs, act).min(0).values
        actor_loss = (alpha * logp - q).mean(1)
        self._descend(actor_loss, weight, self.actor_params, self.actor_opt, active)

        log_alpha = self.log_alpha.view(-1)
        if self._rows is not None:
            log_alpha = log_alpha[torch.from_numpy(self._rows)]
        temperature_loss = -(log_alpha * (logp.detach() + self.target_entropy).mean(1))
        self._descend(temperature_loss, weight, [self.log_alpha], self.temperature_opt, active)
        return {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss,
            "temperature_loss": temperature_loss,
            "temperature": alpha.view(-1),
        }

    # ---------------------------------------------------------------- acting
    @torch.no_grad()
    def explore(
        self, obs: np.ndarray, rows: np.ndarray, episodes: np.ndarray, steps: np.ndarray
    ) -> np.ndarray:
        """A sample ``tanh(mean + std eps)`` of each row's policy, ``eps`` from the stream of
        (seed, episode, step)."""
        lanes = obs.shape[1]
        idx = torch.from_numpy(np.asarray(rows, np.int64))
        mean, log_std = self.actor.distribution(torch.as_tensor(obs, dtype=torch.float32))
        mean, log_std = mean[idx], log_std[idx]  # (B, L, act)
        n = lanes * self.act_dim
        width = np.uint64(max(16, 2 * ((n + 1) // 2)))  # counters a step takes
        base = ((episodes.astype(np.uint64) << np.uint64(24)) + steps.astype(np.uint64)) * width
        eps = normals(self._explore_keys[rows], base, n).astype(np.float32)
        eps = torch.from_numpy(eps).view(len(rows), lanes, self.act_dim)
        return torch.tanh(mean + log_std.exp() * eps).numpy()

    def exploration_at(self, episode: int) -> list[tuple[float, float]]:
        return [(0.0, math.nan)] * len(self.uav_cfgs)

    # ---------------------------------------------------------------- state
    def init_actor(self, k: int, net, side: str = "") -> None:
        """Transfer: the mean head of seed index ``k``'s actor from an eager actor net."""
        self.actor.load_member(k, net)

    def _extra_state(self) -> dict:
        return {"log_alpha": self.log_alpha.detach().clone()}

    def _load_extra_state(self, state: dict) -> None:
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
