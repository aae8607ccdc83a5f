"""Learning parity with the outside anchor: uavmj's stacked SAC against Stable-Baselines3's SAC
on stage 1, at the same env-step budget and the same networks, over several seeds (issue 28).

1. uavmj: ``uavmj train --stage stage1 --algo sac --preset paper --model kinematic --seeds
   S --episodes E`` (one stack of all seeds, one process).
2. SB3: one ``stable_baselines3.SAC`` a seed on :class:`uavmj.tasks.adapters.UavGymEnv`, for
   exactly as many env steps as uavmj's run of that seed took, with the numbers uavmj's SAC uses
   (Table 5's networks ``[128, 64]``, gamma, tau, batch, buffer and learning rates, the actor's
   rate 1e-5 and the critic's 1e-4 set per optimizer, updates from 5,000 transitions, the
   temperature learned from 1.0 toward the entropy -dim(A)) and uavmj's training layouts of that
   seed (never the results layouts). Seeds run in ``--procs`` processes.
3. Both: the deterministic actor (SAC's mean) of every seed, exported as ``policy.pt`` (SB3's
   ``latent_pi`` and ``mu`` are exactly uavmj's actor MLP), flown by :func:`uavmj.experiments.
   arms.compare_arms` on the protocol's results layouts.

Parity holds when uavmj's mean lies inside SB3's 95% t-interval over seeds, or above it.
Everything is resumable: a finished seed is not trained again, an evaluation is cached.
Needs the ``bench`` extra (``pip install -e ".[bench]"``).

``python -m uavmj.benchmarks.bench_sb3_parity [--seeds 0-4] [--episodes 150] [--procs 2]
[--eval-episodes 10000] [--runs results/runs/sb3_parity] [--out results/algorithms/sb3_parity]``
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing
import subprocess
import sys
import time
from pathlib import Path

import torch

from uavmj.agents.networks import Actor
from uavmj.agents.policy import export_policy
from uavmj.experiments.arms import compare_arms
from uavmj.experiments.report import mean_ci
from uavmj.experiments.seeds import parse_seeds
from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.scenarios import training_scenario
from uavmj.tasks.adapters import UavGymEnv

try:  # the ``bench`` extra
    from stable_baselines3 import SAC
except ImportError:
    SAC = None
from uavmj.sim.config import Config, config_to_dict

#: what uavmj's SAC arm is trained with
PRESET, MODEL, STAGE = "paper", "kinematic", "stage1"


def _env_steps(run_dir: Path) -> int:
    """The env steps a finished uavmj run took (the last row of its ``episodes.csv``)."""
    with open(run_dir / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return int(rows[-1]["env_steps"])


def _done(run_dir: Path) -> bool:
    info = run_dir / "run.json"
    return info.is_file() and json.loads(info.read_text()).get("status") == "done"


def train_uavmj(seeds: list[int], episodes: int, out: Path, quiet: bool) -> None:
    """uavmj's SAC over ``seeds`` in one stack (resumed if a checkpoint is there)."""
    if all(_done(out / f"seed_{s}") for s in seeds):
        return
    argv = [
        sys.executable, "-m", "uavmj", "train", "--stage", STAGE, "--algo", "sac",
        "--preset", PRESET, "--model", MODEL, "--seeds", ",".join(map(str, seeds)),
        "--episodes", str(episodes), "--procs", "1", "--out", str(out),
    ]  # fmt: skip
    if (out / "checkpoint.pt").is_file():
        argv.append("--resume")
    if quiet:
        argv.append("--no-progress")
    subprocess.run(argv, check=True)


class _TrainingLayouts:
    """A scenario source for the task: episode ``e`` of seed ``s`` flies uavmj's training
    layout ``(s, e)``, the one uavmj's trainer draws for that episode."""

    def __init__(self, seed: int) -> None:
        self.seed, self.episode = seed, 0

    def next(self, config, random):
        sc = training_scenario(config, self.seed, self.episode)
        self.episode += 1
        return sc


