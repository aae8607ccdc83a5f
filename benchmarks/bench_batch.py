"""Stage-1 Monte Carlo throughput: batched MuJoCo worlds against a NumPy reference and dm_control.

Every path plays the same episodes (the same layouts, the same scripted optimal-heading
attacker) and is timed in the same process, one after the other, so that the ratios compare
like with like on whatever machine runs them:

* ``numpy_reference``: :mod:`benchmarks.numpy_reference`, vectorised over all episodes at once;
* ``batch_kinematic`` / ``batch_dynamic``: :func:`uavmj.batch.run_episodes`;
* ``single_kinematic`` / ``single_dynamic``: the dm_control environment of
  :func:`uavmj.tasks.load`, one episode at a time in a Python loop, timed on a few episodes and
  extrapolated to all of them;
* ``ddpg_update``: one DDPG update of the Table 5 networks (batch 64, one torch thread).

Each path reports wall seconds, env-steps/s, CPU seconds per env-step (``time.process_time``:
the work done, all threads, whatever else loads the machine) and its peak resident memory.
"""

from __future__ import annotations

import os
import platform
import threading
import time
from typing import Any

import mujoco
import numpy as np

from uavmj.batch import episode_scenario, run_episodes
from uavmj.benchmarks.numpy_reference import run_stage1
from uavmj.sim.config import Config
from uavmj.tasks import load
from uavmj.tasks.heuristics import optimal_heading_attacker

try:
    import resource
except ImportError:  # pragma: no cover - not Unix
    resource = None

__all__ = [
    "PeakRSS",
    "bench_batch",
    "bench_ddpg",
    "bench_reference",
    "bench_single_env",
    "format_report",
    "make_layouts",
    "run_suite",
]


# ------------------------------------------------------------------------------- memory
def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):  # not Linux: the high-water mark so far
        if resource is None:  # pragma: no cover - not Unix either
            return 0
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class PeakRSS:
    """Context manager sampling the process's resident memory every ``interval`` seconds."""

    def __init__(self, interval: float = 0.005) -> None:
        self.interval = interval
        self.start = self.peak = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.peak = max(self.peak, _rss_bytes())

    def __enter__(self) -> PeakRSS:
        self.start = self.peak = _rss_bytes()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.peak = max(self.peak, _rss_bytes())

    def as_dict(self) -> dict[str, float]:
        return {
            "peak_rss_mb": self.peak / 2**20,
            "rss_increase_mb": (self.peak - self.start) / 2**20,
        }


def _timed(fn, *args, **kwargs) -> tuple[Any, dict[str, float]]:
    with PeakRSS() as mem:
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn(*args, **kwargs)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return out, {"wall_seconds": wall, "cpu_seconds": cpu, **mem.as_dict()}


# ------------------------------------------------------------------------------- paths
def make_layouts(config: Config, n: int, seed: int = 0) -> tuple[list, float]:
    """``n`` layouts of :func:`uavmj.batch.episode_scenario` and the seconds sampling took."""
    t0 = time.perf_counter()
    layouts = [episode_scenario(config, seed, k) for k in range(n)]
    return layouts, time.perf_counter() - t0


def _rates(res: dict, timing: dict) -> dict:
    steps = int(res["env_steps"])
    return {
        "episodes": int(res.get("n_episodes", len(res["outcome_codes"]))),
        "env_steps": steps,
        **timing,
        "env_steps_per_s": steps / timing["wall_seconds"],
        "cpu_us_per_env_step": timing["cpu_seconds"] / steps * 1e6,
        "outcomes": res["outcomes"],
    }


