"""Several defenders against one attacker (docs/design.md §12), and the one-defender reference.

The reference figures below were recorded at commit d69166c, before the lidar noise setting
(§3.9) and N defenders existed: with ``defender.count = 1`` and the noise off, the code must
reproduce those trajectories (outcomes, lengths and returns; observation sums as a checksum).
The rest: config and scenario checks, the crash-and-removal rule, interception by index, the
team observation, the adapters (``parallel_api_test`` for N = 3), batch against single env for
N = 3, the batch snapshot, and evaluation of a one-defender policy flying a team.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavmj.batch import BatchEnv, run_episodes
from uavmj.sim.config import Config, ConfigError, apply_overrides, replace
from uavmj.sim.outcomes import OUTCOMES, RUNNING
from uavmj.sim.scenarios import ScenarioError, episode_scenario, parse_scenario, scenario_list
from uavmj.tasks import load, rules
from uavmj.tasks.heuristics import OptimalRayPilot

REF_CFG = replace(Config(), sim={"max_steps": 200})
REF_LEARNERS = {"stage2": ("defender",), "stage3": ("attacker",), "duel": ("attacker", "defender")}
#: (outcome, steps, return of the learner(s), sum of every observation entry) per episode
REFERENCE = {
    "stage2/kinematic": [
        ("intercepted", 192, 74.51366340550129, 5914.764136793901),
        ("timeout", 200, 64.72733601540901, 6111.514943339824),
        ("intercepted", 195, 83.75152684454632, 6026.0688170220665),
        ("defender_out_of_bounds", 31, -17.670070628129608, 899.328430468945),
    ],
    "stage2/dynamic": [
        ("intercepted", 192, 74.50505001088331, 5913.12231935163),
        ("timeout", 200, 64.55459071797179, 6110.454267931836),
        ("intercepted", 195, 83.60253376197284, 6025.733084822477),
        ("defender_out_of_bounds", 32, -17.840896296853685, 928.4332019845814),
    ],
    "stage3/kinematic": [
        ("attacker_passed_defender", 193, 36.22421967473914, 5511.751394029571),
        ("timeout", 200, 17.980921065497252, 5639.974456951086),
        ("intercepted", 195, -2.149196352029225, 5461.848999405426),
        ("attacker_out_of_bounds", 23, -21.748475447930858, 584.2257839124422),
    ],
    "stage3/dynamic": [
        ("attacker_passed_defender", 193, 36.25819228886556, 5513.069181053518),
        ("timeout", 200, 17.671931406231113, 5635.044438479844),
        ("intercepted", 195, -2.2472138485390305, 5461.746065769653),
        ("attacker_out_of_bounds", 24, -22.445288721540734, 607.7535198614288),
    ],
    "duel/kinematic": [
        ("intercepted", 192, (14.959373170558626, 75.46572155414037), 3809.0619715922567),
        ("timeout", 200, (17.962811748134037, 63.72615043285635), 3922.2249928682527),
        ("intercepted", 193, (-3.164949939722262, 83.28960496796797), 3775.7363170264916),
        (
            "attacker_out_of_bounds",
            23,
            (-21.748475447930858, -2.2414868244563104),
            403.9487741398944,
        ),
    ],
    "duel/dynamic": [
        ("intercepted", 192, (14.8262904164156, 75.42081005867755), 3808.48295615926),
        ("timeout", 200, (17.472757275186087, 63.61184235457016), 3918.2682671941643),
        ("intercepted", 193, (-2.6196889476944456, 83.34794685662918), 3778.1619682135865),
        (
            "attacker_out_of_bounds",
            24,
            (-22.445288721540734, -2.3643530261445864),
            420.21069043932056,
        ),
    ],
}
#: run_episodes of 300 episodes (seed 4) with the scripted pilot as the learner
BATCH_REFERENCE = {
    "stage2": (
        {
            "defender_hit_obstacle": 3,
            "intercepted": 185,
            "attacker_passed_defender": 69,
            "timeout": 43,
        },
        58416,
        {"attacker": 5823.563328547501, "defender": 15786.949713075843},
    ),
    "stage3": (
        {
            "defender_hit_obstacle": 3,
            "intercepted": 177,
            "attacker_passed_defender": 72,
            "timeout": 48,
        },
        58494,
        {"attacker": 5598.8159977783125, "defender": 15668.206441658167},
    ),
}


def _wobble(a: np.ndarray, t: int, k: int) -> np.ndarray:
    """The recorded flights: the pilot with a smooth deterministic wobble; episode 3 turns left
    at full throttle until it leaves the arena."""
    if k == 3:
        return np.array([1.0, 0.5])
    d = 0.35 * np.array([np.sin(0.37 * t + k), np.cos(0.23 * t + 2 * k)])
    return np.clip(a + d, -1, 1)


def _reference_episodes(task: str, model: str, config: Config) -> list[tuple]:
    learners = REF_LEARNERS[task]
    out = []
    for k in range(4):
        env = load(task, model=model, config=config, scenario=episode_scenario(config, 3, k))
        pilots = {u: OptimalRayPilot(u, config) for u in learners}
        ts = env.reset()
        obs_sum = sum(float(np.sum(v)) for v in ts.observation.values())
        ret = dict.fromkeys(learners, 0.0)
        t = 0
        while not ts.last():
            t += 1
            if len(learners) == 1:
                (u,) = learners
                ts = env.step(_wobble(pilots[u](ts.observation["state"]), t, k))
                ret[u] += float(ts.reward)
            else:
                obs = ts.observation
                ts = env.step({u: _wobble(p(obs[f"{u}_state"]), t, k) for u, p in pilots.items()})
                for u in learners:
                    ret[u] += float(ts.reward[u])
            obs_sum += sum(float(np.sum(v)) for v in ts.observation.values())
        value = ret[learners[0]] if len(learners) == 1 else tuple(ret.values())
        out.append((env.task.outcome, env.task.steps, value, obs_sum))
    return out


@pytest.mark.parametrize("key", list(REFERENCE))
def test_one_defender_reproduces_the_recorded_trajectories(key):
    task, model = key.split("/")
    # the defaults, and the same settings written out: one defender, a noise-free lidar
    for config in (REF_CFG, replace(REF_CFG, lidar={"range_noise_std_m": 0, "dropout_prob": 0})):
        got = _reference_episodes(task, model, config)
        for (o, n, ret, s), (o_ref, n_ref, ret_ref, s_ref) in zip(got, REFERENCE[key], strict=True):
            assert (o, n) == (o_ref, n_ref)
            np.testing.assert_allclose(ret, ret_ref, rtol=0, atol=1e-9)
            assert s == pytest.approx(s_ref, abs=1e-7)


@pytest.mark.parametrize("task", list(BATCH_REFERENCE))
def test_one_defender_batch_reproduces_the_recorded_counts(task):
    (learner,) = REF_LEARNERS[task]
    res = run_episodes(
        task, OptimalRayPilot(learner, REF_CFG), 300, config=REF_CFG, seed=4, progress=False
    )
    counts, steps, returns = BATCH_REFERENCE[task]
    assert {k: v for k, v in res["outcomes"].items() if v} == counts
    assert res["env_steps"] == steps
    for u, total in returns.items():
        assert float(res["returns"][u].sum()) == pytest.approx(total, abs=1e-7)


# ------------------------------------------------------------------------------- N defenders
def _cfg(n: int, **sections) -> Config:
    cfg = replace(Config(), defender={"count": n}, sim={"max_steps": 120})
    return replace(cfg, **sections) if sections else cfg


def pose(x, y, heading, speed):
    return {"x": x, "y": y, "heading": heading, "speed": speed}


def test_count_is_validated_and_names_the_world():
    for bad in ("defender.count=0", "defender.count=5", "defender.count=1.5"):
        with pytest.raises(ConfigError, match=r"defender\.count .*\[1, 4\]"):
            apply_overrides(Config(), [bad])
    with pytest.raises(ConfigError, match="unknown key attacker.count"):
        apply_overrides(Config(), ["attacker.count=2"])
    cfg = apply_overrides(Config(), ["defender.count=3"])
    assert cfg.uavs == ("attacker", "defender_0", "defender_1", "defender_2")
    assert Config().uavs == ("attacker", "defender")
    assert cfg.uav("defender_2") is cfg.defender
    # the arc around the target: the middle one on the configured start, all 3.54 km out
    starts = [cfg.defender_start(i) for i in range(3)]
    assert starts[1] == (97.5, 77.5, cfg.defender.start_heading_rad)
    for x, y, _ in starts:
        assert math.hypot(x - 95.0, y - 75.0) == pytest.approx(math.hypot(2.5, 2.5))
    gaps = [math.dist(starts[i][:2], starts[i + 1][:2]) for i in range(2)]
    assert gaps[0] == pytest.approx(gaps[1]) and gaps[0] > 1.5
    # a spread that puts a start outside the arena is a one-line error naming the keys
    with pytest.raises(ConfigError, match="defender.spread_deg") as info:
        apply_overrides(
            Config(),
            [
                "defender.count=4",
                "defender.start_x_km=99",
                "defender.start_y_km=79.5",
                "defender.spread_deg=60",
            ],
        )
    assert "\n" not in str(info.value)


def test_scenario_defenders_list_and_its_errors():
    cfg3 = _cfg(3)
    starts = [pose(90.0, 70.0 + k, 3.9, 0.1) for k in range(3)]
    sc = parse_scenario({"obstacles": [], "defenders": starts}, "s", cfg3)
    assert sc.start("defender_2", cfg3).y == 72.0
    assert parse_scenario(sc.to_dict(), "again", cfg3).defenders == sc.defenders
    with pytest.raises(
        ScenarioError, match=r"s: field 'defenders' has 2 start\(s\) but defender.count = 3"
    ):
        parse_scenario({"obstacles": [], "defenders": starts[:2]}, "s", cfg3)
    with pytest.raises(
        ScenarioError, match="field 'defender' is one defender's start but defender.count = 3"
    ):
        parse_scenario({"obstacles": [], "defender": starts[0]}, "s", cfg3)
    with pytest.raises(ScenarioError, match="'defender' and 'defenders' both given"):
        parse_scenario({"obstacles": [], "defender": starts[0], "defenders": starts}, "s")
    with pytest.raises(ScenarioError, match=r"field 'defenders\[1\]'.x is missing"):
        parse_scenario({"obstacles": [], "defenders": [starts[0], {"y": 1}]}, "s")
    with pytest.raises(ScenarioError, match=r"field 'defenders\[2\]' at \(150, 72\) is not inside"):
        parse_scenario(
            {"obstacles": [], "defenders": [*starts[:2], pose(150, 72, 0, 0)]}, "s", cfg3
        )
    # the one-defender key keeps working for one defender; a list of one too
    cfg1 = _cfg(1)
    assert (
        parse_scenario({"obstacles": [], "defender": starts[0]}, "s", cfg1)
        .start("defender", cfg1)
        .y
        == 70.0
    )
    assert (
        parse_scenario({"obstacles": [], "defenders": starts[:1]}, "s", cfg1)
        .start("defender", cfg1)
        .y
        == 70.0
    )
    # an unchecked scenario meets the world's count when a task starts it
    env = load(
        "stage3", config=cfg3, scenario=scenario_list({"obstacles": [], "defenders": starts[:2]})[0]
    )
    with pytest.raises(ScenarioError, match="defender.count = 3"):
        env.reset()


def test_every_defender_has_its_body_lidar_and_hull():
    env = load("duel", config=_cfg(4))
    m = env.physics.model
    assert env.physics.uavs == ("attacker", *(f"defender_{i}" for i in range(4)))
    for i in range(4):
        u = f"defender_{i}"
        assert m.body(u).id > 0 and m.geom(f"{u}_hull").id > 0 and m.sensor(f"{u}_ray_6").id > 0
    assert m.nsensor == 5 * 7 and m.nu == 5 * 4
    assert env.task.learners == env.physics.uavs


def _straight(n_steps):
    return [np.zeros(2)] * n_steps


def test_a_crashed_defender_leaves_the_episode_and_the_lidar():
    """defender_1 flies south into the obstacle below it; the attacker, still above it, looks
    south along its middle ray: it sees the defender's hull, after the crash the obstacle."""
    cfg = _cfg(3, lidar={"defender_visible_in_duel": True})
    sc = {
        "obstacles": [[50.0, 40.0, 4.0]],
        "attacker": pose(50.0, 52.0, -math.pi / 2, 0.0),
        "defenders": [
            pose(90.0, 70.0, 0.0, 0.0),
            pose(50.0, 46.0, -math.pi / 2, 0.3),
            pose(80.0, 20.0, math.pi, 0.0),
        ],
    }
    env = load("duel", config=cfg, scenario=sc)
    ts = env.reset()
    task, physics = env.task, env.physics
    still = {u: np.zeros(2) for u in task.learners}
    mid = 3
    seen = []
    while task.alive["defender_1"]:
        assert task.outcome is None and task.steps < 20
        seen.append(physics.ray_distances("attacker")[mid])
        assert ts.observation["defender_0_state"][13] == 1.0  # defender_1's flag
        ts = env.step(still)
    crash = task.steps
    assert task.outcome is None and task.crash_steps == {"defender_1": crash}
    assert task.reward_terms["defender_1"]["sparse"] == cfg.reward.collision_reward
    assert ts.reward["defender_1"] == pytest.approx(sum(task.reward_terms["defender_1"].values()))
    assert all(d < 8.0 - 0.4 for d in seen)  # the hull, in front of the obstacle's top at y = 44
    final = ts.observation["defender_1_state"].copy()
    for _ in range(3):
        ts = env.step({u: a for u, a in still.items() if u != "defender_1"})
        assert task.outcome is None
        # gone from the attacker's lidar: its middle ray reaches the obstacle top, 8 km away
        assert physics.ray_distances("attacker")[mid] == pytest.approx(8.0, abs=1e-9)
        # gone from the map, stopped, zeros in the team-mates' observations, its own frozen
        assert "defender_1" not in physics.present_uavs() and physics.speed("defender_1") == 0
        np.testing.assert_array_equal(ts.observation["defender_0_state"][11:14], 0.0)
        np.testing.assert_array_equal(ts.observation["defender_2_state"][14:17], 0.0)
        np.testing.assert_allclose(ts.observation["defender_2_state"][11:14], [0.1, 0.625, 1])
        np.testing.assert_array_equal(ts.observation["defender_1_state"], final)
        assert ts.reward["defender_1"] == 0.0
    # the PettingZoo view: it terminated alone and left the agents
    from uavmj.tasks.adapters import UavDuelParallelEnv

    pz = UavDuelParallelEnv(config=cfg, scenario=sc)
    pz.reset()
    while "defender_1" in pz.agents:
        _, rewards, terms, truncs, _ = pz.step({a: np.zeros(2) for a in pz.agents})
    assert terms["defender_1"] and not terms["defender_0"]
    assert pz.agents == ["attacker", "defender_0", "defender_2"]
    assert rewards["defender_1"] < -9


