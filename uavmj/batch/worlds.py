"""The per-world arrays of :class:`~uavmj.batch.env.BatchEnv` and its snapshot of them.

:class:`ActiveWorlds` holds the running worlds' rows (compacted as worlds end),
:class:`WorldRecords` every world's record (one row per world); :func:`to_state` and
:func:`from_state` turn both into the ``{name: array}`` snapshot of
:meth:`BatchEnv.get_state <uavmj.batch.env.BatchEnv.get_state>` and back.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from uavmj.sim.outcomes import CODE, RUNNING
from uavmj.tasks.rules import REWARD_TERMS

__all__ = ["ActiveWorlds", "Layout", "WorldRecords", "from_state", "to_state"]


@dataclasses.dataclass(frozen=True)
class Layout:
    """What a batch's per-world arrays hold: the UAV columns, the defenders, the sizes."""

    uavs: tuple[str, ...]  # the UAV columns, in active_uavs order
    defenders: tuple[str, ...]
    n_obstacles: int
    state_size: int  # numbers of the rules' state of a UAV
    obs_size: Mapping[str, int]  # uav -> numbers of its observation
    dynamic: bool  # whether the dynamic model's arrays are held
    history_size: int = 0  # numbers of a UAV's action history (docs/design.md §3.12)

    @property
    def team(self) -> bool:
        """Several defenders (docs/design.md §12)."""
        return len(self.defenders) > 1


