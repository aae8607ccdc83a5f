"""The plan of a sweep: which jobs (group of seeds, run) run, in which order, with which
arguments (``uavmj sweep``; run by :mod:`uavmj.experiments.sweep`).

Groups: the seeds are cut into consecutive groups (:mod:`uavmj.experiments.seeds`), one per
CPU of the Ray instance (or of this machine without Ray) unless ``--group-size N`` caps them at
N seeds; each run of a group is one job that trains all its seeds at once. ``--seeds 0-15`` on
2 CPUs gives 2 groups of 8. A folder keeps the group size its manifest recorded unless
``--group-size`` is given.

Layout (each seed's runs in the agents' layout, see :mod:`uavmj.agents.training`)::

    sweeps/NAME/sweep.json              the manifest: config, seeds, groups, every job's status
    sweeps/NAME/seed_<s>/<run>/         run.json, episodes.csv, policy.pt, ...
    sweeps/NAME/seed_<s>/<run>/eval.json  with --eval-episodes N: Monte Carlo evaluation
    sweeps/NAME/groups/<group>/<run>/   checkpoint.pt of the group (e.g. groups/seeds_0-7/)

Algorithm: ``algo`` (``uavmj sweep --algo td3``) trains the one-side runs (stages 1-3); the
``maddpg`` run stays MADDPG. Each seed's ``run.json`` records it; a run folder holding another
algorithm's run is refused (the folder's ``sweep.json`` records the algo as well).

Order: a job waits for its dependencies of the same group: ``stage2`` for ``stage1``; both
stage-3 runs for ``stage2`` (and ``stage1``, whose actor the transfer run starts from);
``maddpg`` has none. Different groups never wait for each other. A run that a seed began in
another group than the plan's is refused (give the ``--seeds`` and ``--group-size`` of the call
that began it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavmj.agents.curriculum import CURRICULUM, RUN_NAMES, curriculum_specs
from uavmj.agents.runlog import read_run_info
from uavmj.agents.training import policy_paths
from uavmj.experiments.seeds import SweepError, group_name, seed_groups
from uavmj.sim.inputs import RESULT_FILE_LIMIT, load_json_file
from uavmj.tasks.stages import stage_spec

__all__ = [
    "DEFAULT_EVAL_SEED",
    "EVAL_FILE",
    "Job",
    "eval_is_current",
    "evals_are_current",
    "parse_runs",
    "plan_sweep",
    "run_is_finished",
]

EVAL_FILE = "eval.json"
DEFAULT_EVAL_SEED = 1_000_000


def parse_runs(text: str) -> tuple[str, ...]:
    """``"curriculum"`` (all five runs) or a comma list of run names, in curriculum order."""
    names = [x.strip() for x in str(text).split(",") if x.strip()]
    if names == ["curriculum"]:
        return RUN_NAMES
    unknown = [n for n in names if n not in RUN_NAMES]
    if unknown or not names:
        raise SweepError(
            f"--runs {text!r}: unknown run(s) {', '.join(unknown) or '(none given)'}; use "
            f"'curriculum' or a comma list of {', '.join(RUN_NAMES)}"
        )
    return tuple(n for n in RUN_NAMES if n in names)


@dataclass
class Job:
    """One run of one group of seeds: a K-seed training run, then optionally its evaluations."""

    seeds: tuple[int, ...]
    run: str
    stage: str
    spec: Any  # uavmj.agents.training.RunSpec with seeds
    deps: list[str] = field(default_factory=list)  # keys of jobs of this sweep it waits for
    finished: bool = False  # done before this call (skipped)
    eval_args: list[dict] | None = None  # per seed: evaluate keywords, or None

    @property
    def group(self) -> str:
        return group_name(self.seeds)

    @property
    def key(self) -> str:
        return f"{self.group}/{self.run}"

    @property
    def seed_dirs(self) -> list[Path]:
        return self.spec.seed_dirs()


def _dir_finished(run_dir: Path, spec) -> bool:
    """Whether ``run_dir`` (one seed's folder of ``spec``) holds a finished run of its length
    and algorithm."""
    try:
        info = read_run_info(Path(run_dir) / "run.json")
    except (OSError, ValueError):  # none there, or not a run.json: not finished
        return False
    if info.get("status") != "done" or (info.get("algo") or spec.algo) != spec.algo:
        return False
    done = info.get("episodes_done")
    if done is None or done < spec.config.ddpg.episodes:
        return False
    sides = stage_spec(spec.stage).learners
    return all(p.is_file() for p in policy_paths(Path(run_dir), spec.algo, sides).values())


def run_is_finished(spec) -> bool:
    """Whether every seed directory of ``spec`` holds a finished run of ``spec``'s length."""
    return all(_dir_finished(d, spec) for d in spec.seed_dirs())


def _eval_args(step, spec, seed: int, episodes: int, eval_seed: int, backend: str) -> dict:
    """What :func:`uavmj.experiments.evaluation.evaluate` gets for one seed's run."""
    i = spec.seed_list().index(seed)
    run_dir = spec.seed_dirs()[i]
    opponent = spec.per_seed(spec.opponent)[i]
    if stage_spec(step.stage).joint:
        pol = policy_paths(run_dir, spec.algo, ("attacker", "defender"))
        attacker, defender = pol["attacker"], pol["defender"]
    elif step.stage == "stage1":
        attacker, defender = run_dir / "policy.pt", None
    elif step.stage == "stage2":
        attacker, defender = opponent, run_dir / "policy.pt"
    else:
        attacker, defender = run_dir / "policy.pt", opponent
    return dict(
        stage=step.stage,
        attacker=str(attacker),
        defender=None if defender is None else str(defender),
        episodes=episodes,
        seed=eval_seed,
        config=spec.config,
        backend=backend,
    )


def _check_membership(job: Job) -> None:
    """Refuse a job whose seed has trained part of this run in another group, whose checkpoint
    alone can continue it (the group plan changed between two calls: other ``--group-size``,
    seeds or CPUs), or whose seed folder holds another algorithm's run; a fresh start would
    discard that seed's episodes."""
    for seed, run_dir in zip(job.seeds, job.seed_dirs, strict=True):
        try:
            info = read_run_info(run_dir / "run.json")
        except (OSError, ValueError):
            continue
        if (info.get("algo") or job.spec.algo) != job.spec.algo:
            raise SweepError(
                f"{run_dir} holds a {info['algo']} run, not {job.spec.algo}: choose another "
                f"--out (or --algo {info['algo']})"
            )
        old = info.get("group") or {}
        if (
            old.get("out")
            and Path(old["out"]) != Path(job.spec.out)
            and (Path(old["out"]) / "checkpoint.pt").is_file()
        ):
            raise SweepError(
                f"seed {seed}'s {job.run} was trained in group {old['out']} (seeds "
                f"{old.get('seeds')}), whose checkpoint continues it, not in {job.group}: use "
                "the --seeds and --group-size of the call that started it"
            )


def plan_sweep(
    out: Path,
    config,
    seeds: list[int],
    runs: tuple[str, ...],
    *,
    group_size: int | None = None,
    preset: str | None = None,
    algo: str | None = None,
    eval_episodes: int = 0,
    eval_seed: int = DEFAULT_EVAL_SEED,
    eval_backend: str = "batch",
) -> list[Job]:
    """The jobs of a sweep, one per (group of seeds, run), in dependency order (group-major).

    ``group_size``: at most this many seeds per group (default all seeds in one group). Seed
    ``k`` of run ``name`` writes ``out/seed_<k>/name/``; the group's checkpoint is
    ``out/groups/<group>/name/checkpoint.pt``. A dependency outside ``runs`` must already have
    finished in each seed's folder. ``algo``: that of the one-side runs (default DDPG).
    """
    out = Path(out).resolve()
    seeds = sorted(seeds)
    jobs: list[Job] = []
    for group in seed_groups(seeds, group_size or len(seeds)):
        gname = group_name(group)
        specs = curriculum_specs(
            out,
            config,
            seeds=group,
            algo=algo,
            threads=1,
            progress=False,
            preset=preset,
            extend=True,
        )
        for spec, step in zip(specs, CURRICULUM, strict=True):
            spec.out = out / "groups" / gname / step.name
            spec.name = f"{gname}/{step.name}"
        by_name = {step.name: spec for step, spec in zip(CURRICULUM, specs, strict=True)}
        for step, spec in zip(CURRICULUM, specs, strict=True):
            if step.name not in runs:
                continue
            deps = []
            for need in dict.fromkeys(n for n in (step.opponent_from, step.init_from) if n):
                if need in runs:
                    deps.append(f"{gname}/{need}")
                elif not run_is_finished(by_name[need]):
                    dirs = by_name[need].seed_dirs()
                    missing = [
                        s
                        for s, d in zip(group, dirs, strict=True)
                        if not _dir_finished(d, by_name[need])
                    ]
                    raise SweepError(
                        f"run {step.name} of seed {missing[0]} needs {need}, which is not in "
                        f"--runs and has not finished in {out / f'seed_{missing[0]}' / need}: "
                        f"add {need} to --runs"
                    )
            job = Job(group, step.name, step.stage, spec, deps, finished=run_is_finished(spec))
            if not job.finished:
                _check_membership(job)
            if eval_episodes > 0:
                job.eval_args = [
                    _eval_args(step, spec, s, eval_episodes, eval_seed, eval_backend) for s in group
                ]
            jobs.append(job)
    return jobs


def eval_is_current(run_dir: Path, eval_args: dict) -> bool:
    """Whether ``run_dir/eval.json`` evaluated the run's current policy with these settings."""
    try:
        ev = load_json_file(Path(run_dir) / EVAL_FILE, "evaluation file", RESULT_FILE_LIMIT)
        info = read_run_info(Path(run_dir) / "run.json")
    except (OSError, ValueError):
        return False
    return (
        ev.get("episodes") == eval_args["episodes"]
        and ev.get("seed") == eval_args["seed"]
        and ev.get("trained_episodes") == info.get("episodes_done")
    )


def evals_are_current(job: Job) -> bool:
    """Whether every seed of ``job`` has a current ``eval.json`` (or none is asked for)."""
    if job.eval_args is None:
        return True
    return all(eval_is_current(d, a) for d, a in zip(job.seed_dirs, job.eval_args, strict=True))
