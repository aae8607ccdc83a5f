"""uavmj.batch: world k replays the single-env task exactly; determinism; throughput smoke.

The reference is the dm_control task of :func:`uavmj.tasks.load` stepped one episode at a time
with the actions the batch saw (recorded per world and step).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from uavmj.batch import BatchEnv, episode_scenario, evaluate_batched, run_episodes
from uavmj.sim.config import Config, replace
from uavmj.sim.outcomes import OUTCOMES, RUNNING
from uavmj.tasks import load
from uavmj.tasks.heuristics import OptimalRayPilot, optimal_heading_attacker

LEARNERS = {
    "stage1": ("attacker",),
    "stage2": ("defender",),
    "stage3": ("attacker",),
    "duel": ("attacker", "defender"),
}
#: short episodes keep the single-env replays cheap; some worlds time out on purpose
CONFIG = replace(Config(), sim={"max_steps": 150})
#: per-world flight: the scripted pilot, the pilot with noise, straight on at full throttle
#: (into an obstacle), a steady left turn from the start corner (out of the arena)
MODES = ("pilot", "noisy", "straight", "left")


def _batch_run(task: str, model: str, rays: str, seed: int = 15):
    """Run one world per flight mode; record the actions and what each world returned."""
    n = len(MODES)
    scs = [episode_scenario(CONFIG, seed, k) for k in range(n)]
    env = BatchEnv(task, n, model=model, config=CONFIG, scenarios=scs, rays=rays)
    pilots = {u: OptimalRayPilot(u, CONFIG) for u in LEARNERS[task]}
    rng = np.random.default_rng(seed)
    fixed = {"straight": (1.0, 0.0), "left": (1.0, 0.4)}
    obs = env.reset()
    history = [{"obs": obs, "actions": None, "reward": None}]
    while env.n_active:
        ids = env.active_ids
        actions = {}
        for u, pilot in pilots.items():
            a = pilot(obs[u][ids])
            for row, k in enumerate(ids):
                if MODES[k] == "noisy":
                    a[row] += rng.normal(0, 0.3, 2)
                elif MODES[k] in fixed:
                    a[row] = fixed[MODES[k]]
            actions[u] = np.clip(a, -1, 1)
        full = {u: np.full((n, 2), np.nan) for u in pilots}
        for u in pilots:
            full[u][ids] = actions[u]
        step = env.step(actions if len(pilots) > 1 else actions[LEARNERS[task][0]])
        obs = step.obs
        history.append({"obs": obs, "actions": full, "reward": step.reward, "done": step.done})
    return env, scs, history


def _replay(task, model, env, scs, history, atol):
    learners = LEARNERS[task]
    for k, sc in enumerate(scs):
        single = load(task, model=model, config=CONFIG, scenario=sc)
        ts = single.reset()
        for u in env.active_uavs:
            np.testing.assert_allclose(
                ts.observation[f"{u}_state"], history[0]["obs"][u][k], rtol=0, atol=atol
            )
        t = 0
        while not ts.last():
            t += 1
            h = history[t]
            if len(learners) == 1:
                action = h["actions"][learners[0]][k]
            else:
                action = {u: h["actions"][u][k] for u in learners}
            ts = single.step(action)
            for u in env.active_uavs:
                np.testing.assert_allclose(
                    ts.observation[f"{u}_state"], h["obs"][u][k], rtol=0, atol=atol, err_msg=f"{u}"
                )
            if len(learners) == 1:
                assert ts.reward == pytest.approx(h["reward"][k], abs=atol)
            else:
                for u in learners:
                    assert ts.reward[u] == pytest.approx(h["reward"][u][k], abs=atol)
            assert bool(h["done"][k]) == ts.last()
        assert t == env.steps[k]
        assert single.task.outcome == OUTCOMES[env.outcome[k]]


@pytest.mark.parametrize(
    "task, model, rays",
    [
        ("stage1", "kinematic", "sensor"),
        ("stage1", "kinematic", "ray"),
        ("stage1", "dynamic", "sensor"),
        ("stage1", "dynamic", "ray"),
        ("duel", "kinematic", "sensor"),
        ("duel", "dynamic", "ray"),
        ("stage2", "kinematic", "ray"),
        ("stage3", "dynamic", "sensor"),
    ],
)
def test_world_k_replays_the_single_env(task, model, rays):
    env, scs, history = _batch_run(task, model, rays)
    # rangefinders: the same C code on the same state; "ray": directions from numpy, which
    # differ from the site frames in the last bits, amplified at grazing incidence
    _replay(task, model, env, scs, history, atol=1e-12 if rays == "sensor" else 1e-9)
    assert set(env.outcome) != {RUNNING}


def test_the_replayed_flights_cover_crashes_and_timeouts():
    env, _, _ = _batch_run("stage1", "kinematic", "ray")
    labels = [OUTCOMES[c] for c in env.outcome]
    assert labels[0] == labels[1] == "timeout"  # 150 steps are too few to reach the target
    assert labels[2] == "attacker_hit_obstacle" and labels[3] == "attacker_out_of_bounds"


def test_determinism_by_seed_and_independence_of_batch_size():
    pilot = optimal_heading_attacker(CONFIG)
    a = run_episodes("stage1", pilot, 60, config=CONFIG, seed=5, progress=False, batch_size=60)
    b = run_episodes(
        "stage1", pilot, 60, config=CONFIG, seed=5, progress=False, batch_size=25, workers=2
    )
    c = run_episodes("stage1", pilot, 60, config=CONFIG, seed=6, progress=False)
    np.testing.assert_array_equal(a["outcome_codes"], b["outcome_codes"])
    np.testing.assert_array_equal(a["lengths"], b["lengths"])
    np.testing.assert_allclose(a["returns"]["attacker"], b["returns"]["attacker"], atol=1e-12)
    env = BatchEnv("stage1", 4, config=CONFIG, seed=5)
    first = env.reset([7, 8])
    np.testing.assert_array_equal(env.obstacles[0], _obstacles(env, episode_scenario(CONFIG, 5, 7)))
    assert env.done.tolist() == [False, False, True, True]
    assert not np.array_equal(first["attacker"][0], np.zeros(11))
    assert not np.allclose(a["returns"]["attacker"], c["returns"]["attacker"])


def _obstacles(env, sc):
    out = sc.sorted_obstacles().copy()
    out[:, 2] = env._radii
    return out


def test_actions_by_row_or_full_and_bad_shapes():
    env = BatchEnv("stage1", 3, config=CONFIG, seed=0)
    env.reset()
    step = env.step(np.zeros((3, 2)))
    assert step.obs["attacker"].shape == (3, 11) and step.reward.shape == (3,)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((5, 2)))
    duel = BatchEnv("duel", 2, config=CONFIG, seed=0)
    duel.reset()
    with pytest.raises(ValueError, match="dict"):
        duel.step(np.zeros((2, 2)))
    out = duel.step({"attacker": np.zeros((2, 2)), "defender": np.ones((2, 2))})
    assert set(out.reward) == {"attacker", "defender"}


def test_thousand_worlds_finish():
    pilot = optimal_heading_attacker()
    res = run_episodes("stage1", pilot, 1000, seed=0, progress=False)
    assert sum(res["outcomes"].values()) == 1000
    assert res["outcomes"]["target_reached"] > 950
    assert (res["outcome_codes"] != RUNNING).all()
    assert res["env_steps"] == res["lengths"].sum() > 1000 * 100


def test_evaluate_batched_matches_the_eval_single_backend():
    from uavmj.experiments.evaluation import run_single

    layouts = [episode_scenario(CONFIG, 2, k) for k in range(4)]
    policies = {u: OptimalRayPilot(u, CONFIG) for u in ("attacker", "defender")}
    batched = evaluate_batched("stage3", policies, layouts, config=CONFIG)
    single = run_single("stage3", policies, layouts, config=CONFIG)
    assert batched == single


def test_benchmark_entry_point_runs_small(tmp_path, capsys):
    from benchmarks.__main__ import main

    out = tmp_path / "bench.json"
    argv = ["--n", "24", "--quick", "--ddpg-seconds", "0.05", "--single-episodes", "1"]
    assert main([*argv, "--repeat", "2", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "NumPy reference" in printed and "DDPG update" in printed
    data = json.loads(out.read_text())
    paths = data["paths"]
    assert set(paths) >= {"numpy_reference", "batch_kinematic", "batch_dynamic"}
    assert data["kinematic_outcome_agreement"] > 0.9
    assert data["ddpg_update"]["updates_per_s"] > 0
    # each round's ratio is that round's batch rate over the same round's reference rate
    ref = paths["numpy_reference"]
    for key in ("batch_kinematic", "batch_dynamic"):
        p = paths[key]
        expect = [
            (p["env_steps"] / b) / (ref["env_steps"] / r)
            for b, r in zip(p["runs_seconds"], ref["runs_seconds"], strict=True)
        ]
        np.testing.assert_allclose(data["round_ratios"][key], expect, rtol=1e-9)
        assert data["targets"][key]["median_round_ratio"] == pytest.approx(np.median(expect))
    assert "median" in printed


def test_time_inside_mujoco_is_accounted_per_model():
    pilot = optimal_heading_attacker()
    kin = run_episodes("stage1", pilot, 40, seed=1, progress=False, workers=1)
    dyn = run_episodes("stage1", pilot, 40, seed=1, model="dynamic", progress=False, workers=1)
    assert kin["mujoco_seconds"]["physics"] == 0.0  # eq. 3 is numpy: no MuJoCo substeps
    for res in (kin, dyn):
        assert 0.0 < res["mujoco_seconds"]["rays"] < res["wall_seconds"]
    inside = dyn["mujoco_seconds"]["physics"] + dyn["mujoco_seconds"]["rays"]
    assert 0.0 < dyn["mujoco_seconds"]["physics"] and inside < dyn["wall_seconds"]


def test_step_compact_matches_step_and_states_are_read_only():
    pilot = optimal_heading_attacker(CONFIG)
    full = BatchEnv("stage1", 6, config=CONFIG, seed=3)
    compact = BatchEnv("stage1", 6, config=CONFIG, seed=3)
    full.reset()
    compact.reset()
    while full.n_active:
        ids = full.active_ids
        s = compact.states()["attacker"]
        with pytest.raises(ValueError):
            s[0, 0] = 1.0
        np.testing.assert_array_equal(s, full.active_obs()["attacker"])
        a = pilot(s)
        step = full.step(a)
        cs = compact.step_compact(a)
        np.testing.assert_array_equal(cs.ids, ids)
        np.testing.assert_array_equal(cs.reward["attacker"], step.reward[ids])
        np.testing.assert_array_equal(cs.outcome, step.outcome[ids])
    assert compact.n_active == 0
    np.testing.assert_array_equal(compact.outcome, full.outcome)
    np.testing.assert_array_equal(compact.steps, full.steps)
    np.testing.assert_array_equal(compact.returns["attacker"], full.returns["attacker"])


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_layout_without_obstacles_matches_single_env(model):
    """A scenario with ``"obstacles": []`` (open arena) runs in the batch and gives the
    single-env episode's outcome and length."""
    sc = {"obstacles": []}
    pilot = optimal_heading_attacker()
    res = run_episodes("stage1", pilot, 2, model=model, scenarios=[sc], progress=False)
    env = load("stage1", model=model, scenario=sc)
    ts = env.reset()
    while not ts.last():
        ts = env.step(pilot(ts.observation["state"]))
    assert [OUTCOMES[c] for c in res["outcome_codes"]] == [env.task.outcome] * 2
    assert res["lengths"].tolist() == [env.task.steps] * 2


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_restart_mid_batch_replays_the_single_env_and_leaves_the_others(model):
    """World 0 crashes, restarts on a new layout mid-batch and replays the single-env episode
    of that layout bit for bit (rays="sensor"); worlds 1 and 2 fly exactly as without it."""
    cfg = replace(CONFIG, sim={"max_steps": 60})
    scs = [episode_scenario(cfg, 3, k) for k in range(3)]
    fresh = episode_scenario(cfg, 4, 0)
    pilot = OptimalRayPilot("attacker", cfg)

    def fly(restart: bool):
        env = BatchEnv("stage1", 3, model=model, config=cfg, scenarios=scs, rays="sensor")
        env.reset()
        straight, restarted, second = True, False, []
        trace = {1: [], 2: []}
        while env.n_active:
            ids = env.active_ids
            s = env.states()["attacker"]
            a = pilot(s)
            if straight and 0 in ids:
                a[0] = (1.0, 0.0)  # full throttle straight on: out of the arena or a crash
            step = env.step(a)
            for k in trace:
                trace[k].append(step.obs["attacker"][k].copy())
            if restarted and 0 in ids:
                second.append((a[list(ids).index(0)].copy(), step.obs["attacker"][0].copy()))
            if restart and not restarted and step.done[0]:
                env.restart([0], [fresh], episodes=[7])
                assert env.episode[0] == 7 and not env.done[0] and 0 in env.active_ids
                first = env.states()["attacker"][0].copy()
                restarted, straight = True, False
        return env, trace, (first if restart else None), second

    env, trace, first, second = fly(restart=True)
    _, ref, _, _ = fly(restart=False)
    for k in (1, 2):
        n = min(len(trace[k]), len(ref[k]))
        np.testing.assert_array_equal(np.array(trace[k][:n]), np.array(ref[k][:n]))
    single = load("stage1", model=model, config=cfg, scenario=fresh)
    ts = single.reset()
    np.testing.assert_array_equal(ts.observation["state"], first)
    for action, obs in second:
        ts = single.step(action)
        np.testing.assert_array_equal(ts.observation["state"], obs)
    assert ts.last() and single.task.outcome == OUTCOMES[env.outcome[0]]
    with pytest.raises(ValueError, match="still running|must be distinct"):
        env2 = BatchEnv("stage1", 2, config=cfg, scenarios=scs)
        env2.reset()
        env2.restart([0], [fresh])


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_snapshot_mid_episode_restores_into_a_fresh_env(model):
    """stage3 (both UAVs fly): a snapshot taken mid-episode, some worlds already done, restored
    into a new BatchEnv of the same settings, continues exactly as the original (observations,
    rewards, outcomes, steps, returns and reward parts bit for bit)."""
    cfg = replace(CONFIG, sim={"max_steps": 80})
    scs = [episode_scenario(cfg, 8, k) for k in range(5)]
    pilot = OptimalRayPilot("attacker", cfg)
    rng = np.random.default_rng(3)
    noise = rng.normal(0, 0.4, (200, 5, 2))

    def make() -> BatchEnv:
        return BatchEnv("stage3", 5, model=model, config=cfg, scenarios=scs, rays="ray")

    def act(env: BatchEnv, t: int) -> np.ndarray:
        a = pilot(env.states()["attacker"]) + noise[t, env.active_ids]
        a[env.active_ids == 4] = (1.0, 0.0)  # world 4 crashes or leaves early
        return np.clip(a, -1, 1)

    def run(env: BatchEnv, t: int) -> list:
        trace = []
        while env.n_active:
            step = env.step(act(env, t))
            trace.append((step.obs, step.reward, step.outcome, env.states()))
            t += 1
        return trace

    env = make()
    env.reset()
    t = 0
    while env.done.sum() == 0 or t < 20:  # mid-episode, with at least one world finished
        env.step(act(env, t))
        t += 1
    assert 0 < env.n_active < 5
    snap = env.get_state()
    restored = make()
    restored.set_state(snap)
    for key, v in restored.get_state().items():
        np.testing.assert_array_equal(v, snap[key], err_msg=key)
    for u, s in env.states().items():
        np.testing.assert_array_equal(restored.states()[u], s)
    a, b = run(env, t), run(restored, t)
    assert len(a) == len(b) > 0
    for (oa, ra, ca, sa), (ob, rb, cb, sb) in zip(a, b, strict=True):
        assert np.array_equal(ra, rb) and np.array_equal(ca, cb)
        for u in oa:
            assert np.array_equal(oa[u], ob[u]) and np.array_equal(sa[u], sb[u])
    assert np.array_equal(env.steps, restored.steps)
    for u in env.active_uavs:
        assert np.array_equal(env.returns[u], restored.returns[u])
        for term, v in env.term_returns[u].items():
            assert np.array_equal(v, restored.term_returns[u][term])
    with pytest.raises(ValueError, match="worlds"):
        BatchEnv("stage3", 4, model=model, config=cfg, scenarios=scs).set_state(snap)


