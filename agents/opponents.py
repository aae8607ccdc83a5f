"""The frozen opponents of a K-seed run: per seed, shared, or a pool drawn per episode."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from uavmj.agents.policy import resolve_policy
from uavmj.agents.stacked import StackedPolicy
from uavmj.tasks.heuristics import HEURISTICS

__all__ = ["Opponents", "POOL_STREAM", "pool_member"]


class Opponents:
    """The :class:`~uavmj.agents.trainer.Trainer`'s opponents: resolving SPECs per seed and
    the one vectorised callable the batch flies them through."""

    def _resolve_opponents(self, value: Any) -> list[Any]:
        """Seed ``k``'s frozen opponent of ``value`` (``RunSpec.opponent`` or a pool member:
        one SPEC, K SPECs, a ``{seed}`` format) resolved with the run's config; ``[None] * K``
        for the task's scripted pilot."""
        specs = self.spec.per_seed(value)
        cache: dict[str, Any] = {}
        out = []
        for s in specs:
            if s is None or not isinstance(s, (str, Path)):
                out.append(s)
                continue
            key = str(s)
            if key not in cache:
                cache[key] = resolve_policy(s, self.opp_side, self.cfg, flag="opponent")
            out.append(cache[key])
        return out

    def _opponent_call(self, opps: list[Any] | None = None):
        """One vectorised callable for the batch: the shared opponent as it is, or the K
        seeds' actors as one :class:`StackedPolicy` on the active rows' seeds."""
        opps = self.opponents if opps is None else opps
        if all(o is None for o in opps):
            return None
        if all(o is opps[0] for o in opps):
            return opps[0]
        if all(isinstance(o, Mapping) for o in opps):  # MADDPG teams: {uav: policy} per seed
            uavs = list(opps[0])
            if not all(
                list(o) == uavs and all(hasattr(p, "actor") for p in o.values()) for o in opps
            ):
                raise ValueError("per-seed opponent teams must fly the same defenders")
            return {u: _SeedRows(StackedPolicy([o[u].actor for o in opps]), self) for u in uavs}
        if not all(hasattr(o, "actor") for o in opps):
            raise ValueError("per-seed opponents must all be trained policies (or one SPEC)")
        return _SeedRows(StackedPolicy([o.actor for o in opps]), self)

    def _pool_call(self) -> _PoolRows:
        """The batch's opponent for a pool: each world flies its episode's member."""
        members = []
        for opps in self.pool:
            call = self._opponent_call(opps)
            if call is None:  # the task's scripted pilot
                call = HEURISTICS[self.opp_side](self.cfg)
            if isinstance(call, Mapping):
                raise ValueError("opponent_pool: a pool of defender teams (MADDPG) is not built")
            members.append(call)
        return _PoolRows(members, self)

    def _choose_pool(self, rows: np.ndarray) -> None:
        """Which pool member the seeds ``rows`` face in their current episode."""
        m = len(self.pool)
        for i in rows:
            self.counts.pool_choice[i] = pool_member(self.seeds[i], int(self.counts.done_eps[i]), m)


def _param_hash(policy: Any) -> str | None:
    """A trained policy's parameter hash (None for a scripted pilot)."""
    return getattr(policy, "param_hash", lambda: None)()


class _SeedRows:
    """Per-seed frozen actors as the batch's opponent: rows of the running worlds go to their
    seed's actor. The batch calls a policy flying several defenders on their rows stacked
    (``(U B, obs)``, defender-major), so the world ids repeat per block."""

    def __init__(self, stacked: StackedPolicy, trainer: Any) -> None:
        self.stacked, self.trainer = stacked, trainer
        self.obs_dim = stacked.obs_dim

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.call(obs, self.trainer.env.active_ids)

    def call(self, obs: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Actions of the rows ``obs`` of the worlds (seed rows) ``ids``, repeated per block."""
        nb = len(ids)
        if len(obs) == nb:
            return self.stacked(obs, ids)
        return np.concatenate([self.stacked(obs[j : j + nb], ids) for j in range(0, len(obs), nb)])


#: first entropy word of the pool draws (ASCII "pool")
POOL_STREAM = 0x706F6F6C


def pool_member(seed: int, episode: int, members: int) -> int:
    """The pool member seed ``seed`` faces in 0-based ``episode``: uniform, counter-based on
    ``(seed, episode)`` (so a resumed run and any grouping of seeds draw the same)."""
    return int(np.random.default_rng([POOL_STREAM, seed, episode, 3]).integers(members))


class _PoolRows:
    """A pool of frozen opponents as the batch's opponent: each running world's rows go to the
    member its seed's episode drew (:func:`pool_member`), each member called once on its rows."""

    def __init__(self, members: list[Any], trainer: Any) -> None:
        state = 4 + trainer.cfg.lidar.n_rays
        dims = {getattr(m, "obs_dim", state) for m in members}
        radar = {bool(getattr(m, "radar", False)) for m in members}  # radar pilots, §3.10
        if len(dims) > 1 or len(radar) > 1:
            raise ValueError(
                f"opponent_pool: members take observations of lengths {sorted(dims)}"
                + (" (radar pilots and others)" if len(radar) > 1 else "")
            )
        self.members, self.trainer, self.obs_dim = members, trainer, dims.pop()
        self.radar = radar.pop()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        ids = self.trainer.env.active_ids
        nb = len(ids)
        choice = self.trainer.counts.pool_choice[ids]
        out = np.empty((len(obs), 2))
        for start in range(0, len(obs), nb):  # a block of rows per defender
            block = obs[start : start + nb]
            for j, m in enumerate(self.members):
                sel = np.flatnonzero(choice == j)
                if len(sel) == 0:
                    continue
                rows = block[sel]
                a = m.call(rows, ids[sel]) if isinstance(m, _SeedRows) else m(rows)
                out[start + sel] = np.asarray(a, dtype=float).reshape(len(sel), 2)
        return out
