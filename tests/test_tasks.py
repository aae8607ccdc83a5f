"""Suite-wide invariants of the tasks, API conformance, and every rule on hand-built scenarios."""

from __future__ import annotations

import math
import unittest

import numpy as np
import pytest
from dm_env import test_utils

from uavmj import tasks
from uavmj.sim.config import Config, replace
from uavmj.sim.outcomes import OUTCOMES
from uavmj.tasks.heuristics import optimal_heading_attacker, pure_pursuit_defender

MODELS = ("kinematic", "dynamic")
SHORT = replace(Config(), sim={"max_steps": 40})


def scripted_actions(env, ts):
    """Scripted pilots for whoever learns in ``env``."""
    cfg = env.task.config
    pilots = {"attacker": optimal_heading_attacker(cfg), "defender": pure_pursuit_defender(cfg)}
    if env.task.learner:
        return pilots[env.task.learner](ts.observation["state"])
    return {u: pilots[u](ts.observation[f"{u}_state"]) for u in env.task.learners}


def random_actions(env, rng):
    if env.task.learner:
        return rng.uniform(-1, 1, 2)
    return {u: rng.uniform(-1, 1, 2) for u in env.task.learners}


def rollout(env, rng, n_steps=40):
    """Observations, rewards and discounts of one episode with random actions."""
    out = []
    ts = env.reset()
    out.append(ts.observation)
    for _ in range(n_steps):
        ts = env.step(random_actions(env, rng))
        out.append((ts.observation, ts.reward, ts.discount))
        if ts.last():
            break
    return out


def flatten(trajectory):
    vals = []
    for item in trajectory:
        obs = item if isinstance(item, dict) else item[0]
        vals.extend(np.concatenate(list(obs.values())).tolist())
        if not isinstance(item, dict):
            r = item[1]
            vals.extend(sorted(r.values()) if isinstance(r, dict) else [r])
    return np.array(vals)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("name", tasks.ALL_TASKS)
class TestSuiteInvariants:
    def test_specs_match_observations_and_values_finite(self, name, model):
        env = tasks.load(name, model=model, seed=0, config=SHORT)
        spec = env.observation_spec()
        rng = np.random.default_rng(0)
        ts = env.reset()
        for _ in range(15):
            assert set(ts.observation) == set(spec)
            for key, value in ts.observation.items():
                spec[key].validate(value)
                assert np.all(np.isfinite(value)), key
            if ts.last():
                ts = env.reset()
            ts = env.step(random_actions(env, rng))
            rewards = ts.reward if isinstance(ts.reward, dict) else {"r": ts.reward}
            assert all(math.isfinite(r) for r in rewards.values())
        keys = set(spec)
        if name == "duel":
            assert keys == {"attacker_state", "defender_state"}
        else:
            assert "state" in keys and f"{env.task.learner}_state" in keys
            np.testing.assert_array_equal(
                ts.observation["state"], ts.observation[f"{env.task.learner}_state"]
            )

    def test_same_seed_same_trajectory_different_seed_different_layout(self, name, model):
        a = flatten(
            rollout(tasks.load(name, model=model, seed=3, config=SHORT), np.random.default_rng(1))
        )
        b = flatten(
            rollout(tasks.load(name, model=model, seed=3, config=SHORT), np.random.default_rng(1))
        )
        np.testing.assert_array_equal(a, b)
        e1 = tasks.load(name, model=model, seed=3, config=SHORT)
        e2 = tasks.load(name, model=model, seed=4, config=SHORT)
        e1.reset()
        e2.reset()
        assert not np.allclose(e1.physics.obstacles(), e2.physics.obstacles())
        # successive resets of one environment give new layouts too
        first = e1.physics.obstacles().copy()
        e1.reset()
        assert not np.allclose(first, e1.physics.obstacles())

    def test_reward_is_sum_of_reported_terms_and_one_outcome(self, name, model):
        env = tasks.load(name, model=model, seed=5, config=SHORT)
        ts = env.reset()
        while not ts.last():
            ts = env.step(scripted_actions(env, ts))
            for uav in env.task.learners:
                terms = env.task.reward_terms[uav]
                assert set(terms) == {"distance", "lidar", "speed", "heading", "sparse"}
                r = ts.reward[uav] if isinstance(ts.reward, dict) else ts.reward
                assert r == pytest.approx(sum(terms.values()), abs=1e-12)
            if not ts.last():
                assert env.task.outcome is None and ts.discount == 1.0
        assert env.task.outcome in OUTCOMES
        assert ts.discount == (1.0 if env.task.outcome == "timeout" else 0.0)