def test_the_last_defender_to_crash_ends_the_episode_for_the_attacker():
    cfg = _cfg(2)
    sc = {
        "obstacles": [[20.0, 60.0, 4.0]],
        "attacker": pose(10.0, 10.0, 0.0, 0.0),
        "defenders": [pose(97.0, 40.0, 0.0, 0.3), pose(60.0, 76.0, math.pi / 2, 0.3)],
    }
    env = load("duel", config=cfg, scenario=sc)
    env.reset()
    while env.task.outcome is None:
        assert env.task.steps < 30
        env.step({u: np.zeros(2) for u in env.task.learners if env.task.alive.get(u, True)})
    first, last = env.task.crash_steps["defender_0"], env.task.crash_steps["defender_1"]
    assert first < last == env.task.steps  # the first crash left the episode running
    assert env.task.outcome == "defender_out_of_bounds" and env.task.success()


def test_interception_by_any_defender_records_its_index():
    cfg = _cfg(3)
    sc = {
        "obstacles": [[20.0, 60.0, 4.0]],
        "attacker": pose(60.0, 40.0, 0.0, 0.2),
        "defenders": [
            pose(40.0, 70.0, 0.0, 0.0),
            pose(80.0, 10.0, 0.0, 0.0),
            pose(61.1, 40.0, math.pi, 0.0),
        ],
    }
    env = load("duel", config=cfg, scenario=sc)
    env.reset()
    env.step({u: np.zeros(2) for u in env.task.learners})
    assert env.task.outcome == "intercepted" and env.task.interceptor == 2
    # the team's success: every flying defender gets +10, the attacker -10
    for u in env.task.learners:
        want = -10.0 if u == "attacker" else 10.0
        assert env.task.reward_terms[u]["sparse"] == want

    def still(obs):
        return np.zeros((len(obs), 2))

    policies = {"attacker": still, "defender": still}
    res = run_episodes("duel", policies, 1, config=cfg, scenarios=[sc], progress=False)
    assert res["interceptors"].tolist() == [2] and res["outcomes"]["intercepted"] == 1


