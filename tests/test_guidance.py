"""The scripted radar defenders ``scripted:guard`` and ``scripted:pn`` (docs/design.md §3.11):
hand-made cases with a known answer, the obstacle avoidance, and their SPECs wherever a
defender is taken."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uavmj.batch import BatchEnv
from uavmj.sim.config import Config, replace
from uavmj.sim.outcomes import CODE, RUNNING
from uavmj.sim.radar import radar_fields, radar_track
from uavmj.tasks.guidance import GuardPilot, PNPilot, intercept_distance, scripted_defender

CFG = Config()
V_A, V_D = 0.34, 0.30
OMEGA = math.pi / 22.6  # the defender's turn limit, rad per 1-s step
K = V_D / V_A
FREE = [1.0, 1, 1, 2, 1, 1, 1]  # every ray free; the middle one marked optimal


def pilot_obs(own, heading, speed, attacker, att_vel, rays=FREE, cfg=CFG):
    """A defender's 11 numbers (paper eq. 4) followed by its 5 radar numbers, written out."""
    state = [own[0] / 100, own[1] / 80, heading / (2 * math.pi), speed / V_D, *rays]
    track = radar_track(np.array(own), heading, speed, np.array(attacker), np.array(att_vel))
    return np.concatenate([state, radar_fields(track, cfg)])


def toward(a, b, speed):
    d = np.subtract(b, a)
    return speed * d / np.hypot(*d)


TARGET = (95.0, 75.0)


# ------------------------------------------------------------------- the intercept point
def test_intercept_distance_by_hand_and_against_a_search():
    # head-on, 40 km apart: they close at (1 + k) per km the attacker flies, minus the kill
    # radius: s = (40 - 1) / (1 + k)
    s = intercept_distance(np.array([40.0, 0]), np.array([-1.0, 0]), K, 1.0, 100.0)
    assert s == pytest.approx(39 / (1 + K))
    # equal speeds, crossing: the attacker 20 km west and 20 km north, flying east; the
    # quadratic is linear: s = (|w|^2 - R^2) / (2 (R - w.u)) = 799 / 42
    s = intercept_distance(np.array([-20.0, 20]), np.array([1.0, 0]), 1.0, 1.0, 100.0)
    assert s == pytest.approx(799 / 42)
    assert math.hypot(-20 + 799 / 42, 20) == pytest.approx(1 + 799 / 42)  # reached on time
    # already within the kill radius: now; out of reach before the line ends: none
    assert intercept_distance(np.array([0.5, 0]), np.array([1.0, 0]), K, 1.0, 10.0) == 0
    assert np.isnan(intercept_distance(np.array([5.0, 0]), np.array([1.0, 0]), K, 1.0, 50.0))
    # random cases against the least s of a fine grid meeting |w + s u| <= R + k s
    rng = np.random.default_rng(1)
    n = 200
    w = rng.uniform(-40, 40, (n, 2))
    ang = rng.uniform(0, 2 * np.pi, n)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    k = rng.uniform(0.3, 1.6, n)
    length = rng.uniform(5, 60, n)
    got = intercept_distance(w, u, k, 1.0, length)
    grid = np.linspace(0, 60, 30001)
    for i in range(n):
        p = w[i] + grid[:, None] * u[i]
        ok = (np.hypot(p[:, 0], p[:, 1]) <= 1.0 + k[i] * grid) & (grid <= length[i])
        if ok.any():
            assert got[i] == pytest.approx(grid[np.argmax(ok)], abs=3e-3), i
        else:
            assert np.isnan(got[i]), i
    assert np.isfinite(got).sum() > 30 and np.isnan(got).sum() > 30  # both kinds occur


# ----------------------------------------------------------------------- the guard by hand
def test_guard_head_on_heads_straight_at_the_attacker():
    # the attacker flies from (50, 30) to the target along the diagonal the defender sits on
    own, att = (80.0, 60.0), (50.0, 30.0)
    h = 5 * math.pi / 4  # the defender faces it
    x = pilot_obs(own, h, V_D, att, toward(att, TARGET, V_A))
    point, found = GuardPilot(CFG).aim(x)
    s = (math.hypot(30, 30) - 1) / (1 + K)  # as the head-on case above
    assert found and point == pytest.approx(np.array(att) + s / math.sqrt(2), abs=1e-9)
    assert GuardPilot(CFG)(x) == pytest.approx([1.0, 0.0], abs=1e-9)


