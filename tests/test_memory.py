"""The memory option ``observation.previous_actions`` (docs/design.md §3.12): the default
leaving every observation as before, the history after a reset and after hand-made actions
(a learner's and a frozen opponent's own), the batch against the single task, the snapshot,
the replay's next observations, and a train / eval round trip with its policy checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from helpers import SMALL, set_flags

from uavmj.agents.checkpoint import load_checkpoint
from uavmj.agents.policy import PolicyError, load_policy, resolve_policy
from uavmj.batch import BatchEnv, run_episodes
from uavmj.cli import main
from uavmj.sim.config import Config, ConfigError, replace
from uavmj.sim.outcomes import OUTCOMES
from uavmj.sim.scenarios import episode_scenario
from uavmj.tasks import load, rules
from uavmj.tasks.heuristics import OptimalRayPilot
from uavmj.tasks.task import learner_actions

K2 = {"previous_actions": 2}


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread, as training uses (two crawl on a shared 2-core box; a batched actor's
    last bits depend on the thread count, so the recorded figures are of one)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _cfg(**sections) -> Config:
    return replace(Config(), **sections)


# ------------------------------------------------------------------ the option and its sizes
def test_option_range_and_observation_sizes():
    from uavmj.tasks.adapters import UavDuelParallelEnv, UavGymEnv

    assert Config().observation.previous_actions == 0
    with pytest.raises(ConfigError, match=r"observation.previous_actions = 9 .*\[0, 8\]"):
        _cfg(observation={"previous_actions": 9})
    # (radar, k, defenders) -> (attacker in stage 1, attacker in stage 3, defender_0)
    cases = {
        ("none", 0, 1): (11, 11, 11),
        ("none", 2, 1): (15, 15, 15),
        ("none", 8, 1): (27, 27, 27),
        ("both", 2, 3): (15, 20, 11 + 5 + 4 + 6),
    }
    for (radar, k, n), want in cases.items():
        c = _cfg(observation={"radar": radar, "previous_actions": k}, defender={"count": n})
        d = "defender" if n == 1 else "defender_0"
        got = tuple(rules.observation_size(u, c, s) for u, s in
                    (("attacker", "stage1"), ("attacker", "stage3"), (d, "stage2")))  # fmt: skip
        assert got == want, (radar, k, n)
    c = _cfg(observation=K2, defender={"count": 2})
    assert UavGymEnv("stage1", config=c).observation_space.shape == (15,)
    pz = UavDuelParallelEnv(config=c)
    assert [pz.observation_space(a).shape for a in pz.possible_agents] == [(15,), (18,), (18,)]


# ----------------------------------------------------------------------- the default as before
#: recorded at commit ee13aac, before the option existed, with the calls of the test below
#: (150-step episodes; one torch thread, as a batched actor call rounds by thread count):
#: stage 1 flown by shipped:stage1_attacker on 6 layouts of seed 11 and stage 2 by two
#: shipped:stage2_defender against it on 4 (outcome codes, lengths, the returns summed), and
#: one single-task stage-3 episode with two defenders (steps, the sum of every observation
#: number over the episode, the outcome)
BEFORE_STAGE1 = ([7] * 6, [150] * 6, 192.9036171245366)
BEFORE_STAGE2 = ([7] * 4, [150] * 4, [183.24460796316112, 185.89965828207067])
BEFORE_SINGLE = (201, 8422.181782141133, "attacker_passed_defender")


def test_the_default_flies_as_before():
    c = _cfg(sim={"max_steps": 150})
    att = resolve_policy("shipped:stage1_attacker", "attacker", c)
    r = run_episodes("stage1", att, 6, seed=11, config=c, progress=False, workers=1)
    codes, lengths, ret = BEFORE_STAGE1
    assert r["outcome_codes"].tolist() == codes and r["lengths"].tolist() == lengths
    assert float(r["returns"]["attacker"].sum()) == ret
    c2 = _cfg(defender={"count": 2}, sim={"max_steps": 150})
    dfd = resolve_policy("shipped:stage2_defender", "defender", c2)
    r = run_episodes("stage2", dfd, 4, seed=11, config=c2, opponent=att, progress=False,
                     workers=1)  # fmt: skip
    codes, lengths, rets = BEFORE_STAGE2
    assert r["outcome_codes"].tolist() == codes and r["lengths"].tolist() == lengths
    assert [float(r["returns"][u].sum()) for u in ("defender_0", "defender_1")] == rets
    c3 = _cfg(defender={"count": 2}, sim={"max_steps": 250})
    env = load("stage3", config=c3, scenario=episode_scenario(c3, 3, 0),
               opponent=OptimalRayPilot("defender", c3))  # fmt: skip
    ts, total, n = env.reset(), 0.0, 0
    while True:
        total += sum(float(ts.observation[k].sum()) for k in sorted(ts.observation))
        n += 1
        if ts.last():
            break
        ts = env.step(learner_actions(env.task, ts.observation, {"attacker": att}))
    steps, before, outcome = BEFORE_SINGLE
    assert (n, env.task.outcome) == (steps, outcome)
    # the single task calls the actor on one observation, whose matmul kernel (and so its last
    # bits) depends on the CPU: recorded on AVX2, an AVX-512 machine sums 2.4e-9 apart
    assert total == pytest.approx(before, rel=1e-8, abs=0)


# ------------------------------------------------------------- the history by hand
#: the learner's and the frozen defender's commands, some outside [-1, 1]
ATTACKER_ACTS = [(0.5, -0.25), (1.5, 2.0), (-3.0, 0.75), (0.0, -1.0)]
DEFENDER_ACTS = [(-0.5, 0.125), (2.0, -5.0), (0.25, 0.25), (1.0, 1.0)]
#: the histories after each step, written out: [a_t, a_{t-1}] clipped, zeros before step 1
ATTACKER_HIST = [
    [0, 0, 0, 0],
    [0.5, -0.25, 0, 0],
    [1, 1, 0.5, -0.25],
    [-1, 0.75, 1, 1],
    [0, -1, -1, 0.75],
]
DEFENDER_HIST = [
    [0, 0, 0, 0],
    [-0.5, 0.125, 0, 0],
    [1, -1, -0.5, 0.125],
    [0.25, 0.25, 1, -1],
    [1, 1, 0.25, 0.25],
]


class Scripted:
    """A frozen defender that reads its 15 numbers (state and its own history), keeps what it
    read, and flies :data:`DEFENDER_ACTS` in turn."""

    obs_dim = 15

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        self.seen.append(obs.copy())
        a = np.array(DEFENDER_ACTS[(len(self.seen) - 1) % len(DEFENDER_ACTS)], dtype=float)
        return np.broadcast_to(a, obs.shape[:-1] + (2,)).copy()


def test_single_task_history_by_hand_and_after_a_reset():
    c = _cfg(observation=K2, sim={"max_steps": 4})
    opp = Scripted()
    env = load("stage3", config=c, scenario=episode_scenario(c, 0, 0), opponent=opp)
    for episode in range(2):
        ts = env.reset()
        for t in range(5):
            np.testing.assert_array_equal(ts.observation["state"][11:], ATTACKER_HIST[t])
            np.testing.assert_array_equal(ts.observation["defender_state"][11:], DEFENDER_HIST[t])
            if t == 4:
                break
            ts = env.step(ATTACKER_ACTS[t])
        assert ts.last()
        # the opponent read its own history (not the learner's) before each of its commands
        for t, seen in enumerate(opp.seen[4 * episode :]):
            np.testing.assert_array_equal(seen[11:], DEFENDER_HIST[t])


def test_batch_history_by_hand_and_after_a_restart():
    c = _cfg(observation=K2, sim={"max_steps": 4})
    scs = [episode_scenario(c, 0, k) for k in range(2)]
    opp = Scripted()
    env = BatchEnv("stage3", 2, config=c, scenarios=scs, opponent=opp)
    obs = env.reset()
    for t in range(4):
        # world 1's attacker flies the commands negated, so its history is negated (the clip
        # is odd); both defenders fly the scripted ones
        want = [ATTACKER_HIST[t], np.negative(ATTACKER_HIST[t])]
        np.testing.assert_array_equal(obs["attacker"][:, 11:], want)
        np.testing.assert_array_equal(obs["defender"][:, 11:], [DEFENDER_HIST[t]] * 2)
        obs = env.step(np.array([ATTACKER_ACTS[t], np.negative(ATTACKER_ACTS[t])])).obs
    assert env.done.all()
    np.testing.assert_array_equal(obs["attacker"][:, 11:], [ATTACKER_HIST[4], [0, 1, 1, -0.75]])
    np.testing.assert_array_equal(obs["defender"][:, 11:], [DEFENDER_HIST[4]] * 2)
    env.restart([1], [scs[0]])
    np.testing.assert_array_equal(env.states()["attacker"][:, 11:], [[0, 0, 0, 0]])
    assert env.get_state()["c/history/defender"].tolist() == [[0, 0, 0, 0]]


# ------------------------------------------------------------ batch against the single task
@pytest.mark.parametrize("task", ["stage3", "duel"])
def test_batch_equals_the_single_task_step_by_step(task):
    """k = 2 with two defenders (and in the duel the radar on both sides): world k of the batch
    and the single task given the same actions give the same observations at every step. The
    action histories are equal bit for bit; the rest to 1e-12, the lidar fractions of the
    batch's sensing model against the world's rangefinders (tests/test_batch.py). In the duel
    defender_1 of world 1 turns off the map and crashes: its history stops there, its
    observation is frozen; the learner's actions carry noise and leave [-1, 1]."""
    obs_cfg = {"previous_actions": 2, "radar": "both" if task == "duel" else "none"}
    c = _cfg(defender={"count": 2}, observation=obs_cfg, sim={"max_steps": 90})
    scs = [episode_scenario(c, 5, k) for k in range(2)]
    opp = OptimalRayPilot("defender", c) if task == "stage3" else None
    env = BatchEnv(task, 2, config=c, scenarios=scs, opponent=opp, rays="sensor")
    pilots = {u: OptimalRayPilot(u.split("_")[0], c) for u in env.learners}
    noise = np.random.default_rng(1).normal(0, 0.8, (100, 2, 2))
    obs, history, t = env.reset(), [], 0
    history.append((obs, None))
    while env.n_active:
        ids = env.active_ids
        acts = {u: p(obs[u][ids][:, :11]) + noise[t, ids] for u, p in pilots.items()}
        if task == "duel" and 1 in ids:
            acts["defender_1"][list(ids).index(1)] = (1.0, 1.0)
        full = {u: np.full((2, 2), np.nan) for u in acts}
        for u in acts:
            full[u][ids] = acts[u]
        obs = env.step(acts if task == "duel" else acts["attacker"]).obs
        history.append((obs, full))
        t += 1
    if task == "duel":
        assert not env.alive["defender_1"][1] and env.alive["defender_1"][0]
    own = 11 + 5 * (task == "duel")  # the history follows the state and the radar numbers
    for k, sc in enumerate(scs):
        single = load(task, config=c, scenario=sc, opponent=opp)
        ts = single.reset()
        for t, (h_obs, h_act) in enumerate(history):
            if t:
                alive = single.task.alive
                step = {u: h_act[u][k] for u in h_act if alive.get(u, True)}
                ts = single.step(step if task == "duel" else step["attacker"])
            for u in env.active_uavs:
                got, want = ts.observation[f"{u}_state"], h_obs[u][k]
                assert got.shape == (own + 4 + 3 * (u != "attacker"),)
                np.testing.assert_array_equal(got[own : own + 4], want[own : own + 4], f"{u} {t}")
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=f"{u} {t}")
            if ts.last():
                break
        assert t == env.steps[k] and single.task.outcome == OUTCOMES[env.outcome[k]]
    last = history[-1][0]["attacker"]
    assert np.abs(last[:, own : own + 4]).max() == 1.0  # clipped noisy actions reached the edge


