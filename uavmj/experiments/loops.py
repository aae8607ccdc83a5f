"""Why stage-1 attackers time out (issue 28, item 6): where the lost episodes go and what the
observation shows there.

Each policy flies ``episodes`` results layouts in the batch; its timeouts are flown again one by
one in the single task with every step recorded, and each is put in one class:

* ``loop``: the heading winds through a full turn (2 pi, unwrapped) within the episode; the loop
  is "around an obstacle" when an obstacle's centre lies inside the closed loop (winding number);
* ``turned_away``: no loop, but the attacker came within ``NEAR_KM`` of the target's edge and
  ended farther from it than ``AWAY_KM`` beyond its closest approach;
* ``detour``: neither: the path was too long for the episode (500 steps at 0.34 km/s is 170 km
  against about 113 km of straight line).

Per loop it reports where the loop happens (its centre's distance to the target and to the
nearest obstacle edge) and what the 7-ray observation showed at the loop's start: the bearing of
the target off the heading, whether the ray toward the target was blocked, and which ray carried
the optimal-heading mark (Fig. 4). The edge rays (0 and 6) marked mean the target was outside
the 120-degree field of view. ``follows_mark`` is the share of a loop's steps whose turn command
has the sign of the marked ray's offset; ``pilot_wins_traced`` counts the traced timeouts whose
layout the scripted optimal-ray pilot, which reads the very same 11 numbers, wins.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uavmj import tasks
from uavmj.batch.driver import run_episodes
from uavmj.experiments.arms import arm_seeds, flown_config
from uavmj.experiments.reproduce import RESULTS_SEED
from uavmj.sim.atomic import atomic_write, atomic_write_json
from uavmj.sim.config import Config, ObservationConfig
from uavmj.sim.layouts import layout
from uavmj.sim.lidar import OPTIMAL_MARK
from uavmj.sim.outcomes import CODE
from uavmj.sim.world import lidar_offsets_rad
from uavmj.tasks.heuristics import optimal_heading_attacker

__all__ = [
    "AWAY_KM",
    "NEAR_KM",
    "EpisodeTrace",
    "classify",
    "find_loops",
    "fly_trace",
    "loop_study",
    "winding_number",
]

#: "came near the target": within this distance of its edge (km)
NEAR_KM = 15.0
#: "turned away": ended this much farther from the target than its closest approach (km)
AWAY_KM = 5.0
#: the yes/no fields of a loop whose share over the loops is reported
LOOP_SHARES = ("around_obstacle", "target_in_view", "target_ray_blocked")


@dataclass
class EpisodeTrace:
    """One flown episode: per step ``(T,)`` or ``(T, k)`` arrays, km, rad, km/s."""

    episode: int
    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    rays: np.ndarray
    actions: np.ndarray
    obstacles: np.ndarray
    target: np.ndarray
    target_radius: float
    outcome: str | None = None
    loops: list[dict] = field(default_factory=list)


def find_loops(heading: np.ndarray) -> list[tuple[int, int]]:
    """``(start, end)`` step windows in which the unwrapped heading winds through 2 pi.

    Scans once: the spread ``max - min`` of the unwrapped heading since the last loop's end;
    a loop ends where that spread first reaches 2 pi and begins at the opposite extreme; the
    next search starts at its end, so weaving back and forth never adds up to a loop.
    """
    theta = np.unwrap(np.asarray(heading, float))
    loops = []
    lo = hi = theta[0] if len(theta) else 0.0
    i_lo = i_hi = 0
    for t in range(1, len(theta)):
        if theta[t] < lo:
            lo, i_lo = theta[t], t
        if theta[t] > hi:
            hi, i_hi = theta[t], t
        if hi - lo >= 2 * np.pi:
            loops.append((i_lo if t == i_hi else i_hi, t))  # from the opposite extreme
            lo, hi, i_lo, i_hi = theta[t], theta[t], t, t
    return loops


def winding_number(path: np.ndarray, point: np.ndarray) -> int:
    """How many times the closed polygon ``path`` ``(n, 2)`` winds around ``point`` ``(2,)``."""
    d = np.asarray(path, float) - np.asarray(point, float)
    ang = np.arctan2(d[:, 1], d[:, 0])
    turn = np.angle(np.exp(1j * np.diff(np.append(ang, ang[:1]))))
    return int(np.rint(turn.sum() / (2 * np.pi)))


def _bearing(xy: np.ndarray, heading: float, goal: np.ndarray) -> float:
    """The goal's bearing off the heading, in (-pi, pi] (positive: to the left)."""
    los = np.arctan2(goal[1] - xy[1], goal[0] - xy[0])
    return float(np.angle(np.exp(1j * (los - heading))))


