"""``uavmj train``: train DDPG on one curriculum stage, or MADDPG on the duel.

Examples::

    uavmj train --stage stage1 --out runs/stage1
    uavmj train --stage stage2 --attacker runs/stage1/policy.pt --out runs/stage2
    uavmj train --stage stage3 --defender runs/stage2/policy.pt \\
        --init-actor runs/stage1/policy.pt --out runs/stage3_transfer
    uavmj train --algo maddpg --stage duel --out runs/maddpg
    uavmj train --stage stage1 --init-agent runs/stage1 --episodes 300 \\
        --eval-every 25 --out runs/stage1_finetune
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavmj.agents.checkpoint import CheckpointError
from uavmj.agents.ddpg import NonFiniteError
from uavmj.agents.networks import ShapeMismatchError
from uavmj.agents.policy import PolicyError
from uavmj.agents.presets import PRESETS, build_config
from uavmj.agents.training import RunResult, RunSpec, train
from uavmj.sim.config import Config, ConfigError
from uavmj.tasks.stages import ALL_TASKS, STAGES

__all__ = [
    "add_arguments",
    "add_common_arguments",
    "add_config_arguments",
    "config_from_args",
    "run",
]

#: errors reported as one line and exit status 2 instead of a traceback
USER_ERRORS = (
    ConfigError,
    CheckpointError,
    PolicyError,
    ShapeMismatchError,
    NonFiniteError,
    ValueError,
    FileNotFoundError,
)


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
    g.add_argument("--episodes", type=int, metavar="N", help="training episodes (ddpg.episodes)")


def add_common_arguments(parser: argparse.ArgumentParser, *, resume: bool = True) -> None:
    """Options shared by ``train`` and ``curriculum`` (which always resumes: no ``--resume``)."""
    add_config_arguments(parser)
    r = parser.add_argument_group("run")
    r.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    if resume:
        r.add_argument("--resume", action="store_true", help="continue from OUT's checkpoint.pt")
        r.add_argument(
            "--extend",
            action="store_true",
            help="with --resume, accept a changed ddpg.episodes (--episodes): epsilon and sigma "
            "then decay over the new length (the new schedule is printed)",
        )
    r.add_argument("--threads", type=int, default=1, help="torch threads (default 1: fastest)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--tensorboard", action="store_true", help="also write OUT/tb (if installed)")
    e = parser.add_argument_group("noise-free evaluation during training")
    e.add_argument(
        "--eval-every",
        type=int,
        metavar="N",
        help="every N episodes, fly the actor without noise into OUT/evals.csv and keep the "
        "best as OUT/policy_best.pt (default: never; curriculum fine-tuning runs: 20)",
    )
    e.add_argument(
        "--eval-episodes",
        type=int,
        metavar="N",
        help="episodes per evaluation (default 1000; curriculum fine-tuning runs: 2000)",
    )
    e.add_argument("--eval-seed", type=int, help="layout seed of the evaluations (default 1e6)")


def eval_options(args: argparse.Namespace) -> dict:
    """The ``--eval-*`` flags that were given, as :class:`RunSpec` fields."""
    names = ("eval_every", "eval_episodes", "eval_seed")
    return {k: getattr(args, k) for k in names if getattr(args, k, None) is not None}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stage", choices=ALL_TASKS, help="stage1 | stage2 | stage3 | duel (default stage1)"
    )
    parser.add_argument(
        "--algo", choices=("ddpg", "maddpg"), help="default: maddpg for the duel, else ddpg"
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
        help="stage3's frozen defender: policy.pt, run dir, shipped:NAME or heuristic:defender",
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


def _is_policy_file(spec: str | None) -> bool:
    return spec is not None and not spec.startswith("heuristic:")


def spec_from_args(args: argparse.Namespace) -> RunSpec:
    stage = args.stage or next(s.name for s in STAGES.values() if s.algo == (args.algo or "ddpg"))
    algo = args.algo or STAGES[stage].algo
    frozen = STAGES[stage].opponent
    given = {"attacker": args.attacker, "defender": args.defender}
    opponent = given.get(frozen)
    for flag, value, ok in (
        ("--attacker", args.attacker, frozen == "attacker"),
        ("--defender", args.defender, frozen == "defender"),
    ):
        if value is not None and not ok:
            raise ValueError(f"{flag} is the frozen opponent of a stage; stage {stage} has none")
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
    spec = RunSpec(
        stage=stage,
        out=args.out,
        config=config_from_args(args),
        algo=algo,
        seed=args.seed,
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
    spec.validate()
    return spec


def report(result: RunResult) -> str:
    """One line summarising a run."""
    if result.session_episodes == 0:
        return f"{result.out}: already finished ({result.episodes} episodes)"
    means = ", ".join(f"{s} {v:.2f}" for s, v in result.mean100.items())
    return (
        f"{result.out}: {result.episodes} episodes, {result.env_steps} env steps, "
        f"{result.updates} updates in {result.wall_s:.0f} s; mean of last 100 returns: {means}; "
        f"success {result.success100:.1%}; {result.env_steps_per_s:.0f} env-steps/s, "
        f"{result.updates_per_s:.0f} updates/s"
    )


def run(args: argparse.Namespace) -> int:
    try:
        result = train(spec_from_args(args))
    except USER_ERRORS as e:
        print(f"uavmj train: error: {e}", file=sys.stderr)
        return 2
    print(report(result))
    return 0
