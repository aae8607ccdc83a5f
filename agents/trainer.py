"""The trainer object behind :func:`uavmj.agents.training.train`: one run's state and its steps.

:meth:`Trainer.run` is the whole run; each step is a method, and everything a step changes is an
attribute::

    trainer = Trainer(spec)
    trainer.build()                        # env (with the frozen opponent), agent, replay buffer
    trainer.start()                        # resume from out/checkpoint.pt, or a fresh directory
    for k in range(trainer.start_episode, trainer.end_episode):
        stats = trainer.run_episode(k)     # act with noise, step, store; update() each step
        trainer.record(k, stats)           # last-100 windows, episodes.csv, progress bar
        if trainer.eval_due(): trainer.evaluate()        # evals.csv, policy_best.pt
        if trainer.checkpoint_due(): trainer.checkpoint()  # checkpoint.pt, policy files
    result = trainer.finish()              # run.json, RunResult

The episode loop (:meth:`run_episode`), the gradient steps (:meth:`update`), the logging
(:meth:`record`) and the files (:meth:`checkpoint`, :meth:`export`) only meet through these
attributes, so that each can be replaced on its own (e.g. by a K-seed vectorised loop).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from uavmj import tasks
from uavmj.agents.buffer import ReplayBuffer
from uavmj.agents.checkpoint import (
    CheckpointError,
    capture_rng,
    load_checkpoint,
    restore_rng,
    save_checkpoint,
)
from uavmj.agents.ddpg import DDPG, NonFiniteError
from uavmj.agents.exploration import noisy_action, schedule, schedule_summary
from uavmj.agents.maddpg import MADDPG
from uavmj.agents.monitor import evaluate_actors, win_side
from uavmj.agents.policy import export_policy, load_policy, resolve_policy
from uavmj.agents.runlog import EpisodeLog, git_revision, update_run_info
from uavmj.agents.training import (
    BEST_POLICY,
    WINDOW,
    RunResult,
    RunSpec,
    episode_seed,
    policy_paths,
)
from uavmj.sim.config import Config, config_diff, config_to_dict, dump_config
from uavmj.tasks.heuristics import HEURISTICS
from uavmj.tasks.stages import stage_spec

__all__ = ["EpisodeStats", "Trainer"]

#: what loading a checkpoint's contents raises when they are damaged (not another run's)
_DAMAGE = (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError)


@dataclass
class EpisodeStats:
    """What one training episode hands to the log."""

    returns: np.ndarray  # (n_learners,) summed rewards
    terms: dict[str, float]  # r_<term>: each reward term summed over the episode
    steps: int  # environment steps
    outcome: str | None
    success: bool  # the learner's (the first learner's in the duel) success
    eps_sigma: list[tuple[float, float]]  # per learner: epsilon, sigma (normalised units)
    losses: dict[str, float]  # summed over the episode's updates
    updates: int  # gradient updates in the episode
    wall_s: float  # seconds the episode took


class Trainer:
    """One training run of :class:`~uavmj.agents.training.RunSpec` (see the module docstring)."""

    def __init__(self, spec: RunSpec) -> None:
        spec.validate()
        self.spec = spec
        self.cfg = spec.config
        self.d = spec.config.ddpg
        self.out = Path(spec.out)
        self.ckpt_path = self.out / "checkpoint.pt"
        stage = stage_spec(spec.stage)
        self.sides: tuple[str, ...] = stage.learners
        self.opp_side: str | None = stage.opponent
        self.single = spec.algo == "ddpg"
        self.cfg_dict = config_to_dict(self.cfg)
        self.label = spec.name or spec.stage
        self.paths = policy_paths(self.out, spec.algo, self.sides)
        # "when the buffer is full" (paper): a learning_starts at or above the capacity means full
        self.learning_starts = max(min(self.d.learning_starts, self.d.buffer_size), 1)
        # run state (a resume overwrites it)
        self.start_episode = 0  # the first episode of this session
        self.episode = 0  # episodes completed
        self.env_steps = 0
        self.wall_s = 0.0  # training seconds, all sessions
        self.returns: dict[str, deque] = {s: deque(maxlen=WINDOW) for s in self.sides}
        self.successes: deque = deque(maxlen=WINDOW)
        self.best: dict[str, Any] = {"episode": None, "win_rate": None}
        # this session's speed
        self.session_t0 = time.perf_counter()
        self.session_steps = 0
        self.session_updates = 0
        self.updates_t = 0.0  # seconds in gradient updates
        self.log: EpisodeLog | None = None
        self.eval_log: EpisodeLog | None = None
        self.bar = None
        self.git: str | None = None

    @property
    def end_episode(self) -> int:
        """Where this session stops: ``ddpg.episodes``, or ``stop_after`` if that is sooner."""
        if self.spec.stop_after is None:
            return self.d.episodes
        return min(self.d.episodes, self.spec.stop_after)

    # ------------------------------------------------------------------------- build
    def build(self) -> None:
        """The environment (with the frozen opponent), the agent and the replay buffer."""
        spec, cfg, d = self.spec, self.cfg, self.d
        torch.set_num_threads(spec.threads)
        self.out.mkdir(parents=True, exist_ok=True)
        self.opponent = None
        if spec.opponent is not None:
            self.opponent = resolve_policy(spec.opponent, self.opp_side, cfg, flag="opponent")
        self.env = (spec.make_env or _default_env)(spec, self.opponent)
        obs_spec, act_spec = self.env.observation_spec(), self.env.action_spec()
        self.obs_key = "state" if self.single else None
        obs_dim = int(obs_spec["state" if self.single else f"{self.sides[0]}_state"].shape[0])
        act_dim = int((act_spec if self.single else act_spec[self.sides[0]]).shape[0])
        self.uav_cfgs = [cfg.uav(s) for s in self.sides]

        torch.manual_seed(spec.seed)
        if self.single:
            prior = None
            if d.prior_weight > 0:
                prior = HEURISTICS[self.sides[0]](cfg)
            self.agent: DDPG | MADDPG = DDPG(obs_dim, act_dim, d, prior=prior)
        else:
            self.agent = MADDPG(obs_dim, act_dim, d)
        n = len(self.sides)
        self.buffer = ReplayBuffer(
            d.buffer_size,
            (obs_dim,) if self.single else (n, obs_dim),
            (act_dim,) if self.single else (n, act_dim),
            reward_shape=() if self.single else (n,),
            seed=np.random.SeedSequence([spec.seed, 2]),
        )
        opp = self.opponent
        self.identity = {
            "algo": spec.algo,
            "stage": spec.stage,
            "learner": "+".join(self.sides),
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "seed": spec.seed,
            # a resumed run must face the same frozen opponent
            "opponent_hash": opp.param_hash() if hasattr(opp, "param_hash") else None,
        }

    # ------------------------------------------------------------------------- start
    def start(self) -> None:
        """Resume from ``out/checkpoint.pt`` (``spec.resume``), or start a fresh run directory."""
        if self.ckpt_path.exists() and not self.spec.resume:
            raise CheckpointError(
                f"{self.out} already holds a run (checkpoint.pt): pass --resume to continue it, "
                "or choose another --out"
            )
        if self.ckpt_path.exists():
            self.resume()
        else:
            self.start_fresh()
        self.git = git_revision().get("commit")

    def resume(self) -> None:
        """Restore the agent, buffer, random streams, counters and windows of the checkpoint."""
        path = self.ckpt_path
        ck = load_checkpoint(path, expect=self.identity)
        old = ck.get("config", {})
        defaults = config_to_dict(Config())
        diff = [
            x
            for x in config_diff(old, self.cfg_dict, defaults=defaults, label="checkpoint")
            if not x.startswith("ddpg.episodes:")
        ]
        if diff:
            raise CheckpointError(
                f"checkpoint {path} was written with another config: " + "; ".join(diff)
            )
        old_episodes = int((old.get("ddpg") or {}).get("episodes", defaults["ddpg"]["episodes"]))
        if old_episodes != self.d.episodes and not self.spec.extend:
            raise CheckpointError(
                f"checkpoint {path} was written with ddpg.episodes = {old_episodes}, now "
                f"{self.d.episodes}: epsilon and sigma decay over ddpg.episodes, so changing it "
                "reshapes their schedules for the rest of the run; pass --extend (RunSpec.extend) "
                f"to continue with the new schedule, or keep ddpg.episodes = {old_episodes}"
            )
        try:
            self._restore(ck)
        except _DAMAGE as e:
            raise CheckpointError(
                f"checkpoint {path} is damaged: it has the header of a {self.spec.algo} "
                f"{self.spec.stage} checkpoint but its contents do not load "
                f"({type(e).__name__}: {e}); delete it or the run directory to start over"
            ) from None
        tb = self.out / "tb" if self.spec.tensorboard else None
        self.log = EpisodeLog(
            self.out / "episodes.csv", resume_from=self.start_episode, tensorboard=tb
        )
        # an evaluation at the checkpoint's episode ran before the checkpoint was written
        self.eval_log = EpisodeLog(self.out / "evals.csv", resume_from=self.start_episode + 1)
        print(f"[{self.label}] resuming {self.out} at episode {self.start_episode}", flush=True)
        if old_episodes != self.d.episodes:
            self._extend(old_episodes)

    def _restore(self, ck: dict) -> None:
        self.agent.load_state_dict(ck["agent"])
        self.buffer.load_state_dict(ck["buffer"])
        restore_rng(ck["rng"], self.env.task.random)
        self.start_episode = self.episode = int(ck["episode"])
        self.env_steps, self.wall_s = int(ck["env_steps"]), float(ck["wall_s"])
        for s in self.sides:
            self.returns[s].extend(ck["history"]["returns"][s])
        self.successes.extend(ck["history"]["successes"])
        self.best = dict(ck.get("best") or self.best)
        scenarios = getattr(self.env.task, "scenarios", None)
        if scenarios is not None:
            # the position in a scenario file; one layout per episode, so a checkpoint written
            # before the position was saved was at its episode count
            index = ck.get("scenario_index")
            scenarios.index = self.start_episode if index is None else int(index)

    def _extend(self, old_episodes: int) -> None:
        """Print and record the schedule a changed ``ddpg.episodes`` gives (``--extend``)."""
        k = self.start_episode
        before = schedule_summary(dataclasses.replace(self.d, episodes=old_episodes), at=k)
        after = schedule_summary(self.d, at=k)
        print(
            f"[{self.label}] --extend: ddpg.episodes {old_episodes} -> {self.d.episodes}\n"
            f"  was: {before}\n  now: {after}",
            flush=True,
        )
        info_path = self.out / "run.json"
        info = {}
        if info_path.is_file():
            info = json.loads(info_path.read_text())
        update_run_info(
            info_path,
            episodes=self.d.episodes,
            extended=[
                *info.get("extended", []),
                {"at_episode": k, "from": old_episodes, "to": self.d.episodes},
            ],
        )

    def start_fresh(self) -> None:
        """A new run: the transfer or fine-tuning start, ``config.toml``, logs and ``run.json``."""
        spec = self.spec
        if spec.resume and (self.out / "episodes.csv").exists():
            print(f"[{self.label}] no checkpoint in {self.out}: starting over", flush=True)
        if spec.init_agent is not None:
            self._init_agent()
        if spec.init_actor is not None:
            source = load_policy(spec.init_actor)
            if not hasattr(source, "actor"):
                raise ValueError(f"init_actor {spec.init_actor!r} is not a trained policy file")
            for s in self.sides:
                self.agent.init_actor(
                    source.actor.state_dict(), what=f"{source.source} into the {s} actor", side=s
                )
        dump_config(self.cfg, self.out / "config.toml")
        tb = self.out / "tb" if spec.tensorboard else None
        self.log = EpisodeLog(self.out / "episodes.csv", tensorboard=tb)
        self.eval_log = EpisodeLog(self.out / "evals.csv")
        update_run_info(
            self.out / "run.json",
            **self.identity,
            preset=spec.preset,
            opponent=_describe(spec.opponent, self.opp_side),
            init_actor=None if spec.init_actor is None else str(spec.init_actor),
            init_agent=None if spec.init_agent is None else str(spec.init_agent),
            episodes=self.d.episodes,
            git=git_revision(),
            command=sys.argv,
            torch=torch.__version__,
            threads=spec.threads,
            started=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            status="running",
        )

    def _init_agent(self) -> None:
        """Start the agent and buffer from another run's checkpoint (fine-tuning)."""
        path = Path(self.spec.init_agent)
        if path.is_dir():
            path = path / "checkpoint.pt"
        expect = {k: self.identity[k] for k in ("algo", "stage", "learner", "obs_dim", "act_dim")}
        ck = load_checkpoint(path, expect=expect)
        self.agent.load_state_dict(ck["agent"])
        self.agent.updates = 0
        rng_state = self.buffer.rng.bit_generator.state  # keep this run's own sampling stream
        try:
            self.buffer.load_state_dict(ck["buffer"])
        except ValueError as e:
            raise CheckpointError(f"init_agent {path}: {e} (ddpg.buffer_size must match)") from None
        self.buffer.rng.bit_generator.state = rng_state
        print(
            f"[{self.label}] fine-tuning from {path} (episode {ck['episode']}, "
            f"{len(self.buffer)} replay transitions)",
            flush=True,
        )

    # ------------------------------------------------------------------------- one episode
    def run_episode(self, k: int) -> EpisodeStats:
        """Fly 0-based episode ``k`` with exploration noise, storing every transition and
        calling :meth:`update` after each step once the buffer holds ``learning_starts``.

        Episode ``k``'s layout comes from ``episode_seed(seed, k)`` and its noise from a
        generator seeded with ``(seed, k, 1)``, so it does not depend on earlier sessions.
        """
        t0 = time.perf_counter()
        env, seed = self.env, self.spec.seed
        env.task.random.seed(episode_seed(seed, k))
        rng = np.random.default_rng(np.random.SeedSequence([seed, k, 1]))
        eps_sigma = [schedule(self.d, k, u) for u in self.uav_cfgs]
        ts = env.reset()
        obs = self._observe(ts.observation)
        ep_return = np.zeros(len(self.sides))
        terms: dict[str, float] = {}
        losses: dict[str, float] = {}
        updates, steps = 0, 0
        while not ts.last():
            action = self._explore(obs, eps_sigma, rng)
            ts = env.step(self._env_action(action))
            reward = self._reward(ts.reward)
            next_obs = self._observe(ts.observation)
            if not (np.isfinite(reward).all() and np.isfinite(next_obs).all()):
                raise NonFiniteError(
                    f"the environment returned a non-finite reward or observation at episode "
                    f"{k} step {steps}: reward {reward}, observation {next_obs}"
                )
            self.buffer.add(obs, action, reward, ts.discount, next_obs)
            ep_return += reward
            _add_terms(terms, env.task.reward_terms, self.sides)
            steps += 1
            self.env_steps += 1
            if len(self.buffer) >= self.learning_starts:
                updates += self.update(losses)
            obs = next_obs
        outcome = env.task.outcome
        return EpisodeStats(
            returns=ep_return,
            terms=terms,
            steps=steps,
            outcome=outcome,
            success=bool(env.task.success(outcome)),
            eps_sigma=eps_sigma,
            losses=losses,
            updates=updates,
            wall_s=time.perf_counter() - t0,
        )

    def _explore(
        self, obs: np.ndarray, eps_sigma: list[tuple[float, float]], rng: np.random.Generator
    ) -> np.ndarray:
        """The noisy action(s) of the learner(s): ``(act_dim,)`` or ``(n, act_dim)``."""
        mu = self.agent.act(obs)
        if self.single:
            return noisy_action(mu, *eps_sigma[0], rng)
        return np.stack([noisy_action(mu[i], *eps_sigma[i], rng) for i in range(len(self.sides))])

    def _env_action(self, action: np.ndarray):
        if self.single:
            return action.astype(np.float64)
        return {s: action[i].astype(np.float64) for i, s in enumerate(self.sides)}

    def _reward(self, reward) -> float | np.ndarray:
        if self.single:
            return float(reward)
        return np.array([reward[s] for s in self.sides], dtype=np.float64)

    def _observe(self, observation) -> np.ndarray:
        """The learner's observation ``(obs_dim,)``, or both sides' ``(2, obs_dim)`` in the duel."""
        if self.obs_key is not None:
            return np.asarray(observation[self.obs_key], dtype=np.float32)
        return np.stack(
            [np.asarray(observation[f"{s}_state"], dtype=np.float32) for s in self.sides]
        )

    def update(self, losses: dict[str, float]) -> int:
        """``updates_per_step`` gradient steps on replay minibatches, adding each step's losses to
        ``losses``, then the target networks every ``target_update_every`` environment steps.
        Returns the number of gradient steps."""
        d = self.d
        t0 = time.perf_counter()
        for _ in range(d.updates_per_step):
            for key, v in self.agent.update(self.buffer.sample(d.batch_size)).items():
                losses[key] = losses.get(key, 0.0) + v
        if self.env_steps % d.target_update_every == 0:
            self.agent.update_targets()
        self.updates_t += time.perf_counter() - t0
        return d.updates_per_step

    # ------------------------------------------------------------------------- logging
    def record(self, k: int, stats: EpisodeStats) -> None:
        """Count episode ``k`` in the windows and the session, log its row, move the bar."""
        for i, s in enumerate(self.sides):
            self.returns[s].append(float(stats.returns[i]))
        self.successes.append(stats.success)
        self.wall_s += stats.wall_s
        self.session_steps += stats.steps
        self.session_updates += stats.updates
        self.episode = k + 1
        n = stats.updates
        self.log.write(
            _row(
                k,
                self.sides,
                returns=stats.returns,
                terms=stats.terms,
                steps=stats.steps,
                outcome=stats.outcome,
                success=stats.success,
                windows=(self.returns, self.successes),
                eps_sigma=stats.eps_sigma,
                updates=self.agent.updates,
                losses={key: v / n for key, v in stats.losses.items()},
                env_steps=self.env_steps,
                wall_s=self.wall_s,
            )
        )
        if self.bar is not None:
            el = max(time.perf_counter() - self.session_t0, 1e-9)
            self.bar.update(1)
            self.bar.set_postfix_str(
                " ".join(f"R100[{s[0]}]={np.mean(self.returns[s]):.1f}" for s in self.sides)
                + f" win100={np.mean(self.successes):.0%} steps/s={self.session_steps / el:.0f}"
                + (
                    f" upd/s={self.session_updates / self.updates_t:.0f}"
                    if self.updates_t > 0
                    else ""
                )
            )

    # ------------------------------------------------------------------------- evaluation
    def eval_due(self) -> bool:
        """Whether an evaluation follows the episode just recorded (every ``eval_every`` and at
        the last episode)."""
        every, k = self.spec.eval_every, self.episode
        return bool(every) and (k % every == 0 or k == self.d.episodes)

    def actors(self) -> dict[str, torch.nn.Module]:
        """The learners' current actors by side."""
        return {side or self.sides[0]: a for side, a in self.agent.exported_actors().items()}

    def evaluate(self) -> None:
        """Fly the actor(s) without noise into ``evals.csv``; keep the best as ``policy_best.pt``.

        Runs before the checkpoint of the same episode, which records the best so far."""
        spec = self.spec
        r = evaluate_actors(
            spec.stage,
            self.actors(),
            config=self.cfg,
            opponent=self.opponent,
            episodes=spec.eval_episodes,
            seed=spec.eval_seed,
        )
        best = self.best["win_rate"]
        improved = self.single and (best is None or r["win_rate"] > best)
        if improved:
            self.best.update(episode=self.episode, win_rate=r["win_rate"])
            self.export(
                {self.sides[0]: self.out / BEST_POLICY},
                extra={"eval": {**r, "episodes": spec.eval_episodes, "seed": spec.eval_seed}},
            )
        self.eval_log.write(
            {
                "episode": self.episode,
                "env_steps": self.env_steps,
                "win_rate": r["win_rate"],
                "ci95_lo": r["ci95_lo"],
                "ci95_hi": r["ci95_hi"],
                "mean_length": r["mean_length"],
                **r["outcomes"],
                "best": improved,
            }
        )
        if self.bar is not None:
            self.bar.write(
                f"[{self.label}] episode {self.episode}: {win_side(spec.stage)} wins "
                f"{r['win_rate']:.2%} of {spec.eval_episodes} noise-free episodes"
                + (" (best so far)" if improved else "")
            )

    # ------------------------------------------------------------------------- files
    def checkpoint_due(self) -> bool:
        """Whether a checkpoint follows the episode just recorded."""
        k = self.episode
        return k % self.d.checkpoint_every == 0 or k == self.end_episode

    def checkpoint(self) -> None:
        """Write ``checkpoint.pt`` (after a non-finite check of the networks), then export."""
        _check_modules_finite(self.agent, self.episode)
        for log in (self.log, self.eval_log):
            log.sync()  # the rows up to the checkpoint reach the disk before it does
        scenarios = getattr(self.env.task, "scenarios", None)
        save_checkpoint(
            self.ckpt_path,
            {
                **self.identity,
                "episode": self.episode,
                "env_steps": self.env_steps,
                "agent": self.agent.state_dict(),
                "buffer": self.buffer.state_dict(),
                "rng": capture_rng(self.env.task.random),
                "history": {
                    "returns": {s: list(self.returns[s]) for s in self.sides},
                    "successes": list(self.successes),
                },
                "wall_s": self.wall_s,
                "config": self.cfg_dict,
                "best": self.best,
                "scenario_index": None if scenarios is None else int(scenarios.index),
            },
        )
        self.export()

    def export(self, targets: dict[str, Path] | None = None, extra: dict | None = None) -> None:
        """Export each learner's actor to ``targets[side]`` (default: the run's policy files)."""
        for side, actor in self.actors().items():
            export_policy(
                (targets or self.paths)[side],
                actor,
                side=side,
                stage=self.spec.stage,
                algo=self.spec.algo,
                config=self.cfg_dict,
                episodes=self.episode,
                git=self.git,
                extra=extra,
            )

    # ------------------------------------------------------------------------- the run
    def run(self) -> RunResult:
        """Build, start, run the episodes up to :attr:`end_episode`, finish."""
        self.build()
        self.start()
        self.session_t0 = time.perf_counter()
        self.bar = _progress(self.spec, self.start_episode, self.d.episodes)
        try:
            for k in range(self.start_episode, self.end_episode):
                stats = self.run_episode(k)
                self.record(k, stats)
                if self.eval_due():
                    self.evaluate()  # before the checkpoint, which records the best so far
                if self.checkpoint_due():
                    self.checkpoint()
        except NonFiniteError as e:
            update_run_info(self.out / "run.json", status=f"failed: {e}")
            raise
        finally:
            self.close()
        return self.finish()

    def close(self) -> None:
        """Close the progress bar and the logs."""
        if self.bar is not None:
            self.bar.close()
        for log in (self.log, self.eval_log):
            if log is not None:
                log.close()

    def finish(self) -> RunResult:
        """The session's :class:`RunResult`, also merged into ``run.json`` if episodes ran."""
        episode, start = self.episode, self.start_episode
        if episode == start and start > 0:
            self.export()  # nothing left to run: make sure the policy files exist
        el = time.perf_counter() - self.session_t0
        done = episode >= self.d.episodes
        result = RunResult(
            out=self.out,
            episodes=episode,
            env_steps=self.env_steps,
            updates=self.agent.updates,
            wall_s=self.wall_s,
            mean100={s: _mean(self.returns[s]) for s in self.sides},
            success100=_mean(self.successes),
            policies=self.paths,
            env_steps_per_s=self.session_steps / el if self.session_steps else math.nan,
            updates_per_s=(
                self.session_updates / self.updates_t if self.updates_t > 0 else math.nan
            ),
            done=done,
            session_episodes=episode - start,
        )
        if result.session_episodes == 0:
            return result  # nothing ran: keep run.json as the last session left it
        update_run_info(
            self.out / "run.json",
            status="done" if done else f"stopped at episode {episode}",
            episodes_done=episode,
            env_steps=self.env_steps,
            updates=self.agent.updates,
            wall_s=round(self.wall_s, 2),
            mean100=result.mean100,
            success100=result.success100,
            best=self.best if self.best["episode"] is not None else None,
            last_session={
                "episodes": [start, episode],
                "env_steps_per_s": _round(result.env_steps_per_s),
                "updates_per_s": _round(result.updates_per_s),
            },
        )
        return result


# ----------------------------------------------------------------------------- helpers
def _default_env(spec: RunSpec, opponent: Any):
    return tasks.load(
        spec.stage,
        model=None,
        seed=spec.seed,
        scenario=spec.scenario,
        config=spec.config,
        opponent=opponent,
    )


def _check_modules_finite(agent, episode: int) -> None:
    for name, m in agent.modules().items():
        for pname, p in m.named_parameters():
            if not bool(torch.isfinite(p).all()):
                raise NonFiniteError(
                    f"{name}.{pname} holds NaN/inf after episode {episode}: stopping without "
                    "writing a checkpoint"
                )


def _mean(values: deque) -> float:
    return float(np.mean(values)) if values else math.nan


def _round(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 1)


def _describe(opponent: Any, side: str | None) -> str | None:
    if side is None:
        return None
    if opponent is None:
        return f"heuristic:{side} (task default)"
    return str(opponent) if isinstance(opponent, (str, Path)) else repr(opponent)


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
    return tqdm(
        total=total,
        initial=initial,
        desc=spec.name or spec.stage,
        unit="ep",
        dynamic_ncols=True,
        mininterval=0.5,
    )