def bench_reference(config: Config, layouts: list) -> tuple[dict, np.ndarray]:
    """The vectorised NumPy stage 1 over every layout at once."""
    obstacles = np.stack([sc.sorted_obstacles() for sc in layouts])
    starts = np.array([[*_start(sc, config)] for sc in layouts])
    a, t, u, lid = config.arena, config.target, config.attacker, config.lidar
    res, timing = _timed(
        run_stage1,
        obstacles,
        starts,
        arena=(a.x_min_km, a.x_max_km, a.y_min_km, a.y_max_km),
        target=(t.x_km, t.y_km, t.radius_km),
        max_speed=u.max_speed_kmps,
        max_accel=u.max_accel_kmps2,
        max_turn=u.max_turn_rate_radps,
        lidar_range=u.lidar_range_km,
        n_rays=lid.n_rays,
        fov_deg=lid.fov_deg,
        dt=config.sim.ctrl_dt_s,
        max_steps=config.sim.max_steps,
        weights=(
            config.reward.w_distance,
            config.reward.w_lidar,
            config.reward.w_speed,
            config.reward.w_heading,
        ),
        collision_reward=config.reward.collision_reward,
        success_reward=config.reward.success_reward,
    )
    res["n_episodes"] = len(layouts)
    return _rates(res, timing), res["outcome_codes"]


def _start(sc, config: Config) -> tuple[float, float, float, float]:
    s = sc.start("attacker", config)
    return s.x, s.y, s.heading, s.speed


def bench_batch(
    config: Config,
    layouts: list,
    model: str,
    *,
    workers: int | None = None,
    nthread: int | None = None,
    rays: str = "ray",
    batch_size: int | None = None,
) -> tuple[dict, np.ndarray]:
    """:func:`uavmj.batch.run_episodes` of stage 1 with the scripted attacker."""
    res, timing = _timed(
        run_episodes,
        "stage1",
        optimal_heading_attacker(config),
        len(layouts),
        model=model,
        config=config,
        scenarios=layouts,
        batch_size=batch_size,
        progress=False,
        workers=workers,
        nthread=nthread,
        rays=rays,
    )
    out = _rates(res, timing)
    out.update(workers=res["workers"], batch_size=res["batch_size"], rays=rays)
    # where the workers' time went: MuJoCo's C calls (physics substeps, lidar) and the rest
    thread_seconds = res["workers"] * res["wall_seconds"]
    out["mujoco_seconds"] = res["mujoco_seconds"]
    out["mujoco_share"] = {k: v / thread_seconds for k, v in res["mujoco_seconds"].items()}
    return out, res["outcome_codes"]


def bench_single_env(config: Config, layouts: list, model: str, episodes: int) -> dict:
    """The dm_control environment stepped in Python, one episode after another."""
    pilot = optimal_heading_attacker(config)
    episodes = max(1, min(episodes, len(layouts)))

    def play() -> dict:
        env = load("stage1", model=model, config=config, scenario=layouts[:episodes])
        steps = 0
        outcomes: dict[str, int] = {}
        for _ in range(episodes):
            ts = env.reset()
            while not ts.last():
                ts = env.step(pilot(ts.observation["state"]))
                steps += 1
            outcomes[env.task.outcome] = outcomes.get(env.task.outcome, 0) + 1
        return {"env_steps": steps, "outcomes": outcomes, "n_episodes": episodes}

    res, timing = _timed(play)
    res["outcome_codes"] = np.zeros(episodes)
    return _rates(res, timing)