# ------------------------------------------------------------------ dm_env conformance
def _conformance_case(name, model):
    class Case(test_utils.EnvironmentTestMixin, unittest.TestCase):
        def make_object_under_test(self):
            return tasks.load(name, model=model, seed=0, config=SHORT)

        def make_action_sequence(self):
            rng = np.random.default_rng(0)
            env = self.make_object_under_test()
            for _ in range(60):
                yield random_actions(env, rng)

    Case.__name__ = f"TestConformance_{name}_{model}"
    return Case


for _name in tasks.ALL_TASKS:
    for _model in MODELS:
        _case = _conformance_case(_name, _model)
        globals()[_case.__name__] = _case
del _case


def test_gymnasium_check_env_and_pettingzoo_parallel_api():
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import parallel_api_test

    from uavmj.tasks.adapters import UavDuelParallelEnv, UavGymEnv

    for name in ("stage1", "stage2", "stage3"):
        check_env(UavGymEnv(name, config=SHORT), skip_render_check=True)
    parallel_api_test(UavDuelParallelEnv(config=SHORT), num_cycles=100)


def test_gymnasium_seeding_reproduces_layouts():
    from uavmj.tasks.adapters import UavGymEnv

    env = UavGymEnv("stage1", config=SHORT)
    o1, _ = env.reset(seed=11)
    layout1 = env.dm_env.physics.obstacles().copy()
    env.reset(seed=12)
    o2, _ = env.reset(seed=11)
    np.testing.assert_array_equal(layout1, env.dm_env.physics.obstacles())
    np.testing.assert_array_equal(o1, o2)


# ------------------------------------------------------------------ hand-built rules
def pose(x, y, heading, speed):
    return {"x": x, "y": y, "heading": heading, "speed": speed}


FAR_OBSTACLE = [[20.0, 60.0, 4.0]]  # out of every ray's reach in the scenarios below


def eq3(x, y, psi, v, a, w, cfg_uav, dt=1.0):
    a = min(max(a, -cfg_uav.max_accel_kmps2), cfg_uav.max_accel_kmps2)
    w = min(max(w, -cfg_uav.max_turn_rate_radps), cfg_uav.max_turn_rate_radps)
    psi2 = psi + w * dt
    return (
        x + v * dt * math.cos(psi2),
        y + v * dt * math.sin(psi2),
        psi2 % (2 * math.pi),
        min(max(v + a * dt, 0.0), cfg_uav.max_speed_kmps),
    )


def test_stage1_reward_terms_against_hand_computed_values():
    cfg = Config()
    start = pose(30.0, 40.0, 0.3, 0.2)
    env = tasks.load("stage1", scenario={"obstacles": FAR_OBSTACLE, "attacker": start}, config=cfg)
    ts = env.reset()
    action = np.array([0.5, -0.25])
    ts = env.step(action)
    u = cfg.attacker
    x, y, psi, v = eq3(
        30.0, 40.0, 0.3, 0.2, 0.5 * u.max_accel_kmps2, -0.25 * u.max_turn_rate_radps, u
    )
    target = (95.0, 75.0)
    d0 = math.hypot(target[0] - 30.0, target[1] - 40.0)
    d1 = math.hypot(target[0] - x, target[1] - y)
    los = math.atan2(target[1] - y, target[0] - x)
    offsets = [math.radians(-60 + 20 * i) for i in range(7)]
    # all rays free here: the optimal ray is the one closest to the line of sight
    diffs = [abs((psi + o - los + math.pi) % (2 * math.pi) - math.pi) for o in offsets]
    c = int(np.argmin(diffs))
    terms = env.task.reward_terms["attacker"]
    assert terms["distance"] == pytest.approx(0.3 * (d0 - d1), abs=1e-9)
    assert terms["lidar"] == pytest.approx(0.0, abs=1e-12)
    assert terms["speed"] == pytest.approx(0.2 * v / u.max_speed_kmps, abs=1e-12)
    assert terms["heading"] == pytest.approx(-0.3 * abs(offsets[c]) / math.pi, abs=1e-12)
    assert terms["sparse"] == 0.0
    state = ts.observation["state"]
    np.testing.assert_allclose(
        state[:4], [x / 100, y / 80, psi / (2 * math.pi), v / u.max_speed_kmps], atol=1e-12
    )
    expected_rays = np.ones(7)
    expected_rays[c] = 2.0
    np.testing.assert_array_equal(state[4:], expected_rays)