def test_guard_crossing_intercept_point_by_hand():
    # the attacker flies east along y = 75 at the defender's top speed; the defender, 20 km
    # east and 20 km south of it, heads north: the crossing case, s = 799 / 42
    own, att = (75.0, 55.0), (55.0, 75.0)
    x = pilot_obs(own, math.pi / 2, 0.2, att, (V_D, 0.0))
    point, found = GuardPilot(CFG).aim(x)
    assert found and point == pytest.approx([55 + 799 / 42, 75.0], abs=1e-9)
    want = math.atan2(20.0, 55 + 799 / 42 - 75) - math.pi / 2  # 2.8 deg left of north
    assert GuardPilot(CFG)(x) == pytest.approx([1.0, want / OMEGA], abs=1e-9)


def test_guard_falls_back_to_the_target_edge_when_the_attacker_is_past():
    # the attacker is 11.2 km from the target, the defender 27 km behind it: no point of the
    # line before the target's edge is reachable in time: it heads where the line meets it
    own, att = (60.0, 60.0), (85.0, 70.0)
    x = pilot_obs(own, 0.0, V_D, att, toward(att, TARGET, V_A))
    point, found = GuardPilot(CFG).aim(x)
    length = math.hypot(10, 5)
    edge = np.array(att) + (length - 5) * np.array([10, 5]) / length
    assert not found and point == pytest.approx(edge, abs=1e-9)


# ---------------------------------------------------------------------------- PN by hand
def test_pn_turns_at_n_times_the_los_rate():
    # heading north at 0.30 from (50, 40); the attacker 10 km east and north flying west at
    # 0.34: relative velocity (-0.34, -0.30), LOS rate (10 (-0.30) - 10 (-0.34)) / 200
    own, att = (50.0, 40.0), (60.0, 50.0)
    x = pilot_obs(own, math.pi / 2, V_D, att, (-V_A, 0.0))
    los = (10 * -0.30 - 10 * -0.34) / 200
    assert los == pytest.approx(0.002)
    assert PNPilot(CFG)(x) == pytest.approx([1.0, 3 * los / OMEGA], abs=1e-12)
    assert scripted_defender("pn:5", CFG)(x) == pytest.approx([1.0, 5 * los / OMEGA], abs=1e-12)
    # the range opening (the attacker west of it, flying west): it turns toward the
    # attacker, 90 deg to its left, as fast as it can
    x = pilot_obs(own, math.pi / 2, V_D, (40.0, 40.0), (-V_A, 0.0))
    assert PNPilot(CFG)(x) == pytest.approx([1.0, 1.0])


# --------------------------------------------------------------------- obstacle avoidance
def test_steering_picks_the_free_ray_nearest_to_the_wanted_heading():
    pilot = GuardPilot(CFG)
    own, att = (80.0, 60.0), (50.0, 30.0)  # head-on: it wants the attacker's direction
    v_att = toward(att, TARGET, V_A)
    h = 5 * math.pi / 4 + 0.05  # it faces 2.9 deg left of it
    # every ray but the two on the right hits something 2.4 km ahead: the free ray nearest
    # to the wanted heading is the one at -40 deg (marked 2: the freest nearest the attacker)
    right = [1.0, 2, 0.3, 0.3, 0.3, 0.3, 0.3]
    assert pilot(pilot_obs(own, h, V_D, att, v_att, right)) == pytest.approx([1.0, -1.0])
    # free rays at -40 and +40 deg, the three middle ones blocked: a tie across the way; it
    # turns away from the wanted heading (left), and keeps doing so as it turns
    middle = [1.0, 2, 0.3, 0.3, 0.3, 1, 1]
    assert pilot(pilot_obs(own, h, V_D, att, v_att, middle)) == pytest.approx([1.0, 1.0])
    # what is 2.4 km ahead does not matter when it goes 2 km: straight to the wanted heading
    near = (own[0] - 3 / math.sqrt(2), own[1] - 3 / math.sqrt(2))
    a = pilot(pilot_obs(own, h, V_D, near, v_att, middle))
    assert a == pytest.approx([1.0, -0.05 / OMEGA], abs=1e-9)
    # no ray clear: the optimal (marked) ray, as the pure-pursuit pilot flies
    dark = [0.1, 0.2, 0.3, 0.2, 0.3, 0.1, 2]
    assert pilot(pilot_obs(own, h, V_D, att, v_att, dark)) == pytest.approx([1.0, 1.0])


