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
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from uavmj.agents.training import RunResult, RunSpec, policy_paths, train
from uavmj.config import Config

__all__ = ["CURRICULUM", "CurriculumStep", "curriculum_specs", "run_curriculum"]


@dataclass(frozen=True)
class CurriculumStep:
    """One run of the curriculum; ``opponent_from`` / ``init_from`` name earlier runs."""

    name: str
    stage: str
    algo: str = "ddpg"
    opponent_from: str | None = None
    init_from: str | None = None


CURRICULUM = (
    CurriculumStep("stage1", "stage1"),
    CurriculumStep("stage2", "stage2", opponent_from="stage1", init_from="stage1"),
    CurriculumStep("stage3_transfer", "stage3", opponent_from="stage2", init_from="stage1"),
    CurriculumStep("stage3_scratch", "stage3", opponent_from="stage2"),
    CurriculumStep("maddpg", "duel", algo="maddpg"),
)
RUN_NAMES = tuple(s.name for s in CURRICULUM)


def curriculum_specs(out: Path, config: Config, *, seed: int = 0, **run_options) -> list[RunSpec]:
    """The :class:`RunSpec` of each curriculum run (policies of earlier runs as file paths)."""
    out = Path(out)
    specs = []
    for step in CURRICULUM:

        def policy_of(name: str | None) -> Path | None:
            if name is None:
                return None
            return policy_paths(out / name, "ddpg", ("attacker",))["attacker"]

        specs.append(
            RunSpec(
                stage=step.stage,
                out=out / step.name,
                config=config,
                algo=step.algo,
                seed=seed,
                opponent=policy_of(step.opponent_from),
                init_actor=policy_of(step.init_from),
                resume=True,
                name=step.name,
                **run_options,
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
    **run_options,
) -> dict[str, RunResult]:
    """Run (or resume, or skip when finished) each curriculum run in order.

    Args:
        out: parent directory; run ``name`` goes to ``out/name``.
        config: the config of every run.
        seed: the seed of every run.
        only: run just these names (their inputs must already exist), default all five.
        on_result: called after each run with its name and result.
        run_options: further :class:`RunSpec` fields (threads, progress, make_env, ...).
    """
    if only is not None:
        unknown = [n for n in only if n not in RUN_NAMES]
        if unknown:
            raise ValueError(
                f"unknown curriculum run(s) {', '.join(unknown)}: one of {', '.join(RUN_NAMES)}"
            )
    results = {}
    specs = curriculum_specs(out, config, seed=seed, **run_options)
    for step, spec in zip(CURRICULUM, specs, strict=True):
        if only is not None and step.name not in only:
            continue
        for need in (spec.opponent, spec.init_actor):
            if need is not None and not Path(need).is_file():
                raise FileNotFoundError(
                    f"curriculum run {step.name} needs {need}: run "
                    f"{Path(need).parent.name} first (it has not finished)"
                )
        result = train(replace(spec))
        results[step.name] = result
        if on_result is not None:
            on_result(step.name, result)
        if not result.done:
            break  # stopped early (stop_after): later runs would use an unfinished policy
    return results
