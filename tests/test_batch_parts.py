"""The parts of uavmj.batch on their own: the lidar (BatchRays: poses in, distances out), the
per-world arrays (ActiveWorlds, WorldRecords) and the snapshot format they share."""

from __future__ import annotations

import numpy as np
import pytest

from uavmj.batch import BatchEnv
from uavmj.batch.rays import BatchRays
from uavmj.batch.worlds import ActiveWorlds, Layout, WorldRecords, from_state, to_state
from uavmj.sim.config import Config, replace
from uavmj.sim.lidar import ray_fractions
from uavmj.tasks.heuristics import OptimalRayPilot
from uavmj.tasks.rules import REWARD_TERMS


def _rays_of(env: BatchEnv, nthread: int = 1) -> BatchRays:
    """A lidar of its own, as ``env`` builds one."""
    cfg = env.config
    return BatchRays(
        cfg,
        env.n_worlds,
        tuple(float(r) for r in sorted(cfg.obstacles.radii_km)),
        env.active_uavs,
        env.defenders,
        defender_visible=env.attacker_sees_defender and bool(env.defenders),
        rays=env.rays,
        nthread=nthread,
        seconds={"rays": 0.0},
    )


@pytest.mark.parametrize(
    "task, count, rays",
    [("stage1", 1, "ray"), ("stage3", 3, "ray"), ("duel", 3, "sensor"), ("stage2", 2, "ray")],
)
def test_batch_rays_read_what_the_env_observes(task, count, rays):
    """A BatchRays of its own, given the poses and layouts of a running batch's snapshot,
    reads the free fractions of the batch's observations (every ray but the optimal one,
    which the state marks 2), bit for bit."""
    cfg = replace(Config(), defender={"count": count}, sim={"max_steps": 300})
    env = BatchEnv(task, 6, config=cfg, seed=3, rays=rays)
    env.reset()
    pilots = {u: OptimalRayPilot(u.split("_")[0], cfg) for u in env.learners}
    rng = np.random.default_rng(0)
    for _ in range(25):
        obs = env.states()
        actions = {
            u: np.clip(p(np.array(obs[u][:, :11])) + rng.normal(0, 0.2, (env.n_active, 2)), -1, 1)
            for u, p in pilots.items()
        }
        env.step_compact(actions)
    assert env.n_active >= 3
    st = env.get_state()
    poses = np.stack([st[f"c/qpos/{u}"] for u in env.active_uavs], axis=1)
    lidar = _rays_of(env)
    lidar.set_layouts(st["c/mocap"])
    dist = lidar.cast(poses, env.flying())
    n_rays = cfg.lidar.n_rays
    assert dist.shape == (env.n_active, len(env.active_uavs), n_rays)
    fractions = ray_fractions(dist, lidar.lidar_range)
    flying = env.flying()
    for i, u in enumerate(env.active_uavs):
        seen = env.states()[u][:, 4 : 4 + n_rays]
        optimal = seen == 2.0
        assert (optimal.sum(axis=1) == 1).all()
        rows = flying.get(u, np.ones(env.n_active, bool))  # a crashed defender's is frozen
        np.testing.assert_array_equal(
            np.where(optimal, 0.0, seen)[rows], np.where(optimal, 0.0, fractions[:, i])[rows]
        )


@pytest.mark.parametrize("rays", ["ray", "sensor"])
def test_batch_rays_distances_from_poses(rays):
    """Poses in, distances out: the attacker's middle ray meets the defender's hull 4.5 km
    ahead (5 km minus the 0.5 km radius); a team-mate's hull is no obstacle to a defender;
    a crashed defender's hull is gone; nothing in range reads free."""
    cfg = replace(Config(), defender={"count": 2})
    env = BatchEnv("stage3", 2, config=cfg, rays=rays)
    lidar = _rays_of(env)
    mid = cfg.lidar.n_rays // 2
    far = np.zeros((2, lidar.model.nmocap, 3))
    far[:, :, :2] = (50.0, -500.0)  # every obstacle off the arena
    lidar.set_layouts(far)
    poses = np.zeros((2, 3, 3))  # attacker, defender_0, defender_1
    poses[:, 0] = (50.0, 40.0, 0.0)
    poses[:, 1] = (55.0, 40.0, np.pi)
    poses[0, 2] = (60.0, 40.0, np.pi)  # behind defender_0, facing it
    poses[1, 2] = (40.0, 40.0, 0.0)  # behind the attacker, off its rays
    flying = {"defender_0": np.array([True, False]), "defender_1": np.array([True, True])}
    dist = lidar.cast(poses, flying)
    assert dist[0, 0, mid] == pytest.approx(4.5, abs=1e-9)
    assert ray_fractions(dist[1, 0], lidar.lidar_range[0]).tolist() == [1.0] * cfg.lidar.n_rays
    assert (ray_fractions(dist[:, 1:], lidar.lidar_range[1:]) == 1.0).all()
    # the wall 3 km ahead of defender_1 once it turns east
    poses[:, 2] = (cfg.arena.x_max_km - 3.0, 40.0, 0.0)
    assert lidar.cast(poses, flying)[:, 2, mid] == pytest.approx(3.0, abs=1e-7)