def bench_ddpg(seconds: float = 2.0, batch: int = 64, obs_dim: int = 11, act_dim: int = 2) -> dict:
    """Updates/s of a plain DDPG update of the Table 5 networks on one torch thread.

    Actor ``[obs, 128, 64, act]`` (ReLU, tanh), critic ``[obs + act, 128, 64, 1]``, Adam with the
    paper's learning rates, gamma 0.95, a soft update (tau 0.01) of both targets every update:
    the per-update cost that bounds training time (docs/design.md §7).
    """
    import torch  # torch: slow to import, only this benchmark needs it
    from torch import nn  # torch: as above

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)

        def mlp(sizes):
            layers = []
            for i in range(len(sizes) - 1):
                layers.append(nn.Linear(sizes[i], sizes[i + 1]))
                if i < len(sizes) - 2:
                    layers.append(nn.ReLU())
            return nn.Sequential(*layers)

        actor, critic = mlp([obs_dim, 128, 64, act_dim]), mlp([obs_dim + act_dim, 128, 64, 1])
        actor_t, critic_t = mlp([obs_dim, 128, 64, act_dim]), mlp([obs_dim + act_dim, 128, 64, 1])
        actor_t.load_state_dict(actor.state_dict())
        critic_t.load_state_dict(critic.state_dict())
        opt_a = torch.optim.Adam(actor.parameters(), lr=1e-5)
        opt_c = torch.optim.Adam(critic.parameters(), lr=1e-4)
        gamma, tau = 0.95, 0.01
        n = 4096
        obs, obs2 = torch.rand(n, obs_dim), torch.rand(n, obs_dim)
        act = torch.rand(n, act_dim) * 2 - 1
        rew, done = torch.randn(n, 1), torch.zeros(n, 1)

        def update() -> None:
            idx = torch.randint(0, n, (batch,))
            o, a, r, o2, d = obs[idx], act[idx], rew[idx], obs2[idx], done[idx]
            with torch.no_grad():
                a2 = torch.tanh(actor_t(o2))
                y = r + gamma * (1 - d) * critic_t(torch.cat([o2, a2], -1))
            q = critic(torch.cat([o, a], -1))
            loss_c = ((q - y) ** 2).mean()
            opt_c.zero_grad()
            loss_c.backward()
            opt_c.step()
            loss_a = -critic(torch.cat([o, torch.tanh(actor(o))], -1)).mean()
            opt_a.zero_grad()
            loss_a.backward()
            opt_a.step()
            with torch.no_grad():
                for net, target in ((actor, actor_t), (critic, critic_t)):
                    for p, pt in zip(net.parameters(), target.parameters(), strict=True):
                        pt.mul_(1 - tau).add_(p, alpha=tau)

        for _ in range(20):  # warm-up
            update()
        count, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for _ in range(20):
                update()
            count += 20
        wall = time.perf_counter() - t0
    finally:
        torch.set_num_threads(threads)
    return {
        "updates": count,
        "wall_seconds": wall,
        "updates_per_s": count / wall,
        "ms_per_update": wall / count * 1e3,
        "batch": batch,
        "torch_threads": 1,
    }


# ------------------------------------------------------------------------------- suite
#: The batch's targets, as ratios of env-steps/s to the NumPy reference's (and a memory cap).
TARGETS = {"batch_kinematic": 1.0, "batch_dynamic": 0.25, "memory_mb": 4096}


