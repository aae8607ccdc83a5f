"""A run's files: the fresh start (transfer, fine-tuning), the checkpoint and its resume, the
exported policies (docs/design.md §10)."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavmj.agents.checkpoint import (
    CheckpointError,
    check_belongs,
    init_agent_file,
    load_checkpoint,
    save_checkpoint,
)
from uavmj.agents.ddpg import NonFiniteError
from uavmj.agents.exploration import schedule_summary
from uavmj.agents.networks import load_matching, widen_inputs
from uavmj.agents.opponents import _param_hash
from uavmj.agents.policy import _fits, export_policy, load_policy
from uavmj.agents.runlog import (
    EpisodeLog,
    git_revision,
    machine_info,
    read_run_info_if_any,
    update_run_info,
)
from uavmj.sim import names
from uavmj.sim.config import (
    Config,
    config_diff,
    config_to_dict,
    dump_config,
)

__all__ = ["RunFiles"]

#: what loading a checkpoint's contents raises when they are damaged (not another run's)
_DAMAGE = (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError)


class RunFiles:
    """The :class:`~uavmj.agents.trainer.Trainer`'s start, checkpoint, resume and export."""

    def read_checkpoint(self) -> None:
        """Read the checkpoint a resume continues from before anything is built, so that a
        damaged one is reported at once (its identity is checked by :meth:`resume`)."""
        self._checkpoint = None
        if self.spec.resume and self.ckpt_path.exists():
            known = {"algo": self.spec.algo, "stage": self.spec.stage}
            known.update(learner="+".join(self.sides), seeds=list(self.seeds))
            if self.n_seeds == 1:
                known["seed"] = self.seeds[0]
            self._checkpoint = load_checkpoint(self.ckpt_path, expect=known)

    def resume(self) -> None:
        """Restore the agents, buffers, counters, windows and file positions of the checkpoint."""
        path = self.ckpt_path
        ck = getattr(self, "_checkpoint", None)
        self._checkpoint = None
        if ck is None:
            ck = load_checkpoint(path, expect=self.identity)
        check_belongs(path, ck, self.identity)
        old = ck.get("config", {})
        defaults = config_to_dict(Config())
        diff = [
            x
            for x in config_diff(old, self.cfg_dict, defaults=defaults, label="checkpoint")
            if not x.startswith("ddpg.episodes:")
        ]
        if diff:
            raise CheckpointError(
                f"checkpoint {path} was written with another config: " + "; ".join(diff)
            )
        old_episodes = int((old.get("ddpg") or {}).get("episodes", defaults["ddpg"]["episodes"]))
        if old_episodes != self.hp.episodes and not self.spec.extend:
            raise CheckpointError(
                f"checkpoint {path} was written with ddpg.episodes = {old_episodes}, now "
                f"{self.hp.episodes}: epsilon and sigma decay over ddpg.episodes, so changing it "
                "reshapes their schedules for the rest of the run; pass --extend (RunSpec.extend) "
                f"to continue with the new schedule, or keep ddpg.episodes = {old_episodes}"
            )
        try:
            self._restore(ck)
        except _DAMAGE as e:
            raise CheckpointError(
                f"checkpoint {path} is damaged: it has the header of a {self.spec.algo} "
                f"{self.spec.stage} checkpoint but its contents do not load "
                f"({type(e).__name__}: {e}); delete it or the run directory to start over"
            ) from None
        self._open_logs(resume_from=self.counts.done_eps)
        at = f"episode {self.start_episode}"
        if self.counts.done_eps.max() > self.start_episode or self.env.n_active:
            done = self.counts.done_eps.tolist()
            at = f"episodes {done} (mid-episode for {self.env.n_active} seeds)"
        print(f"[{self.label}] resuming {self.out} at {at}", flush=True)
        if old_episodes != self.hp.episodes:
            self._extend(old_episodes)

    def _restore(self, ck: dict) -> None:
        self.agent.load_state_dict(ck["agent"]["stacked"])
        self.buffer.load_state_dict(ck["buffer"])
        self.start_episode = int(ck["episode"])
        self.counts.done_eps[:] = self.start_episode
        tr = ck.get("trainer")
        if tr is not None:  # a mid-run checkpoint: per-seed counters, running worlds
            self.counts.load_episode_state(tr)
            self.env.set_state({key: v.numpy() for key, v in ck["env"].items()})
        self._ckpt_mark = self.episode // self.hp.checkpoint_every
        self.counts.env_steps[:] = np.asarray(ck["env_steps"], np.int64)
        self.wall_s = float(ck["wall_s"])
        for i, h in enumerate(ck["history"]):
            for s in self.sides:
                self.returns[i][s].extend(h["returns"][s])
            self.successes[i].extend(h["successes"])
        self.best = [dict(b) for b in ck["best"]]
        # one layout per episode, so a checkpoint without the position was at its episode count
        self.counts.scenario_index[:] = np.asarray(
            ck.get("scenario_index", self.start_episode), np.int64
        )

    def _extend(self, old_episodes: int) -> None:
        """Print and record the schedule a changed ``ddpg.episodes`` gives (``--extend``)."""
        k = self.start_episode
        before = schedule_summary(dataclasses.replace(self.hp, episodes=old_episodes), at=k)
        after = schedule_summary(self.hp, at=k)
        print(
            f"[{self.label}] --extend: ddpg.episodes {old_episodes} -> {self.hp.episodes}\n"
            f"  was: {before}\n  now: {after}",
            flush=True,
        )
        for d in self.dirs:
            info_path = d / "run.json"
            info = read_run_info_if_any(info_path) or {}
            before = info.get("extended")
            update_run_info(
                info_path,
                episodes=self.hp.episodes,
                extended=[
                    *(before if isinstance(before, list) else []),
                    {"at_episode": k, "from": old_episodes, "to": self.hp.episodes},
                ],
            )

    def _open_logs(self, resume_from: np.ndarray | None) -> None:
        """Open the seeds' logs; on resume drop the rows after each seed's (K,) episode count."""
        tb = self.spec.tensorboard
        at = [None] * self.n_seeds if resume_from is None else [int(x) for x in resume_from]
        self.logs = [
            EpisodeLog(d / "episodes.csv", resume_from=r, tensorboard=d / "tb" if tb else None)
            for d, r in zip(self.dirs, at, strict=True)
        ]
        # an evaluation at a seed's checkpointed episode count ran before the checkpoint
        self.eval_logs = [
            EpisodeLog(d / "evals.csv", resume_from=None if r is None else r + 1)
            for d, r in zip(self.dirs, at, strict=True)
        ]

    def start_fresh(self) -> None:
        """New runs: the transfer or fine-tuning start, ``config.toml``, logs, ``run.json``."""
        spec = self.spec
        if spec.resume and any((d / "episodes.csv").exists() for d in self.dirs):
            print(f"[{self.label}] no checkpoint in {self.out}: starting over", flush=True)
        if spec.init_agent is not None:
            self._init_agent()
        inits = spec.per_seed(spec.init_actor)
        for i, init in enumerate(inits):
            if init is None:
                continue
            team = load_policy(init)
            members = team if isinstance(team, Mapping) else {}
            for s in self.sides:
                source = members.get(s, team)  # a team's member starts the same defender
                if not hasattr(source, "actor"):
                    raise ValueError(f"init_actor {init!r} is not a trained policy file")
                what = f"{source.source} into the {s} actor of seed {self.seeds[i]}"
                src = source.actor
                if src.obs_dim < self.agent.obs_dim and _fits(
                    source, src.obs_dim, names.side(s), self.cfg
                ):
                    # the radar, memory and team-mates' numbers after its inputs: 0 weights
                    src = widen_inputs(src, self.agent.obs_dim)
                eager = type(source.actor)(
                    self.agent.obs_dim, self.agent.act_dim, self.hp.actor_hidden
                )
                load_matching(eager, src.state_dict(), what=what)
                self.agent.init_actor(i, eager.net, s if self.joint else "")
        init_hashes = self._init_hashes()
        for i, d in enumerate(self.dirs):
            dump_config(self.cfg, d / "config.toml")
            update_run_info(
                d / "run.json",
                **{key: v for key, v in self.identity.items() if key not in ("seeds", "seed")},
                seed=self.seeds[i],
                group=None if not spec.seeds else {"out": str(self.out), "seeds": list(self.seeds)},
                preset=spec.preset,
                opponent=_describe(spec.per_seed(spec.opponent)[i], self.opp_side),
                opponent_pool=[
                    _describe(spec.per_seed(p)[i], self.opp_side) for p in spec.opponent_pool
                ]
                or None,
                init_actor=None if inits[i] is None else str(inits[i]),
                init_actor_hash=init_hashes[i],
                init_agent=None if spec.init_agent is None else str(spec.init_agent),
                episodes=self.hp.episodes,
                git=git_revision(),
                command=sys.argv,
                torch=torch.__version__,
                machine=machine_info(),
                threads=spec.threads,
                started=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                status="running",
            )
        self._open_logs(resume_from=None)

    def _init_hashes(self) -> list[Any]:
        """Per seed, the parameter hash of the actor the run starts from (``init_actor``; a
        team's as ``{member: hash}``), None for a start from scratch."""
        out: list[Any] = []
        for init in self.spec.per_seed(self.spec.init_actor):
            if init is None:
                out.append(None)
                continue
            p = load_policy(init)
            members = p.items() if isinstance(p, Mapping) else [(None, p)]
            hashes = {k: _param_hash(v) for k, v in members}
            out.append(hashes if isinstance(p, Mapping) else hashes[None])
        return out

    def _init_agent(self) -> None:
        """Start the agents and buffers from another run's checkpoint (fine-tuning): the same
        stage and algorithm and the same seeds (a group's, or one seed's ``seed_<k>`` dir)."""
        path, only = init_agent_file(self.spec.init_agent)
        keys = ("algo", "stage", "learner", "obs_dim", "act_dim")
        ck = load_checkpoint(path, expect={key: self.identity[key] for key in keys})
        src = [int(s) for s in ck.get("seeds", [])]
        want = [only] * self.n_seeds if only is not None else list(self.seeds)
        if only is None and self.n_seeds == 1 and len(src) == 1:
            want = src  # a one-seed run continues a one-seed run (whatever its seed)
        missing = [s for s in want if s not in src]
        if missing or (only is not None and self.n_seeds != 1):
            raise CheckpointError(
                f"init_agent {path} holds seeds {src}, this run needs seeds {want}"
                + (" (a seed_<k> directory starts a one-seed run)" if only is not None else "")
            )
        rows = [src.index(s) for s in want]
        try:
            self.agent.load_state_dict(ck["agent"]["stacked"], rows=rows)
            self.buffer.load_state_dict(ck["buffer"], rows=rows, draws=False)
        except ValueError as e:
            raise CheckpointError(f"init_agent {path}: {e} (ddpg.buffer_size must match)") from None
        self.agent.updates[:] = 0
        print(
            f"[{self.label}] fine-tuning from {path} (episode {ck['episode']}, "
            f"{self.buffer.sizes.tolist()} replay transitions)",
            flush=True,
        )

    # ------------------------------------------------------------------------- files
    def checkpoint(self) -> None:
        """Write the group's ``checkpoint.pt`` (after a non-finite check), then export.

        At any lockstep step: with the batch's state (running worlds mid-episode) and the
        per-seed episode counters and sums (``trainer``); ``episode`` is the slowest seed's."""
        now = time.perf_counter()
        self.wall_s += now - self._seg_t0
        self._seg_t0 = now
        for name, m in self.agent.modules().items():
            for pname, p in m.named_parameters():
                finite = torch.isfinite(p).flatten(1).all(1).view(self.n_seeds, -1).all(1)
                if not bool(finite.all()):
                    seed = self.seeds[int(torch.nonzero(~finite)[0, 0])]
                    raise NonFiniteError(
                        f"seed {seed}: {name}.{pname} holds NaN/inf after episode {self.episode}: "
                        "stopping without writing a checkpoint"
                    )
        for log in (*self.logs, *self.eval_logs):
            log.sync()  # the rows up to the checkpoint reach the disk before it does
        save_checkpoint(
            self.ckpt_path,
            {
                **self.identity,
                "episode": self.episode,
                "trainer": self.counts.episode_state(),
                "env": {key: torch.from_numpy(v) for key, v in self.env.get_state().items()},
                "env_steps": torch.from_numpy(self.counts.env_steps.copy()),
                "agent": {"stacked": self.agent.state_dict(), "nets": self._eager_actors()},
                "buffer": self.buffer.state_dict(),
                "rng": {},  # every stream is counter-based on (seed, episode, step)
                "history": [
                    {
                        "returns": {s: list(self.returns[i][s]) for s in self.sides},
                        "successes": list(self.successes[i]),
                    }
                    for i in range(self.n_seeds)
                ],
                "wall_s": self.wall_s,
                "config": self.cfg_dict,
                "best": self.best,
                "scenario_index": self.counts.scenario_index.tolist(),
            },
        )
        for i in range(self.n_seeds):
            self.export(i)
        self._dirty = False

    def _eager_actors(self) -> dict[str, dict]:
        """A one-seed run's current actor(s) as eager state dicts under the names
        :func:`uavmj.agents.policy.load_policy` reads from a ``checkpoint.pt`` (``actor``, or
        ``<side>_actor``). A group's checkpoint is no policy: its entries are a placeholder
        whose name tells a loader to take a seed's ``policy.pt`` (loading it fails with that
        name in a one-line error)."""
        if self.n_seeds != 1:
            hint = f"(a group of {self.n_seeds} seeds: load a seed_<k>/ run directory instead)"
            names = ["actor"] if not self.joint else [f"{s}_actor" for s in self.sides]
            return {name: {hint: torch.zeros(0)} for name in names}
        actors = self.agent.exported_actors(0)
        if not self.joint:
            return {"actor": actors[""].state_dict()}
        return {f"{s}_actor": a.state_dict() for s, a in actors.items()}

    def export(
        self, i: int, targets: dict[str, Path] | None = None, extra: dict | None = None
    ) -> None:
        """Export seed index ``i``'s actor(s) to ``targets[side]`` (default: its policy files)."""
        for side, actor in self.actors(i).items():
            uav = {} if names.side(side) == side else {"uav": side}  # a team member's own actor
            export_policy(
                (targets or self.paths[i])[side],
                actor,
                side=names.side(side),
                stage=self.spec.stage,
                algo=self.spec.algo,
                config=self.cfg_dict,
                episodes=int(self.counts.done_eps[i]),
                git=self.git,
                extra={**(extra or {}), **uav} or None,
            )


def _describe(opponent: Any, side: str | None) -> str | None:
    if side is None:
        return None
    if opponent is None:
        return f"heuristic:{side} (task default)"
    return str(opponent) if isinstance(opponent, (str, Path)) else repr(opponent)
