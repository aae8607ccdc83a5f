"""``uavmj render``: play episodes of a stage or the duel and write mp4 / gif videos and png stills.

Each episode is played headless first (fast) with its physics state recorded at every control
step; an episode that passes ``--only-outcome`` is then rendered from those states, one frame per
step plus the initial state, so that discarded episodes cost no rendering.

Examples::

    uavmj render --stage stage1 --out renders/stage1.gif --size 320x240
    uavmj render --stage stage3 --attacker heuristic --defender shipped:stage2_defender \\
        --only-outcome intercepted --episodes 2 --split --out renders/duel.mp4 --still duel.png
    uavmj render --stage stage3 --set defender.count=3 --defender shipped:stage2_defender \
        --out renders/three.mp4   # each defender in its own colour (docs/design.md §12)
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uavmj import cli
from uavmj.cli.errors import (
    STILL_SUFFIXES,
    UsageError,
    add_quiet,
    check_distinct,
    check_in_paths,
    check_out_file,
    count_int,
    int_in_range,
    seed_int,
    warn_slow_substeps,
)
from uavmj.experiments.episodes import make_env, play_episode, render_record
from uavmj.render.options import RenderOptions, parse_camera, parse_frame_size
from uavmj.render.video import VideoWriter, video_format, write_still
from uavmj.sim.config import load_config
from uavmj.sim.outcomes import OUTCOMES
from uavmj.sim.scenarios import load_scenarios
from uavmj.tasks.stages import ALL_TASKS, stage_spec

__all__ = [
    "add_arguments",
    "parse_size",
    "resolve_policy",
    "run",
]


#: the highest ``--fps``: far past the rate of any display; the lowest: a frame every 10 s (the
#: video writer passes the rate to ffmpeg as a fraction of denominator at most 10**6, which
#: rounds a rate near 1e-6 to 0)
MIN_FPS, MAX_FPS = 0.1, 1000.0
#: the most MSAA samples ``--antialias`` may ask for: 16 (GL drivers offer 4 to 32; 4 is already
#: smooth, and a negative count makes MuJoCo's off-screen buffer fail with a fatal error)
MAX_ANTIALIAS = 16


class RenderCommandError(UsageError):
    """A command-line value is unusable; the message says which and why (exit 2)."""


# ---------------------------------------------------------------------- policies
def resolve_policy(spec: str, side: str, config=None) -> Callable[[np.ndarray], np.ndarray]:
    """A policy ``(4 + n_rays,) -> (2,)`` for ``side`` from a command-line SPEC and the run's
    config: :func:`uavmj.agents.policy.resolve_policy`."""
    # torch loads with uavmj.agents.policy: only when a policy is resolved, not for --help
    from uavmj.agents.policy import resolve_policy as resolve

    return resolve(spec, side, config)


# ---------------------------------------------------------------------- command line
def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480) (:func:`uavmj.render.options.parse_frame_size`); a
    :class:`RenderCommandError` names ``--size``."""
    try:
        return parse_frame_size(text, "--size")
    except ValueError as e:
        raise RenderCommandError(str(e)) from None