@dataclasses.dataclass(eq=False)
class ActiveWorlds:
    """The running worlds' arrays, rows in world-id order (``B`` rows; ``U`` columns are the
    UAVs in ``active_uavs`` order).

    Every array has the same rows, so that dropping finished worlds (:meth:`take`) and adding
    started ones (:meth:`merge`) treat them all alike. ``heading``, ``speed`` and ``state`` are
    readouts of the poses, refreshed after every change of the poses.
    """

    ids: np.ndarray  # (B,) int32 world ids
    steps: np.ndarray  # (B,) int64 steps of the episode so far
    mocap: np.ndarray  # (B, n_obstacles, 3) the sensing model's obstacle bodies
    obstacles: np.ndarray  # (B, n_obstacles, 3) x, y, radius (km)
    qpos: np.ndarray  # (B, U, 3) x, y, yaw
    qvel: np.ndarray  # (B, U, 3) their rates
    heading: np.ndarray  # (B, U) the wrapped yaws (rad)
    speed: np.ndarray  # (B, U) km/s
    goal_distance: np.ndarray  # (B, U) km, at the last step (the progress reward's base)
    returns: np.ndarray  # (B, U) episode sums of the rewards
    terms: dict[str, np.ndarray]  # reward term -> (B, U) its episode sums
    state: dict[str, np.ndarray]  # uav -> (B, 11) the rules' state
    obs: dict[str, np.ndarray]  # uav -> (B, n) observation (a crashed defender's frozen)
    alive: dict[str, np.ndarray]  # defender -> (B,) bool: still flying
    act: np.ndarray | None = None  # (B, U) thrust activations (dynamic model only)
    warm: np.ndarray | None = None  # (B, U, 3) qacc warm starts (dynamic model only)
    #: uav -> (B, 2 k) its last actions, the latest first (docs/design.md §3.12); empty
    #: without memory
    history: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    @classmethod
    def zeros(cls, layout: Layout, n: int, alive: bool = False) -> ActiveWorlds:
        """``n`` rows of zeros (world ids 0, the defenders ``alive``)."""
        n_uav = len(layout.uavs)
        return cls(
            ids=np.zeros(n, dtype=np.int32),
            steps=np.zeros(n, dtype=np.int64),
            mocap=np.zeros((n, layout.n_obstacles, 3)),
            obstacles=np.zeros((n, layout.n_obstacles, 3)),
            qpos=np.zeros((n, n_uav, 3)),
            qvel=np.zeros((n, n_uav, 3)),
            heading=np.zeros((n, n_uav)),
            speed=np.zeros((n, n_uav)),
            goal_distance=np.zeros((n, n_uav)),
            returns=np.zeros((n, n_uav)),
            terms={t: np.zeros((n, n_uav)) for t in REWARD_TERMS},
            state={u: np.zeros((n, layout.state_size)) for u in layout.uavs},
            obs={u: np.zeros((n, layout.obs_size[u])) for u in layout.uavs},
            alive={d: np.full(n, alive) for d in layout.defenders},
            act=np.zeros((n, n_uav)) if layout.dynamic else None,
            warm=np.zeros((n, n_uav, 3)) if layout.dynamic else None,
            history={u: np.zeros((n, layout.history_size)) for u in layout.uavs}
            if layout.history_size
            else {},
        )

    @classmethod
    def at_starts(
        cls,
        layout: Layout,
        ids: np.ndarray,
        obstacles: np.ndarray,
        starts: Mapping[str, np.ndarray],
    ) -> tuple[ActiveWorlds, np.ndarray]:
        """The rows of worlds ``ids`` starting an episode, and their start speeds ``(B, U)``.

        ``obstacles``: ``(B, n_obstacles, 3)`` x, y, radius; ``starts``: each UAV's ``(B, 4)``
        start x, y, heading and speed.
        """
        new = cls.zeros(layout, len(ids), alive=True)
        new.ids = ids.astype(np.int32)
        new.mocap[:, :, :2] = obstacles[:, :, :2]
        new.obstacles = obstacles
        qpos, qvel = [], []
        for u in layout.uavs:
            x, y, hd, v = starts[u].T
            qpos.append(np.stack([x, y, hd], axis=-1))
            # as UavPhysics.write_state: velocity along the heading, turn rate 0
            qvel.append(np.stack([v * np.cos(hd), v * np.sin(hd), np.zeros(len(ids))], axis=-1))
        new.qpos, new.qvel = np.stack(qpos, axis=1), np.stack(qvel, axis=1)
        return new, np.stack([starts[u][:, 3] for u in layout.uavs], axis=1)

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, rows: np.ndarray) -> ActiveWorlds:
        """The rows ``rows`` (a boolean mask or indices) of every array."""
        return self._map(lambda a: a[rows])

    def merge(self, new: ActiveWorlds) -> tuple[ActiveWorlds, np.ndarray]:
        """These rows and ``new``'s, in world-id order; and which rows are ``new``'s."""
        order = np.argsort(np.concatenate([self.ids, new.ids]), kind="stable")
        merged = self._map(lambda a, b: np.concatenate([a, b])[order], new)
        return merged, order >= len(self)

    def _map(self, f: Callable[..., np.ndarray], other: ActiveWorlds | None = None) -> ActiveWorlds:
        """Apply ``f`` to every array (with ``other``'s matching one as a second argument)."""
        out = {}
        for field in dataclasses.fields(self):
            a = getattr(self, field.name)
            b = None if other is None else getattr(other, field.name)
            if a is None:
                out[field.name] = None
            elif isinstance(a, dict):
                out[field.name] = {k: f(v) if b is None else f(v, b[k]) for k, v in a.items()}
            else:
                out[field.name] = f(a) if b is None else f(a, b)
        return ActiveWorlds(**out)