@pytest.mark.parametrize("task", ["stage3", "duel"])
def test_reward_parts_sum_to_the_return_and_match_the_single_env(task):
    """Each flying UAV's per-episode sums of the named reward parts add up to its return and
    equal the single-env task's ``reward_terms`` summed over the same episode (rays="sensor")."""
    env, scs, history = _batch_run(task, "kinematic", "sensor")
    assert env.done.all()
    for u in env.active_uavs:
        parts = env.term_returns[u]
        assert set(parts) == {"distance", "lidar", "speed", "heading", "sparse"}
        np.testing.assert_allclose(sum(parts.values()), env.returns[u], rtol=0, atol=1e-9)
    learners = LEARNERS[task]
    for k, sc in enumerate(scs):
        single = load(task, model="kinematic", config=CONFIG, scenario=sc)
        ts = single.reset()
        sums = {u: dict.fromkeys(env.term_returns[u], 0.0) for u in env.active_uavs}
        t = 0
        while not ts.last():
            t += 1
            acts = history[t]["actions"]
            ts = single.step(
                acts[learners[0]][k] if len(learners) == 1 else {u: acts[u][k] for u in learners}
            )
            for u in env.active_uavs:
                for term, v in single.task.reward_terms[u].items():
                    sums[u][term] += v
        for u in env.active_uavs:
            for term, v in sums[u].items():
                assert env.term_returns[u][term][k] == pytest.approx(v, abs=1e-12), (k, u, term)