def test_events_with_several_defenders():
    cfg = _cfg(3)
    obstacles = np.array([[50.0, 40.0, 4.0]])
    a = np.array([60.0, 60.0])
    pos = {
        "attacker": a,
        "defender_0": np.array([60.5, 60.0]),  # 0.5 km: would intercept, but crashed earlier
        "defender_1": np.array([60.0, 60.9]),  # 0.9 km
        "defender_2": np.array([59.1, 60.0]),  # 0.9 km: a tie, the lower index wins
    }
    alive = {
        "defender_0": np.array(False),
        "defender_1": np.array(True),
        "defender_2": np.array(True),
    }
    ev = rules.events(pos, obstacles, cfg, True, 1, alive=alive)
    assert OUTCOMES[int(ev.code)] == "intercepted" and int(ev.interceptor) == 1
    # the early end counts the flying defenders only; the target distance of a crashed one
    # does not matter
    far = {**pos, "defender_1": np.array([10.0, 10.0]), "defender_2": np.array([20.0, 20.0])}
    far["defender_0"] = np.array([94.0, 74.0])
    assert (
        OUTCOMES[int(rules.event_code(far, obstacles, cfg, True, 1, alive=alive))]
        == "attacker_passed_defender"
    )
    alive_all = dict.fromkeys(pos.keys() - {"attacker"}, np.array(True))
    assert int(rules.event_code(far, obstacles, cfg, True, 1, alive=alive_all)) == RUNNING
    # one defender into the obstacle: it crashes, the episode goes on; the attacker's crash on
    # the same step ends it first and the defender's crash does not count
    hit = {**far, "defender_1": np.array([50.0, 40.0])}
    ev = rules.events(hit, obstacles, cfg, True, 1, alive=alive_all)
    assert int(ev.code) == RUNNING and bool(ev.crashed["defender_1"])
    both = {**hit, "attacker": np.array([50.0, 41.0])}
    ev = rules.events(both, obstacles, cfg, True, 1, alive=alive_all)
    assert OUTCOMES[int(ev.code)] == "attacker_hit_obstacle" and not ev.crashed["defender_1"]
    sparse = rules.team_sparse_rewards(ev, alive_all, cfg.reward)
    assert sparse["attacker"] == -10.0 and all(sparse[u] == 0.0 for u in alive_all)
    # batched rows give the scalar answers
    rows = [pos, far, hit, both]
    stacked = {u: np.stack([r[u] for r in rows]) for u in pos}
    al = {u: np.array([bool(alive[u]), bool(alive[u]), True, True]) for u in alive}
    batch = rules.events(stacked, np.repeat(obstacles[None], 4, 0), cfg, True, np.ones(4), alive=al)
    for k, r in enumerate(rows):
        one = rules.events(r, obstacles, cfg, True, 1, alive={u: al[u][k] for u in al})
        assert int(one.code) == batch.code[k] and int(one.interceptor) == batch.interceptor[k]