@dataclasses.dataclass(eq=False)
class WorldRecords:
    """Every world's record, one row per world (``N``): kept while it runs, final once done.

    The arrays are only ever written in place, so that the env's attributes can be them.
    """

    done: np.ndarray  # (N,) bool: not running
    outcome: np.ndarray  # (N,) int64 outcome code, RUNNING while running
    steps: np.ndarray  # (N,) int64
    episode: np.ndarray  # (N,) int64 episode label (-1: none)
    interceptor: np.ndarray  # (N,) int64 the intercepting defender's index, else -1
    obstacles: np.ndarray  # (N, n_obstacles, 3) x, y, radius (km)
    obs: dict[str, np.ndarray]  # uav -> (N, n) latest observation
    returns: dict[str, np.ndarray]  # uav -> (N,) episode return
    terms: dict[str, dict[str, np.ndarray]]  # uav -> reward term -> (N,) its episode sum
    alive: dict[str, np.ndarray]  # defender -> (N,) bool: still flying

    @classmethod
    def new(cls, layout: Layout, n: int) -> WorldRecords:
        """``n`` worlds, none run yet."""
        return cls(
            done=np.ones(n, dtype=bool),
            outcome=np.full(n, RUNNING, dtype=np.int64),
            steps=np.zeros(n, dtype=np.int64),
            episode=np.full(n, -1, dtype=np.int64),
            interceptor=np.full(n, -1, dtype=np.int64),
            obstacles=np.zeros((n, layout.n_obstacles, 3)),
            obs={u: np.zeros((n, layout.obs_size[u])) for u in layout.uavs},
            returns={u: np.zeros(n) for u in layout.uavs},
            terms={u: {t: np.zeros(n) for t in REWARD_TERMS} for u in layout.uavs},
            alive={d: np.ones(n, dtype=bool) for d in layout.defenders},
        )

    def reset(self, rows: slice | np.ndarray, episodes: int | np.ndarray) -> None:
        """Worlds ``rows`` as at the start of episodes ``episodes`` (``done`` untouched)."""
        self.episode[rows] = episodes
        self.outcome[rows] = RUNNING
        self.steps[rows] = 0
        self.interceptor[rows] = -1
        self.obstacles[rows] = 0.0
        for a in self.alive.values():
            a[rows] = True
        for u, returns in self.returns.items():
            returns[rows] = 0.0
            self.obs[u][rows] = 0.0
            for a in self.terms[u].values():
                a[rows] = 0.0

    def record(self, worlds: ActiveWorlds, rows: slice | np.ndarray = slice(None)) -> None:
        """Copy the active worlds' rows ``rows`` (steps, returns, observations, flying
        defenders) into their worlds' records."""
        ids = worlds.ids[rows]
        self.steps[ids] = worlds.steps[rows]
        for d, a in self.alive.items():
            a[ids] = worlds.alive[d][rows]
        for i, u in enumerate(self.returns):  # the UAV columns, in the dicts' order
            self.returns[u][ids] = worlds.returns[rows, i]
            self.obs[u][ids] = worlds.obs[u][rows]
            for t, a in self.terms[u].items():
                a[ids] = worlds.terms[t][rows, i]


def to_state(layout: Layout, records: WorldRecords, worlds: ActiveWorlds) -> dict[str, np.ndarray]:
    """The snapshot ``{name: array}`` (copies) of a batch's worlds.

    Keys are ``"c/..."`` (the active worlds' rows) and ``"f/..."`` (every world's record), a
    UAV's ``"<name>/<uav>"``. Compact: ``ids``, ``steps`` ``(B,)``, ``mocap`` / ``obstacles``
    ``(B, n_obstacles, 3)``, per UAV ``qpos`` / ``qvel`` ``(B, 3)``, ``return`` and
    ``term/<term>`` ``(B,)``, ``goal_distance`` ``(B,)`` km, and with the dynamic model ``act``
    ``(B,)`` and the ``warm`` start ``(B, 3)``. Full: ``done``, ``outcome``, ``steps``,
    ``episode`` ``(N,)``, ``obstacles`` ``(N, n_obstacles, 3)``, per UAV ``obs`` ``(N, n)``,
    ``returns`` and ``term/<term>`` ``(N,)``. Also ``n_worlds`` and ``dynamic`` (0-d), to check
    the restoring env. With several defenders also ``f/interceptor`` ``(N,)``, per defender
    ``alive`` (compact and full) and its compact observation ``obs`` (a crashed defender's is
    frozen): with one defender these carry nothing (it always flies, an interception is by
    defender 0, its observation is recomputed). With memory (docs/design.md §3.12) also per
    UAV its compact action history ``history`` ``(B, 2 k)``.
    """
    w, r = worlds, records
    st: dict[str, np.ndarray] = {
        "n_worlds": np.array(len(r.done)),
        "dynamic": np.array(layout.dynamic),
        "c/ids": w.ids,
        "c/steps": w.steps,
        "c/mocap": w.mocap,
        "c/obstacles": w.obstacles,
        "f/done": r.done,
        "f/outcome": r.outcome,
        "f/steps": r.steps,
        "f/episode": r.episode,
        "f/obstacles": r.obstacles,
    }
    for i, u in enumerate(layout.uavs):
        st[f"c/qpos/{u}"] = w.qpos[:, i]
        st[f"c/qvel/{u}"] = w.qvel[:, i]
        st[f"c/return/{u}"] = w.returns[:, i]
        st[f"c/goal_distance/{u}"] = w.goal_distance[:, i]
        st[f"f/obs/{u}"] = r.obs[u]
        st[f"f/returns/{u}"] = r.returns[u]
        if w.act is not None:
            st[f"c/act/{u}"] = w.act[:, i]
            st[f"c/warm/{u}"] = w.warm[:, i]
        for t in REWARD_TERMS:
            st[f"c/term/{t}/{u}"] = w.terms[t][:, i]
            st[f"f/term/{t}/{u}"] = r.terms[u][t]
        if layout.history_size:
            st[f"c/history/{u}"] = w.history[u]
    if layout.team:
        st["f/interceptor"] = r.interceptor
        for d in layout.defenders:
            st[f"c/alive/{d}"] = w.alive[d]
            st[f"f/alive/{d}"] = r.alive[d]
            st[f"c/obs/{d}"] = w.obs[d]
    return {key: np.array(v, copy=True) for key, v in st.items()}


