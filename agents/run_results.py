"""What a K-seed run reports: its :class:`RunResult` per seed and for the group, from this
session or from the finished seed folders alone."""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from typing import Any

import numpy as np

from uavmj.agents.runlog import read_run_info, update_run_info
from uavmj.agents.spec import RunResult
from uavmj.sim.config import (
    ConfigError,
    config_to_dict,
    load_config,
)

__all__ = ["RunResults"]


class RunResults:
    """The :class:`~uavmj.agents.trainer.Trainer`'s results."""

    def recorded_finish(self) -> RunResult | None:
        """The :class:`RunResult` of a finished run from its seed folders alone, or None
        unless every seed's ``run.json`` says ``done`` at ``ddpg.episodes`` with this run's
        identity (stage, algo, learner, sizes, frozen opponents' hashes), seed and start (the
        ``init_actor``'s parameter hash, or its file for runs that did not record the hash;
        the ``init_agent``), its ``config.toml`` holds this config and its policy files
        exist."""
        per_seed = []
        inits = self.spec.per_seed(self.spec.init_actor)
        init_hashes = self._init_hashes()
        for i, d in enumerate(self.dirs):
            try:
                info = read_run_info(d / "run.json")
                recorded_cfg = config_to_dict(load_config(d / "config.toml"))
            except (OSError, ValueError, ConfigError):
                return None
            same_identity = all(
                info.get(key) == value
                for key, value in self.identity.items()
                if key not in ("seeds", "seed")
            )
            init = inits[i]
            if "init_actor_hash" in info:
                same_start = info["init_actor_hash"] == init_hashes[i]
            else:  # a run.json without the hash: the same source file
                same_start = info.get("init_actor") == (None if init is None else str(init))
            agent = self.spec.init_agent
            same_start &= info.get("init_agent") == (None if agent is None else str(agent))
            if (
                not same_start
                or info.get("status") != "done"
                or info.get("episodes_done") != self.hp.episodes
                or info.get("seed") != self.seeds[i]
                or not same_identity
                or recorded_cfg != self.cfg_dict
                or not all(p.is_file() for p in self.paths[i].values())
            ):
                return None
            per_seed.append(
                RunResult(
                    out=d,
                    episodes=self.hp.episodes,
                    env_steps=int(info.get("env_steps", 0)),
                    updates=int(info.get("updates", 0)),
                    wall_s=float(info.get("wall_s", 0.0)),
                    mean100={s: _number((info.get("mean100") or {}).get(s)) for s in self.sides},
                    success100=_number(info.get("success100")),
                    policies=self.paths[i],
                    env_steps_per_s=math.nan,
                    updates_per_s=math.nan,
                    done=True,
                )
            )
        return self._group_result(
            per_seed,
            episodes=self.hp.episodes,
            wall_s=max(r.wall_s for r in per_seed),
            env_steps_per_s=math.nan,
            updates_per_s=math.nan,
            done=True,
        )

    @property
    def idle_fraction(self) -> float:
        """Idle world-steps (seeds done, waiting for the others at the end) over all
        world-steps this session."""
        return self.idle_steps / self.world_steps if self.world_steps else 0.0

    def finish(self) -> RunResult:
        """The session's :class:`RunResult` (per seed in ``per_seed``), merged into each
        seed's ``run.json`` if episodes ran."""
        episode, start = self.episode, self.start_episode
        if episode == start and start > 0:
            for i in range(self.n_seeds):
                self.export(i)  # nothing left to run: make sure the policy files exist
        el = time.perf_counter() - self.session_t0
        done = episode >= self.hp.episodes
        steps_s = self.session_steps / el if self.session_steps else math.nan
        upd_s = self.session_updates / el if self.session_updates else math.nan
        per_seed = []
        for i, d in enumerate(self.dirs):
            r = RunResult(
                out=d,
                episodes=int(self.counts.done_eps[i]),
                env_steps=int(self.counts.env_steps[i]),
                updates=int(self.agent.updates[i]),
                wall_s=self.wall_s,
                mean100={s: _mean(self.returns[i][s]) for s in self.sides},
                success100=_mean(self.successes[i]),
                policies=self.paths[i],
                env_steps_per_s=steps_s / self.n_seeds,
                updates_per_s=upd_s / self.n_seeds,
                done=done,
                session_episodes=episode - start,
            )
            per_seed.append(r)
            if r.session_episodes:
                best = self.best[i]
                update_run_info(
                    d / "run.json",
                    status="done" if done else f"stopped at episode {episode}",
                    episodes_done=episode,
                    env_steps=r.env_steps,
                    updates=r.updates,
                    wall_s=round(self.wall_s, 2),
                    mean100=r.mean100,
                    success100=r.success100,
                    best=best if best["episode"] is not None else None,
                    last_session={
                        "episodes": [start, episode],
                        "seeds": self.n_seeds,
                        "env_steps_per_s": _round(steps_s),
                        "seed_updates_per_s": _round(upd_s),
                        "idle_fraction": round(self.idle_fraction, 4),
                    },
                )
        result = self._group_result(
            per_seed,
            episodes=episode,
            wall_s=self.wall_s,
            env_steps_per_s=steps_s,
            updates_per_s=upd_s,
            done=done,
            session_episodes=episode - start,
        )
        result.idle_fraction = self.idle_fraction
        return result

    def _group_result(self, per_seed: list[RunResult], **fields: Any) -> RunResult:
        """The run's :class:`RunResult` over its seeds' (``per_seed``): the one seed's for
        K = 1, else the sums of steps and updates and the means of the last-100 figures, with
        ``fields`` (episodes, wall_s, rates, done, session_episodes) for the group."""
        if self.n_seeds == 1:
            result = dataclasses.replace(per_seed[0], out=self.out)
        else:
            result = RunResult(
                out=self.out,
                env_steps=sum(r.env_steps for r in per_seed),
                updates=sum(r.updates for r in per_seed),
                mean100={
                    s: float(np.nanmean([r.mean100[s] for r in per_seed])) for s in self.sides
                },
                success100=float(np.nanmean([r.success100 for r in per_seed])),
                policies=self.paths[0],
                **fields,
            )
        result.per_seed = per_seed
        return result


def _number(x: Any) -> float:
    """A number recorded in ``run.json`` (NaN for a missing one)."""
    return math.nan if x is None else float(x)


def _mean(values: deque) -> float:
    return float(np.mean(values)) if values else math.nan


def _round(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 1)
