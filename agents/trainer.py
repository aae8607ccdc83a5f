"""The trainer behind :func:`uavmj.agents.training.train`: K independent seeds in lockstep.

World ``k`` of one :class:`uavmj.batch.BatchEnv` is seed ``k``; the K learners are one stacked
learner of the registered algorithm (:mod:`uavmj.agents.algorithms`, spoken to through
:class:`uavmj.agents.stacked.Learner`), the K replay buffers one
:class:`~uavmj.agents.stacked.StackedReplay`. docs/design.md §10 describes the loop, the
per-seed streams that make a seed's run independent of its batch, the checkpoints and resume.
The parts: :mod:`~uavmj.agents.lockstep` (the loop, updates, logs, evaluations),
:mod:`~uavmj.agents.opponents` (frozen opponents, pools), :mod:`~uavmj.agents.run_files`
(start, checkpoint, resume, export) and :mod:`~uavmj.agents.run_results`.
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from uavmj.agents.algorithms import algorithm
from uavmj.agents.checkpoint import CheckpointError
from uavmj.agents.counters import SeedCounters
from uavmj.agents.ddpg import NonFiniteError
from uavmj.agents.lockstep import Lockstep
from uavmj.agents.opponents import Opponents, _param_hash
from uavmj.agents.run_files import RunFiles
from uavmj.agents.run_results import RunResults
from uavmj.agents.runlog import EpisodeLog, git_revision, update_run_info
from uavmj.agents.spec import WINDOW, RunResult, RunSpec, policy_paths
from uavmj.agents.stacked import Learner, StackedReplay
from uavmj.batch import BatchEnv
from uavmj.sim import names
from uavmj.sim.config import (
    config_to_dict,
)
from uavmj.sim.locks import folder_locks
from uavmj.sim.scenarios import scenario_list
from uavmj.tasks.heuristics import HEURISTICS
from uavmj.tasks.rules import observation_size
from uavmj.tasks.stages import stage_spec

__all__ = ["Trainer"]


class Trainer(Opponents, RunFiles, Lockstep, RunResults):
    """K seeds of one :class:`~uavmj.agents.training.RunSpec` (see the module docstring)."""

    def __init__(self, spec: RunSpec) -> None:
        spec.validate()
        self.spec, self.cfg, self.hp = spec, spec.config, spec.config.ddpg
        self.out = Path(spec.out)
        self.seeds: tuple[int, ...] = spec.seed_list()
        self.n_seeds = len(self.seeds)
        self.dirs = spec.seed_dirs()
        self.ckpt_path = self.out / "checkpoint.pt"
        stage = stage_spec(spec.stage)
        self.stage = stage
        self.algo = algorithm(spec.algo)
        #: the learner's transitions hold every agent at once (MADDPG's centralised critics)
        self.joint = self.algo.joint
        #: the UAVs the learner(s) fly, a row each of the step arrays (the N defenders of a team)
        self.uavs: tuple[str, ...] = stage.learner_uavs(spec.config.defender.count)
        #: shared-parameter DDPG: one actor (and critic) per seed flies every defender
        self.team = not self.joint and len(self.uavs) > 1
        #: the learners' names: the side for DDPG, every UAV for MADDPG (an actor each)
        self.sides: tuple[str, ...] = stage.learners if not self.joint else self.uavs
        self.opp_side: str | None = stage.opponent
        self.cfg_dict = config_to_dict(self.cfg)
        self.label = spec.name or spec.stage
        self.paths = [policy_paths(d, spec.algo, self.sides) for d in self.dirs]
        k = self.n_seeds
        self.start_episode = 0  # episodes the slowest seed had completed at the session start
        self.wall_s = 0.0  # training seconds, all sessions
        self.returns = [{s: deque(maxlen=WINDOW) for s in self.sides} for _ in range(k)]
        self.successes = [deque(maxlen=WINDOW) for _ in range(k)]
        self.best: list[dict[str, Any]] = [{"episode": None, "win_rate": None} for _ in range(k)]
        self.session_t0 = time.perf_counter()
        self.session_steps = 0  # seed env steps this session
        self.session_updates = 0  # seed updates this session
        self.world_steps = 0  # batch steps x K (for the idle fraction)
        self.idle_steps = 0  # idle world-steps of seeds that are done, waiting at the end
        self._ckpt_mark = 0  # checkpoints written: the slowest seed's episodes // checkpoint_every
        self._dirty = False  # steps taken since the last checkpoint
        self.logs: list[EpisodeLog] = []
        self.eval_logs: list[EpisodeLog] = []
        self.bar = None
        self.git: str | None = None

    @property
    def episode(self) -> int:
        """Episodes every seed has completed (the slowest seed's count)."""
        return int(self.counts.done_eps.min())

    @property
    def end_episode(self) -> int:
        """Where this session stops: ``ddpg.episodes``, or ``stop_after`` if that is sooner."""
        if self.spec.stop_after is None:
            return self.hp.episodes
        return min(self.hp.episodes, self.spec.stop_after)

    # ------------------------------------------------------------------------- build
    def build(self) -> None:
        """The batch (with the frozen opponents), the stacked agent and replay, the noise."""
        spec, cfg, hp, k = self.spec, self.cfg, self.hp, self.n_seeds
        torch.set_num_threads(spec.threads)
        for p in {self.out, *self.dirs}:
            p.mkdir(parents=True, exist_ok=True)
        self.opponents = self._resolve_opponents(spec.opponent)
        #: a pool's members (the opponent first): each episode faces one (``opponent_pool``)
        self.pool = [self.opponents] + [self._resolve_opponents(p) for p in spec.opponent_pool]
        self.env = BatchEnv(
            spec.stage,
            k,
            model=None,
            config=cfg,
            opponent=self._pool_call() if spec.opponent_pool else self._opponent_call(),
            nthread=spec.threads,
            rays="ray",
        )
        self.team_world = len(self.env.defenders) > 1  # defenders may leave mid-episode
        self.scenarios = scenario_list(spec.scenario, "training run", cfg)
        dims = {observation_size(u, cfg, spec.stage) for u in self.uavs}
        if len(dims) > 1:
            raise ValueError(
                f"MADDPG needs one observation length for every UAV, these have {sorted(dims)}: "
                f"set defender.team_obs = false (with defender.count = {cfg.defender.count}) "
                f"or observation.radar = 'both' or 'none' (it is "
                f"{cfg.observation.radar!r}) to train {spec.stage}"
            )
        obs_dim, act_dim = dims.pop(), 2
        n = len(self.uavs)
        # MADDPG over a team: each defender's discount is its own (0 from its crash on)
        self.own_discount = self.joint and any(names.side(u) != u for u in self.uavs)
        self.uav_cfgs = [cfg.uav(u) for u in self.uavs]
        options: dict[str, Any] = {"uavs": self.uav_cfgs}
        if self.joint:
            options["sides"] = self.sides
        elif hp.prior_weight > 0:  # the pilot prior (RunSpec.validate: DDPG only)
            options["prior"] = HEURISTICS[self.sides[0]](cfg)
        learner = self.algo.learner_class()
        self.agent: Learner = learner(self.seeds, obs_dim, act_dim, cfg, **options)
        self.loss_names: tuple[str, ...] = tuple(self.agent.loss_names)
        self.buffer = StackedReplay(
            self.seeds,
            hp.buffer_size,
            (obs_dim,) if not self.joint else (n, obs_dim),
            (act_dim,) if not self.joint else (n, act_dim),
            reward_shape=() if not self.joint else (n,),
            discount_shape=(n,) if self.own_discount else (),
            learning_starts=self.algo.learning_starts(cfg),
        )
        #: each learner's rows of the step arrays: the team's N rows for shared DDPG
        self.side_rows = (
            {self.sides[0]: list(range(n))}
            if not self.joint
            else {s: [j] for j, s in enumerate(self.sides)}
        )
        # per-seed step arrays, reused every step: (K, L, obs), (K, L, act), (K, L)
        self._obs = np.zeros((k, n, obs_dim), np.float32)
        self._next = np.zeros((k, n, obs_dim), np.float32)
        self._act = np.zeros((k, n, act_dim), np.float32)
        self._rew = np.zeros((k, n), np.float32)
        self._disc = np.ones((k, n), np.float32)
        self._fly = np.ones((k, n), bool)  # which of the learner's UAVs fly (before the step)
        loss_shape = (k,) if not self.joint else (k, n)
        #: every per-seed counter (episodes, steps, the running episodes' sums)
        self.counts = SeedCounters.zeros(k, n, loss_shape, self.loss_names)

        def hashes_of(opps: list[Any]) -> list[str | None]:
            return [_param_hash(o) for o in opps]

        hashes = hashes_of(self.opponents)
        self.identity = {
            "algo": spec.algo,
            "stage": spec.stage,
            "learner": "+".join(self.sides),
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "seeds": list(self.seeds),
            # a resumed run must face the same frozen opponents
            "opponent_hash": hashes if any(h is not None for h in hashes) else None,
        }
        if spec.opponent_pool:  # and the pool's other members
            self.identity["opponent_pool_hash"] = [hashes_of(m) for m in self.pool[1:]]
        if k == 1:
            self.identity["seed"] = self.seeds[0]
        if cfg.defender.count > 1:
            self.identity["uavs"] = list(self.uavs)

    # ------------------------------------------------------------------------- start
    def start(self) -> None:
        """Resume from ``out/checkpoint.pt`` (``spec.resume``), or start fresh directories."""
        if self.ckpt_path.exists() and not self.spec.resume:
            raise CheckpointError(
                f"{self.out} already holds a run (checkpoint.pt): pass --resume to continue it, "
                "or choose another --out"
            )
        if self.ckpt_path.exists():
            self.resume()
        else:
            self.start_fresh()
        self.git = git_revision().get("commit")

    # ------------------------------------------------------------------------- the run
    def run(self) -> RunResult:
        """Build, start, run every seed to the end (evaluating, checkpointing), finish; the
        group folder and the seeds' folders are locked for one writer throughout
        (:mod:`uavmj.sim.locks`)."""
        with folder_locks([self.out, *self.dirs]):
            return self._run()

    def _run(self) -> RunResult:
        self.read_checkpoint()  # a damaged checkpoint stops the run before anything is built
        self.build()
        if self.spec.resume and not self.ckpt_path.exists():
            recorded = self.recorded_finish()
            if recorded is not None:
                print(f"[{self.label}] finished (its seed folders record it): skipped", flush=True)
                return recorded
        self.start()
        self.session_t0 = time.perf_counter()
        if self.spec.progress:
            self.bar = tqdm(
                total=self.n_seeds * self.hp.episodes,
                initial=int(self.counts.done_eps.sum()),
                desc=self.label + (f" ({self.n_seeds} seeds)" if self.n_seeds > 1 else ""),
                unit="ep",
                dynamic_ncols=True,
                mininterval=0.5,
            )
        self.report_progress()  # started (or resumed): the episodes already done
        try:
            self.run_loop()
        except NonFiniteError as e:
            for d in self.dirs:
                update_run_info(d / "run.json", status=f"failed: {e}")
            raise
        finally:
            self.close()
        return self.finish()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        for log in (*self.logs, *self.eval_logs):
            log.close()
