"""The radar observation option (docs/design.md §3.10): the geometry on hand-made cases, the
normalisation and its inverse, the default leaving every observation as before, the batch's
radar numbers against the single task's, and the spaces and policy checks that follow."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uavmj.batch import BatchEnv, run_episodes
from uavmj.sim.config import Config, ConfigError, replace
from uavmj.sim.outcomes import OUTCOMES
from uavmj.sim.radar import radar_fields, radar_scale, radar_track, relative_motion
from uavmj.sim.scenarios import episode_scenario
from uavmj.tasks import load, rules
from uavmj.tasks.heuristics import OptimalRayPilot

V_A, V_D = 0.34, 0.30  # the paper's top speeds, km/s


def _track(own, heading, speed, other, other_vel):
    t = radar_track(np.array(own), heading, speed, np.array(other), np.array(other_vel))
    return [float(x) for x in t]


# ----------------------------------------------------------------------- geometry by hand
def test_head_on_crossing_and_receding_by_hand():
    # head-on: the other 10 km dead ahead, flying at us: range 10, bearing 0, closing at the
    # two speeds summed, the line of sight does not turn
    assert _track((0, 0), 0.0, V_D, (10, 0), (-V_A, 0)) == pytest.approx(
        [10, 0, 1, V_A + V_D, 0], abs=1e-15
    )
    # crossing: heading north at 0.30, the other 10 km east flying north at 0.34: it is on
    # our right (bearing -90 deg), the range holds, it draws ahead at 0.04 km/s over 10 km:
    # the line of sight turns counter-clockwise at 0.004 rad/s
    assert _track((0, 0), math.pi / 2, V_D, (10, 0), (0, V_A)) == pytest.approx(
        [10, -1, 0, 0, 0.004], abs=1e-15
    )
    # receding: the other 10 km ahead flying away, 0.04 km/s faster: opening, closing < 0
    assert _track((0, 0), 0.0, V_D, (10, 0), (V_A, 0)) == pytest.approx(
        [10, 0, 1, -0.04, 0], abs=1e-15
    )
    # zero range: bearing 0, no closing, no LOS rate (no division by zero)
    assert _track((5, 5), 1.0, V_D, (5, 5), (0, 0)) == [0, 0, 1, 0, 0]


def test_track_matches_finite_differences_of_the_geometry():
    # a 3-4-5 case at an odd heading: bearing from atan2, closing and LOS rate as the time
    # derivatives of the range and of the line-of-sight angle, by central differences
    own, h, v = np.array([1.0, 2.0]), math.pi / 4, 0.2
    other, w = np.array([4.0, 6.0]), np.array([0.0, -0.1])
    vo = v * np.array([math.cos(h), math.sin(h)])

    def at(t):
        d = (other + w * t) - (own + vo * t)
        return math.hypot(*d), math.atan2(d[1], d[0])

    eps = 1e-4
    (r1, l1), (r2, l2) = at(-eps), at(eps)
    rng, sin_b, cos_b, closing, los = _track(own, h, v, other, w)
    assert rng == pytest.approx(5.0)
    assert math.atan2(sin_b, cos_b) == pytest.approx(math.atan2(4, 3) - h)
    assert closing == pytest.approx(-(r2 - r1) / (2 * eps), rel=1e-8)
    assert los == pytest.approx((l2 - l1) / (2 * eps), rel=1e-8)
    # by hand: own velocity 0.1 sqrt2 (1, 1), relative velocity (-0.1 sqrt2, -0.1 - 0.1 sqrt2)
    assert closing == pytest.approx((0.7 * math.sqrt(2) + 0.4) / 5, abs=1e-15)
    assert los == pytest.approx((0.1 * math.sqrt(2) - 0.3) / 25, abs=1e-15)


def test_fields_are_normalised_with_their_stated_ranges_and_invert():
    cfg = Config()
    s = radar_scale(cfg)
    assert s.range_km == pytest.approx(math.hypot(100, 80))
    assert s.speed_kmps == pytest.approx(0.64) and s.los_rate_radps == pytest.approx(0.64)
    f = radar_fields(
        radar_track(np.zeros(2), 0.0, V_D, np.array([10.0, 0]), np.array([-V_A, 0])), cfg
    )
    np.testing.assert_allclose(f, [10 / math.hypot(100, 80), 0, 1, 1, 0], atol=1e-15)
    # inside the kill radius the LOS rate may exceed its scale: clipped to 1
    close = radar_fields(
        radar_track(np.zeros(2), 0.0, 0.0, np.array([0.1, 0]), np.array([0, V_A])), cfg
    )
    assert close[4] == 1.0
    # every state with the UAVs at least the kill radius apart inverts exactly
    rng = np.random.default_rng(0)
    n = 500
    own = rng.uniform(0, [100, 80], (n, 2))
    h, v = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, V_D, n)
    rel = rng.normal(0, 20, (n, 2))
    rel *= np.maximum(1.0, 1.0 / np.hypot(rel[:, 0], rel[:, 1]))[:, None]
    ang, sp = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, V_A, n)
    vel = sp[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    fields = radar_fields(radar_track(own, h, v, own + rel, vel), cfg)
    assert np.all(np.abs(fields[:, 3:]) < 1)  # no running state reaches the clip
    got_rel, got_vel = relative_motion(fields, h, v, cfg)
    np.testing.assert_allclose(got_rel, rel, atol=1e-12)
    np.testing.assert_allclose(got_vel, vel, atol=1e-12)


def test_radar_rows_pick_the_nearest_flying_defender():
    cfg = Config()
    pos = np.array([[50.0, 40], [60, 40], [50, 45], [50, 41]])  # attacker, then 3 defenders
    heads, speeds = np.array([0.0, math.pi, 0, 0]), np.array([0.3, 0.2, 0.1, 0.25])
    fly = np.array([True, True, True, False])  # the nearest (1 km off) crashed
    rows = rules.radar_rows(pos, heads, speeds, fly, cfg)
    vel = speeds[:, None] * np.stack([np.cos(heads), np.sin(heads)], axis=1)
    want_att = radar_fields(radar_track(pos[0], heads[0], speeds[0], pos[2], vel[2]), cfg)
    np.testing.assert_array_equal(rows[0], want_att)  # defender 1 (5 km) beats defender 0
    for i in (1, 2, 3):  # each defender's row is about the attacker
        want = radar_fields(radar_track(pos[i], heads[i], speeds[i], pos[0], vel[0]), cfg)
        np.testing.assert_array_equal(rows[i], want)


# ------------------------------------------------------------------ the option and its sizes
def test_config_option_and_observation_sizes():
    assert Config().observation.radar == "none"
    with pytest.raises(ConfigError, match=r"observation.radar = 'all' is not allowed.*'both'"):
        replace(Config(), observation={"radar": "all"})
    cases = {  # (radar, count) -> sizes of (attacker in stage 2, attacker in stage 3, defender_0)
        ("none", 1): (11, 11, 11),
        ("defender", 1): (11, 11, 16),
        ("both", 1): (11, 16, 16),
        ("both", 3): (11, 16, 16 + 6),
        ("none", 3): (11, 11, 11 + 6),
    }
    for (radar, n), want in cases.items():
        cfg = replace(Config(), observation={"radar": radar}, defender={"count": n})
        d = "defender" if n == 1 else "defender_0"
        got = tuple(rules.observation_size(u, cfg, s) for u, s in
                    (("attacker", "stage2"), ("attacker", "stage3"), (d, "stage2")))  # fmt: skip
        assert got == want, (radar, n)


#: recorded at commit d013c96, before the radar option existed, with the same call:
#: run_episodes("stage3", OptimalRayPilot("attacker", c), 6, seed=11, config=c,
#: opponent=OptimalRayPilot("defender", c), workers=1) for c = Config() with defender.count
#: 1 and 2: (outcome codes, lengths, attacker's return summed, interceptors)
BEFORE = {
    1: ([4] * 6, [193, 193, 194, 193, 199, 196], 113.7465289388532, [0] * 6),
    2: ([4] * 6, [192, 192, 193, 191, 198, 196], 112.00908269529118, [1] * 6),
}


@pytest.mark.parametrize("radar", ["none", "both"])
def test_eval_on_fixed_layouts_is_as_before(radar):
    """The default reproduces the figures recorded before the option; with the radar on,
    pilots that read their 11 numbers fly the same episodes (the radar changes no dynamics)."""
    for n, (codes, lengths, ret, icpt) in BEFORE.items():
        c = replace(Config(), defender={"count": n}, observation={"radar": radar})
        pilots = {side: OptimalRayPilot(side, c) for side in ("attacker", "defender")}
        r = run_episodes("stage3", pilots["attacker"], 6, seed=11, config=c,
                         opponent=pilots["defender"], progress=False, workers=1)  # fmt: skip
        assert r["outcome_codes"].tolist() == codes and r["lengths"].tolist() == lengths
        assert float(r["returns"]["attacker"].sum()) == ret and r["interceptors"].tolist() == icpt


def test_default_observation_is_the_paper_state():
    """With ``observation.radar = "none"`` every observation is the 11-number state of
    rules.uav_state on the physics' readings (paper eq. 4), re-derived here step by step."""
    cfg = replace(Config(), sim={"max_steps": 30})
    env = load("stage3", config=cfg, seed=2)
    pilot = OptimalRayPilot("attacker", cfg)
    ts = env.reset()
    phys, lidar = env.physics, cfg.lidar
    while not ts.last():
        for u in ("attacker", "defender"):
            obs = ts.observation[f"{u}_state"]
            assert obs.shape == (11,)
            frac = rules.measured_fractions(
                phys.ray_distances(u), cfg.uav(u).lidar_range_km, lidar, None, 0
            )
            goal = phys.position("attacker") if u == "defender" else rules.target_position(cfg)
            opt = rules.optimal_ray(
                frac, phys.heading(u), phys.position(u), goal, phys.ray_offsets()
            )
            want = rules.uav_state(phys.position(u), phys.heading(u), phys.speed(u), frac, opt,
                                   100.0, 80.0, cfg.uav(u).max_speed_kmps)  # fmt: skip
            np.testing.assert_array_equal(obs, want)
        ts = env.step(pilot(ts.observation["state"]))