def _numbered(path: Path, k: int, many: bool) -> Path:
    return path.with_name(f"{path.stem}_{k:02d}{path.suffix}") if many else path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uavmj render``."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__.split("Examples::", 1)[1]
    g = parser.add_argument_group("episodes")
    g.add_argument(
        "--stage", choices=ALL_TASKS, default="stage3", help="task to play (default stage3)"
    )
    g.add_argument(
        "--attacker",
        default="heuristic",
        metavar="SPEC",
        help="attacker policy: heuristic, a policy.pt / run directory, or shipped:NAME",
    )
    g.add_argument(
        "--defender",
        metavar="SPEC",
        help="defender policy (default heuristic); not for stage1, where no defender flies",
    )
    g.add_argument(
        "--model",
        choices=("kinematic", "dynamic"),
        help="UAV model (default: the config's sim.model, kinematic)",
    )
    g.add_argument(
        "--seed", type=seed_int, default=0, help="seed of the sampled layouts, in [0, 2**32)"
    )
    g.add_argument("--scenarios", metavar="FILE", help="JSON-lines scenario file (uavmj scenarios)")
    g.add_argument(
        "--index", type=int, metavar="K", help="use only line K (0-based) of --scenarios"
    )
    g.add_argument("--episodes", type=count_int, default=1, help="episodes to render (default 1)")
    g.add_argument(
        "--only-outcome",
        choices=OUTCOMES,
        metavar="OUTCOME",
        help="render only episodes ending so (" + ", ".join(OUTCOMES) + ")",
    )
    g.add_argument(
        "--max-tries",
        type=count_int,
        metavar="N",
        help="episodes to play at most while looking for --only-outcome (default 50 x --episodes)",
    )
    g.add_argument("--config", metavar="FILE", help="TOML config over the paper's defaults")
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. --set sim.max_steps=300 (repeatable)",
    )
    o = parser.add_argument_group("output")
    o.add_argument("--out", metavar="FILE", help="video file, .mp4 (h264) or .gif")
    o.add_argument("--still", metavar="FILE", help="png of each episode's final frame with trails")
    o.add_argument("--split", action="store_true", help="one video (and still) per episode")
    o.add_argument("--fps", type=float, default=20.0, help="frames per second (default 20)")
    o.add_argument("--size", default="640x480", metavar="WxH", help="frame size (default 640x480)")
    o.add_argument(
        "--camera",
        default="top",
        help="top (whole arena, orthographic) or chase:attacker / chase:defender "
        "(chase:defender_<i> with --set defender.count=N)",
    )
    o.add_argument("--no-hud", action="store_true", help="no HUD line")
    o.add_argument("--no-rays", action="store_true", help="do not draw the lidar rays")
    o.add_argument(
        "--antialias",
        type=int_in_range(0, MAX_ANTIALIAS),
        default=0,
        metavar="N",
        help=f"MSAA samples (0 fastest, 4 smooth; at most {MAX_ANTIALIAS})",
    )
    add_quiet(o)


def _config(args):
    return load_config(args.config, args.set or None)


def _scenario(args, config):
    """The ``--scenarios`` file (or its line ``--index``), every line checked against
    ``config`` before any episode is played."""
    if args.scenarios is None:
        if args.index is not None:
            raise RenderCommandError("--index needs --scenarios FILE")
        return None
    scenarios = load_scenarios(args.scenarios, config)
    if args.index is None:
        return Path(args.scenarios)
    if not 0 <= args.index < len(scenarios):
        raise RenderCommandError(
            f"--index {args.index} is out of range: {args.scenarios} has {len(scenarios)} lines"
        )
    return scenarios[args.index]


