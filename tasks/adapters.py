"""Gymnasium and PettingZoo adapters over the dm_control tasks.

* :class:`UavGymEnv`: a ``gymnasium.Env`` for a single-learner stage (stage1, stage2, stage3).
  With ``defender.count = N > 1`` stage 2's learner flies every defender: observations
  ``(N, n)`` (a row per defender), actions ``(N, 2)`` and the team's reward, the sum of the
  defenders' (each one's in ``info["rewards"]``; docs/design.md §12).
* :class:`UavDuelParallelEnv`: a PettingZoo ``ParallelEnv`` for the duel. Its agents are the
  world's UAVs: ``attacker`` and ``defender`` with one defender, ``attacker``, ``defender_0``
  ... ``defender_{N-1}`` with N; a defender that crashes terminates and leaves ``agents`` while
  the others fly on.

Both use the same task, physics and rules as :func:`uavmj.tasks.load`. Seeding follows each API:
``reset(seed=s)`` reseeds the task's layout generator. ``render_mode="rgb_array"`` returns the
frames of :mod:`uavmj.render`.

A policy trained on these adapters by another library can be evaluated on many worlds at once
with :func:`uavmj.batch.run_episodes` as ``lambda obs: model.predict(obs, deterministic=True)[0]``
(Stable-Baselines3). Such a callable runs with one worker thread: several are used only for a
callable that declares ``thread_safe = True``, and SB3's ``predict`` is not thread-safe.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from uavmj import tasks
from uavmj.render.renderer import render_frame
from uavmj.render.trails import TrailRecorder
from uavmj.sim.config import Config

OBS_LOW, OBS_HIGH = -1.0, 2.0  # positions may leave [0, 1] by a step on the way out


def _obs_space(shape: int | tuple[int, ...]) -> spaces.Box:
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    return spaces.Box(OBS_LOW, OBS_HIGH, shape=shape, dtype=np.float32)


def _act_space(shape: tuple[int, ...] = (2,)) -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=shape, dtype=np.float32)


class _Frames:
    """Trails and frames for ``render_mode="rgb_array"`` (the GL context starts with the first
    frame)."""

    def __init__(self, width: int, height: int, camera: str) -> None:
        self.width, self.height, self.camera = width, height, camera
        self.recorder = None

    def reset(self, env) -> None:
        self.recorder = TrailRecorder(env.physics, env.task.active_uavs)

    def step(self, env) -> None:
        if self.recorder is not None:
            self.recorder.record(env.physics)

    def frame(self, env) -> np.ndarray:
        return render_frame(
            env.physics,
            self.recorder,
            width=self.width,
            height=self.height,
            camera=self.camera,
            outcome=env.task.outcome,
        )


class UavGymEnv(gym.Env):
    """A single-learner uavmj stage as a Gymnasium environment.

    Args:
      task: ``stage1``, ``stage2`` or ``stage3``.
      model: ``kinematic`` or ``dynamic``.
      config, scenario, opponent: as :func:`uavmj.tasks.load`.
      render_mode: None or ``"rgb_array"``.
      render_size: (width, height) of rendered frames.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str = "stage1",
        *,
        model: str = "kinematic",
        config: Config | None = None,
        scenario=None,
        opponent: Callable | None = None,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (640, 480),
        camera: str = "top",
    ) -> None:
        if task == "duel":
            raise ValueError("task = 'duel' has two learners: use UavDuelParallelEnv")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r} is not allowed: None or 'rgb_array'")
        self._env = tasks.load(
            task, model=model, config=config, scenario=scenario, opponent=opponent, seed=None
        )
        self.observation_space = _obs_space(self._env.observation_spec()["state"].shape)
        self.action_space = _act_space(self._env.action_spec().shape)
        self.render_mode = render_mode
        self._frames = _Frames(*render_size, camera) if render_mode else None

    @property
    def dm_env(self):
        """The wrapped dm_control environment."""
        return self._env

    def _info(self) -> dict[str, Any]:
        t = self._env.task
        info = {
            "outcome": t.outcome,
            "reward_terms": dict(t.reward_terms.get(t.learners[0], {})),
            "success": t.success() if t.outcome else False,
            "steps": t.steps,
        }
        if len(t.learners) > 1:  # every defender of stage 2 (docs/design.md §12)
            info["reward_terms"] = {u: dict(t.reward_terms.get(u, {})) for u in t.learners}
            info["rewards"] = np.array([t.rewards.get(u, 0.0) for u in t.learners])
            info["alive"] = np.array([t.alive[u] for u in t.learners])
        if t.defenders:
            info["interceptor"] = t.interceptor
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.task._random = np.random.RandomState(seed)
        ts = self._env.reset()
        if self._frames:
            self._frames.reset(self._env)
        return ts.observation["state"].astype(np.float32), self._info()

    def step(self, action):
        ts = self._env.step(np.asarray(action, dtype=np.float64))
        if self._frames:
            self._frames.step(self._env)
        outcome = self._env.task.outcome
        terminated = outcome is not None and outcome != "timeout"
        truncated = outcome == "timeout"
        obs = ts.observation["state"].astype(np.float32)
        return obs, float(np.sum(ts.reward)), terminated, truncated, self._info()

    def render(self):
        if self._frames is None:
            return None
        return self._frames.frame(self._env)