def test_team_part_of_the_observation_is_switchable():
    cfg = _cfg(3)
    env = load("stage2", config=cfg, seed=3)
    ts = env.reset()
    assert ts.observation["state"].shape == (3, 17)
    own = {u: ts.observation[f"{u}_state"] for u in env.task.learners}
    p = {u: env.physics.position(u) for u in env.task.learners}
    rel = (p["defender_2"] - p["defender_0"]) / np.array([100.0, 80.0])
    np.testing.assert_allclose(own["defender_0"][14:], [*rel, 1.0], atol=1e-12)
    off = load("stage2", config=replace(cfg, defender={"team_obs": False}), seed=3)
    ts_off = off.reset()
    assert ts_off.observation["state"].shape == (3, 11)
    np.testing.assert_array_equal(ts_off.observation["state"], ts.observation["state"][:, :11])


def test_a_one_defender_policy_flies_a_team_on_its_own_state():
    """The frozen defender policy sees (obs_dim) 11 numbers of each defender's observation."""
    cfg = _cfg(3)
    seen = []

    class Eleven:
        obs_dim = 11

        def __call__(self, obs):
            seen.append(np.shape(obs))
            return OptimalRayPilot("defender", cfg)(obs)

    env = load("stage3", config=cfg, opponent=Eleven(), seed=1)
    env.reset()
    env.step(np.zeros(2))
    assert seen == [(11,)] * 3
    seen.clear()
    b = BatchEnv("stage3", 4, config=cfg, opponent=Eleven())
    b.reset()
    b.step(np.zeros((4, 2)))
    assert seen == [(12, 11)]  # the three defenders of four worlds in one call