def _follows_mark(trace: EpisodeTrace, ray_offsets: np.ndarray, a: int, b: int) -> float:
    """The share of steps ``a..b-1`` whose turn command has the sign of the marked ray's offset
    (steps with the mark straight ahead count when the command is below a tenth of the limit)."""
    rays, turn = trace.rays[a:b], trace.actions[a:b, 1]
    offset = np.asarray(ray_offsets)[np.argmax(rays >= OPTIMAL_MARK - 1e-9, axis=1)]
    ahead = np.abs(offset) < 1e-9
    agree = np.where(ahead, np.abs(turn) < 0.1, np.sign(turn) == np.sign(offset))
    return float(agree.mean()) if len(agree) else 1.0


def classify(trace: EpisodeTrace, ray_offsets: np.ndarray) -> str:
    """``loop``, ``turned_away`` or ``detour`` (module docstring); fills ``trace.loops``."""
    trace.loops = []
    for a, b in find_loops(trace.heading):
        path = trace.xy[a : b + 1]
        centre = path.mean(0)
        edges = np.linalg.norm(trace.obstacles[:, :2] - centre, axis=1) - trace.obstacles[:, 2]
        around = [i for i, c in enumerate(trace.obstacles[:, :2]) if winding_number(path, c) != 0]
        bearing = _bearing(trace.xy[a], trace.heading[a], trace.target)
        near = int(np.argmin(np.abs(np.asarray(ray_offsets) - bearing)))
        inside_fov = abs(bearing) <= abs(ray_offsets).max()
        marked = trace.rays[a] >= OPTIMAL_MARK - 1e-9
        trace.loops.append(
            {
                "start": int(a),
                "end": int(b),
                "centre_km": [float(v) for v in centre],
                "to_target_km": float(np.linalg.norm(centre - trace.target)),
                "to_obstacle_edge_km": float(edges.min()),
                "around_obstacle": bool(around),
                "target_bearing_rad": bearing,
                "target_in_view": bool(inside_fov),
                "target_ray_blocked": bool(inside_fov and min(trace.rays[a][near], 1.0) < 1.0),
                "marked_ray": int(np.argmax(marked)),
                "follows_mark": _follows_mark(trace, ray_offsets, a, b),
            }
        )
    if trace.loops:
        return "loop"
    gap = np.linalg.norm(trace.xy - trace.target, axis=1) - trace.target_radius
    if gap.min() <= NEAR_KM and gap[-1] >= gap.min() + AWAY_KM:
        return "turned_away"
    return "detour"


