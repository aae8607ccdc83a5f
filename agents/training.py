"""The training loop shared by DDPG and MADDPG: episodes, exploration, updates, logs, checkpoints.

:func:`train` runs one stage of the curriculum (paper Table 2) into a run directory::

    out/config.toml      the full config of the run (preset, file and overrides applied)
    out/run.json         stage, algo, seed, opponent, transfer source, git revision, status, speed
    out/episodes.csv     one row per episode (see :mod:`uavmj.agents.runlog`)
    out/checkpoint.pt    everything needed to continue exactly (:mod:`uavmj.agents.checkpoint`)
    out/policy.pt        the learner's actor (``policy_attacker.pt`` / ``policy_defender.pt``
                         for MADDPG), see :mod:`uavmj.agents.policy`

Reproducibility: episode ``k``'s layout comes from the task's ``RandomState`` re-seeded with
``episode_seed(seed, k)`` and its exploration noise from a generator seeded with ``(seed, k)``;
the replay sampling generator, the networks and the optimisers are checkpointed. A run resumed
from the checkpoint of episode ``k`` is therefore bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavmj.agents.buffer import ReplayBuffer
from uavmj.agents.checkpoint import (
    CheckpointError,
    capture_rng,
    load_checkpoint,
    restore_rng,
    save_checkpoint,
)
from uavmj.agents.ddpg import DDPG, NonFiniteError
from uavmj.agents.exploration import noisy_action, schedule
from uavmj.agents.maddpg import MADDPG
from uavmj.agents.monitor import evaluate_actors, win_side
from uavmj.agents.policy import export_policy, load_policy
from uavmj.agents.runlog import EpisodeLog, git_revision, update_run_info
from uavmj.sim.config import Config, config_to_dict, dump_config
from uavmj.tasks.stages import stage_spec

__all__ = [
    "RunResult",
    "RunSpec",
    "episode_seed",
    "policy_paths",
    "train",
]

WINDOW = 100  # the paper's "average reward of the last 100 episodes"
BEST_POLICY = "policy_best.pt"  # the noise-free best actor of the periodic evaluations


def episode_seed(seed: int, episode: int) -> int:
    """The task seed of 0-based ``episode`` of a run with ``seed`` (a 32-bit integer)."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