# -------------------------------------------------------------- batch against the single task
CFG = replace(Config(), defender={"count": 2}, observation={"radar": "both"}, sim={"max_steps": 90})


def test_batch_radar_numbers_equal_the_single_tasks():
    """The duel with two defenders and the radar on both sides: world k of the batch and the
    single task given the same actions give the same observations at every step, the radar
    numbers (entries 11-15, after the state, before the team part) to the last bits (numpy's
    vectorised sin and cos may differ by an ulp between array shapes); in world 1
    defender_1 turns off the map and crashes, so the attacker's radar switches to defender_0."""
    scs = [episode_scenario(CFG, 5, k) for k in range(2)]
    env = BatchEnv("duel", 2, config=CFG, scenarios=scs)
    pilots = {u: OptimalRayPilot(u.split("_")[0], CFG) for u in env.learners}
    obs = env.reset()
    history = [(obs, None)]
    while env.n_active:
        ids = env.active_ids
        acts = {u: p(obs[u][ids][:, :11]) for u, p in pilots.items()}
        if 1 in ids:
            acts["defender_1"][list(ids).index(1)] = (1.0, 1.0)
        full = {u: np.full((2, 2), np.nan) for u in acts}
        for u in acts:
            full[u][ids] = acts[u]
        obs = env.step(acts).obs
        history.append((obs, full))
    assert not env.alive["defender_1"][1] and env.alive["defender_1"][0]
    for k, sc in enumerate(scs):
        single = load("duel", config=CFG, scenario=sc)
        ts = single.reset()
        for t, (h_obs, h_act) in enumerate(history):
            if t:
                alive = single.task.alive
                ts = single.step({u: h_act[u][k] for u in h_act if alive.get(u, True)})
            for u in env.active_uavs:
                got, want = ts.observation[f"{u}_state"], h_obs[u][k]
                assert got.shape == (16 + 3 * (u != "attacker"),)
                np.testing.assert_allclose(
                    got[11:16], want[11:16], rtol=0, atol=1e-14, err_msg=f"{u} step {t}"
                )
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
            if ts.last():
                break
        assert t == env.steps[k] and single.task.outcome == OUTCOMES[env.outcome[k]]