def test_lidar_term_and_optimal_ray_with_obstacle_straight_ahead():
    cfg = Config()
    # obstacle dead ahead after the step: centre 6 km in front, radius 4 -> 2 km to the surface
    start = pose(40.0, 40.0, 0.0, 0.0)
    env = tasks.load(
        "stage1", scenario={"obstacles": [[46.0, 40.0, 4.0]], "attacker": start}, config=cfg
    )
    env.reset()
    env.step(np.array([0.0, 0.0]))
    offsets = [math.radians(-60 + 20 * i) for i in range(7)]
    R = cfg.attacker.lidar_range_km
    expected = []
    for o in offsets:
        dx, dy = math.cos(o), math.sin(o)
        # ray (40,40) + t (dx, dy) against circle (46, 40) r 4
        b = dx * (40 - 46) + dy * 0
        cc = 36 - 16
        disc = b * b - cc
        t = -b - math.sqrt(disc) if disc >= 0 else math.inf
        t = t if t > 0 else math.inf
        expected.append(min(t / R, 1.0))
    expected = np.array(expected)
    terms = env.task.reward_terms["attacker"]
    assert terms["lidar"] == pytest.approx(0.2 * np.sum(expected - 1.0), abs=1e-7)
    assert expected[3] == pytest.approx(2.0 / 12.0)
    state = env.task.get_observation(env.physics)["state"]
    assert state[4 + 3] == pytest.approx(2.0 / 12.0)  # blocked centre ray is not optimal
    assert 2.0 in state[4:]


@pytest.mark.parametrize("model", MODELS)
def test_collision_with_obstacle_ends_with_penalty(model):
    # the hull (0.5 km) just clear of the obstacle; the centre is inside it after 2 steps
    start = pose(50.5, 40.0, 0.0, 0.34)
    env = tasks.load(
        "stage1", model=model, scenario={"obstacles": [[55.0, 40.0, 4.0]], "attacker": start}
    )
    env.reset()
    ts = env.step(np.array([0.0, 0.0]))
    assert not ts.last()
    ts = env.step(np.array([0.0, 0.0]))
    assert ts.last() and ts.discount == 0.0
    assert env.task.outcome == "attacker_hit_obstacle"
    assert env.task.reward_terms["attacker"]["sparse"] == -10.0


@pytest.mark.parametrize("model", MODELS)
def test_boundary_ends_with_penalty(model):
    start = pose(99.5, 40.0, 0.0, 0.3)  # the hull touches the wall x = 100
    env = tasks.load("stage1", model=model, scenario={"obstacles": FAR_OBSTACLE, "attacker": start})
    env.reset()
    ts = env.step(np.array([1.0, 0.0]))
    assert not ts.last()
    ts = env.step(np.array([1.0, 0.0]))
    assert ts.last() and env.task.outcome == "attacker_out_of_bounds"
    assert env.task.reward_terms["attacker"]["sparse"] == -10.0


@pytest.mark.parametrize("model", MODELS)
def test_one_step_from_target(model):
    start = pose(89.7, 75.0, 0.0, 0.34)  # 5.3 km from the centre; after one step 4.96 km
    env = tasks.load("stage1", model=model, scenario={"obstacles": FAR_OBSTACLE, "attacker": start})
    env.reset()
    ts = env.step(np.array([0.0, 0.0]))
    assert ts.last() and ts.discount == 0.0
    assert env.task.outcome == "target_reached" and env.task.success()
    assert ts.reward == pytest.approx(sum(env.task.reward_terms["attacker"].values()))
    assert env.task.reward_terms["attacker"]["sparse"] == 10.0


def test_start_one_step_short_of_target_does_not_end():
    start = pose(89.5, 75.0, 0.0, 0.3)  # after one step 5.2 km from the centre
    env = tasks.load("stage1", scenario={"obstacles": FAR_OBSTACLE, "attacker": start})
    env.reset()
    ts = env.step(np.array([0.0, 0.0]))
    assert not ts.last() and env.task.outcome is None


