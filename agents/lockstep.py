"""The lockstep loop of K seeds: one batch step for every running world, the replay, the
updates, the episode logs and the evaluations as seeds reach them (docs/design.md §10)."""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any

import numpy as np
import torch

from uavmj.agents.ddpg import NonFiniteError
from uavmj.agents.monitor import evaluate_actors, win_side
from uavmj.agents.spec import BEST_POLICY
from uavmj.sim.outcomes import OUTCOMES, RUNNING
from uavmj.sim.scenarios import training_scenario
from uavmj.tasks.rules import REWARD_TERMS

__all__ = ["Lockstep"]

_TIMEOUT = OUTCOMES.index("timeout")


class Lockstep:
    """The :class:`~uavmj.agents.trainer.Trainer`'s episodes, steps, updates and logs."""

    # ------------------------------------------------------------------------- episodes
    def _layout(self, i: int, episode: int):
        """Seed index ``i``'s layout of 0-based ``episode``."""
        if self.scenarios is not None:
            sc = self.scenarios[int(self.counts.scenario_index[i]) % len(self.scenarios)]
            self.counts.scenario_index[i] += 1
            return sc
        return training_scenario(self.cfg, self.seeds[i], episode)

    def _begin(self, rows: np.ndarray) -> None:
        """Start the next episode of the seeds ``rows`` in their worlds."""
        if len(rows) == 0:
            return
        scs = [self._layout(int(i), int(self.counts.done_eps[i])) for i in rows]
        if len(self.pool) > 1:
            self._choose_pool(rows)
        self.env.restart(rows, scs, episodes=self.counts.done_eps[rows])
        self.counts.begin(rows)

    def run_loop(self) -> None:
        """Run every seed to ``end_episode`` completed episodes: lockstep steps, evaluations as
        seeds reach them, checkpoints as the slowest seed passes a multiple of
        ``checkpoint_every``, and a last checkpoint at the end."""
        env, hp, k = self.env, self.hp, self.n_seeds
        target = self.end_episode
        self._seg_t0 = time.perf_counter()
        if len(self.pool) > 1:  # worlds restored mid-episode keep their episode's member
            self._choose_pool(np.arange(k))
        # worlds restored running go on; the other seeds with episodes left start one
        self._begin(np.flatnonzero(env.done & (self.counts.done_eps < target)))
        n = len(self.uavs)
        one_uav = n == 1  # one learning UAV: the paper's single learner
        stepped = np.zeros(k, bool)
        while env.n_active:
            ids = env.active_ids  # (B,) seed indices of the running worlds
            states = env.states()
            for j, u in enumerate(self.uavs):
                self._obs[ids, j] = states[u]
            if self.team_world:
                fly = env.flying()
                for j, u in enumerate(self.uavs):
                    if u in fly:
                        self._fly[ids, j] = fly[u]
            a = self.agent.explore(
                self._obs, ids, self.counts.done_eps[ids], self.counts.ep_step[ids]
            )
            act = {u: a[:, j].astype(np.float64) for j, u in enumerate(self.uavs)}
            cs = env.step_compact(act[self.uavs[0]] if one_uav else act)
            code = cs.outcome
            alive = code == RUNNING
            nxt = env.states()  # the worlds still running (ids[alive]), after the step
            for j, u in enumerate(self.uavs):
                self._next[ids[alive], j] = nxt[u]
            if not alive.all():
                # the worlds that ended: their final state (after step_compact, observation()
                # holds it for them only; its rows of running worlds are stale)
                ended, full = ids[~alive], env.observation()
                for j, u in enumerate(self.uavs):
                    self._next[ended, j] = full[u][ended]
            for j, u in enumerate(self.uavs):
                self._rew[ids, j] = cs.reward[u]
            # a timeout is not a termination; a defender that crashed ends alone (discount 0 on
            # its crash step and, in MADDPG's joint transitions, after it: reward 0, absorbing)
            self._disc[ids] = np.where(alive | (code == _TIMEOUT), 1.0, 0.0)[:, None]
            if cs.flying is not None:
                for j, u in enumerate(self.uavs):
                    if u in cs.flying:
                        self._disc[ids[~cs.flying[u]], j] = 0.0
            if not (np.isfinite(self._rew[ids]).all() and np.isfinite(self._next[ids]).all()):
                bad = ids[
                    ~(np.isfinite(self._rew[ids]).all(1) & np.isfinite(self._next[ids]).all((1, 2)))
                ]
                raise NonFiniteError(
                    f"the environment returned a non-finite reward or observation for seed "
                    f"{self.seeds[bad[0]]} at episode {self.counts.done_eps[bad[0]]}"
                )
            self._act[ids] = a
            stepped[:] = False
            stepped[ids] = True
            if not self.joint:
                # one transition per flying UAV: the team's defenders share the one buffer
                for j in range(n):
                    self.buffer.add(
                        self._obs[:, j],
                        self._act[:, j],
                        self._rew[:, j],
                        self._disc[:, j],
                        self._next[:, j],
                        mask=stepped if one_uav else stepped & self._fly[:, j],
                    )
            else:
                if self.team_world:  # a crashed defender's action did nothing: stored as 0
                    self._act[ids] = np.where(self._fly[ids, :, None], a, 0.0)
                self.buffer.add(
                    self._obs,
                    self._act,
                    self._rew,
                    self._disc if self.own_discount else self._disc[:, 0],
                    self._next,
                    mask=stepped,
                )
            self.counts.env_steps[ids] += 1
            self.counts.ep_step[ids] += 1
            self.counts.ep_return[ids] += self._rew[ids]
            self.session_steps += len(ids)
            self.world_steps += k
            self.idle_steps += k - len(ids)  # worlds of seeds that are done
            self._dirty = True
            ready = stepped & self.buffer.ready
            if ready.any():
                self._update(ready)
            ended = ids[~alive]
            if len(ended):
                for i, c in zip(ended, code[~alive], strict=True):
                    self._record(int(i), int(c))
                self._begin(ended[self.counts.done_eps[ended] < target])
                mark = self.episode // hp.checkpoint_every
                if mark > self._ckpt_mark and env.n_active:
                    self._ckpt_mark = mark
                    self.checkpoint()
        if self._dirty:
            self._ckpt_mark = self.episode // hp.checkpoint_every
            self.checkpoint()  # the end (or stop_after): every seed done, no world running

    def _update(self, ready: np.ndarray) -> None:
        """``updates_per_step`` stacked updates of the ``ready`` seeds, then the soft update of
        those at a multiple of ``target_update_every`` of their own env steps."""
        hp = self.hp
        mask = torch.from_numpy(ready)
        if self.joint:
            mask = mask.unsqueeze(1)
        for _ in range(hp.updates_per_step):
            losses = self.agent.update(self.buffer.sample(hp.batch_size, ready), ready)
            for key in self.loss_names:
                self.counts.loss_sum[key] += torch.where(mask, losses[key], 0.0)
        n = int(ready.sum())
        self.counts.ep_updates[ready] += hp.updates_per_step
        self.session_updates += n * hp.updates_per_step
        self.agent.update_targets(ready, self.counts.env_steps)

    # ------------------------------------------------------------------------- logging
    def _record(self, i: int, code: int) -> None:
        """Log seed index ``i``'s finished episode (and check its losses are finite)."""
        episode = int(self.counts.done_eps[i])  # 0-based, the one that ended
        n = int(self.counts.ep_updates[i])
        losses: dict[str, float] = {}
        if n:
            for key in self.loss_names:
                v = self.counts.loss_sum[key][i].numpy() / n
                if not np.isfinite(v).all():
                    raise NonFiniteError(
                        f"seed {self.seeds[i]}: {key} is not finite in episode {episode}: stopping "
                        "without writing a checkpoint"
                    )
                if not self.joint:
                    losses[key] = float(v)
                else:
                    losses.update({f"{s}_{key}": float(v[j]) for j, s in enumerate(self.sides)})
        outcome = OUTCOMES[code]
        success = outcome in self.stage.wins
        # a learner's return: the sum over its UAVs (the team's, for shared DDPG)
        returns = np.array([self.counts.ep_return[i, r].sum() for r in self.side_rows.values()])
        for j, s in enumerate(self.sides):
            self.returns[i][s].append(float(returns[j]))
        self.successes[i].append(success)
        eps_sigma = self.agent.exploration_at(episode)
        wall = time.perf_counter() - self._seg_t0  # seconds since the last checkpoint
        self.counts.done_eps[i] = episode + 1
        tr = self.env.term_returns
        terms = {
            s: {t: float(sum(tr[self.uavs[j]][t][i] for j in rows)) for t in REWARD_TERMS}
            for s, rows in self.side_rows.items()
        }
        self.logs[i].write(
            _row(
                episode,
                self.sides,
                returns=returns,
                terms=terms,
                steps=int(self.counts.ep_step[i]),
                outcome=outcome,
                success=success,
                windows=(self.returns[i], self.successes[i]),
                eps_sigma=eps_sigma,
                updates=int(self.agent.updates[i]),
                losses=losses,
                loss_names=self.loss_names,
                env_steps=int(self.counts.env_steps[i]),
                wall_s=self.wall_s + wall,
            )
        )
        if self.bar is not None:
            el = max(time.perf_counter() - self.session_t0, 1e-9)
            self.bar.update(1)
            self.bar.set_postfix_str(
                f"win100={np.mean([np.mean(x) for x in self.successes if x]):.0%} "
                f"steps/s={self.session_steps / el:.0f} seed-upd/s={self.session_updates / el:.0f}"
            )
        self.report_progress()
        if self.eval_due(episode + 1):
            t0 = time.perf_counter()
            self.evaluate(i)
            self._seg_t0 += time.perf_counter() - t0  # evaluations are not training time

    # ------------------------------------------------------------------------- evaluation
    def eval_due(self, done: int) -> bool:
        """Whether a seed that has just completed ``done`` episodes is evaluated (every
        ``eval_every`` and at the last episode)."""
        every = self.spec.eval_every
        return bool(every) and done > 0 and (done % every == 0 or done == self.hp.episodes)

    def actors(self, i: int) -> dict[str, torch.nn.Module]:
        """Seed index ``i``'s current actors by side."""
        return {side or self.sides[0]: a for side, a in self.agent.exported_actors(i).items()}

    def evaluate(self, i: int) -> None:
        """Fly seed index ``i``'s actor(s) without noise (its own batch) into its ``evals.csv``;
        keep its best as ``policy_best.pt``. Runs before any checkpoint of the same step."""
        spec, d, episode = self.spec, self.dirs[i], int(self.counts.done_eps[i])
        r = evaluate_actors(
            spec.stage,
            self.actors(i),
            config=self.cfg,
            opponent=self.opponents[i],
            episodes=spec.eval_episodes,
            seed=spec.eval_seed,
        )
        best = self.best[i]["win_rate"]
        improved = not self.joint and (best is None or r["win_rate"] > best)
        if improved:
            self.best[i].update(episode=episode, win_rate=r["win_rate"])
            self.export(
                i,
                {self.sides[0]: d / BEST_POLICY},
                extra={"eval": {**r, "episodes": spec.eval_episodes, "seed": spec.eval_seed}},
            )
        self.eval_logs[i].write(
            {
                "episode": episode,
                "env_steps": int(self.counts.env_steps[i]),
                "win_rate": r["win_rate"],
                "ci95_lo": r["ci95_lo"],
                "ci95_hi": r["ci95_hi"],
                "mean_length": r["mean_length"],
                **r["outcomes"],
                "best": improved,
            }
        )
        line = (
            f"[{self.label} seed {self.seeds[i]}] episode {episode}: "
            f"{win_side(spec.stage)} wins {r['win_rate']:.2%} of {spec.eval_episodes} "
            "noise-free episodes" + (" (best so far)" if improved else "")
        )
        if self.bar is not None:
            self.bar.write(line)
        else:
            self.report_progress(note=line)

    def report_progress(self, note: str | None = None) -> None:
        """Pass the run's counters to ``RunSpec.on_progress`` (if set; see its docstring)."""
        hook = self.spec.on_progress
        if hook is None:
            return
        wins = [np.mean(x) for x in self.successes if x]
        hook(
            {
                "episodes": int(self.counts.done_eps.sum()),
                "updates": self.session_updates,
                "env_steps": self.session_steps,
                "world_steps": self.world_steps,
                "idle_steps": self.idle_steps,
                "success": float(np.mean(wins)) if wins else math.nan,
                "note": note,
            }
        )


