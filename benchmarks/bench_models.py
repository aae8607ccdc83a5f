"""Cost of one control step of the kinematic and the dynamic UAV model, and their position gap.

    python -m benchmarks.bench_models [--steps N] [--runs R] [--json PATH]

Prints side by side, in one run on one machine:

* microseconds per 1-s control step through :class:`~uavmj.sim.physics.UavPhysics`
  (``set_action`` for each flying UAV + ``physics.step(n_substeps)``, which includes the
  rangefinders), with one and with two UAVs flying, and the dynamic / kinematic ratio;
* for reference, the raw pieces: ``kinematic_step`` on scalars (one UAV), ``mj_step`` with
  ``n_substeps`` steps, and ``mj_kinematics + mj_sensorPos`` (the sensor refresh);
* the dynamic model's position gap to the kinematic model (paper eq. 3) over ``--runs`` runs of
  100 steps from the same start under the same random commands: max over the run and final, as
  % of the kinematic path length. Two command profiles: ``uniform`` (a fresh uniform action in
  [-1, 1]^2 every step) and ``held`` (full +-1 actions held for 10 steps, which keeps speed and
  turn rate at their limits). Both models are also compared with the continuous unicycle (eq. 3's
  ODE integrated finely), which shows how much of the gap is eq. 3's own discretisation.

Timings interleave the two models in blocks and report the fastest block (least disturbed by
other processes on a shared machine) and the median block.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.config import Config
from uavmj.sim.models import kinematic_step
from uavmj.sim.physics import UavPhysics, make_physics

UAVS = ("attacker", "defender")
START = (50.0, 40.0)


def _physics(config: Config, model: str, flying: tuple[str, ...]) -> UavPhysics:
    p = make_physics(config, model=model)
    radii = p.radii_km
    with p.reset_context():
        # Free flight: obstacles far outside the arena, the UAVs in the middle.
        p.set_obstacles(
            np.column_stack([np.full(len(radii), 50.0), np.full(len(radii), -500.0), radii])
        )
        p.set_active(flying)
        for k, uav in enumerate(flying):
            v0 = 0.5 * config.uav(uav).max_speed_kmps
            p.set_pose(uav, START[0] + 10 * k, START[1], 0.3 + k, v0)
    return p


def _time_blocks(fns: dict, steps: int, blocks: int) -> dict[str, dict[str, float]]:
    """Call each fn ``steps`` times per block, blocks interleaved; µs per call."""
    per_block: dict[str, list[float]] = {name: [] for name in fns}
    for fn in fns.values():  # warm up
        for _ in range(max(10, steps // 20)):
            fn()
    for _ in range(blocks):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                fn()
            per_block[name].append((time.perf_counter() - t0) / steps * 1e6)
    return {
        name: {"best_us": min(v), "median_us": statistics.median(v)}
        for name, v in per_block.items()
    }


def time_models(config: Config, steps: int, blocks: int, seed: int) -> dict:
    n_sub = config.sim.n_substeps
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (4096, 2))
    fns = {}
    physics = {}
    for model in ("kinematic", "dynamic"):
        for flying in (("attacker",), UAVS):
            p = _physics(config, model, flying)
            key = f"{model}_{len(flying)}uav"
            physics[key] = p
            counter = [0]

            def step(p=p, flying=flying, counter=counter) -> None:
                i = counter[0] = (counter[0] + 1) % len(actions)
                for uav in flying:
                    p.set_action(uav, actions[i])
                p.step(n_sub)
                # Keep the UAVs in the arena: re-centre now and then (not timed separately).
                if i % 64 == 0:
                    for k, uav in enumerate(flying):
                        p.write_state(uav, START[0] + 10 * k, START[1], 0.3 + k, 0.17)

            fns[key] = step

    # Raw references.
    a = config.attacker
    state = [50.0, 40.0, 0.3, 0.17]

    def raw_kinematic() -> None:
        x, y, h, v = kinematic_step(
            *state,
            0.01,
            0.1,
            config.sim.ctrl_dt_s,
            a.max_speed_kmps,
            a.max_accel_kmps2,
            a.max_turn_rate_radps,
        )
        state[2], state[3] = float(h), float(v)

    raw = physics["dynamic_2uav"]
    m, d = raw.model.ptr, raw.data.ptr

    def raw_mj_step() -> None:
        mujoco.mj_step(m, d, n_sub)

    def raw_sensors() -> None:
        mujoco.mj_kinematics(m, d)
        mujoco.mj_sensorPos(m, d)

    fns["raw_kinematic_step"] = raw_kinematic
    fns[f"raw_mj_step_x{n_sub}"] = raw_mj_step
    fns["raw_kinematics_sensorpos"] = raw_sensors
    out = _time_blocks(fns, steps, blocks)
    for n in (1, 2):
        out[f"ratio_dynamic_over_kinematic_{n}uav"] = (
            out[f"dynamic_{n}uav"]["best_us"] / out[f"kinematic_{n}uav"]["best_us"]
        )
    return out


def _fly(config: Config, model: str, uav: str, heading0: float, actions: np.ndarray) -> np.ndarray:
    p = make_physics(config, model=model)
    radii = p.radii_km
    v0 = 0.5 * config.uav(uav).max_speed_kmps
    with p.reset_context():
        p.set_obstacles(
            np.column_stack([np.full(len(radii), 50.0), np.full(len(radii), -500.0), radii])
        )
        p.set_active((uav,))
        p.set_pose(uav, *START, heading0, v0)
    pos = [p.position(uav)]
    for act in actions:
        p.set_action(uav, act)
        p.step(config.sim.n_substeps)
        pos.append(p.position(uav))
    return np.array(pos)


def _continuous(config: Config, uav: str, heading0: float, actions: np.ndarray, sub: int = 100):
    """The unicycle ODE of eq. 3 (speed clipped to [0, v_max]) by midpoint steps of dT / sub."""
    u = config.uav(uav)
    x, y, psi, v = *START, heading0, 0.5 * u.max_speed_kmps
    h = config.sim.ctrl_dt_s / sub
    out = [(x, y)]
    for u0, u1 in actions:
        acc = max(-1.0, min(1.0, u0)) * u.max_accel_kmps2
        w = max(-1.0, min(1.0, u1)) * u.max_turn_rate_radps
        for _ in range(sub):
            v2 = max(0.0, min(u.max_speed_kmps, v + acc * h))
            psi2 = psi + w * h
            x += 0.5 * (v + v2) * h * math.cos(0.5 * (psi + psi2))
            y += 0.5 * (v + v2) * h * math.sin(0.5 * (psi + psi2))
            v, psi = v2, psi2
        out.append((x, y))
    return np.array(out)


def _actions(profile: str, rng: np.random.Generator, n: int) -> np.ndarray:
    if profile == "uniform":
        return rng.uniform(-1.0, 1.0, (n, 2))
    return np.repeat(rng.choice([-1.0, 1.0], (math.ceil(n / 10), 2)), 10, axis=0)[:n]


def model_gap(config: Config, runs: int, steps: int, seed: int) -> dict:
    out: dict = {}
    for profile in ("uniform", "held"):
        for uav in UAVS:
            rows = []
            for r in range(runs):
                rng = np.random.default_rng([seed, r, profile == "held"])
                heading0 = float(rng.uniform(0, 2 * math.pi))
                acts = _actions(profile, rng, steps)
                pk = _fly(config, "kinematic", uav, heading0, acts)
                pd = _fly(config, "dynamic", uav, heading0, acts)
                pc = _continuous(config, uav, heading0, acts)
                path = float(np.sum(np.hypot(*np.diff(pk, axis=0).T)))
                gap = np.hypot(*(pk - pd).T)
                rows.append(
                    {
                        "path_km": path,
                        "gap_max_km": float(gap.max()),
                        "gap_final_km": float(gap[-1]),
                        "gap_max_pct": 100 * float(gap.max()) / path,
                        "gap_final_pct": 100 * float(gap[-1]) / path,
                        "dyn_vs_continuous_max_km": float(np.hypot(*(pd - pc).T).max()),
                        "kin_vs_continuous_max_km": float(np.hypot(*(pk - pc).T).max()),
                    }
                )
            out[f"{profile}/{uav}"] = {
                "runs": rows,
                "gap_max_pct_worst": max(r["gap_max_pct"] for r in rows),
                "gap_max_pct_mean": statistics.mean(r["gap_max_pct"] for r in rows),
                "gap_final_pct_mean": statistics.mean(r["gap_final_pct"] for r in rows),
                "gap_max_km_worst": max(r["gap_max_km"] for r in rows),
                "dyn_vs_continuous_max_km": max(r["dyn_vs_continuous_max_km"] for r in rows),
                "kin_vs_continuous_max_km": max(r["kin_vs_continuous_max_km"] for r in rows),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_models", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--steps", type=int, default=1000, help="timed control steps per block")
    parser.add_argument("--blocks", type=int, default=5, help="interleaved timing blocks")
    parser.add_argument("--runs", type=int, default=10, help="runs of the gap measurement")
    parser.add_argument("--gap-steps", type=int, default=100, help="control steps per gap run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the figures here")
    args = parser.parse_args(argv)

    config = Config()
    n_sub = config.sim.n_substeps
    env = {
        "mujoco": mujoco.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "n_substeps": n_sub,
        "sim_dt_s": config.sim.sim_dt_s,
        "n_rays": config.lidar.n_rays,
    }
    print(
        f"uavmj bench_models: mujoco {env['mujoco']}, python {env['python']}, {env['cpus']} CPUs, "
        f"{n_sub} substeps of {config.sim.sim_dt_s} s per 1-s control step, "
        f"{config.lidar.n_rays} rays per UAV"
    )
    timing = time_models(config, args.steps, args.blocks, args.seed)
    print(f"\nus per control step ({args.blocks} blocks of {args.steps}; best / median block)")
    print(f"  {'':34s} {'kinematic':>18s} {'dynamic':>18s} {'dyn/kin':>8s}")
    for n in (1, 2):
        k, d = timing[f"kinematic_{n}uav"], timing[f"dynamic_{n}uav"]
        label = f"UavPhysics, {n} UAV{'s' if n > 1 else ''} flying"
        print(
            f"  {label:34s} {k['best_us']:8.1f} / {k['median_us']:7.1f} "
            f"{d['best_us']:8.1f} / {d['median_us']:7.1f} "
            f"{timing[f'ratio_dynamic_over_kinematic_{n}uav']:7.2f}x"
        )
    for key, label in (
        ("raw_kinematic_step", "raw kinematic_step (1 UAV)"),
        (f"raw_mj_step_x{n_sub}", f"raw mj_step x{n_sub}"),
        ("raw_kinematics_sensorpos", "raw mj_kinematics + mj_sensorPos"),
    ):
        t = timing[key]
        print(f"  {label:34s} {t['best_us']:8.1f} / {t['median_us']:7.1f}")

    gap = model_gap(config, args.runs, args.gap_steps, args.seed)
    print(
        f"\ndynamic vs kinematic position gap, {args.runs} runs of {args.gap_steps} steps "
        "from the same start and commands (% of the kinematic path length)"
    )
    print(
        f"  {'profile/uav':20s} {'max: worst':>10s} {'mean':>6s} {'final: mean':>11s} "
        f"{'worst km':>8s} {'dyn-ODE km':>10s} {'kin-ODE km':>10s}"
    )
    for key, g in gap.items():
        print(
            f"  {key:20s} {g['gap_max_pct_worst']:9.2f}% {g['gap_max_pct_mean']:5.2f}% "
            f"{g['gap_final_pct_mean']:10.2f}% {g['gap_max_km_worst']:8.3f} "
            f"{g['dyn_vs_continuous_max_km']:10.3f} {g['kin_vs_continuous_max_km']:10.3f}"
        )
    print("  (dyn-ODE / kin-ODE: largest distance of each model from the continuous unicycle)")
    if args.json:
        atomic_write_json(
            args.json,
            {
                "env": env,
                "args": vars(args) | {"json": str(args.json)},
                "timing_us": timing,
                "gap": gap,
            },
        )
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
