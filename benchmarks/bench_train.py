"""Training-update throughput: today's eager single-seed DDPG against the K-seed stack.

Every path does what the trainer does per env step once learning has started: draw a minibatch
of 64 from its replay buffer, one critic and one actor Adam step, and a soft update of both
targets every ``c = 10`` updates (Table 5 networks and hyperparameters, :class:`DDPGConfig`):

* ``eager``: :class:`uavmj.agents.ddpg.DDPG` on minibatches of a one-seed ``StackedReplay``;
* ``stacked K=..``: :class:`uavmj.agents.stacked.StackedDDPG` with
  :class:`~uavmj.agents.stacked.StackedReplay`, K seeds per update, with the fused or the foreach
  :class:`~uavmj.agents.stacked.SeedAdam`, on 1 or 2 torch threads; ``stagger``: every seed at
  another Adam step count and masked soft updates (the cost of exact per-seed starts, worst case);
* ``compiled K=16``: the same update written as one function (``torch.func.grad`` for both
  gradients, Adam in tensor ops) under ``torch.compile(fullgraph=True)``, its compile time
  counted separately. It lives here only, as a measurement: it has no ready mask, one Adam step
  count for all seeds, no MADDPG and no prior term, so ``agents/stacked.py`` does not use it
  (compiling just ``_critic_loss`` / ``_actor_loss`` there bought about 8%).

The figure is seed-updates/s (K updates per stacked call). The buffers hold random transitions
(capacity 20,000 per seed; sampling cost does not depend on the capacity). Other processes may
load the machine: every configuration is timed once per round, rounds interleave all of them,
and the median over rounds is reported.

End to end (``--end-to-end``): the trainer itself (:func:`uavmj.agents.training.train`, env,
noise, replay, updates, logs, checkpoints) on a 20-episode stage-1 run with learning from the
start (``learning_starts = 64``), for K = 1, 4, 16 seeds on 1 and 2 threads, kinematic and
dynamic, reported as seed-updates/s and seed env-steps/s beside :data:`OLD_TRAINER_UPDATES_PER_S`
(today's single-seed eager trainer before the K-seed trainer replaced it, measured the same way),
plus the estimated wall time of a 16-seed, 1500-episode paper-preset stage-1 run.

Measured here (2 shared cores, torch 2.13 CPU, 2026-12-15, ``--end-to-end``, one run each):
K=1 434, K=4 612, K=16 1509 seed-updates/s on 1 thread (1.12x, 1.58x, 3.90x the old trainer's
387); K=16 on 2 threads 1675 (4.33x); idle at the end barrier 50% of world-steps (K=4, K=16:
the seeds' 20-episode totals differ widely); dynamic model K=16, wall per env step against
kinematic: 0.98x (sim_dt_s 0.2), 1.07x (0.05). Targets 5x and 3,000 seed-updates/s: not met.

After the barriers were removed (checkpoints mid-episode, per-seed evaluations; 2026-12-15,
same machine under the load of another training run, one run): K=16 on 1 thread 1078
seed-updates/s, idle 50.3% of world-steps -- all of it now at the end of the run, where seeds
that finished their 20 episodes wait for the slowest (this benchmark has no evaluations and one
checkpoint interval, so the barriers it had were the end barrier too). A 20-episode run cannot
show the gain; runs with ``eval_every`` / many checkpoints, and long runs, do.

Later the same day, quiet machine (lead's run, ``--end-to-end --episodes 20``): K=16 on 1 thread
1543 seed-updates/s over the whole run (3.99x the old trainer), 2267 while all 16 seeds fly
(5.86x; the "all-seeds" column: updates until the first seed ends its last episode, over that
time), 2 threads 1442 / 2329; dynamic K=16 at sim_dt_s 0.2: 1345 / 2142, wall per env step
1.15x the kinematic run. 5x: met while all seeds fly, not over a 20-episode run whose tail
idles; 3,000 seed-updates/s: not met.

16 seeds as 2 processes of 8 (``bench_processes``, seeds 0-7 and 8-15, one thread each, same
machine): 2049 seed-updates/s over the whole run (5.29x), 3172 while all seeds fly (8.20x):
the best of the three layouts on 2 cores, and above 3,000 while all seeds fly.

``python -m uavmj.benchmarks.bench_train [--seconds S] [--rounds R] [--no-compile] [--json P]
[--end-to-end [--episodes N]]``
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from uavmj.agents.buffer import Batch
from uavmj.agents.ddpg import DDPG
from uavmj.agents.stacked import StackedDDPG, StackedReplay
from uavmj.agents.training import RunSpec, train
from uavmj.sim.config import Config, DDPGConfig, apply_overrides

__all__ = [
    "OLD_TRAINER_UPDATES_PER_S",
    "bench_compiled",
    "bench_eager",
    "bench_stacked",
    "bench_trainer",
    "main",
    "run_end_to_end",
    "run_suite",
]

OBS, ACT, CAPACITY = 11, 2, 20_000
KS = (1, 4, 8, 16, 32)
#: today's single-seed trainer (the eager DDPG loop over one dm_control env, replaced by the
#: K-seed trainer) end to end on the 20-episode stage-1 run of :func:`bench_trainer` (kinematic,
#: 1 thread, learning_starts 64, buffer 1e5): 1868 updates in 4.8 s wall = 387 updates/s,
#: 400 env-steps/s (second of two runs; the first, 8.4 s, paid the imports' warm-up). Measured
#: here (2 shared CPU cores, torch 2.13 CPU) on 2026-12-14 before its code was removed.
OLD_TRAINER_UPDATES_PER_S = 387.0


def _random_rows(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """``n`` random transitions ``(obs, action, reward, discount, next_obs)``."""
    return (
        rng.normal(size=(n, OBS)).astype(np.float32),
        rng.uniform(-1, 1, size=(n, ACT)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        (rng.uniform(size=n) > 0.01).astype(np.float32),
        rng.normal(size=(n, OBS)).astype(np.float32),
    )


def _timed(step, seconds: float, chunk: int = 10) -> tuple[float, float]:
    """Calls of ``step`` per wall second and per CPU second (``time.process_time``, all
    threads: what the work costs whatever else loads the machine), over about ``seconds``."""
    for _ in range(chunk):
        step()
    count, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        for _ in range(chunk):
            step()
        count += chunk
    return count / (time.perf_counter() - t0), count / max(time.process_time() - c0, 1e-9)


class _Threads:
    def __init__(self, n: int) -> None:
        self.n, self.old = n, torch.get_num_threads()

    def __enter__(self) -> None:
        torch.set_num_threads(self.n)

    def __exit__(self, *exc) -> None:
        torch.set_num_threads(self.old)


def make_eager(cfg: DDPGConfig):
    """An eager DDPG update step (sample, update, soft update every c) on a random buffer."""
    torch.manual_seed(0)
    agent = DDPG(OBS, ACT, cfg)
    buf = StackedReplay([0], CAPACITY, (OBS,), (ACT,), learning_starts=1)
    rows = _random_rows(np.random.default_rng(0), CAPACITY)
    for t in range(CAPACITY):
        buf.add(*(x[t][None] for x in rows))
    n = [0]

    def step() -> None:
        agent.update(Batch(*(t[0] for t in buf.sample(cfg.batch_size))))
        n[0] += 1
        if n[0] % cfg.target_update_every == 0:
            agent.update_targets()

    return step


def make_stacked(k: int, cfg: DDPGConfig, optimizer: str, staggered: bool = False):
    """A K-seed stacked update step on K random buffers.

    ``staggered``: every seed at another Adam step count (as if each buffer had filled at a
    different env step: the worst case, K runs for the fused kernel) and masked soft updates.
    """
    seeds = list(range(k))
    agent = StackedDDPG(seeds, OBS, ACT, cfg, optimizer=optimizer)
    buf = StackedReplay(seeds, CAPACITY, (OBS,), (ACT,))
    rows = _random_rows(np.random.default_rng(0), CAPACITY * k)
    packed = np.concatenate([np.reshape(x, (CAPACITY * k, -1)) for x in rows], axis=1)
    buf._data.copy_(torch.from_numpy(packed).view_as(buf._data))  # filled in one go
    buf._size[:] = CAPACITY
    if staggered:
        for opt in (agent.actor_opt, agent.critic_opt):
            opt.steps[:] = np.arange(k)
    n = [0]

    def step() -> None:
        ready = buf.ready
        agent.update(buf.sample(cfg.batch_size, ready), ready)
        n[0] += 1
        if n[0] % cfg.target_update_every == 0:
            agent.update_targets(ready if staggered else None)

    return step, agent, buf


def bench_eager(cfg: DDPGConfig, seconds: float, threads: int = 1) -> tuple[float, float]:
    """Eager single-seed updates per wall second and per CPU second."""
    with _Threads(threads):
        return _timed(make_eager(cfg), seconds)


def bench_stacked(
    k: int, cfg: DDPGConfig, seconds: float, threads: int, optimizer: str, staggered: bool = False
) -> tuple[float, float]:
    """Stacked seed-updates (K per call) per wall second and per CPU second."""
    with _Threads(threads):
        step, _, _ = make_stacked(k, cfg, optimizer, staggered)
        wall, cpu = _timed(step, seconds)
        return k * wall, k * cpu


# ------------------------------------------------------------------------------ torch.compile
def _compiled_step(agent: StackedDDPG, buf: StackedReplay):
    """The whole stacked update as one function for ``torch.compile(fullgraph=True)``."""
    cfg = agent.cfg
    b1, b2, eps = 0.9, 0.999, 1e-8

    def mlp(params, x):
        n = len(params) // 2
        for i in range(n):
            x = torch.baddbmm(params[n + i], x, params[i])
            if i < n - 1:
                x = torch.relu(x)
        return x

    def adam(p, g, m, v, step_size, bc2_sqrt):
        for pi, gi, mi, vi in zip(p, g, m, v, strict=True):
            mi.lerp_(gi, 1 - b1)
            vi.mul_(b2).addcmul_(gi, gi, value=1 - b2)
            pi.sub_(step_size * mi / (vi.sqrt() / bc2_sqrt + eps))

    def update(ap, cp, apt, cpt, am, av, cm, cv, obs, act, rew, disc, nobs, a_ss, c_ss, bc2):
        next_mu = torch.tanh(mlp(apt, nobs))
        next_q = mlp(cpt, torch.cat([nobs, next_mu], -1)).squeeze(-1)
        y = rew + cfg.gamma * disc * next_q

        def critic_loss(c):
            q = mlp(c, torch.cat([obs, act], -1)).squeeze(-1)
            return (q - y).square().mean(1).sum()

        adam(cp, torch.func.grad(critic_loss)(cp), cm, cv, c_ss, bc2)

        def actor_loss(a):
            mu = torch.tanh(mlp(a, obs))
            return -mlp(cp, torch.cat([obs, mu], -1)).squeeze(-1).mean(1).sum()

        adam(ap, torch.func.grad(actor_loss)(ap), am, av, a_ss, bc2)

    def plain(net):  # weights then biases, detached views sharing the parameters' storage
        return tuple(p.detach() for p in [*net.weights, *net.biases])

    nets = [plain(m) for m in (agent.actor, agent.critic, agent.actor_target, agent.critic_target)]
    opt = [tuple(x) for o in (agent.actor_opt, agent.critic_opt) for x in (o.exp_avg, o.exp_avg_sq)]
    am, av, cm, cv = opt
    compiled = torch.compile(update, fullgraph=True)
    t = [0]

    def step() -> None:
        t[0] += 1
        b = buf.sample(cfg.batch_size)
        shape = (agent.members, 1, 1)
        a_ss = torch.full(shape, cfg.actor_lr / (1 - b1 ** t[0]))
        c_ss = torch.full(shape, cfg.critic_lr / (1 - b1 ** t[0]))
        bc2 = torch.full(shape, (1 - b2 ** t[0]) ** 0.5)
        compiled(*nets[:2], *nets[2:], am, av, cm, cv, *b, a_ss, c_ss, bc2)
        if t[0] % cfg.target_update_every == 0:
            agent.update_targets()

    return step


def bench_compiled(k: int, cfg: DDPGConfig, seconds: float, rounds: int, threads: int = 1) -> dict:
    """Compile time, then rounds alternating the compiled update and the eager-mode stack
    (seed-updates per wall / CPU second, medians), or the error the compile raised."""
    with _Threads(threads):
        _, agent, buf = make_stacked(k, cfg, "fused")
        try:
            step = _compiled_step(agent, buf)
            t0 = time.perf_counter()
            step()  # compiles
            compile_s = time.perf_counter() - t0
        except Exception as e:  # noqa: BLE001 - reported, not hidden
            return {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"}
        plain, _, _ = make_stacked(k, cfg, "fused")
        runs: dict[str, list[tuple[float, float]]] = {"compiled": [], "eager-mode": []}
        for _ in range(rounds):
            runs["compiled"].append(_timed(step, seconds))
            runs["eager-mode"].append(_timed(plain, seconds))
    med = {
        name: [k * statistics.median(r[i] for r in v) for i in (0, 1)] for name, v in runs.items()
    }
    return {"compile_s": compile_s, "median": med}


# -------------------------------------------------------------------------------------- suite
def run_suite(
    seconds: float = 1.0, rounds: int = 3, compile_: bool = True, log=print
) -> dict[str, object]:
    """Every configuration once per round, interleaved; medians of seed-updates/s."""
    cfg = DDPGConfig()
    configs: list[tuple[str, object]] = [("eager t1", lambda: bench_eager(cfg, seconds, 1))]
    configs.append(("eager t2", lambda: bench_eager(cfg, seconds, 2)))
    for threads in (1, 2):
        for optimizer in ("fused", "foreach"):
            for k in KS:
                name = f"stacked K={k} t{threads} {optimizer}"
                configs.append(
                    (name, lambda k=k, t=threads, o=optimizer: bench_stacked(k, cfg, seconds, t, o))
                )
    for optimizer in ("fused", "foreach"):
        configs.append(
            (
                f"stacked K=16 t1 {optimizer} stagger",
                lambda o=optimizer: bench_stacked(16, cfg, seconds, 1, o, staggered=True),
            )
        )
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name, _ in configs}
    for r in range(rounds):
        for name, fn in configs:
            samples[name].append(fn())
            wall, cpu = samples[name][-1]
            log(f"round {r + 1}/{rounds}  {name:28s} {wall:7.0f}/s wall {cpu:7.0f}/CPU-s")
    out: dict[str, object] = {
        "torch": torch.__version__,
        "rounds": rounds,
        "seconds": seconds,
        "median": {n: statistics.median(w for w, _ in v) for n, v in samples.items()},
        "median_cpu": {n: statistics.median(c for _, c in v) for n, v in samples.items()},
        "samples": samples,
    }
    if compile_:
        out["compiled K=16 t1"] = bench_compiled(16, cfg, seconds, rounds, 1)
    return out


def format_report(res: dict) -> str:
    med, cpu = res["median"], res["median_cpu"]
    base, base_cpu = med["eager t1"], cpu["eager t1"]
    lines = [
        f"torch {res['torch']}; medians of {res['rounds']} interleaved rounds of "
        f"{res['seconds']:.1f} s; seed-updates per wall second and per CPU second",
        f"{'path':28s} {'wall/s':>7s} {'x eager':>7s} {'min..max':>13s} "
        f"{'/CPU-s':>7s} {'x eager':>7s}",
    ]
    for name, v in med.items():
        s = [w for w, _ in res["samples"][name]]
        lines.append(
            f"{name:28s} {v:7.0f} {v / base:7.2f} {min(s):6.0f}..{max(s):<6.0f} "
            f"{cpu[name]:7.0f} {cpu[name] / base_cpu:7.2f}"
        )
    if "compiled K=16 t1" in res:
        c = res["compiled K=16 t1"]
        if "error" in c:
            lines.append(f"compiled K=16 t1: failed: {c['error']}")
        else:
            (cw, cc), (pw, pc) = c["median"]["compiled"], c["median"]["eager-mode"]
            lines.append(
                f"compiled K=16 t1: compile {c['compile_s']:.1f} s; alternating rounds: compiled "
                f"{cw:.0f}/s wall {cc:.0f}/CPU-s, eager-mode stack {pw:.0f}/s wall "
                f"{pc:.0f}/CPU-s ({cw / pw:.2f}x wall, {cc / pc:.2f}x CPU)"
            )
    k16, k16c = med["stacked K=16 t1 fused"], cpu["stacked K=16 t1 fused"]
    lines.append(
        f"targets (16-seed stack, fused, 1 thread): >= 5x eager -> {k16 / base:.2f}x wall, "
        f"{k16c / base_cpu:.2f}x CPU; >= 3000 seed-updates/s -> {k16:.0f} wall, {k16c:.0f}/CPU-s"
    )
    return "\n".join(lines)


# --------------------------------------------------------------------------------- end to end
def bench_trainer(
    k: int,
    threads: int = 1,
    *,
    episodes: int = 20,
    overrides: tuple[str, ...] = (),
    first_seed: int = 0,
) -> dict[str, float]:
    """One K-seed stage-1 training run end to end in a temporary directory (``seed=first_seed``
    for K = 1, else seeds ``first_seed .. first_seed + K - 1``): wall seconds, seed-updates/s,
    seed env-steps/s."""
    cfg = apply_overrides(
        Config(),
        [f"ddpg.episodes={episodes}", "ddpg.learning_starts=64", "ddpg.buffer_size=100000"]
        + list(overrides),
    )
    with tempfile.TemporaryDirectory() as tmp:
        seeds = None if k == 1 else tuple(range(first_seed, first_seed + k))
        spec = RunSpec(
            "stage1",
            Path(tmp) / "run",
            cfg,
            seed=first_seed,
            seeds=seeds,
            threads=threads,
            progress=False,
        )
        t0 = time.perf_counter()
        r = train(spec)
        wall = time.perf_counter() - t0
        steady = _all_seeds_rate(Path(tmp) / "run", seeds)
    return {
        "wall_s": wall,
        "seed_updates": r.updates,
        "seed_env_steps": r.env_steps,
        "seed_updates_per_s": r.updates / wall,
        "seed_env_steps_per_s": r.env_steps / wall,
        "idle_fraction": r.idle_fraction,
        "steady_seed_updates_per_s": steady,
    }


def _bench_group(args: tuple[int, int, int]) -> dict[str, float]:
    k, episodes, first_seed = args
    return bench_trainer(k, 1, episodes=episodes, first_seed=first_seed)


def bench_processes(k: int, processes: int, episodes: int = 20) -> dict[str, float]:
    """K seeds as ``processes`` concurrent processes of K / processes seeds each (one torch
    thread each; what ``uavmj sweep`` does with one group per CPU). Rates are the sums of the
    processes' rates; the wall time is the slowest process's."""
    size = k // processes
    jobs = [(size, episodes, p * size) for p in range(processes)]
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        parts = pool.map(_bench_group, jobs)
    wall = max(r["wall_s"] for r in parts)
    steps = sum(r["seed_env_steps"] for r in parts)
    return {
        "wall_s": wall,
        "seed_updates": sum(r["seed_updates"] for r in parts),
        "seed_env_steps": steps,
        "seed_updates_per_s": sum(r["seed_updates"] for r in parts) / wall,
        "seed_env_steps_per_s": steps / wall,
        "idle_fraction": sum(r["idle_fraction"] * r["seed_env_steps"] for r in parts) / steps,
        "steady_seed_updates_per_s": sum(r["steady_seed_updates_per_s"] for r in parts),
    }


def _all_seeds_rate(out: Path, seeds: tuple[int, ...] | None) -> float:
    """Seed-updates/s while every seed still flies: from the per-seed ``episodes.csv`` logs
    (cumulative ``updates`` and ``wall_s``), the updates all seeds had made by the time the
    first seed ended its last episode, over that time. This leaves out the run's tail, where
    seeds that are done wait for the slowest (a 20-episode run's totals differ widely)."""
    logs = []
    for d in [out] if seeds is None else [out / f"seed_{i}" for i in seeds]:
        with open(d / "episodes.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        logs.append(
            (
                np.array([float(x["wall_s"]) for x in rows]),
                np.array([int(x["updates"]) for x in rows]),
            )
        )
    t_first = min(w[-1] for w, _ in logs)
    done = sum(int(u[np.searchsorted(w, t_first, side="right") - 1]) for w, u in logs)
    return done / t_first if t_first > 0 else math.nan


def run_end_to_end(episodes: int = 20, log=print) -> dict[str, object]:
    """The trainer end to end: K = 1, 4, 16 on 1 and 2 threads (kinematic), the dynamic model
    at sim_dt_s 0.2 and 0.05 against kinematic for K = 16, and the paper-run estimate."""
    runs: dict[str, dict[str, float]] = {}
    bench_trainer(1, episodes=2)  # warm-up: imports, first allocations
    plan = [(f"K={k} t{t} kinematic", k, t, ()) for t in (1, 2) for k in (1, 4, 16)]
    plan += [
        (f"K=16 t1 dynamic dt={dt}", 16, 1, ("sim.model='dynamic'", f"sim.sim_dt_s={dt}"))
        for dt in (0.2, 0.05)
    ]
    for name, k, t, ov in plan:
        runs[name] = bench_trainer(k, t, episodes=episodes, overrides=ov)
        r = runs[name]
        log(
            f"{name:28s} {r['wall_s']:6.1f} s  {r['seed_updates_per_s']:7.0f} seed-updates/s  "
            f"{r['seed_env_steps_per_s']:7.0f} seed-env-steps/s  idle {r['idle_fraction']:.1%}"
        )
    name = "K=16 as 2 processes of 8"
    runs[name] = bench_processes(16, 2, episodes)
    r = runs[name]
    log(
        f"{name:28s} {r['wall_s']:6.1f} s  {r['seed_updates_per_s']:7.0f} seed-updates/s  "
        f"{r['seed_env_steps_per_s']:7.0f} seed-env-steps/s  idle {r['idle_fraction']:.1%}"
    )
    # warm-up rate (no updates: the paper fills 1e5 transitions first) for the estimate
    warm = bench_trainer(16, 1, episodes=episodes, overrides=("ddpg.learning_starts=100000",))
    runs["K=16 t1 kinematic no updates"] = warm
    return {
        "episodes": episodes,
        "runs": runs,
        "old_trainer_updates_per_s": OLD_TRAINER_UPDATES_PER_S,
    }


def estimate_paper_run(res: dict, mean_length: float) -> float:
    """Hours of a 16-seed, 1500-episode paper-preset stage-1 run (kinematic, 1 thread) with
    episodes of ``mean_length`` steps: 1e5 warm-up steps per seed at the no-update rate, the rest
    at the learning rate (both measured in seed env-steps/s over the 16 seeds)."""
    runs = res["runs"]
    learn = runs["K=16 t1 kinematic"]["seed_env_steps_per_s"]
    warm = runs["K=16 t1 kinematic no updates"]["seed_env_steps_per_s"]
    per_seed = 1500 * mean_length
    warm_steps = min(100_000, per_seed)
    return 16 * (warm_steps / warm + (per_seed - warm_steps) / learn) / 3600


def format_end_to_end(res: dict) -> str:
    base = res["old_trainer_updates_per_s"]
    lines = [
        f"trainer end to end: {res['episodes']}-episode stage-1 runs, learning from step 64; "
        f"today's single-seed trainer (before): {base:.0f} updates/s",
        f"{'run':32s} {'wall s':>7s} {'seed-upd/s':>10s} {'x before':>8s} {'env-st/s':>9s} "
        f"{'idle':>6s} {'all-seeds upd/s':>15s} {'x before':>8s}",
    ]
    for name, r in res["runs"].items():
        steady = r.get("steady_seed_updates_per_s", math.nan)
        lines.append(
            f"{name:32s} {r['wall_s']:7.1f} {r['seed_updates_per_s']:10.0f} "
            f"{r['seed_updates_per_s'] / base:8.2f} {r['seed_env_steps_per_s']:9.0f} "
            f"{r['idle_fraction']:6.1%} {steady:15.0f} {steady / base:8.2f}"
        )
    lines.append(
        "all-seeds upd/s: the rate until the first seed ends its last episode (no run tail)"
    )
    runs = res["runs"]
    kin = runs["K=16 t1 kinematic"]
    for dt in (0.2, 0.05):
        dyn = runs[f"K=16 t1 dynamic dt={dt}"]
        per_step = (dyn["wall_s"] / dyn["seed_env_steps"]) / (kin["wall_s"] / kin["seed_env_steps"])
        lines.append(
            f"dynamic (sim_dt_s {dt}) / kinematic wall time per env step, K=16: {per_step:.2f}x"
        )
    two = runs.get("K=16 as 2 processes of 8")
    if two is not None:
        lines.append(
            f"2 processes of 8 seeds: {two['seed_updates_per_s']:.0f} seed-updates/s whole run "
            f"({two['seed_updates_per_s'] / base:.2f}x), {two['steady_seed_updates_per_s']:.0f} "
            f"while all fly ({two['steady_seed_updates_per_s'] / base:.2f}x)"
        )
    st = kin.get("steady_seed_updates_per_s", math.nan)
    lines.append(
        f"targets: 16 seeds >= 5x before -> {kin['seed_updates_per_s'] / base:.2f}x whole run, "
        f"{st / base:.2f}x all seeds flying; >= 3000 seed-updates/s -> "
        f"{kin['seed_updates_per_s']:.0f} whole run, {st:.0f} all seeds flying"
    )
    for length in (200, 350, 500):
        lines.append(
            f"estimate: 16 seeds x 1500 paper-preset stage-1 episodes of {length} steps: "
            f"{estimate_paper_run(res, length):.2f} h (target <= 1 h)"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m uavmj.benchmarks.bench_train", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--seconds", type=float, default=1.0, help="seconds per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (median)")
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile try")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write results")
    parser.add_argument(
        "--end-to-end", action="store_true", help="the trainer end to end instead of the updates"
    )
    parser.add_argument("--episodes", type=int, default=20, help="episodes per end-to-end run")
    args = parser.parse_args(argv)
    if args.end_to_end:
        res = run_end_to_end(args.episodes, log=lambda m: print(m, file=sys.stderr, flush=True))
        print(format_end_to_end(res))
        if args.json is not None:
            args.json.write_text(json.dumps(res, indent=2) + "\n")
        return 0
    res = run_suite(
        args.seconds,
        max(1, args.rounds),
        not args.no_compile,
        log=lambda m: print(m, file=sys.stderr, flush=True),
    )
    print(format_report(res))
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
