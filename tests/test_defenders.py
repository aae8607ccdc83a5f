"""The one-defender reference: today's trajectories against figures recorded before changes.

The reference figures below were recorded at commit d69166c, before the lidar noise setting
(docs/design.md §3.9) existed: with the noise off, the code must reproduce those trajectories
(outcomes, lengths and returns; observation sums as a checksum).
"""

from __future__ import annotations

import numpy as np
import pytest

from uavmj.batch import run_episodes
from uavmj.sim.config import Config, replace
from uavmj.sim.scenarios import episode_scenario
from uavmj.tasks import load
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
