"""The transfer curriculum of paper Table 1, plus MADDPG: five runs under one directory.

=================  =======  ===========================  ===============================
run                stage    frozen opponent              actor starts from
=================  =======  ===========================  ===============================
stage1             stage1   none (attacker alone)        scratch
stage2             stage2   stage1's attacker            stage1's actor (transfer)
stage3_transfer    stage3   stage2's defender            stage1's actor (transfer)
stage3_scratch     stage3   stage2's defender            scratch (non-transfer)
maddpg             duel     none (both sides learn)      scratch
=================  =======  ===========================  ===============================

Every run uses the same seed, so the two stage-3 runs see the same layouts. Each run resumes
from its checkpoint if one exists and is skipped if it has finished.

With ``finetune=True`` (``uavmj curriculum --finetune``; ``uavmj reproduce`` trains this way)
three fine-tuning runs follow, each continuing a finished run's agent and replay buffer
(``init_agent``) with little exploration and a noise-free evaluation every 20 episodes on 2,000
held-out layouts, keeping the best actor (:mod:`uavmj.agents.monitor`):

=========================  =======  ==================  =====================================
run                        stage    continues           settings (:data:`FINETUNE_SETTINGS`)
=========================  =======  ==================  =====================================
stage1_finetune            stage1   stage1              4/15 of the episodes (400 of 1500),
                                                        ``ddpg.prior_weight`` 0.5 (a pull
                                                        toward the optimal-ray pilot)
stage3_transfer_finetune   stage3   stage3_transfer     1/3 of the episodes (500 of 1500)
stage3_scratch_finetune    stage3   stage3_scratch      the same budget
=========================  =======  ==================  =====================================

Why: the deterministic stage-1 actor of the paper's recipe loops around obstacles in about 3%
of layouts (timeouts) although it learned the optimal-ray heading the reward R_c points to, and
the last actor of a run is rarely its best; the fine-tuning removes the loops and selects the
actor on held-out layouts. Stage 2 and MADDPG are not fine-tuned.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from uavmj.agents.algorithms import algorithm, default_algorithm, single_algorithms
from uavmj.agents.spec import RunResult, RunSpec, policy_paths
from uavmj.agents.training import train
from uavmj.sim.config import Config, apply_overrides
from uavmj.sim.locks import folder_lock
from uavmj.tasks.stages import stage_spec

__all__ = [
    "ALL_RUNS",
    "CURRICULUM",
    "FINETUNE",
    "FINETUNE_SETTINGS",
    "CurriculumStep",
    "curriculum_specs",
    "run_curriculum",
]


@dataclass(frozen=True)
class CurriculumStep:
    """One run of the curriculum; ``opponent_from`` / ``init_from`` (actor transfer) /
    ``agent_from`` (fine-tuning: the whole agent) name earlier runs; ``settings`` are config
    overrides (``section.key=value``) on top of the curriculum's config."""

    name: str
    stage: str
    algo: str | None = None  # None: the curriculum's (the joint default for the duel)
    opponent_from: str | None = None
    init_from: str | None = None
    agent_from: str | None = None
    settings: tuple[str, ...] = ()
    episodes_fraction: float | None = None  # of the curriculum's ddpg.episodes (fine-tuning)
    pool_from: tuple[str, ...] = ()  # further opponents, one drawn per episode (``--pool``)


CURRICULUM = (
    CurriculumStep("stage1", "stage1"),
    CurriculumStep("stage2", "stage2", opponent_from="stage1", init_from="stage1"),
    CurriculumStep("stage3_transfer", "stage3", opponent_from="stage2", init_from="stage1"),
    CurriculumStep("stage3_scratch", "stage3", opponent_from="stage2"),
    CurriculumStep("maddpg", "duel"),
)
#: the fine-tuning runs' shared settings (besides their episodes and prior weight)
FINETUNE_SETTINGS: tuple[str, ...] = (
    "ddpg.learning_starts=0",  # the continued replay buffer is full already
    "ddpg.noise_sigma_start=1.0",  # m/s^2, down to 0 (the first runs start at 3)
    "ddpg.epsilon_start=0.02",
)
#: noise-free evaluations of the fine-tuning runs (RunSpec fields)
FINETUNE_EVAL: dict[str, Any] = {"eval_every": 20, "eval_episodes": 2000}
FINETUNE = (
    CurriculumStep(
        "stage1_finetune",
        "stage1",
        agent_from="stage1",
        settings=(*FINETUNE_SETTINGS, "ddpg.prior_weight=0.5"),
        episodes_fraction=4 / 15,  # 400 of 1500
    ),
    # both stage-3 arms get the same budget
    *(
        CurriculumStep(
            f"{arm}_finetune",
            "stage3",
            opponent_from="stage2",
            agent_from=arm,
            settings=FINETUNE_SETTINGS,
            episodes_fraction=1 / 3,  # 500 of 1500
        )
        for arm in ("stage3_transfer", "stage3_scratch")
    ),
)
ALL_RUNS = CURRICULUM + FINETUNE
RUN_NAMES = tuple(s.name for s in CURRICULUM)
ALL_RUN_NAMES = tuple(s.name for s in ALL_RUNS)
#: the most alternating rounds ``--rounds`` accepts
MAX_ROUNDS = 12


