"""Frames/s of the off-screen renderer and seconds per 500-step episode, default vs tuned visuals.

    python -m benchmarks.bench_render [--size 640x480] [--stride 5] [--json out.json]

Two workloads, each rendered with MuJoCo's default visuals (shadows, reflections, skybox,
4x MSAA, fine tessellation) and with uavmj's tuned settings (:class:`RenderOptions` defaults),
side by side in one run on the same machine:

* ``flight500``: both UAVs fly a fixed 500-step path through the seed-0 layout (poses written
  directly, no policy, no collisions) so that the trails grow to the full 2 x 501 points and the
  rays see obstacles; every ``--stride``-th frame is rendered (trails still grow by every step)
  and seconds per episode = mean frame time x 501 frames.
* ``duel``: a real stage-3 episode of the scripted pilots (seed 0), played headless and then
  rendered from its recorded states as ``uavmj render`` does; ``tuned+mp4`` also encodes h264.

The default visuals take about a second a frame here, so they render every
``--default-stride``-th step only (the mean over evenly spaced frames estimates the episode).

Frame times include scene update, user geoms, rendering, the HUD and reading the pixels back.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time

import numpy as np

import uavmj  # noqa: F401  (MUJOCO_GL=egl)
from uavmj import tasks
from uavmj.experiments import episodes
from uavmj.render.backend import backend_name
from uavmj.render.options import RenderOptions, parse_frame_size
from uavmj.render.renderer import get_renderer
from uavmj.render.trails import TrailRecorder
from uavmj.render.video import VideoWriter
from uavmj.sim.config import Config
from uavmj.sim.physics import make_physics
from uavmj.sim.scenarios import sample_obstacles

STEPS = 500


def _gl_renderer_string() -> str:
    try:
        from OpenGL import GL  # OpenGL: platform-specific, loaded once a context is current

        return GL.glGetString(GL.GL_RENDERER).decode()
    except Exception:  # PyOpenGL missing or no current context
        return "unknown"


def _flight_pose(k: int, lag: int = 0) -> tuple[float, float, float]:
    """A smooth closed path inside the arena (km, rad); ``lag`` steps behind for the defender."""
    t = 2 * math.pi * (k - lag) / STEPS
    x = 50 + 40 * math.sin(t)
    y = 40 + 30 * math.sin(2 * t + 0.5)
    dx, dy = 40 * math.cos(t), 60 * math.cos(2 * t + 0.5)
    return x, y, math.atan2(dy, dx)


def bench_flight(options: RenderOptions, size: tuple[int, int], stride: int, label: str) -> dict:
    config = Config()
    physics = make_physics(config)
    physics.set_obstacles(sample_obstacles(config, np.random.default_rng(0)))
    physics.set_active(("attacker", "defender"))
    renderer = get_renderer(physics, *size, options)
    trails = TrailRecorder()
    times = []
    t_setup = time.perf_counter()
    for k in range(STEPS + 1):
        for uav, lag in (("attacker", 0), ("defender", 40)):
            x, y, psi = _flight_pose(k, lag)
            physics.set_pose(uav, x, y, psi, 0.3)
        physics.update_sensors()
        if k == 0:
            trails.reset(physics)
        else:
            trails.record(physics)
        if k % stride == 0 or k == STEPS:
            t0 = time.perf_counter()
            renderer.render(physics, trails)
            times.append(time.perf_counter() - t0)
    wall = time.perf_counter() - t_setup
    row = _row("flight500", label, times, STEPS + 1, wall, stride)
    row["gl_renderer"] = _gl_renderer_string()  # the renderer's context is still current
    return row


def bench_duel(
    options: RenderOptions, size: tuple[int, int], label: str, mp4: bool, stride: int = 1
) -> dict:
    """A stage-3 episode of the scripted pilots, replayed from its states as ``uavmj render``
    does (stride 1: :func:`uavmj.experiments.episodes.render_record` itself)."""
    # torch loads with uavmj.agents.policy: only for the duel workload
    from uavmj.agents.policy import resolve_policy

    config = Config()
    policies = {u: resolve_policy("heuristic", u, config) for u in ("attacker", "defender")}
    env = tasks.load("stage3", seed=0, config=config, opponent=policies["defender"])
    t0 = time.perf_counter()
    rec = episodes.play_episode(env, "stage3", policies)
    t_play = time.perf_counter() - t0
    times: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        writer = VideoWriter(os.path.join(tmp, "duel.mp4"), fps=20) if mp4 else None
        t0 = time.perf_counter()
        if stride == 1:
            last = [t0]

            def on_frame(frame):
                if writer is not None:
                    writer.append(frame)
                now = time.perf_counter()
                times.append(now - last[0])
                last[0] = now

            episodes.render_record(
                env.physics,
                rec,
                width=size[0],
                height=size[1],
                options=options,
                on_frame=on_frame,
            )
        else:
            physics = env.physics
            renderer = get_renderer(physics, *size, options)
            trails = TrailRecorder()
            for k, state in enumerate(rec.states):
                physics.set_state(state)
                physics.update_sensors()
                trails.reset(physics) if k == 0 else trails.record(physics)
                if k % stride == 0 or k == rec.steps:
                    t1 = time.perf_counter()
                    frame = renderer.render(physics, trails)
                    if writer is not None:
                        writer.append(frame)
                    times.append(time.perf_counter() - t1)
        if writer is not None:
            writer.close()
        wall = time.perf_counter() - t0
    row = _row("duel", label, times, len(rec.states), wall, stride)
    row.update(outcome=rec.outcome, steps=rec.steps, play_seconds=t_play)
    return row


def _row(workload: str, label: str, times: list[float], frames: int, wall: float, stride: int):
    t = np.array(times)
    return {
        "workload": workload,
        "visuals": label,
        "frames_rendered": len(t),
        "stride": stride,
        "frames_per_s": float(1.0 / t.mean()),
        "ms_per_frame_mean": float(1e3 * t.mean()),
        "ms_per_frame_first": float(1e3 * t[0]),
        "ms_per_frame_last": float(1e3 * t[-1]),
        "s_per_500_step_episode": float(t.mean() * (STEPS + 1)),
        "wall_seconds": wall,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="640x480", help="frame size WxH (default 640x480)")
    parser.add_argument(
        "--stride", type=int, default=5, help="tuned: render every n-th step of flight500 (5)"
    )
    parser.add_argument(
        "--default-stride",
        type=int,
        default=25,
        help="default visuals (about 1 s a frame here): every n-th step of both workloads (25)",
    )
    parser.add_argument("--skip-default", action="store_true", help="tuned visuals only")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    size = parse_frame_size(args.size, "--size")
    load_before = os.getloadavg()
    tuned = RenderOptions()
    rows = []
    if not args.skip_default:
        slow = RenderOptions.mujoco_defaults()
        rows.append(bench_flight(slow, size, max(1, args.default_stride), "default"))
    rows.append(bench_flight(tuned, size, max(1, args.stride), "tuned"))
    if not args.skip_default:
        rows.append(bench_duel(slow, size, "default", mp4=False, stride=args.default_stride))
    rows.append(bench_duel(tuned, size, "tuned", mp4=False))
    rows.append(bench_duel(tuned, size, "tuned+mp4", mp4=True))
    info = {
        "size": f"{size[0]}x{size[1]}",
        "backend": backend_name(),
        "gl_renderer": rows[0].get("gl_renderer", "unknown"),
        "cpu_count": os.cpu_count(),
        "loadavg_before": load_before[0],
        "loadavg_after": os.getloadavg()[0],
    }
    print(
        f"render benchmark, {info['size']}, {info['backend']} ({info['gl_renderer']}), "
        f"{info['cpu_count']} CPUs, load average {info['loadavg_before']:.1f} before and "
        f"{info['loadavg_after']:.1f} after (other processes slow every figure)"
    )
    head = f"{'workload':<10} {'visuals':<10} {'frames':>6} {'stride':>6} {'frames/s':>9} "
    head += f"{'ms/frame':>9} {'first':>7} {'last':>7} {'s/500-step ep':>14}"
    print(head)
    for r in rows:
        print(
            f"{r['workload']:<10} {r['visuals']:<10} {r['frames_rendered']:>6} {r['stride']:>6} "
            f"{r['frames_per_s']:>9.1f} {r['ms_per_frame_mean']:>9.1f} "
            f"{r['ms_per_frame_first']:>7.1f} {r['ms_per_frame_last']:>7.1f} "
            f"{r['s_per_500_step_episode']:>14.1f}"
        )
    duel = next(r for r in rows if r["workload"] == "duel")
    print(
        f"duel episode: {duel['steps']} steps, {duel['outcome']}, played headless in "
        f"{duel['play_seconds']:.2f} s"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"info": info, "rows": rows}, f, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