def run_suite(
    n: int = 10_000,
    *,
    quick: bool = False,
    seed: int = 0,
    single_episodes: int | None = None,
    ddpg_seconds: float | None = None,
    workers: int | None = None,
    nthread: int | None = None,
    rays: str = "ray",
    models: tuple[str, ...] = ("kinematic", "dynamic"),
    repeat: int = 1,
    log=print,
) -> dict[str, Any]:
    """Every path on the same ``n`` layouts; returns the JSON-ready results."""
    config = Config()
    single_episodes = single_episodes if single_episodes is not None else (1 if quick else 3)
    ddpg_seconds = ddpg_seconds if ddpg_seconds is not None else (0.5 if quick else 3.0)
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        cpus = os.cpu_count() or 1
    results: dict[str, Any] = {
        "n_episodes": n,
        "task": "stage1",
        "policy": "scripted optimal-heading attacker",
        "machine": {
            "cpus": cpus,
            "platform": platform.platform(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "mujoco": mujoco.__version__,
            "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        },
        "paths": {},
        "repeat": repeat,
    }
    log(f"sampling {n} layouts ...")
    layouts, t_layouts = make_layouts(config, n, seed)
    results["layout_seconds"] = t_layouts
    paths = results["paths"]

    # The reference and the batch paths take turns, repeat times; each keeps its fastest run
    # (the one least disturbed by other processes), as every run computes the same episodes.
    def keep_fastest(key: str, run: dict) -> None:
        run["runs_seconds"] = paths.get(key, {}).get("runs_seconds", []) + [run["wall_seconds"]]
        if key not in paths or run["wall_seconds"] < paths[key]["wall_seconds"]:
            paths[key] = run
        else:
            paths[key]["runs_seconds"] = run["runs_seconds"]

    # Each round's batch runs over the reference run just before them: a paired ratio, less
    # exposed to the machine's speed drifting between rounds than the fastest runs' ratio.
    round_ratios: dict[str, list[float]] = {f"batch_{m}": [] for m in models}
    for r in range(repeat):
        tag = f" (run {r + 1} of {repeat})" if repeat > 1 else ""
        log(f"numpy reference{tag} ...")
        run, ref_codes = bench_reference(config, layouts)
        keep_fastest("numpy_reference", run)
        ref_round = run["env_steps_per_s"]
        for model in models:
            log(f"batch {model}{tag} ...")
            run, codes = bench_batch(
                config, layouts, model, workers=workers, nthread=nthread, rays=rays
            )
            keep_fastest(f"batch_{model}", run)
            round_ratios[f"batch_{model}"].append(run["env_steps_per_s"] / ref_round)
            if model == "kinematic":
                results["kinematic_outcome_agreement"] = float(np.mean(codes == ref_codes))
    for model in models:
        log(f"single env {model} ({single_episodes} episodes) ...")
        single = bench_single_env(config, layouts, model, single_episodes)
        batch_steps = paths.get(f"batch_{model}", paths["numpy_reference"])["env_steps"]
        single["extrapolated_seconds"] = batch_steps / single["env_steps_per_s"]
        paths[f"single_{model}"] = single
    log("ddpg update ...")
    results["ddpg_update"] = bench_ddpg(ddpg_seconds)

    ref_rate = paths["numpy_reference"]["env_steps_per_s"]
    ref_cpu = paths["numpy_reference"]["cpu_us_per_env_step"]
    for p in paths.values():
        p["ratio_to_numpy"] = p["env_steps_per_s"] / ref_rate
        # work ratio: NumPy CPU time per env-step / this path's (all its threads together)
        p["cpu_work_ratio_to_numpy"] = ref_cpu / p["cpu_us_per_env_step"]
    peak = max(p["peak_rss_mb"] for k, p in paths.items() if k.startswith("batch_"))
    results["round_ratios"] = round_ratios
    results["targets"] = {
        name: {
            "target_ratio": TARGETS[name],
            "ratio": paths[name]["ratio_to_numpy"],
            "median_round_ratio": float(np.median(round_ratios[name])),
            "met": paths[name]["ratio_to_numpy"] >= TARGETS[name],
        }
        for name in ("batch_kinematic", "batch_dynamic")
        if name in paths
    }
    results["targets"]["memory"] = {
        "target_mb": TARGETS["memory_mb"],
        "peak_rss_mb": peak,
        "met": peak < TARGETS["memory_mb"],
    }
    results["machine"]["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return results


_LABELS = {
    "numpy_reference": "NumPy reference (kinematic, vectorised)",
    "batch_kinematic": "uavmj.batch kinematic (MuJoCo rays)",
    "batch_dynamic": f"uavmj.batch dynamic (MuJoCo, {Config().sim.n_substeps} substeps)",
    "single_kinematic": "dm_control single env, kinematic *",
    "single_dynamic": "dm_control single env, dynamic *",
}


def format_report(results: dict[str, Any]) -> str:
    """The side-by-side table of :func:`run_suite`'s results."""
    m = results["machine"]
    lines = [
        f"uavmj bench: {results['task']}, {results['policy']}, "
        f"{results['n_episodes']:,} episodes on the same layouts "
        f"(sampling them took {results['layout_seconds']:.1f} s, not counted)",
        f"machine: {m['cpus']} CPUs, numpy {m['numpy']}, mujoco {m['mujoco']}, load average "
        f"{m['loadavg_start'][0]:.1f} at start, {m['loadavg_end'][0]:.1f} at end"
        if m.get("loadavg_start")
        else f"machine: {m['cpus']} CPUs",
        "",
        f"{'path':<44}{'env-steps':>11}{'seconds':>10}{'env-steps/s':>13}"
        f"{'vs NumPy':>10}{'CPU us/step':>13}{'CPU vs NumPy':>14}{'peak RSS MB':>13}",
    ]
    for key, p in results["paths"].items():
        secs = p.get("extrapolated_seconds", p["wall_seconds"])
        lines.append(
            f"{_LABELS.get(key, key):<44}{p['env_steps']:>11,}{secs:>10.2f}"
            f"{p['env_steps_per_s']:>13,.0f}{p['ratio_to_numpy']:>9.2f}x"
            f"{p['cpu_us_per_env_step']:>13.2f}{p['cpu_work_ratio_to_numpy']:>13.2f}x"
            f"{p['peak_rss_mb']:>13.0f}"
        )
    singles = [p for k, p in results["paths"].items() if k.startswith("single_")]
    if singles:
        lines.append(
            f"* timed on {singles[0]['episodes']} episode(s), seconds extrapolated to all "
            "episodes' env-steps"
        )
    if results.get("repeat", 1) > 1:
        lines.append(
            f"NumPy and batch rows: fastest of {results['repeat']} interleaved runs "
            "(all runs' seconds in the JSON)"
        )
    lines.append(
        "vs NumPy: env-steps/s over the reference's (wall clock, this run); CPU vs NumPy: the "
        "reference's CPU time per env-step over the path's, all threads counted (the work ratio, "
        "robust to other load on the machine)"
    )
    for key, p in results["paths"].items():
        if "mujoco_share" in p:
            sh = p["mujoco_share"]
            rest = max(0.0, 1.0 - sh["physics"] - sh["rays"])
            lines.append(
                f"{_LABELS.get(key, key)}: of the worker threads' time, {100 * sh['physics']:.0f}% "
                f"in MuJoCo physics, {100 * sh['rays']:.0f}% in MuJoCo rays, {100 * rest:.0f}% "
                "the rest (numpy, policy, Python)"
            )
    if results.get("repeat", 1) > 1:
        for key, rr in results.get("round_ratios", {}).items():
            lines.append(
                f"{key} vs the NumPy run of the same round: "
                + ", ".join(f"{x:.2f}x" for x in rr)
                + f" (median {results['targets'][key]['median_round_ratio']:.2f}x)"
            )
    d = results["ddpg_update"]
    lines += [
        "",
        f"DDPG update (Table 5 networks, batch {d['batch']}, 1 torch thread): "
        f"{d['updates_per_s']:,.0f} updates/s ({d['ms_per_update']:.2f} ms each)",
    ]
    if "kinematic_outcome_agreement" in results:
        lines.append(
            "outcome agreement, batch kinematic vs NumPy reference: "
            f"{100 * results['kinematic_outcome_agreement']:.2f}% of episodes"
        )
    lines.append("")
    lines.append("targets (ratios measured in this run):")
    for name, t in results["targets"].items():
        if name == "memory":
            lines.append(
                f"  peak RSS of the batch runs < {t['target_mb']} MB: {t['peak_rss_mb']:.0f} MB"
                f" -> {'met' if t['met'] else 'NOT met'}"
            )
        else:
            rounds = (
                f" (per-round median {t['median_round_ratio']:.2f}x)"
                if results.get("repeat", 1) > 1
                else ""
            )
            lines.append(
                f"  {name} >= {t['target_ratio']:.2f}x NumPy: {t['ratio']:.2f}x{rounds}"
                f" -> {'met' if t['met'] else 'NOT met'}"
            )
    return "\n".join(lines)