@dataclass
class RunSpec:
    """What :func:`train` runs.

    Attributes:
        stage: ``stage1``, ``stage2``, ``stage3`` or ``duel``.
        out: the run directory.
        config: the full config (``config.ddpg`` holds the hyperparameters).
        algo: ``ddpg`` (stages 1-3) or ``maddpg`` (duel).
        seed: seeds the networks, the replay sampling and each episode (:func:`episode_seed`).
        opponent: the frozen opponent of stage 2 (an attacker) or 3 (a defender): a
            :func:`~uavmj.agents.policy.load_policy` spec or a callable; None: the task's
            scripted pilot.
        init_actor: a policy spec whose actor initialises the learner's (transfer), or None.
        init_agent: fine-tuning: a checkpoint (or the run directory holding one) of the same
            stage and algorithm whose networks, target networks, optimiser states and replay
            transitions start this run (its counters, schedule and random streams do not).
        resume: continue from ``out/checkpoint.pt`` if it exists.
        threads: torch intra-op threads (1 is fastest for these tiny networks).
        progress: show a tqdm progress bar.
        tensorboard: also write TensorBoard events to ``out/tb`` (needs ``tensorboard``).
        scenario: passed to :func:`uavmj.tasks.load` (a fixed layout, e.g. no obstacles).
        preset: the preset name, recorded in ``run.json``.
        name: label of the progress bar.
        stop_after: stop, with a checkpoint, once this many episodes are done in total
            (for chunked runs and tests; None: run all ``config.ddpg.episodes``).
        make_env: ``make_env(spec, opponent) -> dm_control Environment`` (default
            :func:`uavmj.tasks.load`); tests pass a tiny environment.
        eval_every: every this many episodes (at a checkpoint), evaluate the actor without
            noise on ``eval_episodes`` held-out layouts into ``evals.csv`` and keep the best one
            as ``policy_best.pt`` (:mod:`uavmj.agents.monitor`); 0: never.
        eval_episodes: episodes per evaluation (batched, so 1,000 take a few seconds).
        eval_seed: layout seed of the evaluations (default: that of ``uavmj sweep``'s).
    """

    stage: str
    out: Path
    config: Config = field(default_factory=Config)
    algo: str = "ddpg"
    seed: int = 0
    opponent: Any = None
    init_actor: Any = None
    resume: bool = False
    threads: int = 1
    progress: bool = True
    tensorboard: bool = False
    scenario: Any = None
    preset: str | None = None
    name: str = ""
    stop_after: int | None = None
    make_env: Callable | None = None
    init_agent: Any = None
    eval_every: int = 0
    eval_episodes: int = 1000
    eval_seed: int = 1_000_000

    def validate(self) -> None:
        """Raise :class:`ValueError` naming the first inconsistent setting."""
        stage_spec(self.stage)  # a StageError names the allowed stages
        if self.algo not in ("ddpg", "maddpg"):
            raise ValueError(f"algo = {self.algo!r} is not allowed: one of 'ddpg', 'maddpg'")
        if self.algo != stage_spec(self.stage).algo:
            raise ValueError(
                f"algo = {self.algo!r} does not fit stage = {self.stage!r}: maddpg trains the "
                "duel (both sides), ddpg trains stage1, stage2 or stage3"
            )
        if self.opponent is not None and stage_spec(self.stage).opponent is None:
            raise ValueError(f"stage {self.stage} has no frozen opponent, but one was given")
        if self.seed < 0:
            raise ValueError(f"seed = {self.seed} must be a non-negative integer")
        if self.threads < 1:
            raise ValueError(f"threads = {self.threads} must be at least 1")
        if self.eval_every < 0:
            raise ValueError(f"eval_every = {self.eval_every} must be >= 0 (0: no evaluations)")
        if self.eval_episodes < 1:
            raise ValueError(f"eval_episodes = {self.eval_episodes} must be at least 1")
        if self.eval_seed < 0:
            raise ValueError(f"eval_seed = {self.eval_seed} must be a non-negative integer")
        if self.init_agent is not None and self.init_actor is not None:
            raise ValueError(
                "init_agent (fine-tune a whole agent) and init_actor (transfer an actor) "
                "exclude each other: give one"
            )


@dataclass
class RunResult:
    """What a finished (or stopped) run reports."""

    out: Path
    episodes: int
    env_steps: int
    updates: int
    wall_s: float
    mean100: dict[str, float]
    success100: float
    policies: dict[str, Path]
    env_steps_per_s: float
    updates_per_s: float
    done: bool
    session_episodes: int = 0  # episodes run by this call (0: it was already finished)


def policy_paths(out: Path, algo: str, sides: tuple[str, ...]) -> dict[str, Path]:
    """Where a run exports its policies: ``policy.pt``, or one per side for MADDPG."""
    if algo == "maddpg":
        return {s: out / f"policy_{s}.pt" for s in sides}
    return {sides[0]: out / "policy.pt"}


def _default_env(spec: RunSpec, opponent: Callable | None):
    from uavmj import tasks

    return tasks.load(
        spec.stage,
        model=None,
        seed=spec.seed,
        scenario=spec.scenario,
        config=spec.config,
        opponent=opponent,
    )


def _config_diff(a: dict, b: dict, prefix: str = "", default: dict | None = None) -> list[str]:
    """Keys where config dict ``a`` (a checkpoint's) and ``b`` differ; a key that ``a`` lacks
    (written before the key existed) counts as its ``default`` value."""
    if default is None:
        default = config_to_dict(Config())
    keys = sorted(set(a) | set(b))
    out = []
    for k in keys:
        va, vb = a.get(k, default.get(k)), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _config_diff(va, vb, f"{prefix}{k}.", default.get(k) or {})
        elif va != vb:
            out.append(f"{prefix}{k}: checkpoint {va!r}, now {vb!r}")
    return out


def _check_modules_finite(agent, episode: int) -> None:
    for name, m in agent.modules().items():
        for pname, p in m.named_parameters():
            if not bool(torch.isfinite(p).all()):
                raise NonFiniteError(
                    f"{name}.{pname} holds NaN/inf after episode {episode}: stopping without "
                    "writing a checkpoint"
                )