def test_gymnasium_and_pettingzoo_with_three_defenders():
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import parallel_api_test

    from uavmj.tasks.adapters import UavDuelParallelEnv, UavGymEnv

    cfg = _cfg(3, sim={"max_steps": 40})
    gym_env = UavGymEnv("stage2", config=cfg)
    assert gym_env.observation_space.shape == (3, 17) and gym_env.action_space.shape == (3, 2)
    check_env(gym_env, skip_render_check=True)
    _, _, _, _, info = gym_env.step(gym_env.action_space.sample())
    assert info["rewards"].shape == (3,) and "interceptor" in info
    check_env(UavGymEnv("stage3", config=cfg), skip_render_check=True)
    pz = UavDuelParallelEnv(config=cfg)
    assert pz.possible_agents == ["attacker", "defender_0", "defender_1", "defender_2"]
    parallel_api_test(pz, num_cycles=100)
    assert UavDuelParallelEnv(config=_cfg(1)).possible_agents == ["attacker", "defender"]


# ------------------------------------------------------- batch against the single env, N = 3
#: flight modes per world: the pilots; the pilots with noise; defender_1 turns left at full
#: throttle from the start (out of the arena, the others fly on); defender_2 straight on
MODES = ("pilot", "noisy", "left", "straight")
CFG3 = _cfg(3)


