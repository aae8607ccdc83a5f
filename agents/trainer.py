"""The trainer behind :func:`uavmj.agents.training.train`: K independent seeds in lockstep.

World ``k`` of one :class:`uavmj.batch.BatchEnv` (``rays="ray"``, either model) is seed ``k``;
the K learners are one :class:`~uavmj.agents.stacked.StackedDDPG` (or
:class:`~uavmj.agents.stacked.StackedMADDPG`), the K replay buffers one
:class:`~uavmj.agents.stacked.StackedReplay`. One env step of the batch is::

    mu = agent.act(obs)                         # (K, [n,] act): every seed's actor(s)
    a = noise(rows, mu, episode, step, eps, sigma)   # counter-based per-seed streams
    env.step_compact(a)                         # the running worlds only
    buffer.add(..., mask=stepped)               # one transition per stepped seed
    agent.update(buffer.sample(B, ready), ready)     # ready = stepped and buffer full
    agent.update_targets(ready & (env_steps % c == 0))

For each seed this is the single-seed recipe (Table 5): learning starts when *its* buffer holds
``learning_starts`` transitions, one update per env step of that seed, a soft update every ``c``
of its env steps, a timeout is not a termination (discount 1), epsilon and sigma decay with its
own episode index. Its layouts are :func:`uavmj.sim.scenarios.training_scenario` ``(seed, e)``
(or the lines of a scenario file in turn, the position checkpointed), its noise is keyed by
``(seed, episode, step)`` (:class:`uavmj.agents.exploration.StackedNoise`), its replay sampling
by its own draw counter, and its networks start as ``torch.manual_seed(seed)`` builds them: a
seed's run does not depend on which seeds share the batch (``tests/test_multiseed.py``).

A world whose episode ends restarts at once (:meth:`BatchEnv.restart`) unless its seed has
done its episodes; there are no barriers:

* seed ``k`` is evaluated (noise-free, :mod:`uavmj.agents.monitor`, in its own batch) when *its*
  episode count reaches a multiple of ``eval_every`` (and at ``ddpg.episodes``), right after
  that episode's last update; the other seeds' worlds are not stopped (the evaluation draws
  nothing from any training stream, so its rows do not depend on which seeds share the batch);
* the group checkpoint is written after the lockstep step in which the slowest seed completes
  a multiple of ``ddpg.checkpoint_every`` episodes, and at the end. It holds the batch's
  mid-episode state (:meth:`BatchEnv.get_state`) and every seed's episode counters, step,
  return, update and loss sums, so a resumed run continues each running episode bit for bit;
* the only idle world-steps are at the end, where seeds that are done wait for the others
  (``idle_fraction`` in ``run.json`` and :class:`RunResult`).

A defender team (``defender.count = N > 1`` in stage 2 / 4, docs/design.md §12) has N rows
of UAVs per seed. Shared-parameter DDPG (``algo = "ddpg"``): one actor and critic per seed fly
every defender on its own observation, and each flying defender's transition is its own row of
the seed's one buffer (N per env step, so it fills N times faster; still one update per env
step); a defender that crashes stores its crash step with discount 0 and nothing after it.
MADDPG (``algo = "maddpg"``): an actor per defender and centralised critics over the N
defenders' observations and actions, one joint transition per env step with a discount per
defender (0 from its crash on, where its reward is 0 and its stored action 0). The returns
logged for shared DDPG are the team's sums. An actor transferred into a team (``init_actor``,
one defender's policy) starts with zero weights on the team-mates' numbers
(:func:`uavmj.agents.networks.widen_inputs`): the team starts flying as that policy flies alone.

``episodes.csv`` has the reward parts' episode sums (``r_<term>``, the duel ``r_<side>_<term>``,
from :attr:`BatchEnv.term_returns`).

Layout: with ``RunSpec.seeds`` every seed writes what a single run writes into its own
directory (``out/seed_<k>/`` or ``RunSpec.seed_out``) and the group's state is one atomic
``out/checkpoint.pt``; without, the one seed writes into ``out/`` itself.

A finished run needs no checkpoint to be skipped: with ``resume`` and no ``checkpoint.pt``, a run
whose every seed folder records it finished (``run.json`` status ``done`` at ``ddpg.episodes``,
the run's identity, seed and start, a ``config.toml`` of the same config, the policy files) is
reported finished from those records and nothing is trained or written. The checkpoint holds
the replay buffers (tens of MB a seed), the seed folders only policies and logs, so a finished
curriculum can be kept, moved or committed without its ``groups/`` folder and resumed from the
next run on (:meth:`Trainer.recorded_finish`). A fine-tuning run's ``init_agent`` still needs
its source's checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from uavmj.agents.algorithms import algorithm
from uavmj.agents.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from uavmj.agents.ddpg import NonFiniteError
from uavmj.agents.exploration import schedule_summary
from uavmj.agents.monitor import evaluate_actors, win_side
from uavmj.agents.networks import load_matching, widen_inputs
from uavmj.agents.policy import export_policy, load_policy, resolve_policy
from uavmj.agents.runlog import EpisodeLog, git_revision, machine_info, update_run_info
from uavmj.agents.stacked import Learner, StackedPolicy, StackedReplay
from uavmj.agents.training import BEST_POLICY, WINDOW, RunResult, RunSpec, policy_paths
from uavmj.batch import BatchEnv
from uavmj.sim import names
from uavmj.sim.config import (
    Config,
    ConfigError,
    config_diff,
    config_to_dict,
    dump_config,
    load_config,
)
from uavmj.sim.outcomes import OUTCOMES, RUNNING
from uavmj.sim.scenarios import scenario_list, training_scenario
from uavmj.tasks.heuristics import HEURISTICS
from uavmj.tasks.rules import REWARD_TERMS, observation_size
from uavmj.tasks.stages import stage_spec

__all__ = ["Trainer"]

#: what loading a checkpoint's contents raises when they are damaged (not another run's)
_DAMAGE = (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError)
_TIMEOUT = OUTCOMES.index("timeout")


class Trainer:
    """K seeds of one :class:`~uavmj.agents.training.RunSpec` (see the module docstring)."""

    def __init__(self, spec: RunSpec) -> None:
        spec.validate()
        self.spec, self.cfg, self.d = spec, spec.config, spec.config.ddpg
        self.out = Path(spec.out)
        self.seeds: tuple[int, ...] = spec.seed_list()
        self.k = len(self.seeds)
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
        k = self.k
        self.start_episode = 0  # episodes the slowest seed had completed at the session start
        self.done_eps = np.zeros(k, np.int64)  # (K,) episodes completed
        self.env_steps = np.zeros(k, np.int64)  # (K,) env steps, all sessions
        self.wall_s = 0.0  # training seconds, all sessions
        self.returns = [{s: deque(maxlen=WINDOW) for s in self.sides} for _ in range(k)]
        self.successes = [deque(maxlen=WINDOW) for _ in range(k)]
        self.best: list[dict[str, Any]] = [{"episode": None, "win_rate": None} for _ in range(k)]
        self.scenario_index = np.zeros(k, np.int64)  # next line of a scenario file, per seed
        self.pool_choice = np.zeros(k, np.int64)  # the pool member of each seed's episode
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
        return int(self.done_eps.min())

    @property
    def end_episode(self) -> int:
        """Where this session stops: ``ddpg.episodes``, or ``stop_after`` if that is sooner."""
        if self.spec.stop_after is None:
            return self.d.episodes
        return min(self.d.episodes, self.spec.stop_after)

    # ------------------------------------------------------------------------- build
    def build(self) -> None:
        """The batch (with the frozen opponents), the stacked agent and replay, the noise."""
        spec, cfg, d, k = self.spec, self.cfg, self.d, self.k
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
        dims = {observation_size(u, cfg) for u in self.uavs}
        if len(dims) > 1:
            raise ValueError(
                f"MADDPG needs one observation length for every UAV, these have {sorted(dims)}: "
                f"set defender.team_obs = false to train {spec.stage} with "
                f"defender.count = {cfg.defender.count}"
            )
        obs_dim, act_dim = dims.pop(), 2
        n = len(self.uavs)
        # MADDPG over a team: each defender's discount is its own (0 from its crash on)
        self.own_discount = self.joint and any(names.side(u) != u for u in self.uavs)
        self.uav_cfgs = [cfg.uav(u) for u in self.uavs]
        options: dict[str, Any] = {"uavs": self.uav_cfgs}
        if self.joint:
            options["sides"] = self.sides
        elif d.prior_weight > 0:  # the pilot prior (RunSpec.validate: DDPG only)
            options["prior"] = HEURISTICS[self.sides[0]](cfg)
        learner = self.algo.learner_class()
        self.agent: Learner = learner(self.seeds, obs_dim, act_dim, cfg, **options)
        self.loss_names: tuple[str, ...] = tuple(self.agent.loss_names)
        self.buffer = StackedReplay(
            self.seeds,
            d.buffer_size,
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
        self._ep_step = np.zeros(k, np.int64)
        self._ep_return = np.zeros((k, n))
        self._ep_updates = np.zeros(k, np.int64)
        shape = (k,) if not self.joint else (k, n)
        self._loss_sum = {key: torch.zeros(shape) for key in self.loss_names}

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
            self.pool_choice[i] = pool_member(self.seeds[i], int(self.done_eps[i]), m)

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

    def resume(self) -> None:
        """Restore the agents, buffers, counters, windows and file positions of the checkpoint."""
        path = self.ckpt_path
        ck = load_checkpoint(path, expect=self.identity)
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
        if old_episodes != self.d.episodes and not self.spec.extend:
            raise CheckpointError(
                f"checkpoint {path} was written with ddpg.episodes = {old_episodes}, now "
                f"{self.d.episodes}: epsilon and sigma decay over ddpg.episodes, so changing it "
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
        self._open_logs(resume_from=self.done_eps)
        at = f"episode {self.start_episode}"
        if self.done_eps.max() > self.start_episode or self.env.n_active:
            at = f"episodes {self.done_eps.tolist()} (mid-episode for {self.env.n_active} seeds)"
        print(f"[{self.label}] resuming {self.out} at {at}", flush=True)
        if old_episodes != self.d.episodes:
            self._extend(old_episodes)

    def _restore(self, ck: dict) -> None:
        self.agent.load_state_dict(ck["agent"]["stacked"])
        self.buffer.load_state_dict(ck["buffer"])
        self.start_episode = int(ck["episode"])
        self.done_eps[:] = self.start_episode
        tr = ck.get("trainer")
        if tr is not None:  # a mid-run checkpoint: per-seed counters, running worlds
            self.done_eps[:] = tr["done_eps"].numpy()
            self._ep_step[:] = tr["ep_step"].numpy()
            self._ep_return[:] = tr["ep_return"].numpy()
            self._ep_updates[:] = tr["ep_updates"].numpy()
            for key in self.loss_names:
                self._loss_sum[key][:] = tr["loss_sum"][key]
            self.env.set_state({key: v.numpy() for key, v in ck["env"].items()})
        self._ckpt_mark = self.episode // self.d.checkpoint_every
        self.env_steps[:] = np.asarray(ck["env_steps"], np.int64)
        self.wall_s = float(ck["wall_s"])
        for i, h in enumerate(ck["history"]):
            for s in self.sides:
                self.returns[i][s].extend(h["returns"][s])
            self.successes[i].extend(h["successes"])
        self.best = [dict(b) for b in ck["best"]]
        # one layout per episode, so a checkpoint without the position was at its episode count
        self.scenario_index[:] = np.asarray(ck.get("scenario_index", self.start_episode), np.int64)

    def _extend(self, old_episodes: int) -> None:
        """Print and record the schedule a changed ``ddpg.episodes`` gives (``--extend``)."""
        k = self.start_episode
        before = schedule_summary(dataclasses.replace(self.d, episodes=old_episodes), at=k)
        after = schedule_summary(self.d, at=k)
        print(
            f"[{self.label}] --extend: ddpg.episodes {old_episodes} -> {self.d.episodes}\n"
            f"  was: {before}\n  now: {after}",
            flush=True,
        )
        for d in self.dirs:
            info_path = d / "run.json"
            info = json.loads(info_path.read_text()) if info_path.is_file() else {}
            update_run_info(
                info_path,
                episodes=self.d.episodes,
                extended=[
                    *info.get("extended", []),
                    {"at_episode": k, "from": old_episodes, "to": self.d.episodes},
                ],
            )

    def _open_logs(self, resume_from: np.ndarray | None) -> None:
        """Open the seeds' logs; on resume drop the rows after each seed's (K,) episode count."""
        tb = self.spec.tensorboard
        at = [None] * self.k if resume_from is None else [int(x) for x in resume_from]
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
                if len(self.uavs) > 1 and src.obs_dim < self.agent.obs_dim:
                    src = widen_inputs(src, self.agent.obs_dim)  # team-mates' numbers: 0 weights
                eager = type(source.actor)(
                    self.agent.obs_dim, self.agent.act_dim, self.d.actor_hidden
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
                episodes=self.d.episodes,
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
        path, only = Path(self.spec.init_agent), None
        if path.is_dir():
            if (path / "checkpoint.pt").is_file():
                path = path / "checkpoint.pt"
            elif path.name.startswith("seed_") and (path.parent / "checkpoint.pt").is_file():
                only, path = int(path.name[len("seed_") :]), path.parent / "checkpoint.pt"
            else:
                path = path / "checkpoint.pt"
        keys = ("algo", "stage", "learner", "obs_dim", "act_dim")
        ck = load_checkpoint(path, expect={key: self.identity[key] for key in keys})
        src = [int(s) for s in ck.get("seeds", [])]
        want = [only] * self.k if only is not None else list(self.seeds)
        if only is None and self.k == 1 and len(src) == 1:
            want = src  # a one-seed run continues a one-seed run (whatever its seed)
        missing = [s for s in want if s not in src]
        if missing or (only is not None and self.k != 1):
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

    # ------------------------------------------------------------------------- episodes
    def _layout(self, i: int, episode: int):
        """Seed index ``i``'s layout of 0-based ``episode``."""
        if self.scenarios is not None:
            sc = self.scenarios[int(self.scenario_index[i]) % len(self.scenarios)]
            self.scenario_index[i] += 1
            return sc
        return training_scenario(self.cfg, self.seeds[i], episode)

    def _begin(self, rows: np.ndarray) -> None:
        """Start the next episode of the seeds ``rows`` in their worlds."""
        if len(rows) == 0:
            return
        scs = [self._layout(int(i), int(self.done_eps[i])) for i in rows]
        if len(self.pool) > 1:
            self._choose_pool(rows)
        self.env.restart(rows, scs, episodes=self.done_eps[rows])
        self._ep_step[rows] = 0
        self._ep_return[rows] = 0.0
        self._ep_updates[rows] = 0
        for key in self.loss_names:
            self._loss_sum[key][torch.from_numpy(np.asarray(rows, np.int64))] = 0.0

    def run_loop(self) -> None:
        """Run every seed to ``end_episode`` completed episodes: lockstep steps, evaluations as
        seeds reach them, checkpoints as the slowest seed passes a multiple of
        ``checkpoint_every``, and a last checkpoint at the end."""
        env, d, k = self.env, self.d, self.k
        target = self.end_episode
        self._seg_t0 = time.perf_counter()
        if len(self.pool) > 1:  # worlds restored mid-episode keep their episode's member
            self._choose_pool(np.arange(k))
        # worlds restored running go on; the other seeds with episodes left start one
        self._begin(np.flatnonzero(env.done & (self.done_eps < target)))
        n = len(self.uavs)
        lone = n == 1  # one learning UAV: the paper's single learner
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
            a = self.agent.explore(self._obs, ids, self.done_eps[ids], self._ep_step[ids])
            act = {u: a[:, j].astype(np.float64) for j, u in enumerate(self.uavs)}
            cs = env.step_compact(act[self.uavs[0]] if lone else act)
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
                    f"{self.seeds[bad[0]]} at episode {self.done_eps[bad[0]]}"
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
                        mask=stepped if lone else stepped & self._fly[:, j],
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
            self.env_steps[ids] += 1
            self._ep_step[ids] += 1
            self._ep_return[ids] += self._rew[ids]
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
                self._begin(ended[self.done_eps[ended] < target])
                mark = self.episode // d.checkpoint_every
                if mark > self._ckpt_mark and env.n_active:
                    self._ckpt_mark = mark
                    self.checkpoint()
        if self._dirty:
            self._ckpt_mark = self.episode // d.checkpoint_every
            self.checkpoint()  # the end (or stop_after): every seed done, no world running

    def _update(self, ready: np.ndarray) -> None:
        """``updates_per_step`` stacked updates of the ``ready`` seeds, then the soft update of
        those at a multiple of ``target_update_every`` of their own env steps."""
        d = self.d
        mask = torch.from_numpy(ready)
        if self.joint:
            mask = mask.unsqueeze(1)
        for _ in range(d.updates_per_step):
            losses = self.agent.update(self.buffer.sample(d.batch_size, ready), ready)
            for key in self.loss_names:
                self._loss_sum[key] += torch.where(mask, losses[key], 0.0)
        n = int(ready.sum())
        self._ep_updates[ready] += d.updates_per_step
        self.session_updates += n * d.updates_per_step
        self.agent.update_targets(ready, self.env_steps)

    # ------------------------------------------------------------------------- logging
    def _record(self, i: int, code: int) -> None:
        """Log seed index ``i``'s finished episode (and check its losses are finite)."""
        k = int(self.done_eps[i])
        n = int(self._ep_updates[i])
        losses: dict[str, float] = {}
        if n:
            for key in self.loss_names:
                v = self._loss_sum[key][i].numpy() / n
                if not np.isfinite(v).all():
                    raise NonFiniteError(
                        f"seed {self.seeds[i]}: {key} is not finite in episode {k}: stopping "
                        "without writing a checkpoint"
                    )
                if not self.joint:
                    losses[key] = float(v)
                else:
                    losses.update({f"{s}_{key}": float(v[j]) for j, s in enumerate(self.sides)})
        outcome = OUTCOMES[code]
        success = outcome in self.stage.wins
        # a learner's return: the sum over its UAVs (the team's, for shared DDPG)
        returns = np.array([self._ep_return[i, r].sum() for r in self.side_rows.values()])
        for j, s in enumerate(self.sides):
            self.returns[i][s].append(float(returns[j]))
        self.successes[i].append(success)
        eps_sigma = self.agent.exploration_at(k)
        wall = time.perf_counter() - self._seg_t0  # seconds since the last checkpoint
        self.done_eps[i] = k + 1
        tr = self.env.term_returns
        terms = {
            s: {t: float(sum(tr[self.uavs[j]][t][i] for j in rows)) for t in REWARD_TERMS}
            for s, rows in self.side_rows.items()
        }
        self.logs[i].write(
            _row(
                k,
                self.sides,
                returns=returns,
                terms=terms,
                steps=int(self._ep_step[i]),
                outcome=outcome,
                success=success,
                windows=(self.returns[i], self.successes[i]),
                eps_sigma=eps_sigma,
                updates=int(self.agent.updates[i]),
                losses=losses,
                loss_names=self.loss_names,
                env_steps=int(self.env_steps[i]),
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
        if self.eval_due(k + 1):
            t0 = time.perf_counter()
            self.evaluate(i)
            self._seg_t0 += time.perf_counter() - t0  # evaluations are not training time

    # ------------------------------------------------------------------------- evaluation
    def eval_due(self, k: int) -> bool:
        """Whether a seed that has just completed ``k`` episodes is evaluated (every
        ``eval_every`` and at the last episode)."""
        every = self.spec.eval_every
        return bool(every) and k > 0 and (k % every == 0 or k == self.d.episodes)

    def actors(self, i: int) -> dict[str, torch.nn.Module]:
        """Seed index ``i``'s current actors by side."""
        return {side or self.sides[0]: a for side, a in self.agent.exported_actors(i).items()}

    def evaluate(self, i: int) -> None:
        """Fly seed index ``i``'s actor(s) without noise (its own batch) into its ``evals.csv``;
        keep its best as ``policy_best.pt``. Runs before any checkpoint of the same step."""
        spec, d, episode = self.spec, self.dirs[i], int(self.done_eps[i])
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
                "env_steps": int(self.env_steps[i]),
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
                "episodes": int(self.done_eps.sum()),
                "updates": self.session_updates,
                "env_steps": self.session_steps,
                "world_steps": self.world_steps,
                "idle_steps": self.idle_steps,
                "success": float(np.mean(wins)) if wins else math.nan,
                "note": note,
            }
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
                finite = torch.isfinite(p).flatten(1).all(1).view(self.k, -1).all(1)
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
                "trainer": {
                    "done_eps": torch.from_numpy(self.done_eps.copy()),
                    "ep_step": torch.from_numpy(self._ep_step.copy()),
                    "ep_return": torch.from_numpy(self._ep_return.copy()),
                    "ep_updates": torch.from_numpy(self._ep_updates.copy()),
                    "loss_sum": {key: v.clone() for key, v in self._loss_sum.items()},
                },
                "env": {key: torch.from_numpy(v) for key, v in self.env.get_state().items()},
                "env_steps": torch.from_numpy(self.env_steps.copy()),
                "agent": {"stacked": self.agent.state_dict(), "nets": self._eager_actors()},
                "buffer": self.buffer.state_dict(),
                "rng": {},  # every stream is counter-based on (seed, episode, step)
                "history": [
                    {
                        "returns": {s: list(self.returns[i][s]) for s in self.sides},
                        "successes": list(self.successes[i]),
                    }
                    for i in range(self.k)
                ],
                "wall_s": self.wall_s,
                "config": self.cfg_dict,
                "best": self.best,
                "scenario_index": self.scenario_index.tolist(),
            },
        )
        for i in range(self.k):
            self.export(i)
        self._dirty = False

    def _eager_actors(self) -> dict[str, dict]:
        """A one-seed run's current actor(s) as eager state dicts under the names
        :func:`uavmj.agents.policy.load_policy` reads from a ``checkpoint.pt`` (``actor``, or
        ``<side>_actor``). A group's checkpoint is no policy: its entries are a placeholder
        whose name tells a loader to take a seed's ``policy.pt`` (loading it fails with that
        name in a one-line error)."""
        if self.k != 1:
            hint = f"(a group of {self.k} seeds: load a seed_<k>/ run directory instead)"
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
                episodes=int(self.done_eps[i]),
                git=self.git,
                extra={**(extra or {}), **uav} or None,
            )

    # ------------------------------------------------------------------------- the run
    def run(self) -> RunResult:
        """Build, start, run every seed to the end (evaluating, checkpointing), finish."""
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
                total=self.k * self.d.episodes,
                initial=int(self.done_eps.sum()),
                desc=self.label + (f" ({self.k} seeds)" if self.k > 1 else ""),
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
                info = json.loads((d / "run.json").read_text())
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
            else:  # written before the hash was recorded: the same source file
                same_start = info.get("init_actor") == (None if init is None else str(init))
            agent = self.spec.init_agent
            same_start &= info.get("init_agent") == (None if agent is None else str(agent))
            if (
                not same_start
                or info.get("status") != "done"
                or info.get("episodes_done") != self.d.episodes
                or info.get("seed") != self.seeds[i]
                or not same_identity
                or recorded_cfg != self.cfg_dict
                or not all(p.is_file() for p in self.paths[i].values())
            ):
                return None
            per_seed.append(
                RunResult(
                    out=d,
                    episodes=self.d.episodes,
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
            episodes=self.d.episodes,
            wall_s=max(r.wall_s for r in per_seed),
            env_steps_per_s=math.nan,
            updates_per_s=math.nan,
            done=True,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        for log in (*self.logs, *self.eval_logs):
            log.close()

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
            for i in range(self.k):
                self.export(i)  # nothing left to run: make sure the policy files exist
        el = time.perf_counter() - self.session_t0
        done = episode >= self.d.episodes
        steps_s = self.session_steps / el if self.session_steps else math.nan
        upd_s = self.session_updates / el if self.session_updates else math.nan
        per_seed = []
        for i, d in enumerate(self.dirs):
            r = RunResult(
                out=d,
                episodes=int(self.done_eps[i]),
                env_steps=int(self.env_steps[i]),
                updates=int(self.agent.updates[i]),
                wall_s=self.wall_s,
                mean100={s: _mean(self.returns[i][s]) for s in self.sides},
                success100=_mean(self.successes[i]),
                policies=self.paths[i],
                env_steps_per_s=steps_s / self.k,
                updates_per_s=upd_s / self.k,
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
                        "seeds": self.k,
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
        if self.k == 1:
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


# ----------------------------------------------------------------------------- helpers
def _param_hash(policy: Any) -> str | None:
    """A trained policy's parameter hash (None for a scripted pilot)."""
    return getattr(policy, "param_hash", lambda: None)()


def _number(x: Any) -> float:
    """A number recorded in ``run.json`` (NaN for a missing one)."""
    return math.nan if x is None else float(x)


class _SeedRows:
    """Per-seed frozen actors as the batch's opponent: rows of the running worlds go to their
    seed's actor. The batch calls a policy flying several defenders on their rows stacked
    (``(U B, obs)``, defender-major), so the world ids repeat per block."""

    def __init__(self, stacked: StackedPolicy, trainer: Trainer) -> None:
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

    def __init__(self, members: list[Any], trainer: Trainer) -> None:
        state = 4 + trainer.cfg.lidar.n_rays
        dims = {getattr(m, "obs_dim", state) for m in members}
        if len(dims) > 1:
            raise ValueError(f"opponent_pool: members take observations of lengths {sorted(dims)}")
        self.members, self.trainer, self.obs_dim = members, trainer, dims.pop()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        ids = self.trainer.env.active_ids
        nb = len(ids)
        choice = self.trainer.pool_choice[ids]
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


def _mean(values: deque) -> float:
    return float(np.mean(values)) if values else math.nan


def _round(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 1)


def _describe(opponent: Any, side: str | None) -> str | None:
    if side is None:
        return None
    if opponent is None:
        return f"heuristic:{side} (task default)"
    return str(opponent) if isinstance(opponent, (str, Path)) else repr(opponent)


def _row(
    k: int,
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

    row: dict[str, Any] = {"episode": k}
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