def fly_trace(policy, config: Config, seed: int, episode: int) -> EpisodeTrace:
    """Fly results layout ``(seed, episode)`` of stage 1 in the single task, recording it."""
    env = tasks.load("stage1", scenario=layout(config, "results", seed, episode), config=config)
    ts = env.reset()
    ph = env.physics
    rows: dict[str, list] = {k: [] for k in ("xy", "heading", "speed", "rays", "actions")}
    while True:
        obs = ts.observation["state"]
        rows["xy"].append(ph.position("attacker").copy())
        rows["heading"].append(ph.heading("attacker"))
        rows["speed"].append(ph.speed("attacker"))
        rows["rays"].append(np.asarray(obs[4 : 4 + config.lidar.n_rays], float))  # not memory
        if ts.last():
            break
        action = np.asarray(policy(obs[None]), float).reshape(-1)
        rows["actions"].append(action)
        ts = env.step(action)
    return EpisodeTrace(
        episode=episode,
        xy=np.array(rows["xy"])[:, :2],
        heading=np.array(rows["heading"]),
        speed=np.array(rows["speed"]),
        rays=np.array(rows["rays"]),
        actions=np.array(rows["actions"]).reshape(-1, 2),
        obstacles=np.asarray(ph.obstacles(), float),
        target=np.asarray(ph.target_km(), float)[:2],
        target_radius=float(config.target.radius_km),
        outcome=env.task.outcome,
    )


def loop_study(
    policy,
    *,
    config: Config | None = None,
    episodes: int = 1000,
    seed: int = 0,
    max_traces: int = 100,
    progress: bool = False,
) -> dict:
    """The timeouts of ``policy`` on ``episodes`` results layouts, classified (module docs).

    Returns ``{"episodes", "timeouts", "traced", "classes": {class: count}, "loops": {...}}``
    and the traces under ``"traces"`` (not JSON: drop it before writing).
    """
    config = config or Config()
    res = run_episodes("stage1", policy, episodes, config=config, seed=seed, progress=progress)
    timeouts = np.flatnonzero(res["outcome_codes"] == CODE["timeout"])
    offsets = np.asarray(lidar_offsets_rad(config.lidar.n_rays, config.lidar.fov_deg))
    # The pilot reads the paper's 11 numbers: it flies the same layouts without the policy's
    # extra inputs (memory, radar), which change the observation and not the world.
    pilot_config = replace(config, observation=ObservationConfig())
    pilot = optimal_heading_attacker(pilot_config)
    traces, classes = [], {"loop": 0, "turned_away": 0, "detour": 0}
    pilot_wins = 0
    for e in timeouts[:max_traces]:
        trace = fly_trace(policy, config, seed, int(e))
        pilot_wins += fly_trace(pilot, pilot_config, seed, int(e)).outcome == "target_reached"
        if trace.outcome != "timeout":  # the batch and the single task agree (tested)
            raise RuntimeError(f"episode {e}: the single task ended {trace.outcome}")
        trace.outcome = classify(trace, offsets)
        classes[trace.outcome] += 1
        traces.append(trace)
    loops = [lp for t in traces for lp in t.loops]
    return {
        "episodes": episodes,
        "seed": seed,
        "win_rate": float(res["outcomes"]["target_reached"] / episodes),
        "timeouts": int(len(timeouts)),
        "traced": len(traces),
        "classes": classes,
        "pilot_wins_traced": pilot_wins,
        "loops": _loop_summary(loops, len(offsets)),
        "traces": traces,
    }


def _median(loops: list[dict], key: str) -> float | None:
    return float(np.median([lp[key] for lp in loops])) if loops else None


def _loop_summary(loops: list[dict], n_rays: int) -> dict:
    """What the loops have in common: their count, the share of each yes/no field, where the
    optimal-ray mark stood at their start (a count per ray), the mean share of steps turning
    toward the mark, and the median distances (None where there is no loop)."""
    n = max(len(loops), 1)
    shares = {k: sum(lp[k] for lp in loops) / n for k in LOOP_SHARES}
    return {
        "count": len(loops),
        **shares,
        "marked_ray_hist": np.bincount(
            [lp["marked_ray"] for lp in loops], minlength=n_rays
        ).tolist(),
        "follows_mark": float(np.mean([lp["follows_mark"] for lp in loops])) if loops else None,
        "median_to_target_km": _median(loops, "to_target_km"),
        "median_to_obstacle_edge_km": _median(loops, "to_obstacle_edge_km"),
    }