def _sb3_seed(job: tuple[int, int, str]) -> dict:
    """Train SB3's SAC for seed ``seed`` over ``steps`` env steps; export its mean actor."""
    seed, steps, out = job
    out = Path(out)
    if (out / "policy.pt").is_file():
        return json.loads((out / "sb3.json").read_text())
    torch.set_num_threads(1)
    cfg = Config()  # the paper preset: Table 5's numbers
    d, s = cfg.ddpg, cfg.sac
    env = UavGymEnv(STAGE, model=MODEL, config=cfg)
    env.dm_env.task.scenarios = _TrainingLayouts(seed)
    lrs = {"actor": d.actor_lr, "critic": d.critic_lr, "ent": s.temperature_lr}

    class PerOptimizerSAC(SAC):
        """SB3 sets one learning rate on every optimizer; Table 5 has two."""

        def _update_learning_rate(self, optimizers) -> None:
            for opt in optimizers:
                key = (
                    "actor"
                    if opt is self.actor.optimizer
                    else "critic"
                    if opt is self.critic.optimizer
                    else "ent"
                )
                for group in opt.param_groups:
                    group["lr"] = lrs[key]

    model = PerOptimizerSAC(
        "MlpPolicy",
        env,
        learning_rate=d.critic_lr,
        buffer_size=d.buffer_size,
        learning_starts=s.learning_starts,
        batch_size=d.batch_size,
        tau=d.tau,
        gamma=d.gamma,
        train_freq=1,
        gradient_steps=d.updates_per_step,
        ent_coef=f"auto_{s.init_temperature}",
        target_update_interval=s.target_update_every,
        target_entropy=s.target_entropy_per_dim * env.action_space.shape[0],
        policy_kwargs={"net_arch": list(d.actor_hidden)},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    actor = Actor(env.observation_space.shape[0], env.action_space.shape[0], d.actor_hidden)
    linears = [m for m in model.actor.latent_pi if isinstance(m, torch.nn.Linear)]
    linears.append(model.actor.mu)
    ours = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for dst, src in zip(ours, linears, strict=True):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
    info = {"seed": seed, "env_steps": steps, "wall_s": wall, "updates_per_s": steps / wall}
    out.mkdir(parents=True, exist_ok=True)
    export_policy(
        out / "policy.pt", actor, side="attacker", stage=STAGE, algo="sac",
        config=config_to_dict(cfg), episodes=0, extra={"sb3": info},
    )  # fmt: skip
    (out / "sb3.json").write_text(json.dumps(info))
    return info


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-4", help="seeds of both sides (at least 5)")
    parser.add_argument("--episodes", type=int, default=150, help="uavmj's training episodes")
    parser.add_argument("--procs", type=int, default=2, help="processes for SB3's seeds")
    parser.add_argument("--eval-episodes", type=int, default=10_000)
    parser.add_argument("--runs", type=Path, default=Path("results/runs/sb3_parity"))
    parser.add_argument("--out", type=Path, default=Path("results/algorithms/sb3_parity"))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if SAC is None:
        parser.error("needs stable-baselines3: pip install -e '.[bench]'")
    seeds = parse_seeds(args.seeds)
    ours, theirs = args.runs / "uavmj_sac", args.runs / "sb3_sac"
    t0 = time.perf_counter()
    train_uavmj(seeds, args.episodes, ours, args.quiet)
    uavmj_wall = time.perf_counter() - t0
    jobs = [(s, _env_steps(ours / f"seed_{s}"), str(theirs / f"seed_{s}")) for s in seeds]
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(min(args.procs, len(jobs))) as pool:
        infos = pool.map(_sb3_seed, jobs)
    result = compare_arms(
        [
            {"id": "uavmj_sac", "algo": "sac", "folder": ours, "preset": PRESET},
            {"id": "sb3_sac", "algo": "sac", "folder": theirs, "preset": "sb3, uavmj numbers"},
        ],
        args.out,
        episodes=args.eval_episodes,
        baseline="sb3_sac",
        progress=not args.quiet,
    )
    rows = {r["id"]: r for r in result["rows"]}
    print(f"stage 1, seeds {seeds}, {args.episodes} uavmj episodes a seed; SB3 the same env steps")
    print(f"{result['episodes']} results layouts a policy, noise-free, last actor")
    print("| seed | env steps | uavmj SAC | SB3 SAC | SB3 updates/s |")
    print("|---|---|---|---|---|")
    by_seed = {c["seed"]: c["rate"] for c in rows["sb3_sac"]["per_seed"]}
    for cell, info in zip(rows["uavmj_sac"]["per_seed"], infos, strict=True):
        print(
            f"| {cell['seed']} | {info['env_steps']:,} | {cell['rate']:.2%} | "
            f"{by_seed[cell['seed']]:.2%} | {info['updates_per_s']:.0f} |"
        )
    m_ours = rows["uavmj_sac"]["mean"]
    stats = mean_ci([c["rate"] for c in rows["sb3_sac"]["per_seed"]], bounds=(0.0, 1.0))
    m_sb3, ci_sb3 = stats["mean"], stats["ci95"]
    verdict = "holds" if m_ours >= ci_sb3[0] else "FAILS"
    print(f"uavmj mean {m_ours:.2%}; SB3 mean {m_sb3:.2%} [{ci_sb3[0]:.2%}, {ci_sb3[1]:.2%}]")
    print(f"parity {verdict}: uavmj's mean is inside SB3's 95% interval or above it")
    print(f"uavmj trained all seeds in {uavmj_wall:,.0f} s (0 if resumed from done runs)")
    summary = {
        "seeds": seeds,
        "uavmj_episodes": args.episodes,
        "env_steps": {str(i["seed"]): i["env_steps"] for i in infos},
        "sb3_updates_per_s": {str(i["seed"]): i["updates_per_s"] for i in infos},
        "uavmj_mean": m_ours,
        "sb3_mean": m_sb3,
        "sb3_ci95": list(ci_sb3),
        "parity": verdict == "holds",
    }
    atomic_write_json(args.out / "parity.json", summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
