"""uavmj.tasks.rules against independent re-statements of the paper's rules.

The reward is paper eq. 7-9 written again with ``math``; the event cases place UAVs exactly on
each boundary, circle and radius; worlds where two events fire at once check the OUTCOMES order.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from uavmj.sim.config import Config, replace
from uavmj.sim.outcomes import CODE, OUTCOMES, RUNNING
from uavmj.sim.scenarios import Scenario, ScenarioError, scenario_list
from uavmj.tasks import rules

CFG = Config()
A = CFG.arena
T = CFG.target
#: one obstacle of radius 4 km at (50, 40)
OBSTACLES = np.array([[50.0, 40.0, 4.0], [20.0, 60.0, 5.0]])
#: a quiet pose: inside the arena, off the obstacles, far from the target and the other UAV
CALM = {"attacker": np.array([10.0, 10.0]), "defender": np.array([80.0, 20.0])}


def _code(positions, early_end=True, steps=1, config=CFG, obstacles=OBSTACLES):
    return int(rules.event_code(positions, obstacles, config, early_end, steps))


# ---------------------------------------------------------------------------- rewards
def _paper_reward(prev_d, d, frac, v, v_max, offset, sparse, w):
    """Paper eq. 7-9 as read in docs/design.md §3.3-3.4, term by term."""
    r_d = prev_d - d
    r_h = sum(x - 1.0 for x in frac)
    r_v = v / v_max
    wrapped = math.remainder(offset, 2 * math.pi)  # in [-pi, pi]
    r_c = -abs(wrapped) / math.pi
    return (
        w.w_distance * r_d + w.w_lidar * r_h + w.w_speed * r_v + w.w_heading * r_c + sparse,
        {"distance": r_d, "lidar": r_h, "speed": r_v, "heading": r_c},
    )


def test_reward_is_the_papers_weighted_sum():
    rng = np.random.default_rng(0)
    w = replace(CFG, reward={"w_distance": 0.7, "w_lidar": 0.1, "w_speed": 0.4}).reward
    n = 50
    prev_d, d = rng.uniform(0, 100, n), rng.uniform(0, 100, n)
    frac = rng.uniform(0, 1, (n, 7))
    v = rng.uniform(0, 0.34, n)
    offset = rng.uniform(-4, 4, n)
    sparse = rng.choice([-10.0, 0.0, 10.0], n)
    out = rules.reward(prev_d, d, frac, v, 0.34, offset, sparse, w)
    assert tuple(out.parts) == rules.REWARD_TERMS
    for k in range(n):
        total, raw = _paper_reward(prev_d[k], d[k], frac[k], v[k], 0.34, offset[k], sparse[k], w)
        assert out.total[k] == pytest.approx(total, abs=1e-12)
        for name, value in raw.items():
            assert getattr(out.raw, name)[k] == pytest.approx(value, abs=1e-12)
        assert out.parts["sparse"][k] == sparse[k]
        assert out.parts["distance"][k] == pytest.approx(0.7 * raw["distance"], abs=1e-12)
    # the total is the parts summed in REWARD_TERMS order, exactly
    acc = 0.0
    for name in rules.REWARD_TERMS:
        acc = acc + out.parts[name]
    np.testing.assert_array_equal(out.total, acc)


def test_reward_on_scalars_matches_the_batch():
    w = CFG.reward
    batch = rules.reward(
        np.array([3.0, 1.0]), np.array([2.5, 1.5]), np.full((2, 7), 0.5), np.array([0.1, 0.2]),
        0.3, np.array([0.2, -3.0]), np.array([0.0, 10.0]), w,
    )  # fmt: skip
    one = rules.reward(1.0, 1.5, np.full(7, 0.5), 0.2, 0.3, -3.0, 10.0, w)
    assert float(one.total) == batch.total[1]
    # heading term: an optimal ray straight ahead costs nothing, one behind costs 1 (weighted)
    ahead = rules.reward(0.0, 0.0, np.ones(7), 0.0, 0.3, 0.0, 0.0, w)
    behind = rules.reward(0.0, 0.0, np.ones(7), 0.0, 0.3, math.pi, 0.0, w)
    assert float(ahead.total) == 0.0
    assert float(behind.total) == pytest.approx(-w.w_heading)


@pytest.mark.parametrize(
    "outcome, att, dfd",
    [
        ("attacker_out_of_bounds", -10.0, 0.0),
        ("attacker_hit_obstacle", -10.0, 0.0),
        ("defender_out_of_bounds", 0.0, -10.0),
        ("defender_hit_obstacle", 0.0, -10.0),
        ("intercepted", -10.0, 10.0),
        ("target_reached", 10.0, -10.0),
        ("attacker_passed_defender", 10.0, -10.0),
        ("timeout", 0.0, 0.0),
    ],
)
def test_sparse_rewards_per_outcome(outcome, att, dfd):
    a, d = rules.sparse_rewards(np.array([CODE[outcome], RUNNING]), CFG.reward)
    assert (a[0], d[0]) == (att, dfd)
    assert (a[1], d[1]) == (0.0, 0.0)


# ----------------------------------------------------------------------------- events
def _on_circle(k: int, angle: float) -> np.ndarray:
    x, y, r = OBSTACLES[k]
    return np.array([x + r * math.cos(angle), y + r * math.sin(angle)])


#: for each outcome: positions that fire it and nothing earlier in OUTCOMES order
CASES = {
    "attacker_out_of_bounds": {**CALM, "attacker": np.array([A.x_min_km, 30.0])},
    "attacker_hit_obstacle": {**CALM, "attacker": np.array([46.0, 40.0])},  # on the circle
    "defender_out_of_bounds": {**CALM, "defender": np.array([60.0, A.y_max_km])},
    "defender_hit_obstacle": {**CALM, "defender": np.array([20.0, 55.0])},
    "intercepted": {"attacker": np.array([30.0, 30.0]), "defender": np.array([30.0, 31.0])},
    "target_reached": {
        "attacker": np.array([T.x_km - T.radius_km, T.y_km]),
        "defender": np.array([T.x_km - 3.0, T.y_km - 3.0]),  # closer to the target
    },
    "attacker_passed_defender": {
        "attacker": np.array([70.0, 60.0]),
        "defender": np.array([40.0, 20.0]),
    },
}


@pytest.mark.parametrize("outcome", list(CASES))
def test_each_event_fires_alone(outcome):
    assert _code(CASES[outcome]) == CODE[outcome]


def test_calm_world_runs_until_the_timeout():
    assert _code(CALM) == RUNNING
    m = CFG.sim.max_steps
    assert _code(CALM, steps=m - 1) == RUNNING
    assert _code(CALM, steps=m) == CODE["timeout"]
    # an event on the last step is the event, not a timeout
    assert _code(CASES["intercepted"], steps=m) == CODE["intercepted"]


def test_just_inside_the_limits_fires_nothing():
    eps = 1e-9
    pos = {**CALM, "attacker": np.array([A.x_min_km + eps, 30.0])}
    assert _code(pos) == RUNNING
    pos = {**CALM, "attacker": np.array([46.0 - eps, 40.0])}
    assert _code(pos) == RUNNING
    pos = {"attacker": np.array([30.0, 30.0]), "defender": np.array([30.0, 31.0 + eps])}
    assert _code(pos, early_end=False) == RUNNING
    pos = {"attacker": np.array([T.x_km - T.radius_km - eps, T.y_km])}
    assert _code(pos) == RUNNING


def test_early_end_only_when_the_stage_has_it_and_both_fly():
    pos = CASES["attacker_passed_defender"]
    assert _code(pos, early_end=False) == RUNNING
    assert _code({"attacker": pos["attacker"]}, early_end=True) == RUNNING


def test_absent_uavs_fire_no_event():
    # stage 1: only the attacker flies; a defender position is never looked at
    assert _code({"attacker": CALM["attacker"]}) == RUNNING
    # the defender alone out of the arena ends the episode; without it, nothing happens
    assert _code({"defender": np.array([-1.0, 10.0])}) == CODE["defender_out_of_bounds"]


def _merge(first: str, second: str) -> dict[str, np.ndarray] | None:
    """Positions that fire both events, or None where they cannot (same UAV, two places)."""
    a, b = CASES[first], CASES[second]
    moved_a = {u for u in a if not np.array_equal(a[u], CALM.get(u))}
    moved_b = {u for u in b if not np.array_equal(b[u], CALM.get(u))}
    if moved_a & moved_b:
        return None
    return {u: (a[u] if u in moved_a else b[u]) for u in ("attacker", "defender")}


def test_two_events_on_one_step_take_the_earlier_outcome():
    checked = 0
    for first, second in itertools.combinations(CASES, 2):
        pos = _merge(first, second)
        if pos is None:
            continue
        assert _code(pos) == min(CODE[first], CODE[second]), (first, second)
        checked += 1
    assert checked >= 3
    # crash and interception at once: the crash wins
    pos = {"attacker": np.array([A.x_max_km, 40.0]), "defender": np.array([A.x_max_km - 0.5, 40.0])}
    assert _code(pos) == CODE["attacker_out_of_bounds"]
    # interception inside the target zone: the interception wins
    pos = {"attacker": np.array([T.x_km, T.y_km]), "defender": np.array([T.x_km + 0.5, T.y_km])}
    assert _code(pos) == CODE["intercepted"]
    # both UAVs crash: the attacker's crash is listed first
    pos = {"attacker": np.array([46.0, 40.0]), "defender": np.array([A.x_min_km, 40.0])}
    assert _code(pos) == CODE["attacker_hit_obstacle"]


def test_batched_codes_equal_the_scalar_codes():
    worlds = list(CASES.values()) + [CALM]
    batch = {u: np.stack([w[u] for w in worlds]) for u in ("attacker", "defender")}
    obstacles = np.broadcast_to(OBSTACLES, (len(worlds), *OBSTACLES.shape))
    steps = np.arange(len(worlds)) + CFG.sim.max_steps - 1
    codes = rules.event_code(batch, obstacles, CFG, True, steps)
    expect = [_code(w, steps=int(s)) for w, s in zip(worlds, steps, strict=True)]
    assert codes.tolist() == expect
    assert codes[-1] == CODE["timeout"]
    # the broadphase mask only skips rows; rows it keeps are tested exactly
    hit_row = list(CASES).index("attacker_hit_obstacle")
    none = {u: np.zeros(len(worlds), dtype=bool) for u in batch}
    every = {u: np.ones(len(worlds), dtype=bool) for u in batch}
    masked = rules.event_code(batch, obstacles, CFG, True, steps, none)
    assert masked[hit_row] != CODE["attacker_hit_obstacle"]
    full = rules.event_code(batch, obstacles, CFG, True, steps, every)
    np.testing.assert_array_equal(full, codes)


def test_terminal_discount():
    assert float(rules.terminal_discount(CODE["timeout"])) == 1.0
    for name in OUTCOMES[:-1]:
        assert float(rules.terminal_discount(CODE[name])) == 0.0


# ------------------------------------------------------------- actions, heading, state
def test_action_scaling_clips_then_scales():
    a_max, w_max = 0.02, 0.2
    acts = np.array([[0.5, -0.25], [3.0, -7.0], [-1.0, 1.0], [1.0 + 1e-12, 0.0]])
    accel, turn = rules.scale_action(acts, a_max, w_max)
    np.testing.assert_allclose(accel, [0.01, a_max, -a_max, a_max], rtol=0, atol=1e-15)
    np.testing.assert_allclose(turn, [-0.05, -w_max, w_max, 0.0], rtol=0, atol=1e-15)
    assert np.all(np.abs(accel) <= a_max) and np.all(np.abs(turn) <= w_max)
    a1, w1 = rules.scale_action(np.array([3.0, -7.0]), a_max, w_max)
    assert (float(a1), float(w1)) == (a_max, -w_max)


def test_heading_wrap():
    two_pi = 2 * math.pi
    got = rules.wrap_heading(np.array([-1e-17, two_pi, 7.0, -0.5, 0.0, 3.0]))
    expect = [0.0, 0.0, 7.0 - two_pi, two_pi - 0.5, 0.0, 3.0]
    np.testing.assert_allclose(got, expect, rtol=0, atol=1e-15)
    assert np.all((got >= 0) & (got < two_pi))
    assert float(rules.wrap_heading(-1e-17)) == 0.0


def test_observe_goal_lookup_and_state():
    pos = {"attacker": np.array([[10.0, 20.0]]), "defender": np.array([[13.0, 24.0]])}
    heading = {"attacker": np.array([0.5]), "defender": np.array([math.pi])}
    speed = {"attacker": np.array([0.17]), "defender": np.array([0.15])}
    frac = {u: np.array([[1.0, 0.5, 1.0, 1.0, 0.2, 1.0, 0.9]]) for u in pos}
    offsets = np.linspace(-math.pi / 3, math.pi / 3, 7)
    obs = rules.observe(pos, heading, speed, frac, offsets, CFG)
    # the defender chases the attacker: its goal distance is theirs (a 3-4-5 triangle)
    assert obs["defender"].goal_distance[0] == pytest.approx(5.0)
    target = math.hypot(T.x_km - 10.0, T.y_km - 20.0)
    assert obs["attacker"].goal_distance[0] == pytest.approx(target)
    s = obs["attacker"].state[0]
    assert s.shape == (11,)
    v_max = CFG.uav("attacker").max_speed_kmps
    np.testing.assert_allclose(
        s[:4], [10 / A.x_max_km, 20 / A.y_max_km, 0.5 / (2 * math.pi), 0.17 / v_max]
    )
    # the optimal ray: among the free rays (0, 2, 3, 5) the one closest to the line of sight
    # to the goal (the target; for the defender, the attacker)
    goals = {"attacker": (T.x_km, T.y_km), "defender": (10.0, 20.0)}
    for u, (gx, gy) in goals.items():
        x, y = pos[u][0]
        los = math.atan2(gy - y, gx - x)
        free = [0, 2, 3, 5]
        off = [abs(math.remainder(heading[u][0] + offsets[i] - los, 2 * math.pi)) for i in free]
        best = free[int(np.argmin(off))]
        state = obs[u].state[0]
        assert list(np.flatnonzero(state[4:] == 2.0)) == [best], u
        assert obs[u].optimal_offset[0] == offsets[best]
        np.testing.assert_array_equal(np.delete(state[4:], best), np.delete(frac[u][0], best))
    assert list(np.flatnonzero(obs["defender"].state[0, 4:] == 2.0)) == [5]


# ---------------------------------------------------------------------- scenario lists
def test_scenario_list_forms_and_errors(tmp_path):
    sc = Scenario(obstacles=np.array([[30.0, 30.0, 4.0], [60.0, 40.0, 5.0]]))
    d = sc.to_dict()
    assert scenario_list(None) is None
    assert scenario_list(sc)[0] is sc
    assert scenario_list(d)[0].radii_km == sc.radii_km
    path = tmp_path / "s.jsonl"
    path.write_text(json.dumps(d) + "\n" + json.dumps(d) + "\n")
    assert len(scenario_list(path)) == 2
    assert len(scenario_list(str(path))) == 2
    assert len(scenario_list([sc, d])) == 2
    with pytest.raises(ScenarioError, match="empty"):
        scenario_list([])
    other = Scenario(obstacles=np.array([[30.0, 30.0, 4.0], [60.0, 40.0, 6.0]]))
    with pytest.raises(ScenarioError, match="scenario 2 has obstacle radii .* one batch"):
        scenario_list([sc, other], "batch")