def from_state(
    layout: Layout, st: Mapping[str, np.ndarray], records: WorldRecords
) -> tuple[ActiveWorlds, dict[str, np.ndarray]]:
    """Restore ``records`` (in place) and the active worlds from a :func:`to_state` snapshot.

    Returns the active worlds (their action histories restored), their readouts zero
    (``heading``, ``speed``, ``state``, ``obs``: recompute them from the poses), and the
    defenders' saved observations (several defenders: a crashed defender's is frozen, not
    recomputed).
    """

    def get(key: str, dtype: Any = float) -> np.ndarray:
        return np.array(st[key], dtype=dtype, copy=True)

    def by_uav(name: str) -> np.ndarray:
        return np.stack([get(f"c/{name}/{u}") for u in layout.uavs], axis=1)

    r = records
    r.done[:] = st["f/done"]
    r.outcome[:] = st["f/outcome"]
    r.steps[:] = st["f/steps"]
    r.episode[:] = st["f/episode"]
    r.obstacles[:] = st["f/obstacles"]
    ids = get("c/ids", np.int32)
    w = ActiveWorlds.zeros(layout, len(ids))
    w.ids = ids
    w.steps = get("c/steps", np.int64)
    w.mocap = get("c/mocap")
    w.obstacles = get("c/obstacles")
    w.returns = by_uav("return")
    w.terms = {t: by_uav(f"term/{t}") for t in REWARD_TERMS}
    w.qpos, w.qvel = by_uav("qpos"), by_uav("qvel")
    w.goal_distance = by_uav("goal_distance")
    if layout.dynamic:
        w.act, w.warm = by_uav("act"), by_uav("warm")
    for u in layout.uavs:
        r.obs[u][:] = st[f"f/obs/{u}"]
        r.returns[u][:] = st[f"f/returns/{u}"]
        for t in REWARD_TERMS:
            r.terms[u][t][:] = st[f"f/term/{t}/{u}"]
        if layout.history_size:
            w.history[u] = get(f"c/history/{u}")
    team_obs = {}
    if layout.team:
        r.interceptor[:] = st["f/interceptor"]
        for d in layout.defenders:
            w.alive[d] = get(f"c/alive/{d}", bool)
            r.alive[d][:] = st[f"f/alive/{d}"]
            team_obs[d] = get(f"c/obs/{d}")
    else:  # one defender: an interception is by defender 0
        r.interceptor[:] = np.where(r.outcome == CODE["intercepted"], 0, -1)
        w.alive = {d: np.ones(len(ids), dtype=bool) for d in layout.defenders}
    return w, team_obs