def _batch_run(task, model, rays, seed=21):
    n = len(MODES)
    scs = [episode_scenario(CFG3, seed, k) for k in range(n)]
    env = BatchEnv(task, n, model=model, config=CFG3, scenarios=scs, rays=rays)
    pilots = {u: OptimalRayPilot(u.split("_")[0], CFG3) for u in env.learners}
    rng = np.random.default_rng(seed)
    obs = env.reset()
    history = [{"obs": obs}]
    while env.n_active:
        ids = env.active_ids
        actions = {}
        for u, pilot in pilots.items():
            a = pilot(obs[u][ids][:, :11])
            for row, k in enumerate(ids):
                if MODES[k] == "noisy":
                    a[row] += rng.normal(0, 0.3, 2)
                elif MODES[k] == "left" and u == "defender_1":
                    a[row] = (1.0, 1.0)
                elif MODES[k] == "straight" and u == "defender_2":
                    a[row] = (1.0, 0.0)
            actions[u] = np.clip(a, -1, 1)
        full = {u: np.full((n, 2), np.nan) for u in pilots}
        for u in pilots:
            full[u][ids] = actions[u]
        step = env.step(actions)
        obs = step.obs
        history.append({"obs": obs, "actions": full, "reward": step.reward, "done": step.done})
    return env, scs, history


def _replay(task, model, env, scs, history, atol):
    learners = env.learners
    for k, sc in enumerate(scs):
        single = load(task, model=model, config=CFG3, scenario=sc)
        ts = single.reset()
        for u in env.active_uavs:
            np.testing.assert_allclose(
                ts.observation[f"{u}_state"], history[0]["obs"][u][k], atol=atol
            )
        t = 0
        while not ts.last():
            t += 1
            h = history[t]
            if single.task.learner and len(learners) > 1:
                action = np.stack([h["actions"][u][k] for u in learners])
            elif single.task.learner:
                action = h["actions"][learners[0]][k]
            else:
                action = {u: h["actions"][u][k] for u in learners if single.task.alive.get(u, True)}
            ts = single.step(action)
            for u in env.active_uavs:
                np.testing.assert_allclose(
                    ts.observation[f"{u}_state"], h["obs"][u][k], rtol=0, atol=atol, err_msg=u
                )
            reward = h["reward"]
            for i, u in enumerate(learners):
                got = (
                    ts.reward
                    if len(learners) == 1
                    else (ts.reward[i] if single.task.learner else ts.reward[u])
                )
                want = reward if len(learners) == 1 else reward[u]
                assert float(got) == pytest.approx(want[k], abs=atol), (u, t)
            assert bool(h["done"][k]) == ts.last()
        assert t == env.steps[k]
        assert single.task.outcome == OUTCOMES[env.outcome[k]]
        assert (
            single.task.interceptor if single.task.interceptor is not None else -1
        ) == env.interceptor[k]
        for d in env.defenders:
            assert single.task.alive[d] == env.alive[d][k]


