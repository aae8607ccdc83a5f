"""What a training run is and what it reports: :class:`RunSpec`, :class:`RunResult`, the
policy file names (torch-free; :func:`uavmj.agents.training.train` runs a spec)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavmj.agents.algorithms import (
    ALGORITHMS,
    algorithm,
    default_algorithm,
    single_algorithms,
)
from uavmj.sim import names
from uavmj.sim.config import Config
from uavmj.tasks.rules import observation_size
from uavmj.tasks.stages import stage_spec

__all__ = [
    "BEST_POLICY",
    "WINDOW",
    "RunResult",
    "RunSpec",
    "episode_seed",
    "policy_paths",
]

WINDOW = 100  # the paper's "average reward of the last 100 episodes"
BEST_POLICY = "policy_best.pt"  # the noise-free best actor of the periodic evaluations


def episode_seed(seed: int, episode: int) -> int:
    """The task seed of 0-based ``episode`` of a run with ``seed`` (a 32-bit integer)."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


@dataclass
class RunSpec:
    """What :func:`train` runs.

    Attributes:
        stage: ``stage1``, ``stage2``, ``stage3`` or ``duel``.
        out: the run directory.
        config: the full config (``config.ddpg`` holds the hyperparameters).
        algo: ``ddpg`` (stages 1-4; with ``defender.count > 1`` the defenders of stage 2 / 4
            share one actor and critic) or ``maddpg`` (the duel, or a defender team of stage 2 /
            4: an actor per defender and centralised critics, docs/design.md §12).
        seed: the one seed of a single run (written into ``out`` itself): it seeds the
            networks, the replay sampling, the noise and the training layouts.
        seeds: K seeds trained together in one batch (:mod:`uavmj.agents.trainer`); seed ``k``
            writes into ``seed_out.format(seed=k)`` (default ``out/seed_<k>``) and the group's
            checkpoint is ``out/checkpoint.pt``. None: ``seed`` alone.
        seed_out: with ``seeds``, a format with ``{seed}`` for each seed's directory.
        opponent: the frozen opponent of stage 2 (an attacker) or 3 (a defender): a
            :func:`~uavmj.agents.policy.resolve_policy` SPEC (built with this run's config) or a
            callable for every seed, a list of one per seed, or a string with ``{seed}``
            (seed k's own earlier policy); None: the task's scripted pilot.
        opponent_pool: further frozen opponents, each given as ``opponent`` is: with a pool,
            every episode of seed ``k`` faces one of ``(opponent, *opponent_pool)``, drawn
            uniformly and counter-based on ``(k, episode)`` (``uavmj curriculum --pool``);
            evaluations (``eval_every``) fly against ``opponent``. Empty: ``opponent`` alone.
        init_actor: a policy spec whose actor initialises the learner's (transfer), or None;
            per seed as ``opponent``.
        init_agent: fine-tuning: a checkpoint (or the run directory holding one) of the same
            stage and algorithm whose networks, target networks, optimiser states and replay
            transitions start this run (its counters, schedule and random streams do not).
        resume: continue from ``out/checkpoint.pt`` if it exists.
        threads: torch intra-op threads (1 is fastest for these tiny networks).
        progress: show a tqdm progress bar.
        tensorboard: also write TensorBoard events to ``out/tb`` (needs ``tensorboard``).
        scenario: passed to :func:`uavmj.tasks.load` (a fixed layout, e.g. no obstacles).
        preset: the preset name, recorded in ``run.json``.
        name: label of the progress bar.
        stop_after: stop, with a checkpoint, once this many episodes are done in total
            (for chunked runs and tests; None: run all ``config.ddpg.episodes``).
        eval_every: every this many episodes (at a checkpoint), evaluate the actor without
            noise on ``eval_episodes`` held-out layouts into ``evals.csv`` and keep the best one
            as ``policy_best.pt`` (:mod:`uavmj.agents.monitor`); 0: never.
        eval_episodes: episodes per evaluation (batched, so 1,000 take a few seconds).
        eval_seed: layout seed of the evaluations (default: that of ``uavmj sweep``'s).
        extend: with ``resume``, accept a ``config.ddpg.episodes`` other than the checkpoint's
            (``--extend``): epsilon and sigma then decay over the new length from the resumed
            episode on (the new schedule is printed). Without it such a resume is refused.
        on_progress: called with a dict of the run's counters after it has started (resumed)
            and after every episode: ``episodes`` (completed, all seeds, all sessions),
            ``updates`` and ``env_steps`` (seed-updates and seed env-steps this session),
            ``world_steps`` and ``idle_steps`` (for the idle fraction), ``success`` (the
            seeds' mean last-100 success, NaN before any episode) and ``note`` (an evaluation's
            line when there is no progress bar to write it to, else None). How
            :mod:`uavmj.experiments.groups` shows one bar for several processes.
    """

    stage: str
    out: Path
    config: Config = field(default_factory=Config)
    algo: str = "ddpg"
    seed: int = 0
    opponent: Any = None
    opponent_pool: tuple[Any, ...] = ()
    init_actor: Any = None
    resume: bool = False
    threads: int = 1
    progress: bool = True
    tensorboard: bool = False
    scenario: Any = None
    preset: str | None = None
    name: str = ""
    stop_after: int | None = None
    init_agent: Any = None
    eval_every: int = 0
    eval_episodes: int = 1000
    eval_seed: int = 1_000_000
    extend: bool = False
    seeds: tuple[int, ...] | None = None
    seed_out: str | None = None
    on_progress: Callable[[dict[str, Any]], None] | None = None

    def seed_list(self) -> tuple[int, ...]:
        """The run's seeds: ``seeds``, or ``(seed,)``."""
        return tuple(int(s) for s in self.seeds) if self.seeds is not None else (int(self.seed),)

    def seed_dirs(self) -> list[Path]:
        """Each seed's run directory: ``out`` for a single run, else ``seed_out`` / ``seed_<k>``."""
        if self.seeds is None:
            return [Path(self.out)]
        fmt = self.seed_out or str(Path(self.out) / "seed_{seed}")
        return [Path(fmt.format(seed=s)) for s in self.seed_list()]

    def replay_bytes(self) -> int:
        """Bytes of the run's replay buffers, as :class:`uavmj.agents.stacked.replay.StackedReplay`
        holds them (and ``checkpoint.pt`` writes them): K seeds x ``ddpg.buffer_size``
        transitions of float32 numbers, each the observation, action, reward, discount and next
        observation (MADDPG: every learner's, with one discount per UAV of a defender team)."""
        cfg = self.config
        uavs = stage_spec(self.stage).learner_uavs(cfg.defender.count)
        obs, act, n = max(observation_size(u, cfg) for u in uavs), 2, len(uavs)
        if algorithm(self.algo).joint:
            own_discount = any(names.side(u) != u for u in uavs)
            width = n * (2 * obs + act + 1) + (n if own_discount else 1)
        else:  # a shared-parameter team stores each defender's transitions as its own row
            width = 2 * obs + act + 2
        return len(self.seed_list()) * cfg.ddpg.buffer_size * width * 4

    def per_seed(self, value: Any) -> list[Any]:
        """``value`` for each seed: a list of K, a string with ``{seed}``, or one for all."""
        seeds = self.seed_list()
        if isinstance(value, (list, tuple)):
            if len(value) != len(seeds):
                raise ValueError(f"{len(value)} values for {len(seeds)} seeds")
            return list(value)
        if isinstance(value, str) and "{seed}" in value:
            return [value.format(seed=s) for s in seeds]
        return [value] * len(seeds)

    def validate(self) -> None:
        """Raise :class:`ValueError` naming the first inconsistent setting."""
        stage_spec(self.stage)  # a StageError names the allowed stages
        algo = algorithm(self.algo)  # a ValueError lists the registered algorithms
        st = stage_spec(self.stage)
        team = st.learner == "defender" and self.config.defender.count > 1
        if algo.joint != st.joint and not (team and algo.joint):
            joint = ", ".join(a.name for a in ALGORITHMS.values() if a.joint)
            single = ", ".join(single_algorithms())
            raise ValueError(
                f"algo = {self.algo!r} does not fit stage = {self.stage!r}: {joint} trains the "
                "duel (both sides) or a defender team (stage2 / stage4 with defender.count > 1); "
                f"{single} train stage1 to stage4 (a defender team with one shared actor)"
            )
        if self.opponent is not None and stage_spec(self.stage).opponent is None:
            raise ValueError(f"stage {self.stage} has no frozen opponent, but one was given")
        if self.seed < 0:
            raise ValueError(f"seed = {self.seed} must be a non-negative integer")
        if self.seeds is not None:
            seeds = list(self.seeds)
            if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
                raise ValueError(f"seeds = {seeds} must be distinct non-negative integers")
        if self.opponent_pool and stage_spec(self.stage).opponent is None:
            raise ValueError(f"stage {self.stage} has no frozen opponent, but a pool was given")
        for name, value in (
            ("opponent", self.opponent),
            ("init_actor", self.init_actor),
            *(("opponent_pool", p) for p in self.opponent_pool),
        ):
            if isinstance(value, (list, tuple)) and len(value) != len(self.seed_list()):
                raise ValueError(f"{name}: {len(value)} values for {len(self.seed_list())} seeds")
        if self.threads < 1:
            raise ValueError(f"threads = {self.threads} must be at least 1")
        if self.eval_every < 0:
            raise ValueError(f"eval_every = {self.eval_every} must be >= 0 (0: no evaluations)")
        if self.eval_episodes < 1:
            raise ValueError(f"eval_episodes = {self.eval_episodes} must be at least 1")
        if self.eval_seed < 0:
            raise ValueError(f"eval_seed = {self.eval_seed} must be a non-negative integer")
        if self.extend and not self.resume:
            raise ValueError("extend (--extend) changes a resumed run's length: it needs resume")
        if self.config.ddpg.prior_weight > 0 and self.algo != default_algorithm(False):
            raise ValueError(
                f"ddpg.prior_weight = {self.config.ddpg.prior_weight} applies to DDPG only; "
                f"{self.algo.upper()} needs 0"
            )
        if self.init_agent is not None and self.init_actor is not None:
            raise ValueError(
                "init_agent (fine-tune a whole agent) and init_actor (transfer an actor) "
                "exclude each other: give one"
            )


@dataclass
class RunResult:
    """What a finished (or stopped) run reports."""

    out: Path
    episodes: int
    env_steps: int
    updates: int
    wall_s: float
    mean100: dict[str, float]
    success100: float
    policies: dict[str, Path]
    env_steps_per_s: float
    updates_per_s: float
    done: bool
    session_episodes: int = 0  # episodes run by this call (0: it was already finished)
    per_seed: list[RunResult] = field(default_factory=list)  # each seed's (K-seed runs)
    idle_fraction: float = 0.0  # world-steps idle (seeds done, waiting for the slowest) / all
    processes: int = 1  # OS processes that trained the seeds (uavmj.experiments.groups)


def policy_paths(out: Path, algo: str, sides: tuple[str, ...]) -> dict[str, Path]:
    """Where a run exports its policies: ``policy.pt``, or one per side for a joint algorithm."""
    if algorithm(algo).joint:
        return {s: out / f"policy_{s}.pt" for s in sides}
    return {sides[0]: out / "policy.pt"}