def train(spec: RunSpec) -> RunResult:
    """Train one stage into ``spec.out``; see the module docstring. Returns a summary."""
    spec.validate()
    torch.set_num_threads(spec.threads)
    cfg, d = spec.config, spec.config.ddpg
    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    stage = stage_spec(spec.stage)
    sides, opp_side = stage.learners, stage.opponent
    single = spec.algo == "ddpg"
    ckpt_path = out / "checkpoint.pt"
    cfg_dict = config_to_dict(cfg)

    # ---- environment, with the frozen opponent
    opponent = None
    if spec.opponent is not None:
        opponent = load_policy(spec.opponent, side=opp_side)
    env = (spec.make_env or _default_env)(spec, opponent)
    obs_spec = env.observation_spec()
    obs_key = "state" if single else None
    obs_dim = int(obs_spec["state" if single else f"{sides[0]}_state"].shape[0])
    act_spec = env.action_spec()
    act_dim = int((act_spec if single else act_spec[sides[0]]).shape[0])
    uav_cfgs = [cfg.uav(s) for s in sides]

    # ---- agent and replay buffer (seeded)
    torch.manual_seed(spec.seed)
    if single:
        prior = None
        if d.prior_weight > 0:
            from uavmj.tasks.heuristics import HEURISTICS

            prior = HEURISTICS[sides[0]](cfg)
        agent: DDPG | MADDPG = DDPG(obs_dim, act_dim, d, prior=prior)
    elif d.prior_weight > 0:
        raise ValueError(
            f"ddpg.prior_weight = {d.prior_weight} applies to DDPG only; MADDPG needs 0"
        )
    else:
        agent = MADDPG(obs_dim, act_dim, d)
    n = len(sides)
    buffer = ReplayBuffer(
        d.buffer_size,
        (obs_dim,) if single else (n, obs_dim),
        (act_dim,) if single else (n, act_dim),
        reward_shape=() if single else (n,),
        seed=np.random.SeedSequence([spec.seed, 2]),
    )
    identity = {
        "algo": spec.algo,
        "stage": spec.stage,
        "learner": "+".join(sides),
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "seed": spec.seed,
        # a resumed run must face the same frozen opponent
        "opponent_hash": opponent.param_hash() if hasattr(opponent, "param_hash") else None,
    }

    # ---- fresh start or resume
    start_episode, env_steps, wall_s = 0, 0, 0.0
    returns = {s: deque(maxlen=WINDOW) for s in sides}
    successes: deque = deque(maxlen=WINDOW)
    best: dict[str, Any] = {"episode": None, "win_rate": None}
    tb = out / "tb" if spec.tensorboard else None
    if ckpt_path.exists() and not spec.resume:
        raise CheckpointError(
            f"{out} already holds a run (checkpoint.pt): pass --resume to continue it, or choose "
            "another --out"
        )
    if ckpt_path.exists():
        ck = load_checkpoint(ckpt_path, expect=identity)
        diff = [
            x
            for x in _config_diff(ck.get("config", {}), cfg_dict)
            if not x.startswith("ddpg.episodes:")
        ]
        if diff:
            raise CheckpointError(
                f"checkpoint {ckpt_path} was written with another config: " + "; ".join(diff)
            )
        agent.load_state_dict(ck["agent"])
        buffer.load_state_dict(ck["buffer"])
        restore_rng(ck["rng"], env.task.random)
        start_episode, env_steps, wall_s = int(ck["episode"]), int(ck["env_steps"]), ck["wall_s"]
        for s in sides:
            returns[s].extend(ck["history"]["returns"][s])
        successes.extend(ck["history"]["successes"])
        best = dict(ck.get("best") or best)
        log = EpisodeLog(out / "episodes.csv", resume_from=start_episode, tensorboard=tb)
        # an evaluation at the checkpoint's episode ran before the checkpoint was written
        eval_log = EpisodeLog(out / "evals.csv", resume_from=start_episode + 1)
        print(f"[{spec.name or spec.stage}] resuming {out} at episode {start_episode}", flush=True)
    else:
        if spec.resume and (out / "episodes.csv").exists():
            print(f"[{spec.name or spec.stage}] no checkpoint in {out}: starting over", flush=True)
        if spec.init_agent is not None:
            _init_agent(spec, agent, buffer, identity)
        if spec.init_actor is not None:
            source = load_policy(spec.init_actor)
            if not hasattr(source, "actor"):
                raise ValueError(f"init_actor {spec.init_actor!r} is not a trained policy file")
            for s in sides:
                agent.init_actor(
                    source.actor.state_dict(), what=f"{source.source} into the {s} actor", side=s
                )
        dump_config(cfg, out / "config.toml")
        log = EpisodeLog(out / "episodes.csv", tensorboard=tb)
        eval_log = EpisodeLog(out / "evals.csv")
        update_run_info(
            out / "run.json",
            **identity,
            preset=spec.preset,
            opponent=_describe(spec.opponent, opp_side),
            init_actor=None if spec.init_actor is None else str(spec.init_actor),
            init_agent=None if spec.init_agent is None else str(spec.init_agent),
            episodes=d.episodes,
            git=git_revision(),
            command=sys.argv,
            torch=torch.__version__,
            threads=spec.threads,
            started=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            status="running",
        )
    git = git_revision().get("commit")
    paths = policy_paths(out, spec.algo, sides)

    def export(targets: dict[str, Path] | None = None, extra: dict | None = None) -> None:
        """Export each learner's actor to ``targets[side]`` (default: the run's policy files)."""
        for side, actor in agent.exported_actors().items():
            side = side or sides[0]
            export_policy(
                (targets or paths)[side],
                actor,
                side=side,
                stage=spec.stage,
                algo=spec.algo,
                config=cfg_dict,
                episodes=episode,
                git=git,
                extra=extra,
            )

    def evaluate() -> None:
        actors = {side or sides[0]: a for side, a in agent.exported_actors().items()}
        r = evaluate_actors(
            spec.stage,
            actors,
            config=cfg,
            opponent=opponent,
            episodes=spec.eval_episodes,
            seed=spec.eval_seed,
        )
        improved = single and (best["win_rate"] is None or r["win_rate"] > best["win_rate"])
        if improved:
            best.update(episode=episode, win_rate=r["win_rate"])
            export(
                {sides[0]: out / BEST_POLICY},
                extra={"eval": {**r, "episodes": spec.eval_episodes, "seed": spec.eval_seed}},
            )
        eval_log.write(
            {
                "episode": episode,
                "env_steps": env_steps,
                "win_rate": r["win_rate"],
                "ci95_lo": r["ci95_lo"],
                "ci95_hi": r["ci95_hi"],
                "mean_length": r["mean_length"],
                **r["outcomes"],
                "best": improved,
            }
        )
        if bar is not None:
            bar.write(
                f"[{spec.name or spec.stage}] episode {episode}: {win_side(spec.stage)} wins "
                f"{r['win_rate']:.2%} of {spec.eval_episodes} noise-free episodes"
                + (" (best so far)" if improved else "")
            )

    def checkpoint() -> None:
        _check_modules_finite(agent, episode)
        save_checkpoint(
            ckpt_path,
            {
                **identity,
                "episode": episode,
                "env_steps": env_steps,
                "agent": agent.state_dict(),
                "buffer": buffer.state_dict(),
                "rng": capture_rng(env.task.random),
                "history": {
                    "returns": {s: list(returns[s]) for s in sides},
                    "successes": list(successes),
                },
                "wall_s": wall_s,
                "config": cfg_dict,
                "best": best,
            },
        )
        export()

    # ---- the episode loop (paper Table 2)
    end = d.episodes if spec.stop_after is None else min(d.episodes, spec.stop_after)
    # "when the buffer is full" (paper): a learning_starts at or above the capacity means full
    learning_starts = max(min(d.learning_starts, d.buffer_size), 1)
    session_t0, session_steps, session_updates = time.perf_counter(), 0, 0
    updates_t = 0.0
    bar = _progress(spec, start_episode, d.episodes)
    episode = start_episode
    try:
        for k in range(start_episode, end):
            t_ep = time.perf_counter()
            env.task.random.seed(episode_seed(spec.seed, k))
            rng = np.random.default_rng(np.random.SeedSequence([spec.seed, k, 1]))
            eps_sigma = [schedule(d, k, u) for u in uav_cfgs]
            ts = env.reset()
            obs = _observe(ts.observation, obs_key, sides)
            ep_return = np.zeros(n)
            terms: dict[str, float] = {}
            losses: dict[str, float] = {}
            ep_updates, steps = 0, 0
            while not ts.last():
                mu = agent.act(obs)
                if single:
                    action = noisy_action(mu, *eps_sigma[0], rng)
                    ts = env.step(action.astype(np.float64))
                    reward = float(ts.reward)
                else:
                    action = np.stack([noisy_action(mu[i], *eps_sigma[i], rng) for i in range(n)])
                    ts = env.step({s: action[i].astype(np.float64) for i, s in enumerate(sides)})
                    reward = np.array([ts.reward[s] for s in sides], dtype=np.float64)
                next_obs = _observe(ts.observation, obs_key, sides)
                if not (np.isfinite(reward).all() and np.isfinite(next_obs).all()):
                    raise NonFiniteError(
                        f"the environment returned a non-finite reward or observation at episode "
                        f"{k} step {steps}: reward {reward}, observation {next_obs}"
                    )
                buffer.add(obs, action, reward, ts.discount, next_obs)
                ep_return += reward
                _add_terms(terms, env.task.reward_terms, sides)
                steps += 1
                env_steps += 1
                if len(buffer) >= learning_starts:
                    t_u = time.perf_counter()
                    for _ in range(d.updates_per_step):
                        for key, v in agent.update(buffer.sample(d.batch_size)).items():
                            losses[key] = losses.get(key, 0.0) + v
                        ep_updates += 1
                    if env_steps % d.target_update_every == 0:
                        agent.update_targets()
                    updates_t += time.perf_counter() - t_u
                obs = next_obs

            outcome = env.task.outcome
            success = bool(env.task.success(outcome))
            for i, s in enumerate(sides):
                returns[s].append(float(ep_return[i]))
            successes.append(success)
            wall_s += time.perf_counter() - t_ep
            session_steps += steps
            session_updates += ep_updates
            episode = k + 1
            log.write(
                _row(
                    k,
                    sides,
                    returns=ep_return,
                    terms=terms,
                    steps=steps,
                    outcome=outcome,
                    success=success,
                    windows=(returns, successes),
                    eps_sigma=eps_sigma,
                    updates=agent.updates,
                    losses={key: v / ep_updates for key, v in losses.items()},
                    env_steps=env_steps,
                    wall_s=wall_s,
                )
            )
            if bar is not None:
                el = max(time.perf_counter() - session_t0, 1e-9)
                bar.update(1)
                bar.set_postfix_str(
                    " ".join(f"R100[{s[0]}]={np.mean(returns[s]):.1f}" for s in sides)
                    + f" win100={np.mean(successes):.0%} steps/s={session_steps / el:.0f}"
                    + (f" upd/s={session_updates / updates_t:.0f}" if updates_t > 0 else "")
                )
            if spec.eval_every and (episode % spec.eval_every == 0 or episode == d.episodes):
                evaluate()  # before the checkpoint, which records the best so far
            if episode % d.checkpoint_every == 0 or episode == end:
                checkpoint()
    except NonFiniteError as e:
        update_run_info(out / "run.json", status=f"failed: {e}")
        raise
    finally:
        if bar is not None:
            bar.close()
        log.close()
        eval_log.close()

    if episode == start_episode and start_episode > 0:
        export()  # nothing left to run: make sure the policy files exist
    el = time.perf_counter() - session_t0
    done = episode >= d.episodes
    result = RunResult(
        out=out,
        episodes=episode,
        env_steps=env_steps,
        updates=agent.updates,
        wall_s=wall_s,
        mean100={s: float(np.mean(returns[s])) if returns[s] else math.nan for s in sides},
        success100=float(np.mean(successes)) if successes else math.nan,
        policies=paths,
        env_steps_per_s=session_steps / el if session_steps else math.nan,
        updates_per_s=session_updates / updates_t if updates_t > 0 else math.nan,
        done=done,
        session_episodes=episode - start_episode,
    )
    if result.session_episodes == 0:
        return result  # nothing ran: keep run.json as the last session left it
    update_run_info(
        out / "run.json",
        status="done" if done else f"stopped at episode {episode}",
        episodes_done=episode,
        env_steps=env_steps,
        updates=agent.updates,
        wall_s=round(wall_s, 2),
        mean100=result.mean100,
        success100=result.success100,
        best=best if best["episode"] is not None else None,
        last_session={
            "episodes": [start_episode, episode],
            "env_steps_per_s": _round(result.env_steps_per_s),
            "updates_per_s": _round(result.updates_per_s),
        },
    )
    return result