def round_name(r: int, pool: bool = False) -> str:
    """The run of alternating round ``r``: rounds 1-3 are the paper's ``stage1``, ``stage2``
    and ``stage3_transfer``; then ``round4_defender``, ``round5_attacker``, ... (with ``pool``:
    ``round4_defender_pool``, ...)."""
    if r < 1:
        raise ValueError(f"round = {r} is not allowed: an integer >= 1")
    paper = {1: "stage1", 2: "stage2", 3: "stage3_transfer"}
    return paper.get(r) or f"round{r}_{round_side(r)}" + ("_pool" if pool else "")


def round_side(r: int) -> str:
    """Who learns in round ``r``: the attacker in odd rounds, the defender in even ones."""
    return "attacker" if r % 2 else "defender"


def round_steps(rounds: int, pool: bool = False) -> tuple[CurriculumStep, ...]:
    """The runs past stage 3 of ``rounds`` alternating rounds (none for ``rounds <= 3``).

    Round ``r >= 4`` retrains round ``r - 2``'s side (its actor transfers from round ``r - 2``)
    against round ``r - 1``'s policy, frozen: an even round is the defender against the last
    attacker in ``stage4`` (the attacker's lidar sees the defender, as in stage 3, where that
    attacker learned), an odd round the attacker against the last defender in ``stage3``.
    With ``pool`` each episode of round ``r`` faces one of every earlier round of the other
    side (rounds ``r - 1``, ``r - 3``, ... down to 1 or 2), drawn uniformly per episode."""
    if not 0 <= rounds <= MAX_ROUNDS:
        raise ValueError(f"rounds = {rounds} is not allowed: an integer in [0, {MAX_ROUNDS}]")
    return tuple(
        CurriculumStep(
            round_name(r, pool),
            "stage4" if round_side(r) == "defender" else "stage3",
            opponent_from=round_name(r - 1, pool),
            init_from=round_name(r - 2, pool),
            pool_from=tuple(round_name(q, pool) for q in range(r - 3, 0, -2)) if pool else (),
        )
        for r in range(4, rounds + 1)
    )


def run_names(*, finetune: bool = False, rounds: int = 3, pool: bool = False) -> tuple[str, ...]:
    """The names of the runs a curriculum with these options trains, in order."""
    return tuple(s.name for s in _steps(finetune, rounds, pool))


def _steps(finetune: bool, rounds: int, pool: bool = False) -> tuple[CurriculumStep, ...]:
    return (ALL_RUNS if finetune else CURRICULUM) + round_steps(rounds, pool)


def _step_algorithm(step: CurriculumStep, algo: str | None) -> str:
    """The algorithm of ``step``: the joint default for the duel, else ``algo`` (or DDPG)."""
    if stage_spec(step.stage).joint:
        return default_algorithm(True)
    name = algo or default_algorithm(False)
    if algorithm(name).joint:
        raise ValueError(
            f"algo = {name!r} trains both sides: the curriculum needs one of "
            + ", ".join(single_algorithms())
        )
    if step.agent_from is not None and name != default_algorithm(False):
        raise ValueError(
            f"the fine-tuning runs ({step.name}) tune DDPG's settings: algo = "
            f"{name!r} has none (drop --finetune)"
        )
    return name