def test_interception_in_duel_pays_both_sides():
    scen = {
        "obstacles": FAR_OBSTACLE,
        "attacker": pose(50.0, 40.0, 0.0, 0.2),
        "defender": pose(51.3, 40.0, math.pi, 0.2),
    }
    env = tasks.load("duel", scenario=scen)
    env.reset()
    ts = env.step({"attacker": np.zeros(2), "defender": np.zeros(2)})
    # eq. 3: 50.2 and 51.1 -> 0.9 km apart, inside the 1 km kill radius
    assert env.physics.distance_between_uavs() == pytest.approx(0.9, abs=1e-9)
    assert ts.last() and env.task.outcome == "intercepted"
    assert env.task.reward_terms["defender"]["sparse"] == 10.0
    assert env.task.reward_terms["attacker"]["sparse"] == -10.0
    assert ts.reward["defender"] == pytest.approx(sum(env.task.reward_terms["defender"].values()))


def test_no_interception_at_1_1_km():
    scen = {
        "obstacles": FAR_OBSTACLE,
        "attacker": pose(50.0, 40.0, 0.0, 0.2),
        "defender": pose(51.5, 40.0, math.pi, 0.2),
    }
    env = tasks.load("duel", scenario=scen)
    env.reset()
    ts = env.step({"attacker": np.zeros(2), "defender": np.zeros(2)})
    assert not ts.last()


def test_stage3_attacker_passing_defender_ends_early():
    # defender 9 km from the target, attacker about to come within that distance
    scen = {
        "obstacles": FAR_OBSTACLE,
        "attacker": pose(85.0, 70.0, 0.4636, 0.3),
        "defender": pose(95.0, 66.0, math.pi / 2, 0.0),
    }
    env = tasks.load("stage3", scenario=scen, opponent=lambda obs: np.array([-1.0, 0.0]))
    ts = env.reset()
    assert not ts.last()
    d_def = math.hypot(95 - 95, 75 - 66)
    d_att = math.hypot(95 - 85, 75 - 70)
    assert d_att > d_def
    for _ in range(10):
        ts = env.step(np.array([0.0, 0.0]))
        if ts.last():
            break
    a = env.physics.distance_to_target("attacker")
    d = env.physics.distance_to_target("defender")
    assert env.task.outcome == "attacker_passed_defender" and a < d
    assert env.task.reward_terms["attacker"]["sparse"] == 10.0
    assert env.task.reward_terms["defender"]["sparse"] == -10.0


def test_stage2_defender_collisions():
    # hull (0.5 km) clear of the obstacle at the start, centre inside it after 2 steps at 0.3 km/s
    scen = {"obstacles": [[90.0, 77.5, 4.0]], "defender": pose(94.55, 77.5, math.pi, 0.3)}
    env = tasks.load("stage2", scenario=scen)
    env.reset()
    ts = env.step(np.array([0.0, 0.0]))
    assert env.task.outcome is None
    ts = env.step(np.array([0.0, 0.0]))
    assert env.task.outcome == "defender_hit_obstacle" and ts.discount == 0.0
    assert ts.reward == pytest.approx(sum(env.task.reward_terms["defender"].values()))
    assert env.task.reward_terms["defender"]["sparse"] == -10.0
    scen = {"obstacles": FAR_OBSTACLE, "defender": pose(97.5, 79.5, math.pi / 2, 0.3)}
    env = tasks.load("stage2", scenario=scen)
    env.reset()
    for _ in range(2):
        env.step(np.array([0.0, 0.0]))
    assert env.task.outcome == "defender_out_of_bounds"


def test_timeout_is_a_truncation():
    cfg = replace(Config(), sim={"max_steps": 3})
    env = tasks.load(
        "stage1",
        config=cfg,
        scenario={"obstacles": FAR_OBSTACLE, "attacker": pose(30, 30, 0.2, 0.1)},
    )
    ts = env.reset()
    n = 0
    while not ts.last():
        ts = env.step(np.zeros(2))
        n += 1
    assert n == 3 and env.task.outcome == "timeout" and ts.discount == 1.0


def test_event_on_last_step_is_termination_not_truncation():
    cfg = replace(Config(), sim={"max_steps": 1})
    env = tasks.load(
        "stage1",
        config=cfg,
        scenario={"obstacles": FAR_OBSTACLE, "attacker": pose(89.7, 75, 0, 0.34)},
    )
    env.reset()
    ts = env.step(np.zeros(2))
    assert env.task.outcome == "target_reached" and ts.discount == 0.0