class UavDuelParallelEnv(ParallelEnv):
    """The duel as a PettingZoo ``ParallelEnv``: agents ``attacker`` and ``defender``, or
    ``attacker``, ``defender_0`` ... ``defender_{N-1}`` with ``defender.count = N``.

    A defender that crashes is terminated on that step (its final observation and reward come
    with it) and leaves :attr:`agents`; the episode goes on while one flies (docs/design.md §12).
    ``infos[agent]`` holds the outcome, the reward terms and, once known, the ``interceptor``.
    """

    metadata = {"name": "uavmj_duel_v0", "render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        *,
        model: str = "kinematic",
        config: Config | None = None,
        scenario=None,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (640, 480),
        camera: str = "top",
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r} is not allowed: None or 'rgb_array'")
        self._env = tasks.load("duel", model=model, config=config, scenario=scenario)
        self.possible_agents = list(self._env.task.learners)
        self.agents: list[str] = []
        spec = self._env.observation_spec()
        self._obs_spaces = {a: _obs_space(spec[f"{a}_state"].shape) for a in self.possible_agents}
        self._act_spaces = {a: _act_space() for a in self.possible_agents}
        self.render_mode = render_mode
        self._frames = _Frames(*render_size, camera) if render_mode else None

    # PettingZoo API
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_spaces[agent]

    @property
    def dm_env(self):
        return self._env

    def _obs(self, ts, agents) -> dict[str, np.ndarray]:
        return {a: ts.observation[f"{a}_state"].astype(np.float32) for a in agents}

    def _infos(self, agents) -> dict[str, dict]:
        t = self._env.task
        out = {}
        for a in agents:
            info = {"outcome": t.outcome, "reward_terms": dict(t.reward_terms.get(a, {}))}
            if len(t.defenders) > 1:
                info["interceptor"] = t.interceptor
            out[a] = info
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._env.task._random = np.random.RandomState(seed)
            for i, a in enumerate(self.possible_agents):
                self._obs_spaces[a].seed(seed + i)
                self._act_spaces[a].seed(seed + i)
        ts = self._env.reset()
        self.agents = list(self.possible_agents)
        if self._frames:
            self._frames.reset(self._env)
        return self._obs(ts, self.agents), self._infos(self.agents)

    def step(self, actions: dict[str, np.ndarray]):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions lack {missing}: every agent in agents acts")
        agents = list(self.agents)
        ts = self._env.step({a: np.asarray(actions[a], dtype=np.float64) for a in agents})
        if self._frames:
            self._frames.step(self._env)
        task = self._env.task
        outcome = task.outcome
        terminated = outcome is not None and outcome != "timeout"
        truncated = outcome == "timeout"
        obs = self._obs(ts, agents)
        rewards = {a: float(ts.reward[a]) for a in agents}
        # a crashed defender terminates alone; the others fly on (docs/design.md §12)
        terms = {a: terminated or not task.alive.get(a, True) for a in agents}
        truncs = {a: truncated and not terms[a] for a in agents}
        infos = self._infos(agents)
        self.agents = [] if terminated or truncated else [a for a in agents if not terms[a]]
        return obs, rewards, terms, truncs, infos

    def render(self):
        if self._frames is None:
            return None
        return self._frames.frame(self._env)

    def close(self) -> None:
        pass

    def state(self) -> np.ndarray:
        """Global state: every agent's observation concatenated, in ``possible_agents`` order."""
        ts_obs = self._env.task.get_observation(self._env.physics)
        return np.concatenate([ts_obs[f"{a}_state"] for a in self.possible_agents]).astype(
            np.float32
        )

    @property
    def unwrapped(self):
        return self

    @property
    def num_agents(self) -> int:
        return len(self.agents)

    @property
    def max_num_agents(self) -> int:
        return len(self.possible_agents)


def _register() -> None:
    for name in ("stage1", "stage2", "stage3"):
        env_id = f"uavmj/{name.capitalize()}-v0"
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="uavmj.tasks.adapters:UavGymEnv",
                kwargs={"task": name},
                max_episode_steps=None,
            )


_register()