def _init_agent(spec: RunSpec, agent, buffer: ReplayBuffer, identity: dict) -> None:
    """Start ``agent`` and ``buffer`` from another run's checkpoint (fine-tuning)."""
    path = Path(spec.init_agent)
    if path.is_dir():
        path = path / "checkpoint.pt"
    expect = {k: identity[k] for k in ("algo", "stage", "learner", "obs_dim", "act_dim")}
    ck = load_checkpoint(path, expect=expect)
    agent.load_state_dict(ck["agent"])
    agent.updates = 0
    rng_state = buffer.rng.bit_generator.state  # keep this run's own sampling stream
    try:
        buffer.load_state_dict(ck["buffer"])
    except ValueError as e:
        raise CheckpointError(f"init_agent {path}: {e} (ddpg.buffer_size must match)") from None
    buffer.rng.bit_generator.state = rng_state
    print(
        f"[{spec.name or spec.stage}] fine-tuning from {path} (episode {ck['episode']}, "
        f"{len(buffer)} replay transitions)",
        flush=True,
    )


def _round(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 1)


def _describe(opponent: Any, side: str | None) -> str | None:
    if side is None:
        return None
    if opponent is None:
        return f"heuristic:{side} (task default)"
    return str(opponent) if isinstance(opponent, (str, Path)) else repr(opponent)


