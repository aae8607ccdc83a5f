"""The learner seam: what the trainer asks of a stacked learner, and what the learners share.

The trainer talks to a learner through :class:`Learner` alone. :class:`StackedLearner` holds
what every stacked learner shares: the member layout, the actor and its targets, the update of
only the ready seeds as a gathered sub-stack, target soft updates, the exported actors and the
state. A subclass defines its networks (``_build``), one gradient step (``_step``) and its
exploration (``explore``).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from uavmj.agents.buffer import Batch
from uavmj.agents.exploration import StackedNoise, schedule_arrays
from uavmj.agents.networks import Actor
from uavmj.agents.stacked.adam import OPTIMIZERS, SeedAdam
from uavmj.agents.streams import normals
from uavmj.sim.config import Config, DDPGConfig, UavConfig

__all__ = [
    "UPDATE_STREAM",
    "Learner",
    "StackedLearner",
    "eager_built",
    "select_rows",
    "update_normals",
]


class Learner(Protocol):
    """What :class:`uavmj.agents.trainer.Trainer` needs of a stacked learner of ``K`` seeds."""

    seeds: tuple[int, ...]
    k: int
    obs_dim: int
    act_dim: int
    loss_names: tuple[str, ...]
    updates: np.ndarray  # (K,) updates each seed has taken

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Every seed's deterministic actions: ``(K, [N,] obs_dim) -> (K, [N,] act_dim)``."""

    def explore(
        self, obs: np.ndarray, rows: np.ndarray, episodes: np.ndarray, steps: np.ndarray
    ) -> np.ndarray:
        """Exploring actions ``(B, L, act_dim)`` of the seed rows ``rows (B,)`` from ``obs
        (K, L, obs_dim)``, drawn from streams keyed by ``(seed, episode, step)``."""

    def exploration_at(self, episode: int) -> list[tuple[float, float]]:
        """``(epsilon, sigma)`` per UAV row at 0-based ``episode`` (the log's columns)."""

    def update(self, batch: Batch, ready: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        """One gradient step of the ready seeds; per-seed numbers keyed by ``loss_names``."""

    def update_targets(
        self, ready: np.ndarray | None = None, env_steps: np.ndarray | None = None
    ) -> None:
        """The target updates due after this env step for the ``ready (K,)`` seeds."""

    def modules(self) -> dict[str, nn.Module]: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict, rows: Sequence[int] | None = None) -> None: ...

    def exported_actors(self, k: int) -> dict[str, Actor]: ...

    def init_actor(self, k: int, net: nn.Sequential, side: str = "") -> None: ...


#: stream of the noise an update draws (TD3's target smoothing, SAC's policy samples)
UPDATE_STREAM = 4