def curriculum_specs(
    out: Path,
    config: Config,
    *,
    seed: int = 0,
    finetune: bool = False,
    seeds: tuple[int, ...] | None = None,
    rounds: int = 3,
    pool: bool = False,
    algo: str | None = None,
    **run_options,
) -> list[RunSpec]:
    """The :class:`RunSpec` of each curriculum run (policies of earlier runs as file paths):
    :data:`CURRICULUM`, then :data:`FINETUNE` if ``finetune``, then the alternating rounds past
    stage 3 (:func:`round_steps`) up to ``rounds`` (against pools of earlier opponents with
    ``pool``).

    With ``seeds`` each run trains all seeds at once: seed ``k`` of run ``name`` writes
    ``out/seed_<k>/name/`` and faces seed ``k``'s own earlier policies (``{seed}`` paths); the
    group's checkpoint is ``out/groups/name/checkpoint.pt``."""
    out = Path(out)
    specs = []
    for step in _steps(finetune, rounds, pool):

        def run_dir(name: str) -> Path:
            return out / "seed_{seed}" / name if seeds is not None else out / name

        def policy_of(name: str | None) -> Path | str | None:
            if name is None:
                return None
            path = policy_paths(run_dir(name), default_algorithm(False), ("attacker",))["attacker"]
            return str(path) if seeds is not None else path

        options = dict(run_options)
        step_config = config
        if step.agent_from is not None:
            options = {**FINETUNE_EVAL, **run_options}
        if step.settings:
            step_config = apply_overrides(step_config, list(step.settings))
        if step.episodes_fraction is not None:
            n = max(1, round(config.ddpg.episodes * step.episodes_fraction))
            step_config = apply_overrides(step_config, [f"ddpg.episodes={n}"])
        group = out / "groups" if seeds is not None else out
        specs.append(
            RunSpec(
                stage=step.stage,
                out=group / step.name,
                config=step_config,
                algo=step.algo or _step_algorithm(step, algo),
                seed=seed,
                seeds=None if seeds is None else tuple(seeds),
                seed_out=None if seeds is None else str(run_dir(step.name)),
                opponent=policy_of(step.opponent_from),
                opponent_pool=tuple(policy_of(name) for name in step.pool_from),
                init_actor=policy_of(step.init_from),
                init_agent=None if step.agent_from is None else group / step.agent_from,
                resume=True,
                name=step.name,
                **options,
            )
        )
    return specs


def run_curriculum(
    out: Path,
    config: Config,
    *,
    seed: int = 0,
    only: tuple[str, ...] | None = None,
    on_result: Callable[[str, RunResult], None] | None = None,
    finetune: bool = False,
    seeds: tuple[int, ...] | None = None,
    train_fn: Callable[[RunSpec], RunResult] = train,
    rounds: int = 3,
    pool: bool = False,
    algo: str | None = None,
    **run_options,
) -> dict[str, RunResult]:
    """Run (or resume, or skip when finished) each curriculum run in order.

    Args:
        out: parent directory; run ``name`` goes to ``out/name``.
        config: the config of every run.
        seed: the seed of every run.
        seeds: train these seeds together instead (see :func:`curriculum_specs`).
        only: run just these names (their inputs must already exist), default all five (all
            eight with ``finetune``).
        on_result: called after each run with its name and result.
        train_fn: what trains each run's :class:`RunSpec` (default :func:`train`, one process;
            ``uavmj curriculum --procs`` passes :class:`uavmj.experiments.groups.GroupRunner`,
            which keeps the group checkpoints in folders of its own and checks that a
            fine-tuning run's ``init_agent`` exists itself).
        finetune: also run :data:`FINETUNE` after the five.
        rounds: alternating rounds (:func:`round_steps`): with ``rounds > 3`` the runs
            ``round4_defender``, ``round5_attacker``, ... follow.
        pool: the rounds past stage 3 face pools of every earlier opponent
            (``round4_defender_pool``, ...; :func:`round_steps`).
        algo: the algorithm of the one-side runs (default the paper's DDPG); the duel is
            trained by the joint default (MADDPG).
        run_options: further :class:`RunSpec` fields (threads, progress, ...;
            ``extend=True`` lets the runs resume with a changed ``ddpg.episodes``).
    """
    steps = _steps(finetune, rounds, pool)
    if only is not None:
        names = tuple(s.name for s in steps)
        unknown = [n for n in only if n not in names]
        if unknown:
            raise ValueError(
                f"unknown curriculum run(s) {', '.join(unknown)}: one of {', '.join(names)}"
                + ("" if finetune else " (the *_finetune runs need finetune)")
            )
    results = {}
    specs = curriculum_specs(
        out,
        config,
        seed=seed,
        finetune=finetune,
        seeds=seeds,
        rounds=rounds,
        pool=pool,
        algo=algo,
        **run_options,
    )
    with folder_lock(out):  # each run then holds its own folders inside (same thread)
        for step, spec in zip(steps, specs, strict=True):
            if only is not None and step.name not in only:
                continue
            needs = [spec.opponent, spec.init_actor, *spec.opponent_pool]
            if spec.init_agent is not None and train_fn is train:
                needs.append(Path(spec.init_agent) / "checkpoint.pt")
            for need in [n for x in needs for n in spec.per_seed(x if x is None else str(x))]:
                if need is not None and not Path(need).is_file():
                    raise FileNotFoundError(
                        f"curriculum run {step.name} needs {need}: run "
                        f"{Path(need).parent.name} first (it has not finished)"
                    )
            result = train_fn(replace(spec))
            results[step.name] = result
            if on_result is not None:
                on_result(step.name, result)
            if not result.done:
                break  # stopped early (stop_after): later runs would use an unfinished policy
    return results