def _observe(observation, key: str | None, sides: tuple[str, ...]) -> np.ndarray:
    """The learner's observation ``(obs_dim,)``, or both sides' ``(2, obs_dim)`` in the duel."""
    if key is not None:
        return np.asarray(observation[key], dtype=np.float32)
    return np.stack([np.asarray(observation[f"{s}_state"], dtype=np.float32) for s in sides])


def _add_terms(acc: dict[str, float], terms: dict, sides: tuple[str, ...]) -> None:
    """Accumulate the step's named reward terms (per side in the duel) into ``acc``."""
    if not terms:
        return
    if len(sides) == 1:
        own = terms.get(sides[0], terms)
        for k, v in own.items():
            acc[f"r_{k}"] = acc.get(f"r_{k}", 0.0) + float(v)
        return
    for s in sides:
        for k, v in terms.get(s, {}).items():
            acc[f"r_{s}_{k}"] = acc.get(f"r_{s}_{k}", 0.0) + float(v)


def _row(
    k: int,
    sides: tuple[str, ...],
    *,
    returns: np.ndarray,
    terms: dict[str, float],
    steps: int,
    outcome: str | None,
    success: bool,
    windows: tuple[dict[str, deque], deque],
    eps_sigma: list[tuple[float, float]],
    updates: int,
    losses: dict[str, float],
    env_steps: int,
    wall_s: float,
) -> dict[str, Any]:
    """One ``episodes.csv`` row (columns in :mod:`uavmj.agents.runlog`)."""
    single = len(sides) == 1

    def col(name: str, side: str) -> str:
        return name if single else f"{name}_{side}"

    row: dict[str, Any] = {"episode": k}
    for i, s in enumerate(sides):
        row[col("return", s)] = float(returns[i])
    row.update(terms)
    row.update(steps=steps, outcome=outcome, success=success)
    for s in sides:
        row["mean100_return" if single else f"mean100_{s}"] = float(np.mean(windows[0][s]))
    row["success100"] = float(np.mean(windows[1]))
    for i, s in enumerate(sides):
        row[col("epsilon", s)], row[col("sigma", s)] = eps_sigma[i]
    row["updates"] = updates
    loss_names = ("critic_loss", "actor_loss")
    keys = loss_names if single else [f"{s}_{key}" for s in sides for key in loss_names]
    for key in keys:
        row[key] = losses.get(key, math.nan)
    row.update(env_steps=env_steps, wall_s=wall_s)
    return row


def _progress(spec: RunSpec, initial: int, total: int):
    if not spec.progress:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=spec.name or spec.stage,
        unit="ep",
        dynamic_ncols=True,
        mininterval=0.5,
    )