def update_normals(
    keys: np.ndarray, updates: np.ndarray, shape: tuple[int, ...], draw: int = 0, draws: int = 1
) -> torch.Tensor:
    """Standard normals ``(R, *shape)`` float32 for R seeds: row ``r`` is draw ``draw`` of
    ``draws`` of that seed's update number ``updates[r]`` (counter-based, ``keys (R,)``)."""
    n = int(np.prod(shape))
    width = 2 * ((n + 1) // 2)  # counters one draw takes
    base = (np.asarray(updates, np.uint64) * np.uint64(draws) + np.uint64(draw)) * np.uint64(width)
    z = normals(keys, base, n).astype(np.float32)
    return torch.from_numpy(z).view(len(keys), *shape)


def eager_built(seed: int, build: Callable[[], Any]) -> Any:
    """``build()`` right after ``torch.manual_seed(seed)``, leaving the global RNG untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


class StackedLearner:
    """The shared part of the stacked learners (see the module docstring).

    ``n = len(sides)`` learners per seed (1, or ``n`` agents for MADDPG) make ``M = K n``
    members, member ``m = n k + i`` for agent ``i`` of seed ``k``.

    Args:
        seeds: the run seeds; seed ``k``'s networks are built after ``torch.manual_seed``.
        obs_dim, act_dim: one UAV's observation and action lengths.
        config: the run's whole config (``config.ddpg`` holds the shared numbers).
        uavs: the UAV configs of the learner's rows (exploration scales), one per row.
        optimizer: one of :data:`OPTIMIZERS`.
    """

    sides: tuple[str, ...] = ("",)
    #: the per-update numbers :meth:`update` returns (the registry's ``losses``)
    loss_names: tuple[str, ...] = ("critic_loss", "actor_loss")

    def __init__(
        self,
        seeds: Sequence[int],
        obs_dim: int,
        act_dim: int,
        config: Config | DDPGConfig,
        *,
        uavs: Sequence[UavConfig] = (),
        optimizer: str = "fused",
    ) -> None:
        if isinstance(config, DDPGConfig):
            config = Config(ddpg=config)
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer = {optimizer!r}: one of {OPTIMIZERS}")
        self.config, self.cfg = config, config.ddpg
        self.seeds = tuple(int(s) for s in seeds)
        self.k = len(self.seeds)
        self.members = self.k * len(self.sides)
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.fused = optimizer == "fused"
        self.uav_cfgs = tuple(uavs) or (config.attacker,)
        self.noise = StackedNoise(self.seeds, len(self.uav_cfgs))
        self.updates = np.zeros(self.k, np.int64)
        n = len(self.sides)
        self._act_shape = (self.k, n, self.act_dim) if n > 1 else (self.k, self.act_dim)
        self._build()
        self._online = [p for m in self._online_modules() for p in m.parameters()]
        self._targets = [p for m in self._target_modules() for p in m.parameters()]

    # ---------------------------------------------------------------- what a subclass defines
    def _build(self) -> None:
        """Create ``self.actor`` (a :class:`StackedActor` or a subclass), the other networks,
        the targets and the :class:`SeedAdam` optimisers."""
        raise NotImplementedError

    def _step(self, batch: Batch, weight: torch.Tensor, active: np.ndarray) -> dict:
        """One gradient step on ``batch`` (the computed members'); ``weight (M',)`` 0/1 per
        computed member, ``active (M,)`` the members that move. Returns ``(M',)`` tensors."""
        raise NotImplementedError

    def _online_modules(self) -> list[nn.Module]:
        """The networks whose targets :meth:`update_targets` moves, in target order."""
        return [self.actor, self.critic]

    def _target_modules(self) -> list[nn.Module]:
        return [self.actor_target, self.critic_target]

    def optimizers(self) -> dict[str, SeedAdam]:
        """The optimisers by their checkpoint key."""
        return {"actor_opt": self.actor_opt, "critic_opt": self.critic_opt}

    def modules(self) -> dict[str, nn.Module]:
        """Every network by its checkpoint key (their parameters are checked for NaN)."""
        return {
            "actor": self.actor,
            "critic": self.critic,
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
        }

    def target_due(self, ready: np.ndarray, env_steps: np.ndarray) -> np.ndarray:
        """``(K,)`` the ready seeds whose targets move after this env step: every
        ``ddpg.target_update_every`` of the seed's own env steps."""
        return ready & (env_steps % self.cfg.target_update_every == 0)

    # ---------------------------------------------------------------- shared construction
    def _load_members(self, stack: nn.Module, nets: Sequence[Sequence[nn.Sequential]]) -> None:
        """Member ``n k + i`` of ``stack`` from ``nets[k][i]`` (an eager ``mlp``)."""
        for k, per_side in enumerate(nets):
            for i, net in enumerate(per_side):
                stack.load_member(k * len(self.sides) + i, net)

    @staticmethod
    def _frozen_copy(net: nn.Module) -> nn.Module:
        return copy.deepcopy(net).requires_grad_(False)

    def _adam(self, params: Sequence[torch.Tensor], lr: float, members: int | None = None):
        return SeedAdam(params, lr, members or self.members, fused=self.fused)

    # ---------------------------------------------------------------- the update
    def _member_mask(self, ready: np.ndarray | None) -> np.ndarray:
        """``(K,)`` bool per seed -> ``(M,)`` bool per member (all ``True`` for ``None``)."""
        if ready is None:
            return np.ones(self.members, bool)
        ready = np.asarray(ready, bool)
        if ready.shape != (self.k,):
            raise ValueError(f"ready mask of shape {ready.shape}, need ({self.k},)")
        return np.repeat(ready, len(self.sides))

    def _sub_stack(self, ready: np.ndarray | None) -> np.ndarray | None:
        """The seed rows an update computes on when only some seeds are ready: the ready ones,
        padded to 2 (a 1-member stack rounds differently); None: the whole stack (every seed
        ready, or too few seeds to gain)."""
        if ready is None:
            return None
        on = np.flatnonzero(np.asarray(ready, bool))
        if len(on) == 0 or len(on) >= self.k - 1 or self.k < 3:
            return None
        if len(on) == 1:  # pad with another seed, whose loss weight is 0
            other = 0 if on[0] != 0 else 1
            on = np.sort(np.array([on[0], other]))
        return on.astype(np.int64)

    @contextmanager
    def _computing_on(self, members: np.ndarray | None):
        """Every stacked network computes on ``members`` only (None: all) inside the block."""
        nets = list(self.modules().values())
        if members is not None:
            sel = torch.from_numpy(members)
            for net in nets:
                net.select_members(sel)
        try:
            yield
        finally:
            for net in nets:
                net.select_members(None)

    def update(self, batch: Batch, ready: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        """One gradient step for every ready seed (default: all) on ``batch``.

        Seeds not ``ready`` contribute nothing and stay exactly as they are. Returns the
        per-seed numbers of :attr:`loss_names`, ``(K,)`` (``(K, n)`` for ``n`` agents), as
        tensors (no sync: check them with ``torch.isfinite`` when logging).
        """
        active = self._member_mask(ready)
        seeds = self._sub_stack(ready)
        members = None
        if seeds is not None:  # compute on the ready seeds' members only (a gathered sub-stack)
            n = len(self.sides)
            members = (seeds[:, None] * n + np.arange(n)).reshape(-1)
            rows = torch.from_numpy(seeds)
            batch = Batch(*(t.index_select(0, rows) for t in batch))
            weight = torch.from_numpy(active[members].astype(np.float32))
        else:
            weight = torch.from_numpy(active.astype(np.float32))  # (M,) 0/1 on each loss
        self._rows = seeds  # the seed rows of this step's computed members (None: all)
        with self._computing_on(members):
            losses = self._step(batch, weight, active)

        self.updates += 1 if ready is None else np.asarray(ready, np.int64)
        shape = (self.k,) if len(self.sides) == 1 else (self.k, len(self.sides))
        losses = {key: v.detach() for key, v in losses.items()}
        if members is not None:  # back to every seed's row (0 for the seeds not updated)
            for key, v in losses.items():
                full = torch.zeros(self.members)
                full[torch.from_numpy(members)] = v
                losses[key] = full
        return {key: v.view(shape) for key, v in losses.items()}

    def _computed_rows(self) -> np.ndarray:
        """The seed rows of the members the current update computes on (all, or a sub-stack)."""
        return np.arange(self.k) if self._rows is None else self._rows

    def _descend(
        self, loss: torch.Tensor, weight: torch.Tensor, params: list, opt: SeedAdam, active
    ) -> None:
        """One Adam step of ``opt`` on the members' summed ``weight``-masked ``loss``."""
        grads = torch.autograd.grad((loss * weight).sum(), params)
        opt.step(grads, active)

    def update_targets(
        self, ready: np.ndarray | None = None, env_steps: np.ndarray | None = None
    ) -> None:
        """Soft update (eq. 18) with ``ddpg.tau`` of the targets of the ready seeds that are
        due (:meth:`target_due`; ``env_steps`` None: all ready seeds now).

        A seed that has not started learning has ``target == online``, which a soft update
        leaves bit for bit, so the mask only matters when seeds count env steps differently.
        """
        due = ready if env_steps is None else self.target_due(ready, env_steps)
        if due is None:
            self._soft_update(None)
        elif np.any(due):
            self._soft_update(np.asarray(due, bool))

    @torch.no_grad()
    def _soft_update(self, due: np.ndarray | None) -> None:
        # no_grad on the one writer of the targets, as on networks.soft_update: TD3 calls this
        # from inside its update, where lerping toward parameters that require grad would chain
        # an autograd node onto every target parameter at each step, for the whole run
        tau = self.cfg.tau
        if due is None:
            torch._foreach_lerp_(self._targets, self._online, tau)
            return
        per_member = self._member_mask(due) * np.float32(tau)
        weights = []
        for m in self._online_modules():
            weights += [self._member_weight(m, per_member)] * len(list(m.parameters()))
        torch._foreach_lerp_(self._targets, self._online, weights)

    @staticmethod
    def _member_weight(net: nn.Module, per_member: np.ndarray) -> torch.Tensor:
        """A ``(M', 1, 1)`` factor over ``net``'s leading axis (twins repeat the members)."""
        w = np.tile(per_member.astype(np.float32), getattr(net, "twins", 1))
        return torch.from_numpy(w).view(-1, 1, 1)

    # ---------------------------------------------------------------- acting
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Every seed's deterministic actions, float32.

        One side: ``(K, obs_dim) -> (K, act_dim)``, or ``(K, N, obs_dim) -> (K, N, act_dim)``:
        seed ``k``'s one actor on each of ``N`` rows (shared parameters, e.g. N defenders).
        ``n`` agents (MADDPG): ``(K, n, obs_dim) -> (K, n, act_dim)``, agent ``i``'s own actor.
        """
        x = torch.as_tensor(obs, dtype=torch.float32)
        if x.dim() == 3 and self.members == self.k:  # one side, N rows per seed
            if x.shape[0] != self.k or x.shape[2] != self.obs_dim:
                need = f"({self.k}, {self.obs_dim}) or ({self.k}, N, {self.obs_dim})"
                raise ValueError(f"act on observations of shape {tuple(x.shape)}, need {need}")
            return self.actor(x).numpy()
        mu = self.actor(x.reshape(self.members, 1, self.obs_dim))
        return mu.reshape(self._act_shape).numpy()

    def _act_rows(self, obs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The deterministic actions ``(B, L, act_dim)`` of the seed rows ``rows``."""
        k, lanes = self.k, obs.shape[1]
        mu = self.act(obs[:, 0] if lanes == 1 else obs)
        return mu.reshape(k, lanes, -1)[rows]

    def explore(
        self, obs: np.ndarray, rows: np.ndarray, episodes: np.ndarray, steps: np.ndarray
    ) -> np.ndarray:
        """Paper eq. 10-11: the actor's action plus decaying Gaussian noise, and with a
        decaying probability epsilon a uniform action (:class:`StackedNoise`)."""
        mu = self._act_rows(obs, rows)
        eps_sig = [schedule_arrays(self.cfg, episodes, u) for u in self.uav_cfgs]
        eps = np.stack([e for e, _ in eps_sig], axis=1)
        sig = np.stack([s for _, s in eps_sig], axis=1)
        return self.noise(rows, mu, episodes, steps, eps, sig)

    def exploration_at(self, episode: int) -> list[tuple[float, float]]:
        return [
            tuple(float(x[0]) for x in schedule_arrays(self.cfg, np.array([episode]), u))
            for u in self.uav_cfgs
        ]

    # ---------------------------------------------------------------- actors and state
    def export_actor(self, k: int, side: str = "") -> Actor:
        """An eager :class:`Actor` holding seed index ``k``'s (and ``side``'s) actor weights."""
        m = k * len(self.sides) + self.sides.index(side)
        actor = Actor(self.obs_dim, self.act_dim, self.actor.hidden)
        self.actor.store_member(m, actor.net)
        return actor

    def exported_actors(self, k: int) -> dict[str, Actor]:
        """Seed index ``k``'s actor(s) keyed by side, as ``DDPG.exported_actors`` gives them."""
        return {s: self.export_actor(k, s) for s in self.sides}

    @torch.no_grad()
    def init_actor(self, k: int, net: nn.Sequential, side: str = "") -> None:
        """Transfer: seed index ``k``'s ``side`` actor and its target from an eager actor net."""
        m = k * len(self.sides) + self.sides.index(side)
        self.actor.load_member(m, net)
        if getattr(self, "actor_target", None) is not None:
            self.actor_target.load_member(m, net)

    def _extra_state(self) -> dict:
        """Tensors beyond the networks and optimisers (e.g. SAC's temperature)."""
        return {}

    def _load_extra_state(self, state: dict) -> None:
        """Restore :meth:`_extra_state`."""

    def state_dict(self) -> dict:
        """Networks, optimisers and the per-seed update counters."""
        return {
            "seeds": list(self.seeds),
            "nets": {k: m.state_dict() for k, m in self.modules().items()},
            **{key: opt.state_dict() for key, opt in self.optimizers().items()},
            **self._extra_state(),
            "updates": torch.from_numpy(self.updates.copy()),
        }

    def load_state_dict(self, state: dict, rows: Sequence[int] | None = None) -> None:
        """Restore :meth:`state_dict`; ``rows[k]`` picks the saved seed row of seed ``k``
        (default: the same seeds in the same order), e.g. one seed of a larger group."""
        if rows is None:
            if list(state["seeds"]) != list(self.seeds):
                raise ValueError(f"checkpoint seeds {state['seeds']}, this stack {self.seeds}")
        else:
            state = select_rows(state, list(rows), len(state["seeds"]), len(self.sides))
        for k, m in self.modules().items():
            m.load_state_dict(state["nets"][k])
        for key, opt in self.optimizers().items():
            opt.load_state_dict(state[key])
        self._load_extra_state(state)
        self.updates = state["updates"].numpy().copy()


def select_rows(state: dict, rows: list[int], k_src: int, sides: int) -> dict:
    """The saved learner state of the seed rows ``rows``: tensors whose leading axis is the
    members (``k_src * sides``), twice the members (twin critics) or the seeds (``k_src``)."""
    members = [r * sides + i for r in rows for i in range(sides)]
    m_src = k_src * sides
    by_length = {
        m_src: torch.as_tensor(members),
        2 * m_src: torch.as_tensor(members + [m + m_src for m in members]),
        k_src: torch.as_tensor(rows),
    }

    def take(x):
        if isinstance(x, dict):
            return {key: take(v) for key, v in x.items()}
        if isinstance(x, list):
            return [take(v) for v in x]
        if isinstance(x, torch.Tensor) and x.dim() > 0 and x.shape[0] in by_length:
            return x.index_select(0, by_length[x.shape[0]])
        return x

    out = take({key: v for key, v in state.items() if key not in ("seeds", "updates")})
    out["updates"] = state["updates"].index_select(0, torch.as_tensor(rows))
    out["seeds"] = [state["seeds"][r] for r in rows]
    return out