def test_who_sees_whom():
    # defender 5 km straight ahead of the attacker
    scen = {
        "obstacles": FAR_OBSTACLE,
        "attacker": pose(50.0, 40.0, 0.0, 0.0),
        "defender": pose(55.0, 40.0, math.pi, 0.0),
    }
    still = lambda obs: np.array([0.0, 0.0])  # noqa: E731
    hull = Config().defender.hull_radius_km
    for name, sees in (("stage2", False), ("stage3", True), ("duel", True)):
        kwargs = {"opponent": still} if name != "duel" else {}
        env = tasks.load(name, scenario=scen, **kwargs)
        ts = env.reset()
        centre = ts.observation["attacker_state"][4 + 3]
        expected = (5.0 - hull) / 12.0 if sees else None
        if sees:
            assert centre == pytest.approx(expected, abs=1e-9), name
        else:
            assert centre in (1.0, 2.0), name
        # the defender's lidar never sees the attacker's hull
        d_centre = ts.observation["defender_state"][4 + 3]
        assert d_centre in (1.0, 2.0), name
    cfg = replace(Config(), lidar={"defender_visible_in_duel": False})
    env = tasks.load("duel", scenario=scen, config=cfg)
    ts = env.reset()
    assert ts.observation["attacker_state"][4 + 3] in (1.0, 2.0)


def test_defender_goal_is_the_attacker():
    # attacker due north of the defender: the defender's optimal ray points north
    scen = {
        "obstacles": FAR_OBSTACLE,
        "attacker": pose(50.0, 60.0, 0.0, 0.0),
        "defender": pose(50.0, 40.0, math.pi / 2 - math.radians(40), 0.0),
    }
    env = tasks.load("stage2", scenario=scen, opponent=lambda o: np.zeros(2))
    ts = env.reset()
    rays = ts.observation["state"][4:]
    assert int(np.argmax(rays)) == 5  # offset +40 deg: exactly along the line of sight


class _TorchOpponent:
    """A torch actor as a frozen opponent; records every action it returns."""

    def __init__(self):
        import torch

        torch.manual_seed(0)
        self.net = torch.nn.Sequential(
            torch.nn.Linear(11, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2), torch.nn.Tanh()
        )
        self.actions = []

    def param_hash(self):
        import hashlib

        h = hashlib.sha256()
        for p in self.net.parameters():
            h.update(p.detach().numpy().tobytes())
        return h.hexdigest()

    def __call__(self, obs):
        import torch

        with torch.no_grad():
            a = self.net(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(float)
        self.actions.append(a)
        return a


def test_frozen_opponent_unchanged_and_noise_free():
    opp = _TorchOpponent()
    before = opp.param_hash()
    cfg = replace(Config(), sim={"max_steps": 30})
    env = tasks.load("stage3", opponent=opp, config=cfg, seed=2)
    ts = env.reset()
    d = cfg.defender
    x, y = env.physics.position("defender")
    psi, v = env.physics.heading("defender"), env.physics.speed("defender")
    rng = np.random.default_rng(0)
    while not ts.last():
        ts = env.step(rng.uniform(-1, 1, 2))
        a = opp.actions[-1]
        x, y, psi, v = eq3(x, y, psi, v, a[0] * d.max_accel_kmps2, a[1] * d.max_turn_rate_radps, d)
        np.testing.assert_allclose(env.physics.position("defender"), [x, y], atol=1e-9)
    assert opp.param_hash() == before
    assert len(opp.actions) == env.task.steps


def test_scenario_file_lines_cycle(tmp_path):
    from uavmj.sim.scenarios import Scenario, save_scenarios

    rows = [np.array([[30.0 + k, 40.0, 4.0]]) for k in range(3)]
    path = save_scenarios(tmp_path / "s.jsonl", [Scenario(r) for r in rows])
    env = tasks.load("stage1", scenario=path)
    seen = []
    for _ in range(4):
        env.reset()
        seen.append(env.physics.obstacles()[0, 0])
    assert seen == [30.0, 31.0, 32.0, 30.0]


def test_bad_task_and_opponent_errors():
    with pytest.raises(ValueError, match="one of stage1"):
        tasks.load("stage9")
    with pytest.raises(ValueError, match="no opponent"):
        tasks.load("stage1", opponent=lambda o: o)


def test_scenario_without_obstacles():
    env = tasks.load("stage1", scenario={"obstacles": [], "attacker": pose(80, 70, 0.5, 0.3)})
    ts = env.reset()
    assert env.physics.obstacles().shape == (0, 3)
    np.testing.assert_array_equal(ts.observation["state"][4:] <= 2.0, True)
    n = 0
    while not ts.last():
        ts = env.step(np.array([1.0, 0.0]))
        n += 1
    # straight line at heading 0.5 from (80, 70) passes within 5 km of (95, 75)
    assert env.task.outcome == "target_reached" and n < 60
