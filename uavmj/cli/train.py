"""``uavmj train``: train DDPG on one curriculum stage, or MADDPG on the duel.

Examples::

    uavmj train --stage stage1 --out runs/stage1
    uavmj train --stage stage2 --attacker runs/stage1/policy.pt --out runs/stage2
    uavmj train --stage stage3 --defender runs/stage2/policy.pt \\
        --init-actor runs/stage1/policy.pt --out runs/stage3_transfer
    uavmj train --algo maddpg --stage duel --out runs/maddpg
    uavmj train --stage stage1 --init-agent runs/stage1 --episodes 300 \\
        --eval-every 25 --out runs/stage1_finetune
    uavmj train --stage stage1 --seeds 0-15 --out runs/s1x16     # runs/s1x16/seed_<k>/
    uavmj train --stage stage1 --seeds 0-15 --procs 4 --out runs/s1x16p4   # 4 groups of 4
    uavmj train --stage stage2 --seeds 0-15 --attacker 'runs/s1x16/seed_{seed}' --out runs/s2x16

``--seed k`` trains one seed into OUT itself; ``--seeds`` trains K seeds, each into
``OUT/seed_<k>/`` (a run directory, usable as a policy SPEC or ``--init-agent``), as one group
of seeds per CPU, each group one process of the K-seed trainer (:mod:`uavmj.agents.trainer`,
:mod:`uavmj.experiments.groups`): the group checkpoints in ``OUT/groups/<group>/checkpoint.pt``
and the grouping in ``OUT/groups.json``. ``--procs 1`` trains all seeds in this process, with
the checkpoint in ``OUT/checkpoint.pt``. A policy SPEC with ``{seed}`` gives each seed its own
opponent / initial actor.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavmj.agents.algorithms import ALGORITHMS, algorithm, default_algorithm, single_algorithms
from uavmj.agents.presets import PRESETS, build_config
from uavmj.agents.training import RunResult, RunSpec, train
from uavmj.cli.errors import (
    UsageError,
    add_quiet,
    check_disk,
    check_in_paths,
    check_memory,
    check_out_dir,
    exit_status,
    nonnegative_int,
    positive_int,
    seed_int,
    warn_slow_substeps,
)
from uavmj.experiments.groups import train_groups
from uavmj.experiments.seeds import MAX_SEEDS, SweepError, parse_seeds, plan_groups
from uavmj.sim.config import Config
from uavmj.sim.locks import folder_lock
from uavmj.tasks.stages import ALL_TASKS, STAGES

__all__ = [
    "add_algo_argument",
    "add_arguments",
    "add_common_arguments",
    "add_config_arguments",
    "check_policies",
    "check_resources",
    "config_from_args",
    "run",
    "spec_from_args",
]


#: the options of ``uavmj train`` that name files to read (checked by ``check_in_paths``)
INPUT_OPTIONS = ("config", "attacker", "defender", "init_actor", "init_agent")


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """``--preset --config --set --model --episodes``: shared by train, curriculum and sweep;
    :func:`config_from_args` turns them into a :class:`~uavmj.sim.config.Config`."""
    g = parser.add_argument_group("configuration (later wins: preset, --config, --set, flags)")
    g.add_argument("--preset", choices=sorted(PRESETS), default="paper", help="default: paper")
    g.add_argument("--config", metavar="FILE.toml", help="TOML file of config sections")
    g.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one key, e.g. --set ddpg.batch_size=128 (repeatable)",
    )
    g.add_argument("--model", choices=("kinematic", "dynamic"), help="UAV model (sim.model)")
    g.add_argument(
        "--episodes", type=positive_int, metavar="N", help="training episodes (ddpg.episodes)"
    )


def one_side_algorithm(text: str) -> str:
    """argparse ``type=``: a registered algorithm that trains one side (the curriculum's
    stages 1-3), e.g. ``td3``; the message of anything else lists them."""
    choices = ", ".join(single_algorithms())
    if text not in ALGORITHMS:
        raise argparse.ArgumentTypeError(f"{text!r} is not one of {choices}")
    if algorithm(text).joint:
        raise argparse.ArgumentTypeError(
            f"{text!r} trains both sides (the duel, which the curriculum trains with it "
            f"anyway): the one-side runs take one of {choices}"
        )
    return text


def add_algo_argument(parser: argparse.ArgumentParser, what: str | None = None) -> None:
    """``--algo`` of the one-side runs, ``what`` (``uavmj sweep``, ``reproduce``, ``team``)."""
    one = default_algorithm(False)
    what = what or f"stages 1-3 (the duel stays {default_algorithm(True)}'s)"
    parser.add_argument(
        "--algo",
        type=one_side_algorithm,
        default=one,
        metavar="|".join(single_algorithms()),
        help=f"the algorithm of {what}: "
        + "; ".join(f"{a}: {algorithm(a).summary}" for a in single_algorithms())
        + f" (default {one})",
    )


def seed_range(text: str) -> tuple[int, ...]:
    """argparse ``type=``: ``0-15``, ``0,3,5``, ``0-3,8`` -> sorted distinct seeds."""
    try:
        return tuple(parse_seeds(text))
    except SweepError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_common_arguments(parser: argparse.ArgumentParser, *, resume: bool = True) -> None:
    """Options shared by ``train`` and ``curriculum`` (which always resumes: no ``--resume``)."""
    add_config_arguments(parser)
    r = parser.add_argument_group("run")
    seeds = r.add_mutually_exclusive_group()
    seeds.add_argument(
        "--seed", type=seed_int, default=0, help="run seed, in [0, 2**32) (default 0)"
    )
    seeds.add_argument(
        "--seeds",
        type=seed_range,
        metavar="RANGE",
        help="train these seeds, e.g. 0-15, 0,3,5 or 0-3,8, each into OUT/seed_<k>/ "
        f"(curriculum: OUT/seed_<k>/<run>/), in --procs processes; at most {MAX_SEEDS} seeds, "
        "each below 2**32",
    )
    r.add_argument(
        "--procs",
        type=positive_int,
        metavar="N",
        help="with --seeds: cut the seeds into N groups, each trained by its own process "
        "(default: one per CPU, at most one per seed; 1: all in this process); a resume keeps "
        "the grouping it was begun with (OUT/groups.json)",
    )
    if resume:
        r.add_argument("--resume", action="store_true", help="continue from OUT's checkpoint.pt")
        r.add_argument(
            "--extend",
            action="store_true",
            help="with --resume, accept a changed ddpg.episodes (--episodes): epsilon and sigma "
            "then decay over the new length (the new schedule is printed)",
        )
    r.add_argument(
        "--threads", type=positive_int, default=1, help="torch threads (default 1: fastest)"
    )
    add_quiet(r, dest="no_progress")
    r.add_argument("--tensorboard", action="store_true", help="also write OUT/tb (if installed)")
    e = parser.add_argument_group("noise-free evaluation during training")
    e.add_argument(
        "--eval-every",
        type=nonnegative_int,
        metavar="N",
        help="every N episodes, fly the actor without noise into OUT/evals.csv and keep the "
        "best as OUT/policy_best.pt (default: never; curriculum fine-tuning runs: 20)",
    )
    e.add_argument(
        "--eval-episodes",
        type=positive_int,
        metavar="N",
        help="episodes per evaluation (default 1000; curriculum fine-tuning runs: 2000)",
    )
    e.add_argument(
        "--eval-seed", type=seed_int, help="layout seed of the evaluations (default 1e6)"
    )


def eval_options(args: argparse.Namespace) -> dict:
    """The ``--eval-*`` flags that were given, as :class:`RunSpec` fields."""
    names = ("eval_every", "eval_episodes", "eval_seed")
    return {k: getattr(args, k) for k in names if getattr(args, k, None) is not None}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stage", choices=ALL_TASKS, help="stage1 | stage2 | stage3 | duel (default stage1)"
    )
    parser.add_argument(
        "--algo",
        choices=tuple(ALGORITHMS),
        help="; ".join(f"{a.name}: {a.summary}" for a in ALGORITHMS.values())
        + f" (default: {default_algorithm(True)} for the duel, else {default_algorithm(False)})",
    )
    parser.add_argument("--out", required=True, type=Path, help="run directory")
    parser.add_argument(
        "--attacker",
        metavar="POLICY",
        help="stage2's frozen attacker: policy.pt, run dir, shipped:NAME or heuristic:attacker "
        "(default: the scripted pilot)",
    )
    parser.add_argument(
        "--defender",
        metavar="POLICY",
        help="stage3's frozen defender: policy.pt, run dir, shipped:NAME, heuristic:defender "
        "(pure pursuit) or a radar defender scripted:guard, scripted:pn[:N]",
    )
    parser.add_argument(
        "--init-actor",
        metavar="POLICY",
        help="initialise the learner's actor from this policy (transfer); 'none' for scratch. "
        "Default: stage2 starts from the --attacker policy (paper Table 1), others from scratch",
    )
    parser.add_argument(
        "--init-agent",
        metavar="CHECKPOINT",
        help="fine-tune: start the networks, optimisers and replay transitions from this "
        "checkpoint.pt (or run dir) of the same stage; the schedule starts afresh",
    )
    add_common_arguments(parser)


def config_from_args(args: argparse.Namespace) -> Config:
    """The run's :class:`Config` from ``--preset``, ``--config``, ``--set``, ``--model``,
    ``--episodes``."""
    return build_config(
        args.preset, args.config, args.set, model=args.model, episodes=args.episodes
    )


def _is_heuristic(spec: str | None) -> bool:
    """A SPEC of the task's own scripted pilot (``heuristic``, ``scripted:SIDE``); the radar
    defenders (``scripted:guard``, ``scripted:pn``) are resolved as policies are."""
    if spec is None:
        return False
    word, _, name = spec.strip().partition(":")
    return word in ("heuristic", "scripted") and name in ("", "attacker", "defender")


def _is_policy_file(spec: str | None) -> bool:
    return spec is not None and spec.strip().partition(":")[0] not in ("heuristic", "scripted")


def spec_from_args(args: argparse.Namespace) -> RunSpec:
    """The :class:`~uavmj.agents.training.RunSpec` of ``uavmj train``'s arguments; a
    :class:`~uavmj.cli.errors.UsageError` names the first inconsistent one."""
    joint = args.algo is not None and ALGORITHMS[args.algo].joint
    stage = args.stage or next(s.name for s in STAGES.values() if s.joint == joint)
    algo = args.algo or default_algorithm(STAGES[stage].joint)
    frozen = STAGES[stage].opponent
    given = {"attacker": args.attacker, "defender": args.defender}
    opponent = given.get(frozen)
    for flag, value, ok in (
        ("--attacker", args.attacker, frozen == "attacker"),
        ("--defender", args.defender, frozen == "defender"),
    ):
        if value is not None and not ok:
            has = STAGES[stage].opponent
            raise UsageError(
                f"{flag} is the frozen opponent of a stage; stage {stage} has none"
                if has is None
                else f"{flag} is not the frozen opponent of stage {stage}: use --{has}"
            )
    init = args.init_actor
    if (
        init is None
        and STAGES[stage].init_from_opponent
        and args.init_agent is None
        and _is_policy_file(args.attacker)
    ):
        init = args.attacker
    if init is not None and init.lower() == "none":
        init = None
    config = config_from_args(args)
    if _is_heuristic(opponent):
        # the task builds its scripted opponent from this run's config; resolving the spec
        # here names a wrong side (torch loads with uavmj.agents.policy: not for --help)
        from uavmj.agents.policy import resolve_policy

        resolve_policy(opponent, frozen, config, flag=f"--{frozen}")  # names a wrong side
        opponent = None
    spec = RunSpec(
        stage=stage,
        out=args.out,
        config=config,
        algo=algo,
        seed=args.seed,
        seeds=getattr(args, "seeds", None),
        opponent=opponent,
        init_actor=init,
        init_agent=args.init_agent,
        resume=args.resume,
        extend=args.extend,
        threads=args.threads,
        progress=not args.no_progress,
        tensorboard=args.tensorboard,
        preset=args.preset,
        name=Path(args.out).name,
        **eval_options(args),
    )
    try:
        spec.validate()
    except ValueError as e:
        if exit_status(e) is None:  # RunSpec.validate's plain ValueErrors are bad settings
            raise UsageError(str(e)) from None
        raise
    return spec


def check_policies(spec: RunSpec) -> None:
    """Load the frozen opponent, the ``--init-actor`` policy and the ``--init-agent``
    checkpoint of ``spec`` once, so that a missing, foreign, damaged, non-finite or misfitting
    file is reported before the run directory is touched."""
    # torch loads with uavmj.agents.checkpoint and .policy: only when a run starts, not --help
    from uavmj.agents.checkpoint import CheckpointError, init_agent_file, load_checkpoint
    from uavmj.agents.policy import (  # torch, as above
        PolicyError,
        _fits,
        _obs_sizes,
        load_policy,
        resolve_policy,
    )

    if spec.init_agent is not None:  # a damaged or non-finite checkpoint: before the run dir
        try:
            load_checkpoint(init_agent_file(spec.init_agent)[0])
        except CheckpointError as e:
            raise CheckpointError(f"--init-agent: {e}") from None
    side = STAGES[spec.stage].opponent
    for opponent in dict.fromkeys(map(str, spec.per_seed(spec.opponent))):
        if opponent != "None" and side is not None and isinstance(spec.opponent, (str, Path)):
            resolve_policy(opponent, side, spec.config, flag=f"--{side}")
    if not isinstance(spec.init_actor, (str, Path)):
        return
    for init in dict.fromkeys(map(str, spec.per_seed(spec.init_actor))):
        try:
            source = load_policy(init)
        except PolicyError as e:
            raise PolicyError(f"--init-actor: {e}") from None
        # a leading part of the learners' observations: the state, the radar numbers, the
        # action history (docs/design.md §3.10, §3.12); the rest starts at zero weights
        cfg, want = spec.config, 4 + spec.config.lidar.n_rays
        n = getattr(source, "obs_dim", want)
        sides = STAGES[spec.stage].learners
        if n != want and not all(_fits(source, n, s, cfg) for s in sides):
            sizes = sorted({m for s in sides for m in _obs_sizes(s, cfg)})
            raise PolicyError(
                f"--init-actor {init}: the policy takes observations of length {n}, but this "
                f"run's are of length {' or '.join(map(str, sizes))} (lidar.n_rays = "
                f"{cfg.lidar.n_rays}, observation.radar = {cfg.observation.radar!r}, "
                f"observation.previous_actions = {cfg.observation.previous_actions})"
            )


def check_resources(specs: list[RunSpec], out: Path, command: str, *, memory: bool = True) -> None:
    """Before any run of ``specs`` starts (they train one after another, all into ``out``):
    refuse them if the largest one's replay buffers (:meth:`RunSpec.replay_bytes`) do not fit
    this machine's memory, or the checkpoints, which hold them, its disk (every run keeps its
    own, and an atomic replace needs a second copy of the largest; checkpoints already in
    ``out`` count as written); warn of an absurdly slow substep (one line, the run goes on).
    ``memory=False``: the runs train elsewhere (a Ray cluster), only the disk is checked."""
    sizes = [s.replay_bytes() for s in specs]
    big = max(sizes)
    spec = specs[sizes.index(big)]
    k, hp = len(spec.seed_list()), spec.config.ddpg
    if memory:
        check_memory(
            big,
            f"{k} replay buffer{'s' * (k > 1)} of ddpg.buffer_size = {hp.buffer_size} "
            f"transitions ({spec.stage}, {spec.algo}; {big // (k * hp.buffer_size)} bytes a "
            "transition)",
        )
    root = Path(out)
    have = sum(p.stat().st_size for p in root.rglob("checkpoint.pt")) if root.is_dir() else 0
    check_disk(
        max(0, sum(sizes) + big - have),
        root,
        f"the checkpoints of {len(specs)} run{'s' * (len(specs) > 1)} (each holds its replay)",
    )
    steps = sum(s.config.ddpg.episodes * s.config.sim.max_steps * len(s.seed_list()) for s in specs)
    warn_slow_substeps(spec.config, command, steps, worlds=k)


def report(result: RunResult) -> str:
    """One line summarising a run."""
    if result.session_episodes == 0:
        return f"{result.out}: already finished ({result.episodes} episodes)"
    means = ", ".join(f"{s} {v:.2f}" for s, v in result.mean100.items())
    k, procs = len(result.per_seed), result.processes
    where = f" in {procs} processes" if procs > 1 else ""
    group = f" ({k} seeds{where}; idle at the end {result.idle_fraction:.1%})" if k > 1 else ""
    return (
        f"{result.out}{group}: {result.episodes} episodes, {result.env_steps} env steps, "
        f"{result.updates} updates in {result.wall_s:.0f} s; mean of last 100 returns: {means}; "
        f"success {result.success100:.1%}; {result.env_steps_per_s:.0f} env-steps/s, "
        f"{result.updates_per_s if result.updates else 0:.0f} "
        f"{'seed-' if k > 1 else ''}updates/s"
    )


def seed_groups_of(args: argparse.Namespace, one_process: list[Path]) -> list[tuple[int, ...]]:
    """The groups of seeds ``--seeds`` / ``--procs`` give for the run in ``--out``
    (:func:`uavmj.experiments.seeds.plan_groups`; ``one_process``: the files of a run begun
    in one process); ``--seed`` is one group."""
    if args.seeds is None:
        if args.procs not in (None, 1):
            raise UsageError(f"--procs {args.procs} needs --seeds: --seed trains one seed")
        return [(args.seed,)]
    return plan_groups(args.out, args.seeds, args.procs, one_process=one_process)


def run(args: argparse.Namespace) -> int:
    """Train one run; errors are reported by :func:`uavmj.cli.main` (one line, exit 2 / 1)."""
    check_out_dir(args.out, "--out")
    check_in_paths({f"--{k.replace('_', '-')}": getattr(args, k) for k in INPUT_OPTIONS})
    spec = spec_from_args(args)
    # one writer per run folder, refused before torch loads (the trainer takes it again)
    with folder_lock(args.out):
        groups = seed_groups_of(args, [Path(args.out) / "checkpoint.pt"])
        check_resources([spec], args.out, "train")
        check_policies(spec)
        result = train(spec) if args.seeds is None else train_groups(spec, groups)
    print(report(result))
    return 0