def _row(
    episode: int,
    sides: tuple[str, ...],
    *,
    returns: np.ndarray,
    terms: dict[str, dict[str, float]],
    steps: int,
    outcome: str | None,
    success: bool,
    windows: tuple[dict[str, deque], deque],
    eps_sigma: list[tuple[float, float]],
    updates: int,
    losses: dict[str, float],
    loss_names: tuple[str, ...],
    env_steps: int,
    wall_s: float,
) -> dict[str, Any]:
    """One ``episodes.csv`` row (columns in :mod:`uavmj.agents.runlog`)."""
    single = len(sides) == 1

    def col(name: str, side: str) -> str:
        return name if single else f"{name}_{side}"

    row: dict[str, Any] = {"episode": episode}
    for i, s in enumerate(sides):
        row[col("return", s)] = float(returns[i])
    for s in sides:
        for t, v in terms[s].items():
            row[f"r_{t}" if single else f"r_{s}_{t}"] = v
    row.update(steps=steps, outcome=outcome, success=success)
    for s in sides:
        row["mean100_return" if single else f"mean100_{s}"] = float(np.mean(windows[0][s]))
    row["success100"] = float(np.mean(windows[1]))
    for i, s in enumerate(sides):
        row[col("epsilon", s)], row[col("sigma", s)] = eps_sigma[i]
    row["updates"] = updates
    keys = loss_names if single else [f"{s}_{key}" for s in sides for key in loss_names]
    for key in keys:
        row[key] = losses.get(key, math.nan)
    row.update(env_steps=env_steps, wall_s=wall_s)
    return row