def _merge(studies: list[dict]) -> dict:
    """Counts summed over seeds; the loop summary over every seed's loops together."""
    n_rays = len(studies[0]["loops"]["marked_ray_hist"])
    loops = [lp for s in studies for t in s["traces"] for lp in t.loops]
    return {
        "episodes": sum(s["episodes"] for s in studies),
        "timeouts": sum(s["timeouts"] for s in studies),
        "traced": sum(s["traced"] for s in studies),
        "pilot_wins_traced": sum(s["pilot_wins_traced"] for s in studies),
        "classes": {k: sum(s["classes"][k] for s in studies) for k in studies[0]["classes"]},
        "loops": _loop_summary(loops, n_rays),
    }


def write_loop_study(
    arms: list[dict], out, *, episodes: int, traces: int, progress: bool = True
) -> dict:
    """Run :func:`loop_study` on every seed of every arm (``{"id", "algo", "folder", "run"}``,
    as ``uavmj arms``) and write ``out/loops.json`` and ``out/loops.png``."""
    from uavmj.agents.policy import load_policy  # torch: keep the CLI fast

    out = Path(out)
    todo = [
        (a, s, d) for a in arms for s, d in sorted(arm_seeds(a["folder"], a.get("run")).items())
    ]
    bar = tqdm(total=len(todo), desc="loops", unit="seed", disable=not progress)
    per_arm: dict[str, list[dict]] = {}
    for arm, seed, run_dir in todo:
        policy = load_policy(run_dir / "policy.pt", side="attacker")
        config, _ = flown_config(run_dir)
        study = loop_study(
            policy, episodes=episodes, seed=RESULTS_SEED, max_traces=traces, config=config
        )
        study["seed"] = seed
        per_arm.setdefault(arm["id"], []).append(study)
        bar.update()
    bar.close()
    rows = []
    for arm in arms:
        studies = per_arm[arm["id"]]
        rows.append(
            {
                "id": arm["id"],
                "algo": arm["algo"],
                **_merge(studies),
                "per_seed": [{k: v for k, v in s.items() if k != "traces"} for s in studies],
            }
        )
    result = {"results_seed": RESULTS_SEED, "near_km": NEAR_KM, "away_km": AWAY_KM, "arms": rows}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "loops.json", result)
    _plot(per_arm, out / "loops.png", Config())
    return result


def _plot(per_arm: dict[str, list[dict]], path, config: Config, per_row: int = 4) -> None:
    """A row of lost episodes per arm: obstacles, target, path, loops in red."""
    import matplotlib  # matplotlib is slow to import: only for the figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only for the figure

    fig, axes = plt.subplots(
        len(per_arm), per_row, figsize=(3.2 * per_row, 3.0 * len(per_arm)), squeeze=False
    )
    for row, (arm_id, studies) in zip(axes, per_arm.items(), strict=True):
        traces = [t for s in studies for t in s["traces"]][:per_row]
        for k, ax in enumerate(row):
            ax.set_xticks([]), ax.set_yticks([])
            if k == 0:
                ax.set_ylabel(arm_id)
            if k >= len(traces):
                ax.axis("off")
                continue
            t = traces[k]
            for x, y, r in t.obstacles:
                ax.add_patch(plt.Circle((x, y), r, color="0.6"))
            ax.add_patch(plt.Circle(tuple(t.target), t.target_radius, color="tab:green", alpha=0.4))
            ax.plot(t.xy[:, 0], t.xy[:, 1], lw=0.8, color="tab:blue")
            for lp in t.loops:
                seg = t.xy[lp["start"] : lp["end"] + 1]
                ax.plot(seg[:, 0], seg[:, 1], lw=1.2, color="tab:red")
            ax.set_title(f"episode {t.episode}: {t.outcome}", fontsize=8)
            ax.set_aspect("equal")
            ax.set_xlim(config.arena.x_min_km, config.arena.x_max_km)
            ax.set_ylim(config.arena.y_min_km, config.arena.y_max_km)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=80))
    plt.close(fig)