def _layout(dynamic: bool) -> Layout:
    return Layout(
        uavs=("attacker", "defender_0", "defender_1"),
        defenders=("defender_0", "defender_1"),
        n_obstacles=2,
        state_size=11,
        obs_size={"attacker": 11, "defender_0": 15, "defender_1": 15},
        dynamic=dynamic,
    )


def _numbered(layout: Layout, ids: list[int]) -> ActiveWorlds:
    """Rows whose every number is its world id (alive: odd ids)."""
    w = ActiveWorlds.zeros(layout, len(ids))
    col = np.array(ids, dtype=float)
    for name, a in vars(w).items():
        if isinstance(a, np.ndarray):
            a[...] = col.reshape(-1, *[1] * (a.ndim - 1)) if name != "ids" else ids
        elif isinstance(a, dict):
            for v in a.values():
                v[...] = (col % 2 == 1) if v.dtype == bool else col.reshape(-1, *[1] * (v.ndim - 1))
    return w


@pytest.mark.parametrize("dynamic", [False, True])
def test_active_worlds_merge_and_take_keep_rows_together(dynamic):
    layout = _layout(dynamic)
    running, new = _numbered(layout, [1, 4, 6]), _numbered(layout, [0, 5])
    merged, is_new = running.merge(new)
    assert merged.ids.dtype == np.int32 and merged.ids.tolist() == [0, 1, 4, 5, 6]
    assert is_new.tolist() == [True, False, False, True, False]
    assert (merged.act is None) == (not dynamic) and len(merged) == 5

    def rows_are_ids(w: ActiveWorlds) -> None:
        ids = w.ids.astype(float)
        for a in vars(w).values():
            for v in a.values() if isinstance(a, dict) else [a] if a is not None else []:
                want = (ids % 2 == 1) if v.dtype == bool else ids
                assert (v.reshape(len(ids), -1) == want[:, None]).all()

    rows_are_ids(merged)
    kept = merged.take(np.array([True, False, True, True, False]))
    assert kept.ids.tolist() == [0, 4, 5]
    rows_are_ids(kept)
    assert len(ActiveWorlds.zeros(layout, 0).take(np.zeros(0, bool))) == 0


def test_worlds_snapshot_round_trip_and_keys():
    """to_state / from_state restore every row; the keys are BatchEnv.get_state's (a fixed
    format: saved checkpoints load by it), in its order."""
    layout = _layout(dynamic=True)
    records = WorldRecords.new(layout, 8)
    worlds = _numbered(layout, [1, 4, 6])
    records.reset(slice(None), 3)
    records.record(worlds)
    st = to_state(layout, records, worlds)
    want = ["n_worlds", "dynamic", "c/ids", "c/steps", "c/mocap", "c/obstacles"]
    want += ["f/done", "f/outcome", "f/steps", "f/episode", "f/obstacles"]
    for u in layout.uavs:
        want += [f"c/qpos/{u}", f"c/qvel/{u}", f"c/return/{u}", f"c/goal_distance/{u}"]
        want += [f"f/obs/{u}", f"f/returns/{u}", f"c/act/{u}", f"c/warm/{u}"]
        for t in REWARD_TERMS:
            want += [f"c/term/{t}/{u}", f"f/term/{t}/{u}"]
    want.append("f/interceptor")
    for d in layout.defenders:
        want += [f"c/alive/{d}", f"f/alive/{d}", f"c/obs/{d}"]
    assert list(st) == want
    other = WorldRecords.new(layout, 8)
    back, team_obs = from_state(layout, st, other)
    for name in ("ids", "steps", "mocap", "obstacles", "qpos", "qvel", "returns", "act", "warm"):
        np.testing.assert_array_equal(getattr(back, name), getattr(worlds, name))
    np.testing.assert_array_equal(back.goal_distance, worlds.goal_distance)
    for d in layout.defenders:
        np.testing.assert_array_equal(back.alive[d], worlds.alive[d])
        np.testing.assert_array_equal(team_obs[d], worlds.obs[d])
    for t in REWARD_TERMS:
        np.testing.assert_array_equal(back.terms[t], worlds.terms[t])
    assert list(to_state(layout, other, back)) == want
    for key, v in to_state(layout, other, worlds).items():
        np.testing.assert_array_equal(v, st[key], err_msg=key)


def test_env_snapshot_keys_of_one_defender():
    """A one-defender batch's snapshot holds no team keys, with either model."""
    for model in ("kinematic", "dynamic"):
        env = BatchEnv("stage3", 2, model=model)
        env.reset()
        keys = set(env.get_state())
        assert not any(
            k.startswith(("c/alive/", "f/alive/", "c/obs/", "f/interceptor")) for k in keys
        )
        assert ("c/act/attacker" in keys) == (model == "dynamic")