def test_adapters_and_policy_checks_follow_the_option(tmp_path):
    from uavmj.agents.policy import PolicyError, resolve_policy
    from uavmj.tasks.adapters import UavDuelParallelEnv, UavGymEnv

    one = replace(Config(), observation={"radar": "defender"})
    assert UavGymEnv("stage2", config=one).observation_space.shape == (16,)
    assert UavGymEnv("stage3", config=one).observation_space.shape == (11,)
    pz = UavDuelParallelEnv(config=CFG)
    assert [pz.observation_space(a).shape for a in pz.possible_agents] == [(16,), (19,), (19,)]
    # a paper policy (11 numbers) flies a radar world on its first 11
    assert resolve_policy("shipped:stage2_defender", "defender", one).obs_dim == 11

    class Wide:  # a trained policy's interface: 16 inputs
        obs_dim = 16
        config = {"observation": {"radar": "defender"}}

        def __call__(self, x):
            return np.zeros(x.shape[:-1] + (2,))

    assert resolve_policy(Wide(), "defender", one)  # callables pass as they are
    from uavmj.agents import policy as pol

    assert pol._obs_sizes("defender", one) == [11, 16]
    assert pol._obs_sizes("defender", CFG) == [11, 16, 19]
    assert pol._obs_sizes("attacker", one) == [11]
    with pytest.raises(PolicyError, match=r"length 16 .*observation.radar = 'defender'"):
        resolve_policy(_wide_file(tmp_path), "defender", Config())