def test_neither_flies_into_an_obstacle_across_its_heading():
    """A defender 10 km from an obstacle of 5 km that lies across the heading the guard wants
    (and that PN holds: the LOS barely turns): flown straight on it crashes within 40 steps;
    the guard and PN, each on the batch's radar numbers, do not."""
    cfg = replace(CFG, obstacles={"radii_km": [5.0]}, sim={"max_steps": 80})
    own, att = (60.0, 50.0), (2.5, 2.5)
    v_att = toward(att, TARGET, V_A / 2)
    h0 = 5 * math.pi / 4
    point, found = GuardPilot(cfg).aim(pilot_obs(own, h0, V_D / 2, att, v_att, cfg=cfg))
    d = point - np.array(own)
    h = math.atan2(d[1], d[0]) % (2 * math.pi)  # face the guard's aim point
    centre = np.array(own) + 10 * np.array([math.cos(h), math.sin(h)])
    sc = {
        "obstacles": [[*centre, 5.0]],
        "attacker": {"x": att[0], "y": att[1], "heading": math.pi / 4, "speed": V_A / 2},
        "defender": {"x": own[0], "y": own[1], "heading": h, "speed": V_D / 2},
    }
    env = BatchEnv("stage2", 3, config=cfg, scenarios=[sc])
    env.reset()
    flyers = [GuardPilot(cfg), PNPilot(cfg), None]
    while env.n_active:
        ids, radar = env.active_ids, env.radar_view()
        state = env.states()["defender"][:, :11]
        acts = np.array([[1.0, 0.0]] * len(ids))
        for row, k in enumerate(ids):
            if flyers[k] is not None:
                x = np.concatenate([state[row], radar["defender"][row]])
                acts[row] = flyers[k](x)
        env.step(acts)
    assert found and env.outcome[2] == CODE["defender_hit_obstacle"] and env.steps[2] < 40
    for k in (0, 1):
        assert env.outcome[k] != CODE["defender_hit_obstacle"], k
        assert env.outcome[k] != RUNNING


# ------------------------------------------------------------------ SPECs and their users
def test_specs_resolve_and_refuse():
    from uavmj.agents.policy import PolicyError, load_policy, resolve_policy
    from uavmj.tasks.heuristics import OptimalRayPilot

    assert isinstance(resolve_policy("scripted:guard", "defender", CFG), GuardPilot)
    pn = resolve_policy("scripted:pn:4", "defender", CFG)
    assert isinstance(pn, PNPilot) and pn.gain == 4 and repr(pn) == "scripted:pn:4"
    assert resolve_policy("scripted:pn", "defender", CFG).gain == 3
    assert isinstance(resolve_policy("heuristic", "defender", CFG), OptimalRayPilot)
    assert isinstance(load_policy("heuristic:guard", side="defender"), GuardPilot)
    for spec, side, msg in (
        ("scripted:guard", "attacker", "flies the defender"),
        ("scripted:pn:0", "defender", r"gain N must be a number in \[0.5, 20\]"),
        ("scripted:pn:x", "defender", "gain N"),
        ("scripted:nope", "defender", "no such scripted pilot; one of scripted, .*:guard"),
        ("scripted:guard:2", "defender", "no such scripted pilot"),
    ):
        with pytest.raises(PolicyError, match=msg):
            resolve_policy(spec, side, CFG)
    with pytest.raises(ValueError, match="takes its 11 numbers and 5 radar numbers"):
        GuardPilot(CFG)(np.zeros(11))


def test_eval_train_and_teams_take_the_radar_defenders(tmp_path, capsys):
    """``uavmj eval`` with a radar defender as the learner on the single task (no radar in the
    config: the task feeds it its radar numbers), a team of two guards on the batch, and
    ``uavmj train`` against ``scripted:pn:4`` (the run records that pilot, not the task's
    pure pursuit)."""
    from uavmj.cli import main

    short = ["--set", "sim.max_steps=30", "--episodes", "2", "--quiet"]
    argv = ["eval", "--stage", "stage2", "--defender", "scripted:guard", "--backend", "single"]
    assert main(argv + short) == 0
    assert "vs defender scripted:guard" in capsys.readouterr().out
    argv = [
        "eval",
        "--stage",
        "stage3",
        "--defender",
        "scripted:pn",
        "--json",
        str(tmp_path / "e.json"),
    ]
    assert main(argv + short + ["--set", "defender.count=2"]) == 0
    assert sum(json.loads((tmp_path / "e.json").read_text())["outcomes"].values()) == 2
    out = tmp_path / "run"
    argv = ["train", "--stage", "stage3", "--defender", "scripted:pn:4", "--out", str(out)]
    argv += ["--episodes", "1", "--no-progress", "--set", "sim.max_steps=5"]
    assert main(argv) == 0, capsys.readouterr().err
    info = json.loads((out / "run.json").read_text())
    assert info["opponent_hash"] == [PNPilot(CFG, 4).param_hash()]