@pytest.mark.parametrize(
    "task, model, rays",
    [
        ("duel", "kinematic", "sensor"),
        ("duel", "dynamic", "ray"),
        ("stage2", "kinematic", "ray"),
        ("stage3", "dynamic", "sensor"),
    ],
)
def test_three_defenders_world_k_replays_the_single_env(task, model, rays):
    env, scs, history = _batch_run(task, model, rays)
    _replay(task, model, env, scs, history, atol=1e-12 if rays == "sensor" else 1e-9)
    if task != "stage3":  # the defenders sent off the map crash and leave, the others fly on
        assert not env.alive["defender_1"][2] and not env.alive["defender_2"][3]
        assert env.steps[2] > 20 and env.steps[3] > 20


def test_three_defender_snapshot_continues_bit_for_bit():
    env, _, history = _batch_run("duel", "kinematic", "ray")
    scs = [episode_scenario(CFG3, 21, k) for k in range(4)]
    a = BatchEnv("duel", 4, config=CFG3, scenarios=scs)
    b = BatchEnv("duel", 4, config=CFG3, scenarios=scs)
    a.reset()
    t = 0
    while a.alive["defender_1"][2] or t < 3:  # past defender_1's crash in world 2
        t += 1
        a.step({u: np.nan_to_num(v[a.active_ids]) for u, v in history[t]["actions"].items()})
    assert a.n_active == 4
    b.set_state(a.get_state())
    for h in history[t + 1 :]:
        acts = {u: np.nan_to_num(v[a.active_ids]) for u, v in h["actions"].items()}
        sa, sb = a.step(acts), b.step(acts)
        for u in sa.obs:
            np.testing.assert_array_equal(sa.obs[u], sb.obs[u])
            np.testing.assert_array_equal(sa.obs[u], h["obs"][u])
        if not a.n_active:
            break
    np.testing.assert_array_equal(a.outcome, b.outcome)
    np.testing.assert_array_equal(a.interceptor, b.interceptor)


def test_eval_command_flies_three_defenders_with_one_policy(capsys):
    from uavmj.cli import main

    rc = main(
        [
            "eval",
            "--stage",
            "stage3",
            "--set",
            "defender.count=3",
            "--set",
            "sim.max_steps=60",
            "--attacker",
            "heuristic",
            "--defender",
            "shipped:stage2_defender",
            "--episodes",
            "8",
            "--quiet",
        ]
    )
    assert rc == 0
    assert "stage3" in capsys.readouterr().out


@pytest.mark.parametrize("rays", ["ray", "sensor"])
def test_a_defenders_lidar_sees_no_team_mate_the_attackers_sees_them_all(rays):
    """Three in a row along +x: the attacker at x = 25 looks east at defender_0 (x = 30), whose
    middle ray points at defender_1 (x = 34): the attacker reads defender_0's hull at 4.5 km,
    defender_0 reads past its team-mate (the obstacle at x = 46 is 16 km away: free)."""
    cfg = _cfg(2)
    sc = {
        "obstacles": [[50.0, 20.0, 4.0]],
        "attacker": pose(25.0, 20.0, 0.0, 0.0),
        "defenders": [pose(30.0, 20.0, 0.0, 0.0), pose(34.0, 20.0, 0.0, 0.0)],
    }
    single = load("duel", config=cfg, scenario=sc)
    ts = single.reset()
    mid = 4 + 3
    assert single.physics.ray_distances("attacker")[3] == pytest.approx(4.5, abs=1e-9)
    assert ts.observation["attacker_state"][mid] == pytest.approx(4.5 / 12, abs=1e-9)
    # defender_0 reads nothing within its 8 km, its team-mate 3.5 km ahead included
    np.testing.assert_array_equal(single.physics.rays("defender_0"), 1.0)
    assert ts.observation["defender_0_state"][4:11].min() == 1.0
    batch = BatchEnv("duel", 1, config=cfg, scenarios=[sc], rays=rays)
    obs = batch.reset()
    for u in batch.active_uavs:
        np.testing.assert_allclose(obs[u][0], ts.observation[f"{u}_state"], atol=1e-9)
