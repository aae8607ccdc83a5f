"""Convergence study of the dynamic model's physics substep ``sim.sim_dt_s``; picks the default.

    python -m uavmj.benchmarks.bench_substeps [--episodes N] [--candidates 0.05,0.1,...]
        [--json PATH] [--md PATH] [--quick]

A reference run with ``sim_dt_s = 0.0125`` (80 substeps per 1-s control step) is computed once;
each candidate ``sim_dt_s`` (it must divide ``sim.ctrl_dt_s`` into a whole number of substeps:
:class:`~uavmj.sim.config.SimConfig` rejects anything else) is compared with it on:

(a) trajectories: one UAV in free flight, same start and the same command sequences as the
    reference (``uniform``: a fresh uniform action in [-1, 1]^2 every step; ``held``: +-1 actions
    held for 10 steps, i.e. speed and turn rate at their limits; the generators of
    :mod:`benchmarks.bench_models`), both UAVs; the max and the mean over time of the position
    gap to the reference, as % of the reference path length, per sequence;
(b) outcomes: ``--episodes`` stage-1 episodes of the scripted optimal-ray attacker through
    :func:`uavmj.batch.run_episodes` on the same layouts (``seed``), outcome codes compared
    episode by episode (% agreeing);
(c) throughput: env-steps/s of that dynamic run, and of a kinematic run of the same episodes made
    right after it (so both see the same machine load), and the ratio dynamic / kinematic.

A candidate passes when it stays stable (finite positions, no MuJoCo divergence), its worst
trajectory gap (max over time, worst over sequences, UAVs and both command kinds) is at most
``--traj-tol-pct`` (0.5%) and its outcome agreement is at least ``--agree-tol-pct`` (99.5%).
The chosen default is the largest passing ``sim_dt_s``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from uavmj.batch import run_episodes
from uavmj.benchmarks.bench_models import UAVS, _actions, _fly
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.config import Config, ConfigError, replace
from uavmj.tasks.heuristics import optimal_heading_attacker

REFERENCE_DT_S = 0.0125
CANDIDATES_DT_S = (0.025, 0.05, 0.1, 0.125, 0.2, 0.25, 0.5)
PROFILES = ("uniform", "held")
TRAJ_TOL_PCT = 0.5
AGREE_TOL_PCT = 99.5
#: a position farther than this from the start (km) counts as an exploded state
EXPLODE_KM = 1e4


def with_dt(config: Config, sim_dt_s: float) -> Config:
    """``config`` with ``sim.sim_dt_s`` set (raises :class:`ConfigError` if it does not divide
    ``sim.ctrl_dt_s`` into a whole number of substeps)."""
    return replace(config, sim={"sim_dt_s": float(sim_dt_s)})


def fly(
    config: Config, model: str, uav: str, heading0_rad: float, actions: np.ndarray
) -> tuple[np.ndarray, str | None]:
    """Positions ``(steps + 1, 2)`` in km of one free-flying UAV, and why it failed (or None).

    A MuJoCo divergence (an exception from the step), a non-finite position or one farther than
    :data:`EXPLODE_KM` from the start is reported, not raised; the positions are then NaN.
    """
    nan = np.full((len(actions) + 1, 2), np.nan)
    try:
        pos = _fly(config, model, uav, heading0_rad, actions)
    except Exception as exc:  # noqa: BLE001 - dm_control's PhysicsError and MuJoCo errors
        return nan, f"{type(exc).__name__}: {str(exc).splitlines()[0][:120]}"
    if not np.isfinite(pos).all():
        return nan, "non-finite position"
    if np.abs(pos - pos[0]).max() > EXPLODE_KM:
        return nan, f"position beyond {EXPLODE_KM:g} km"
    return pos, None


def _gap_row(ref: np.ndarray, pos: np.ndarray) -> dict[str, float]:
    path = float(np.sum(np.hypot(*np.diff(ref, axis=0).T)))
    gap = np.hypot(*(pos - ref).T)
    if not np.isfinite(gap).all():
        return {"path_km": path, "gap_max_pct": math.inf, "gap_mean_pct": math.inf}
    return {
        "path_km": path,
        "gap_max_pct": 100.0 * float(gap.max()) / path,
        "gap_mean_pct": 100.0 * float(gap.mean()) / path,
    }


def trajectory_gaps(
    config: Config,
    candidates: Sequence[float],
    *,
    reference_dt_s: float = REFERENCE_DT_S,
    sequences: int = 20,
    steps: int = 100,
    seed: int = 0,
) -> dict[float, dict[str, Any]]:
    """(a) Per candidate ``sim_dt_s``: position gap to the reference, % of path length.

    Returns ``{dt: {"profiles": {"uniform/attacker": {...}, ...}, "worst_max_pct",
    "mean_mean_pct", "vs_eq3_worst_max_pct", "failures"}}``; ``profiles`` entries hold the worst
    (over sequences) max gap and the mean (over sequences) of the time-mean gap. The candidate's
    gap to the kinematic model (paper eq. 3) is given for context.
    """
    ref_cfg = with_dt(config, reference_dt_s)
    cfgs = {dt: with_dt(config, dt) for dt in candidates}
    rows: dict[float, dict[str, list[dict]]] = {dt: {} for dt in candidates}
    eq3: dict[float, list[float]] = {dt: [] for dt in candidates}
    failures: dict[float, list[str]] = {dt: [] for dt in candidates}
    for profile in PROFILES:
        for uav in UAVS:
            key = f"{profile}/{uav}"
            for dt in candidates:
                rows[dt][key] = []
            for r in range(sequences):
                rng = np.random.default_rng([seed, r, profile == "held"])
                heading0 = float(rng.uniform(0, 2 * math.pi))
                acts = _actions(profile, rng, steps)
                ref, why = fly(ref_cfg, "dynamic", uav, heading0, acts)
                if why:
                    raise RuntimeError(f"the reference sim_dt_s = {reference_dt_s} failed: {why}")
                kin, _ = fly(ref_cfg, "kinematic", uav, heading0, acts)
                for dt in candidates:
                    pos, why = fly(cfgs[dt], "dynamic", uav, heading0, acts)
                    if why:
                        failures[dt].append(f"{key} sequence {r}: {why}")
                    rows[dt][key].append(_gap_row(ref, pos))
                    eq3[dt].append(_gap_row(kin, pos)["gap_max_pct"])
    out: dict[float, dict[str, Any]] = {}
    for dt in candidates:
        profiles = {
            key: {
                "worst_max_pct": max(x["gap_max_pct"] for x in rs),
                "mean_max_pct": statistics.fmean(x["gap_max_pct"] for x in rs),
                "mean_mean_pct": statistics.fmean(x["gap_mean_pct"] for x in rs),
            }
            for key, rs in rows[dt].items()
        }
        out[dt] = {
            "profiles": profiles,
            "worst_max_pct": max(p["worst_max_pct"] for p in profiles.values()),
            "mean_mean_pct": statistics.fmean(p["mean_mean_pct"] for p in profiles.values()),
            "vs_eq3_worst_max_pct": max(eq3[dt]),
            "failures": failures[dt],
        }
    return out


def _episodes(config: Config, model: str, episodes: int, seed: int) -> dict[str, Any]:
    res = run_episodes(
        "stage1",
        optimal_heading_attacker(config),
        episodes,
        model=model,
        config=config,
        seed=seed,
        progress=False,
    )
    return {
        "codes": np.asarray(res["outcome_codes"]),
        "lengths": np.asarray(res["lengths"]),
        "env_steps": int(res["env_steps"]),
        "wall_s": float(res["wall_seconds"]),
        "env_steps_per_s": float(res["env_steps_per_s"]),
        "outcomes": {k: int(v) for k, v in res["outcomes"].items()},
    }


def _compare(ref: dict, run: dict) -> dict[str, Any]:
    codes, ref_codes = run["codes"], ref["codes"]
    valid = bool(((codes >= 0) & (codes < len(ref["outcomes"]))).all())
    same_len = run["lengths"] == ref["lengths"]
    return {
        "agree_pct": 100.0 * float(np.mean(codes == ref_codes)),
        "disagreeing": int(np.sum(codes != ref_codes)),
        "same_length_pct": 100.0 * float(np.mean(same_len)),
        "mean_abs_length_diff_steps": float(np.mean(np.abs(run["lengths"] - ref["lengths"]))),
        "all_codes_valid": valid,
    }


def outcome_study(
    config: Config,
    candidates: Sequence[float],
    *,
    reference_dt_s: float = REFERENCE_DT_S,
    episodes: int = 10_000,
    seed: int = 0,
    throughput: bool = True,
    log: Any = None,
) -> dict[str, Any]:
    """(b) and (c): outcome agreement with the reference and env-steps/s per ``sim_dt_s``.

    Returns ``{"reference": {...}, "candidates": {dt: {...}}, "kinematic_vs_reference": {...}}``.
    A run that raises is recorded as failing (``error``), not propagated. With ``throughput``
    a kinematic run of the same episodes follows each dynamic run (``kinematic_steps_per_s``,
    ``ratio_dynamic_over_kinematic``).
    """

    def say(msg: str) -> None:
        if log:
            log(msg)

    def one(dt: float) -> dict[str, Any]:
        cfg = with_dt(config, dt)
        t0 = time.perf_counter()
        dyn = _episodes(cfg, "dynamic", episodes, seed)
        row: dict[str, Any] = {
            "n_substeps": cfg.sim.n_substeps,
            "dynamic_steps_per_s": dyn["env_steps_per_s"],
            "dynamic_env_steps": dyn["env_steps"],
            "dynamic_wall_s": dyn["wall_s"],
            "outcomes": dyn["outcomes"],
        }
        if throughput:
            kin = _episodes(cfg, "kinematic", episodes, seed)
            row["kinematic_steps_per_s"] = kin["env_steps_per_s"]
            row["ratio_dynamic_over_kinematic"] = dyn["env_steps_per_s"] / kin["env_steps_per_s"]
            row["_kinematic"] = kin
        say(f"  sim_dt_s = {dt:g}: {time.perf_counter() - t0:.0f} s")
        return row | {"_run": dyn}

    say(f"reference sim_dt_s = {reference_dt_s:g}, {episodes} episodes")
    ref = one(reference_dt_s)
    out: dict[str, Any] = {"reference": ref, "candidates": {}}
    if throughput:
        out["kinematic_vs_reference"] = _compare(ref["_run"], ref["_kinematic"])
    for dt in candidates:
        try:
            row = one(dt)
        except Exception as exc:  # noqa: BLE001 - an unstable substep must not end the study
            out["candidates"][dt] = {
                "n_substeps": with_dt(config, dt).sim.n_substeps,
                "error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}",
                "agree_pct": 0.0,
            }
            say(f"  sim_dt_s = {dt:g}: failed ({out['candidates'][dt]['error']})")
            continue
        row.update(_compare(ref["_run"], row["_run"]))
        out["candidates"][dt] = row
    for row in (ref, *out["candidates"].values()):
        row.pop("_run", None)
        row.pop("_kinematic", None)
    return out


def choose(
    traj: dict[float, dict],
    outcomes: dict[str, Any],
    *,
    traj_tol_pct: float = TRAJ_TOL_PCT,
    agree_tol_pct: float = AGREE_TOL_PCT,
) -> tuple[float | None, dict[float, dict[str, Any]]]:
    """The largest passing ``sim_dt_s`` (None if none passes) and the verdict per candidate."""
    verdict: dict[float, dict[str, Any]] = {}
    for dt, t in traj.items():
        o = outcomes["candidates"][dt]
        stable = not t["failures"] and "error" not in o and o.get("all_codes_valid", False)
        traj_ok = math.isfinite(t["worst_max_pct"]) and t["worst_max_pct"] <= traj_tol_pct
        agree_ok = o["agree_pct"] >= agree_tol_pct
        verdict[dt] = {
            "stable": stable,
            "trajectory_ok": traj_ok,
            "outcomes_ok": agree_ok,
            "passes": stable and traj_ok and agree_ok,
        }
    passing = [dt for dt, v in verdict.items() if v["passes"]]
    return (max(passing) if passing else None), verdict


def parse_candidates(text: str, ctrl_dt_s: float) -> list[float]:
    """Comma list of ``sim_dt_s`` -> sorted floats; each must divide ``ctrl_dt_s`` (s)."""
    out = []
    for part in text.split(","):
        if not part.strip():
            continue
        dt = float(part)
        n = ctrl_dt_s / dt
        if dt <= 0 or abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ConfigError(
                f"candidate sim_dt_s = {dt:g} does not divide sim.ctrl_dt_s = {ctrl_dt_s:g} "
                "into a whole number of substeps"
            )
        out.append(dt)
    return sorted(set(out))


def run_study(
    config: Config | None = None,
    candidates: Sequence[float] = CANDIDATES_DT_S,
    *,
    reference_dt_s: float = REFERENCE_DT_S,
    episodes: int = 10_000,
    sequences: int = 20,
    steps: int = 100,
    seed: int = 0,
    throughput: bool = True,
    traj_tol_pct: float = TRAJ_TOL_PCT,
    agree_tol_pct: float = AGREE_TOL_PCT,
    log: Any = None,
) -> dict[str, Any]:
    """The whole study: (a), (b), (c) and the choice; a JSON-ready dict (dt keys as strings)."""
    config = config or Config()
    candidates = sorted(float(c) for c in candidates)
    for dt in (reference_dt_s, *candidates):
        with_dt(config, dt)  # validate before spending time
    t0 = time.perf_counter()
    if log:
        log(f"trajectories: {sequences} sequences x {steps} steps x {len(PROFILES)} profiles")
    traj = trajectory_gaps(
        config,
        candidates,
        reference_dt_s=reference_dt_s,
        sequences=sequences,
        steps=steps,
        seed=seed,
    )
    outcomes = outcome_study(
        config,
        candidates,
        reference_dt_s=reference_dt_s,
        episodes=episodes,
        seed=seed,
        throughput=throughput,
        log=log,
    )
    chosen, verdict = choose(traj, outcomes, traj_tol_pct=traj_tol_pct, agree_tol_pct=agree_tol_pct)
    table = []
    for dt in candidates:
        o = outcomes["candidates"][dt]
        t = traj[dt]
        table.append(
            {
                "sim_dt_s": dt,
                "n_substeps": o["n_substeps"],
                "traj_worst_max_pct": t["worst_max_pct"],
                "traj_uniform_worst_max_pct": max(
                    t["profiles"][f"uniform/{u}"]["worst_max_pct"] for u in UAVS
                ),
                "traj_held_worst_max_pct": max(
                    t["profiles"][f"held/{u}"]["worst_max_pct"] for u in UAVS
                ),
                "traj_mean_mean_pct": t["mean_mean_pct"],
                "vs_eq3_worst_max_pct": t["vs_eq3_worst_max_pct"],
                "agree_pct": o["agree_pct"],
                "disagreeing": o.get("disagreeing"),
                "dynamic_steps_per_s": o.get("dynamic_steps_per_s"),
                "kinematic_steps_per_s": o.get("kinematic_steps_per_s"),
                "ratio_dynamic_over_kinematic": o.get("ratio_dynamic_over_kinematic"),
                **verdict[dt],
            }
        )
    return {
        "env": {
            "mujoco": mujoco.__version__,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "integrator": "implicitfast",
            "ctrl_dt_s": config.sim.ctrl_dt_s,
            "config_default_sim_dt_s": config.sim.sim_dt_s,
        },
        "settings": {
            "reference_dt_s": reference_dt_s,
            "reference_n_substeps": with_dt(config, reference_dt_s).sim.n_substeps,
            "candidates_dt_s": candidates,
            "episodes": episodes,
            "sequences": sequences,
            "steps": steps,
            "seed": seed,
            "traj_tol_pct": traj_tol_pct,
            "agree_tol_pct": agree_tol_pct,
        },
        "table": table,
        "chosen_sim_dt_s": chosen,
        "chosen_n_substeps": None if chosen is None else with_dt(config, chosen).sim.n_substeps,
        "all_smaller_pass": None
        if chosen is None
        else all(v["passes"] for dt, v in verdict.items() if dt <= chosen),
        "trajectories": {f"{dt:g}": traj[dt] for dt in candidates},
        "outcomes": {
            "reference": outcomes["reference"],
            "kinematic_vs_reference": outcomes.get("kinematic_vs_reference"),
            "candidates": {f"{dt:g}": o for dt, o in outcomes["candidates"].items()},
        },
        "wall_s": time.perf_counter() - t0,
    }


def _num(x: float | None, fmt: str) -> str:
    if x is None:
        return "-"
    if not math.isfinite(x):
        return "unstable"
    return format(x, fmt)


def to_markdown(study: dict[str, Any]) -> str:
    """The study's table and choice as Markdown."""
    s, env = study["settings"], study["env"]
    ref = study["outcomes"]["reference"]
    lines = [
        "# Dynamic model: convergence in the physics substep `sim.sim_dt_s`",
        "",
        f"Reference: `sim_dt_s = {s['reference_dt_s']:g}` ({s['reference_n_substeps']} substeps "
        f"per {env['ctrl_dt_s']:g}-s control step), integrator {env['integrator']}, MuJoCo "
        f"{env['mujoco']}, {env['cpus']} CPUs (shared with other jobs: throughput is indicative; "
        "the kinematic run is made right after each dynamic run and the ratio is paired).",
        "",
        f"* trajectories: {s['sequences']} command sequences x {s['steps']} steps per command "
        "kind (uniform random, limit-held) and UAV, same start and commands as the reference; "
        "gap = distance to the reference position, % of the reference path length;",
        f"* outcomes: {s['episodes']} stage-1 episodes, scripted optimal-ray attacker, layouts "
        f"of `seed={s['seed']}`, compared episode by episode;",
        f"* pass: stable, worst max gap <= {s['traj_tol_pct']:g}% (both kinds), agreement >= "
        f"{s['agree_tol_pct']:g}%.",
        "",
        "| sim_dt_s | substeps | uniform: worst max gap | held: worst max gap | mean gap "
        "| gap to eq. 3 (worst) | outcomes agree | dynamic steps/s | kinematic steps/s "
        "| dyn/kin | passes |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    if ref.get("kinematic_steps_per_s"):
        lines.append(
            f"| {s['reference_dt_s']:g} (ref) | {s['reference_n_substeps']} | 0 | 0 | 0 | - "
            f"| 100% | {ref['dynamic_steps_per_s']:,.0f} | {ref['kinematic_steps_per_s']:,.0f} "
            f"| {ref['ratio_dynamic_over_kinematic']:.3f} | - |"
        )
    for r in study["table"]:
        why = "yes" if r["passes"] else "no" + ("" if r["stable"] else " (unstable)")
        agree = _num(r["agree_pct"], ".2f") + "%"
        if r.get("disagreeing") is not None:
            agree += f" ({r['disagreeing']} differ)"
        lines.append(
            f"| {r['sim_dt_s']:g} | {r['n_substeps']} "
            f"| {_num(r['traj_uniform_worst_max_pct'], '.3f')}% "
            f"| {_num(r['traj_held_worst_max_pct'], '.3f')}% "
            f"| {_num(r['traj_mean_mean_pct'], '.3f')}% "
            f"| {_num(r['vs_eq3_worst_max_pct'], '.2f')}% | {agree} "
            f"| {_num(r['dynamic_steps_per_s'], ',.0f')} "
            f"| {_num(r['kinematic_steps_per_s'], ',.0f')} "
            f"| {_num(r['ratio_dynamic_over_kinematic'], '.3f')} | {why} |"
        )
    kv = study["outcomes"].get("kinematic_vs_reference")
    lines.append("")
    if kv:
        lines.append(
            f"For context, the kinematic model (eq. 3) agrees with the reference's outcome on "
            f"{kv['agree_pct']:.2f}% of the episodes."
        )
    chosen = study["chosen_sim_dt_s"]
    if chosen is None:
        lines.append("**No candidate passes.**")
    else:
        lines.append(
            f"**Chosen default: `sim_dt_s = {chosen:g}` ({study['chosen_n_substeps']} substeps "
            f"per control step)**, the largest passing candidate"
            + ("." if study["all_smaller_pass"] else "; some smaller candidate fails.")
        )
    fails = {k: v["failures"] for k, v in study["trajectories"].items() if v["failures"]}
    for k, f in fails.items():
        lines.append(f"* sim_dt_s = {k}: {len(f)} unstable sequences, e.g. {f[0]}")
    for k, o in study["outcomes"]["candidates"].items():
        if "error" in o:
            lines.append(f"* sim_dt_s = {k}: episodes failed: {o['error']}")
    lines.append("")
    lines.append(f"Study wall time: {study['wall_s']:.0f} s.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m uavmj.benchmarks.bench_substeps", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--episodes", type=int, default=None, help="stage-1 episodes (10000)")
    parser.add_argument("--sequences", type=int, default=None, help="command sequences (20)")
    parser.add_argument("--steps", type=int, default=100, help="control steps per sequence")
    parser.add_argument(
        "--candidates",
        default=",".join(f"{c:g}" for c in CANDIDATES_DT_S),
        help="comma list of sim_dt_s in s (each must divide sim.ctrl_dt_s)",
    )
    parser.add_argument("--reference", type=float, default=REFERENCE_DT_S, help="sim_dt_s, s")
    parser.add_argument("--seed", type=int, default=0, help="layouts and command sequences")
    parser.add_argument("--traj-tol-pct", type=float, default=TRAJ_TOL_PCT)
    parser.add_argument("--agree-tol-pct", type=float, default=AGREE_TOL_PCT)
    parser.add_argument("--quick", action="store_true", help="small run: 500 episodes, 4 sequences")
    parser.add_argument("--json", type=Path, metavar="PATH", help="write the figures here")
    parser.add_argument("--md", type=Path, metavar="PATH", help="write the Markdown table here")
    args = parser.parse_args(argv)
    episodes = args.episodes or (500 if args.quick else 10_000)
    sequences = args.sequences or (4 if args.quick else 20)
    config = Config()
    candidates = parse_candidates(args.candidates, config.sim.ctrl_dt_s)
    study = run_study(
        config,
        candidates,
        reference_dt_s=args.reference,
        episodes=episodes,
        sequences=sequences,
        steps=args.steps,
        seed=args.seed,
        traj_tol_pct=args.traj_tol_pct,
        agree_tol_pct=args.agree_tol_pct,
        log=lambda m: print(m, file=sys.stderr, flush=True),
    )
    md = to_markdown(study)
    print(md)
    if args.json:
        atomic_write_json(args.json, study)
        print(f"wrote {args.json}")
    if args.md:
        atomic_write_text(args.md, md)
        print(f"wrote {args.md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