def run(args: argparse.Namespace) -> int:
    """Run ``uavmj render``; returns 0, or 1 if fewer episodes than asked were found.

    Bad values raise (:class:`RenderCommandError` and the project's errors), reported by
    :func:`uavmj.cli.main` as one line and exit status 2.
    """
    check_in_paths({"--scenarios": args.scenarios, "--config": args.config,
                    "--attacker": args.attacker, "--defender": args.defender})  # fmt: skip
    width, height = parse_size(args.size)
    if args.episodes < 1:
        raise RenderCommandError(f"--episodes {args.episodes} must be >= 1")
    if args.defender is not None and "defender" not in stage_spec(args.stage).flying:
        raise RenderCommandError(
            f"--defender {args.defender}: no defender flies in {args.stage} (only the attacker)"
        )
    if not MIN_FPS <= args.fps <= MAX_FPS:
        raise RenderCommandError(
            f"--fps {args.fps:g} is not allowed: a number in [{MIN_FPS:g}, {MAX_FPS:g}]"
        )
    try:
        kind, chased = parse_camera(args.camera)
    except ValueError as e:
        raise RenderCommandError(f"--camera: {e}") from None
    if kind == "fixed":  # the world has one fixed camera, the top one
        raise RenderCommandError(
            f"--camera {args.camera!r} is not a camera of the world: top, chase:attacker, "
            "chase:defender or chase:defender_<i>"
        )
    flying = stage_spec(args.stage).flying
    out = Path(args.out) if args.out else None
    if out is None and args.still is None:
        out = Path("renders") / f"{args.stage}.mp4"
    if out is not None:
        try:
            video_format(out)
        except ValueError as e:
            raise RenderCommandError(f"--out: {e}") from None
        check_out_file(out, "--out")
    check_out_file(args.still, "--still", STILL_SUFFIXES)
    check_distinct(
        {"--out": out, "--still": args.still},
        {"--scenarios": args.scenarios, "--config": args.config},
    )
    config = _config(args)
    max_tries = args.max_tries or (50 * args.episodes if args.only_outcome else args.episodes)
    warn_slow_substeps(config, "render", max_tries * config.sim.max_steps, args.model)
    uavs = stage_spec(args.stage).flying_uavs(config.defender.count)
    if kind == "chase" and chased not in uavs:
        raise RenderCommandError(
            f"--camera {args.camera}: no {chased} flies in {args.stage} "
            f"(its UAVs: {', '.join(uavs)})"
        )
    scenario = _scenario(args, config)
    specs = {"attacker": args.attacker, "defender": args.defender}
    policies = {u: resolve_policy(specs[u], u, config) for u in flying}
    env = make_env(
        args.stage,
        policies=policies,
        model=args.model,
        seed=args.seed,
        scenario=scenario,
        config=config,
    )
    options = RenderOptions(antialias=args.antialias, rays=not args.no_rays)
    many = args.episodes > 1
    writer = None
    if out is not None and not args.split:
        writer = VideoWriter(out, fps=args.fps)
    written: list[str] = []
    found = tried = frames = 0
    t_render = 0.0
    try:
        while found < args.episodes and tried < max_tries:
            rec = play_episode(env, args.stage, policies, index=tried)
            tried += 1
            if args.only_outcome and rec.outcome != args.only_outcome:
                if not args.quiet:
                    print(f"episode {rec.index}: {rec.outcome} after {rec.steps} steps, skipped")
                continue
            ep_writer = writer
            if out is not None and args.split:
                ep_writer = VideoWriter(_numbered(out, found, many), fps=args.fps)
            bar = None
            if not args.quiet:
                bar = tqdm(
                    total=len(rec.states),
                    desc=f"episode {rec.index} ({rec.outcome})",
                    unit="frame",
                    leave=True,
                    file=sys.stderr,
                    mininterval=0.5,
                )
            t0 = time.perf_counter()
            final = render_record(
                env.physics,
                rec,
                width=width,
                height=height,
                camera=args.camera,
                hud=not args.no_hud,
                options=options,
                frames=ep_writer is not None,
                on_frame=ep_writer.append if ep_writer is not None else None,
                progress=bar,
            )
            t_render += time.perf_counter() - t0
            frames += len(rec.states) if ep_writer is not None else 1
            if bar is not None:
                bar.close()
            if ep_writer is not None and ep_writer is not writer:
                written.append(str(ep_writer.close()))
            if args.still:
                written.append(str(write_still(_numbered(Path(args.still), found, many), final)))
            found += 1
            print(f"episode {rec.index}: {rec.outcome} after {rec.steps} steps, rendered")
    finally:
        if writer is not None:
            path = writer.close()
            if writer.frames:
                written.insert(0, str(path))
            else:
                path.unlink(missing_ok=True)
    for path in written:
        print(f"wrote {path}")
    if frames and t_render > 0:
        print(f"{frames} frames in {t_render:.1f} s ({frames / t_render:.1f} frames/s)")
    if found < args.episodes:
        want = f" ending {args.only_outcome}" if args.only_outcome else ""
        print(
            f"uavmj render: found {found} of {args.episodes} episodes{want} in {tried} tries "
            "(raise --max-tries)",
            file=sys.stderr,
        )
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """``uavmj render ARGS``, with the error handling of :func:`uavmj.cli.main`."""
    return cli.main(["render", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