def test_snapshot_restores_the_histories():
    c = _cfg(observation={"previous_actions": 3}, sim={"max_steps": 60})
    scs = [episode_scenario(c, 2, k) for k in range(3)]
    acts = np.random.default_rng(4).uniform(-1, 1, (20, 3, 2))

    def make() -> BatchEnv:
        return BatchEnv("stage1", 3, config=c, scenarios=scs)

    env = make()
    env.reset()
    for t in range(7):
        env.step(acts[t])
    snap = env.get_state()
    np.testing.assert_array_equal(snap["c/history/attacker"][:, :2], acts[6])
    restored = make()
    restored.set_state(snap)
    for t in range(7, 10):
        a, b = env.step(acts[t]).obs, restored.step(acts[t]).obs
        np.testing.assert_array_equal(a["attacker"], b["attacker"])
    # without memory the snapshot holds no history: the format of memoryless runs is unchanged
    plain = BatchEnv("stage1", 3, config=Config(), scenarios=scs)
    plain.reset()
    assert not [key for key in plain.get_state() if "history" in key]


# ------------------------------------------------------------- train, replay, export, eval
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 2-episode stage-1 run with k = 2 (updates from 60 transitions on)."""
    out = tmp_path_factory.mktemp("mem") / "run"
    argv = ["train", "--stage", "stage1", "--out", str(out), "--episodes", "2", "--no-progress"]
    argv += set_flags(SMALL) + ["--set", "observation.previous_actions=2"]
    assert main(argv) == 0
    return out


def test_a_memory_run_stores_histories_and_exports_a_policy_that_flies(trained, capsys):
    assert json.loads((trained / "run.json").read_text())["obs_dim"] == 15
    policy = load_policy(trained / "policy.pt")
    assert policy.obs_dim == 15 and policy.config["observation"]["previous_actions"] == 2
    # the replay: every next observation holds the action taken, then the one before it
    buf = load_checkpoint(trained / "checkpoint.pt")["buffer"]
    n = int(buf["size"][0])
    rows = buf["data"][0, :n].numpy()
    obs, act, nxt = rows[:, :15], rows[:, 15:17], rows[:, 19:34]
    assert rows.shape[1] == 15 + 2 + 1 + 1 + 15 and n > 2
    np.testing.assert_array_equal(nxt[:, 11:13], act)
    np.testing.assert_array_equal(nxt[:, 13:15], obs[:, 11:13])
    # one seed, one world: each transition follows the last, but where the second episode
    # starts, and each episode starts from zeros
    breaks = np.flatnonzero(~(obs[1:] == nxt[:-1]).all(1)) + 1
    assert len(breaks) == 1
    assert not obs[0, 11:15].any() and not obs[breaks[0], 11:15].any()
    capsys.readouterr()
    flags = ["--episodes", "3", "--quiet", "--set", "sim.max_steps=30"]
    flags_k = flags + ["--set", "observation.previous_actions=2"]
    for backend in ("batch", "single"):
        rc = main(["eval", "--attacker", str(trained), "--backend", backend] + flags_k)
        assert rc == 0, capsys.readouterr().err
    assert main(["eval", "--attacker", str(trained)] + flags) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("uavmj eval: error: --attacker"), err
    assert "length 15" in err[0] and "observation.previous_actions = 2" in err[0], err


def test_the_resolver_takes_leading_parts_that_mean_what_they_meant(tmp_path):
    from uavmj.agents import policy as pol
    from uavmj.agents.networks import Actor
    from uavmj.agents.policy import export_policy
    from uavmj.sim.config import config_to_dict

    def file(name: str, n: int, side: str, cfg: Config):
        path = tmp_path / f"{name}.pt"
        export_policy(path, Actor(n, 2, (8,)), side=side, stage="stage2", algo="ddpg",
                      config=config_to_dict(cfg), episodes=1)  # fmt: skip
        return path

    k2 = _cfg(observation=K2)
    team3 = _cfg(observation={"previous_actions": 3}, defender={"count": 3})
    both = _cfg(observation={"radar": "both", "previous_actions": 2})
    assert pol._obs_sizes("defender", k2) == [11, 15]
    assert pol._obs_sizes("defender", team3) == [11, 17, 23]
    assert pol._obs_sizes("attacker", both) == [11, 15, 16, 20]  # stages 1-2 and 3 on
    # a paper policy flies a memory run on its first 11 numbers
    assert resolve_policy("shipped:stage2_defender", "defender", team3).obs_dim == 11
    mem = file("mem", 15, "defender", k2)
    assert resolve_policy(mem, "defender", k2).obs_dim == 15
    with pytest.raises(PolicyError, match=r"length 15 .*previous_actions = 2\).*length 11 "):
        resolve_policy(mem, "defender", Config())
    # a memoryless team of 3 (17 numbers) would read the history as its team-mates: refused
    team = file("team", 17, "defender", _cfg(defender={"count": 3}))
    assert resolve_policy(team, "defender", _cfg(defender={"count": 3})).obs_dim == 17
    with pytest.raises(PolicyError, match=r"length 17 .*previous_actions = 0\)"):
        resolve_policy(team, "defender", team3)
    # a k = 3 one-defender policy flies each defender of a k = 3 team on its own 17
    one = file("one", 17, "defender", _cfg(observation={"previous_actions": 3}))
    assert resolve_policy(one, "defender", team3).obs_dim == 17