@pytest.mark.parametrize(
    "task, count, rays",
    [
        ("stage3", 1, "ray"),
        ("stage3", 1, "sensor"),
        ("stage3", 3, "ray"),
        ("duel", 3, "sensor"),
        ("stage2", 2, "ray"),
    ],
)
def test_the_ray_cull_changes_no_reading(task, count, rays):
    """The per-world broadphase (range and field-of-view cull of BatchRays._cull, and the rays
    left uncast where a UAV has nothing in reach) against the same casts with every geom
    switched on and every ray cast, from random poses all over the arena: a little
    beyond its sides, inside obstacles and hulls, facing every way. Readings within the range
    are equal bit for bit, the free fractions all of them."""
    cfg = replace(Config(), defender={"count": count})
    n = 600
    scs = [episode_scenario(cfg, 3, k) for k in range(n)]
    env = BatchEnv(task, n, config=cfg, scenarios=scs, rays=rays)
    env.reset()
    rng = np.random.default_rng(11)
    a = cfg.arena
    q = np.empty((n, len(env.active_uavs), 3))
    q[..., 0] = rng.uniform(a.x_min_km - 0.05, a.x_max_km + 0.05, q.shape[:2])
    q[..., 1] = rng.uniform(a.y_min_km - 0.05, a.y_max_km + 0.05, q.shape[:2])
    q[..., 2] = rng.uniform(0.0, 2 * np.pi, q.shape[:2])
    obst = env.obstacles  # (n, n_obstacles, 3): a sixth of the UAVs sit inside an obstacle
    inside = rng.random(q.shape[:2]) < 1 / 6
    pick = obst[np.arange(n)[:, None], rng.integers(0, obst.shape[1], q.shape[:2])]
    q[..., :2] = np.where(inside[..., None], pick[..., :2] + 0.5 * pick[..., 2:3] * 0.7, q[..., :2])
    if count > 1:  # and some attackers next to (or inside) a defender's hull
        close = rng.random(n) < 0.3
        q[close, 0, :2] = q[close, 1, :2] + rng.uniform(-0.05, 0.05, (close.sum(), 2))
    lidar = env._lidar
    flying = env.flying()
    culled = lidar.cast(q, flying)
    shown = [int(lidar._rgba[:n, :, 3].sum())]
    original = lidar._cull

    def everything_on(*args):
        original(*args)
        lidar._near[...] = True
        lidar._near_walls[...] = True
        if lidar._near_hulls is not None:
            lidar._near_hulls = np.ones_like(lidar._near_hulls)
        lidar._casting = np.ones((n, len(env.active_uavs)), dtype=bool)  # every UAV casts

    lidar._cull = everything_on
    full = lidar.cast(q, flying)
    shown.append(int(lidar._rgba[:n, :, 3].sum()))
    assert shown[0] < 0.5 * shown[1]  # the cull does switch most geoms off
    rng_km = lidar.lidar_range[None]  # (1, U, 1)
    hit = (full >= 0) & (full < rng_km)
    assert hit.mean() > 0.2  # plenty of hits to compare
    np.testing.assert_array_equal(np.where(hit, culled, -1.0), np.where(hit, full, -1.0))
    assert not ((culled >= 0) & (culled < rng_km) & ~hit).any()