def _wide_file(tmp_path):
    """A policy file whose actor takes 16 numbers, as one trained with the radar would."""
    from uavmj.agents.networks import Actor
    from uavmj.agents.policy import export_policy
    from uavmj.sim.config import config_to_dict

    path = tmp_path / "radar.pt"
    cfg = config_to_dict(replace(Config(), observation={"radar": "defender"}))
    export_policy(path, Actor(16, 2, (8,)), side="defender", stage="stage2", algo="ddpg",
                  config=cfg, episodes=1)  # fmt: skip
    return path


def test_a_radar_defender_trains_from_the_paper_actor(tmp_path, capsys):
    """Stage 2 with ``observation.radar = "defender"``: the learner takes 16 numbers and starts
    from the stage-1 attacker's 11-input actor with zero weights on the radar numbers, so
    before any update it flies as that actor does, whatever the radar says."""
    from uavmj.agents.policy import load_policy
    from uavmj.cli import main

    out = tmp_path / "s2"
    argv = ["train", "--stage", "stage2", "--attacker", "shipped:stage1_attacker", "--out"]
    argv += [str(out), "--episodes", "1", "--no-progress", "--set", "sim.max_steps=5"]
    assert main(argv + ["--set", "observation.radar=defender"]) == 0, capsys.readouterr().err
    assert json.loads((out / "run.json").read_text())["obs_dim"] == 16
    trained, init = load_policy(out / "policy.pt"), load_policy("shipped:stage1_attacker")
    x = np.random.default_rng(0).uniform(-1, 1, (5, 16))
    np.testing.assert_allclose(trained(x), init(x[:, :11]), atol=1e-6)
