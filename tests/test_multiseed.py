"""The K-seed trainer (uavmj.agents.trainer): seed independence, kill -9 and resume, layouts,
per-seed opponents, fine-tuning from one seed of a group, the dynamic model, the curriculum.

Real tasks with tiny settings: short episodes (``sim.max_steps``), small buffers and early
learning, so a few hundred updates take seconds.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import SMALL, kill_9_when, start_uavmj

from uavmj.agents.checkpoint import load_checkpoint
from uavmj.agents.exploration import StackedNoise, schedule, schedule_arrays
from uavmj.agents.policy import PolicyError, load_policy
from uavmj.agents.training import RunSpec, train
from uavmj.sim.config import Config, apply_overrides
from uavmj.sim.scenarios import episode_scenario, training_scenario

TERMS = ("distance", "lidar", "speed", "heading", "sparse")


def small(episodes: int = 6, *extra: str) -> Config:
    return apply_overrides(Config(), [f"ddpg.episodes={episodes}", *SMALL, *extra])


def rows(path: Path, drop=("wall_s",)) -> list[dict]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def nets(path: Path, seed: int) -> dict[str, torch.Tensor]:
    """Seed ``seed``'s stacked networks and optimiser moments in a group checkpoint (its
    members ``n i .. n i + n - 1`` for ``n`` learners per seed)."""
    ck = load_checkpoint(path)
    i, n = list(ck["seeds"]).index(seed), len(ck["learner"].split("+"))
    st = ck["agent"]["stacked"]
    out = {}
    for name, sd in st["nets"].items():
        for key, t in sd.items():
            out[f"{name}.{key}"] = t[n * i : n * i + n]
    for opt in ("actor_opt", "critic_opt"):
        for j, t in enumerate(st[opt]["exp_avg"] + st[opt]["exp_avg_sq"]):
            out[f"{opt}.{j}"] = t[n * i : n * i + n]
    return out


@pytest.mark.parametrize("stage,algo", [("stage1", "ddpg"), ("duel", "maddpg")])
def test_seed_k_does_not_depend_on_the_other_seeds(tmp_path, stage, algo):
    """Seeds 2 and 3 trained beside {0, 1} and beside {4, 5}, each evaluated when its own
    episode count reaches a multiple of ``eval_every``: identical episode and evaluation logs,
    best policies and bitwise weights."""
    cfg = small(8) if algo == "ddpg" else small(6, "sim.max_steps=30")
    n = 8 if algo == "ddpg" else 6
    ev = dict(eval_every=2 if algo == "ddpg" else 3, eval_episodes=4, eval_seed=9)
    a = train(
        RunSpec(stage, tmp_path / "a", cfg, algo=algo, seeds=(0, 1, 2, 3), progress=False, **ev)
    )
    b = train(
        RunSpec(stage, tmp_path / "b", cfg, algo=algo, seeds=(2, 3, 4, 5), progress=False, **ev)
    )
    assert a.done and b.done
    for seed in (2, 3):
        ra = rows(tmp_path / "a" / f"seed_{seed}" / "episodes.csv")
        rb = rows(tmp_path / "b" / f"seed_{seed}" / "episodes.csv")
        assert len(ra) == n and ra == rb
        ea = rows(tmp_path / "a" / f"seed_{seed}" / "evals.csv")
        assert ea == rows(tmp_path / "b" / f"seed_{seed}" / "evals.csv")
        every = ev["eval_every"]
        assert [int(r["episode"]) for r in ea] == list(range(every, n + 1, every))
        if algo == "ddpg":
            pa, pb = (load_policy(d / f"seed_{seed}" / "policy_best.pt") for d in (a.out, b.out))
            assert pa.param_hash() == pb.param_hash()
        # the reward parts of each episode add up to its return
        for r in ra:
            sides = [""] if algo == "ddpg" else ["attacker_", "defender_"]
            for side in sides:
                parts = [float(r[f"r_{side}{t}"]) for t in TERMS]
                ret = float(r["return" if not side else f"return_{side[:-1]}"])
                assert sum(parts) == pytest.approx(ret, abs=1e-4)  # float32 return
        wa = nets(tmp_path / "a" / "checkpoint.pt", seed)
        wb = nets(tmp_path / "b" / "checkpoint.pt", seed)
        for key in wa:
            assert torch.equal(wa[key], wb[key]), key  # bitwise (stacks of >= 2 members)
        side = None if algo == "ddpg" else "attacker"
        fname = "policy.pt" if algo == "ddpg" else "policy_attacker.pt"
        pa = load_policy(tmp_path / "a" / f"seed_{seed}" / fname, side=side).param_hash()
        assert pa == load_policy(tmp_path / "b" / f"seed_{seed}" / fname).param_hash()
    ups = [r.updates for r in a.per_seed]
    assert min(ups) > (100 if algo == "ddpg" else 60) and sum(ups) == a.updates
    # different seeds learn differently
    assert rows(tmp_path / "a" / "seed_0" / "episodes.csv") != rows(
        tmp_path / "a" / "seed_1" / "episodes.csv"
    )


def test_each_transition_continues_into_the_next_when_other_seeds_end(tmp_path):
    """A seed's stored ``next_obs`` is the state its next transition starts from, also at a
    step where another seed's episode ends (episodes of 18 to 40 steps end out of step): the
    running worlds' next states come from ``BatchEnv.states()``, not from ``observation()``,
    whose rows of running worlds ``step_compact`` leaves stale."""
    cfg = small(4, "ddpg.learning_starts=1000", "ddpg.buffer_size=1000")
    cfg = apply_overrides(cfg, ["attacker.start_heading_rad=2.0"])
    train(RunSpec("stage3", tmp_path / "r", cfg, seeds=(0, 1, 2, 3), progress=False))
    buf = load_checkpoint(tmp_path / "r" / "checkpoint.pt")["buffer"]
    data, size = buf["data"].numpy(), buf["size"].numpy()
    obs, nxt = slice(0, 11), slice(15, 26)  # obs, action (2), reward, discount, next_obs
    lengths = set()
    for i in range(4):
        steps = [int(r["steps"]) for r in rows(tmp_path / "r" / f"seed_{i}" / "episodes.csv")]
        lengths.update(steps)
        assert sum(steps) == size[i]
        last = set(np.cumsum(steps) - 1)  # each episode's last transition
        for t in range(int(size[i]) - 1):
            if t not in last:
                assert np.array_equal(data[i, t, nxt], data[i, t + 1, obs]), (i, t)
    assert len(lengths) > 2  # the seeds' episodes did end at different steps


def test_one_seed_run_is_the_k1_case_of_the_same_trainer(tmp_path):
    """``seed=k`` writes into ``out`` itself; its episodes equal seed k's in a group up to the
    last bits of a 1-member stack (the critic's 64 -> 1 layer, docs in agents/stacked.py)."""
    cfg = small(3, "ddpg.learning_starts=1000")  # no updates: the trajectories are exact
    one = train(RunSpec("stage1", tmp_path / "one", cfg, seed=5, progress=False))
    grp = train(RunSpec("stage1", tmp_path / "grp", cfg, seeds=(4, 5), progress=False))
    assert one.out == tmp_path / "one" and (tmp_path / "one" / "policy.pt").is_file()
    assert rows(tmp_path / "one" / "episodes.csv") == rows(grp.out / "seed_5" / "episodes.csv")
    assert load_checkpoint(tmp_path / "one" / "checkpoint.pt")["seed"] == 5


def test_noise_is_per_seed_episode_and_step():
    noise = StackedNoise([0, 1, 2])
    mu = np.zeros((3, 1, 2))
    ep, st = np.array([4, 4, 4]), np.array([7, 7, 7])
    e, s = np.zeros((3, 1)), np.full((3, 1), 0.5)
    a = noise(np.arange(3), mu, ep, st, e, s)
    # seed 1's row alone gives the same numbers
    b = noise(np.array([1]), mu[:1], ep[:1], st[:1], e[:1], s[:1])
    assert np.array_equal(a[1], b[0]) and not np.array_equal(a[0], a[1])
    # Gaussian with the schedule's sigma, epsilon-random with its probability
    n = 20000
    many = StackedNoise(range(n))
    g = many(
        np.arange(n),
        np.zeros((n, 1, 2)),
        np.zeros(n, int),
        np.zeros(n, int),
        np.zeros((n, 1)),
        np.full((n, 1), 0.15),
    )
    assert g.std() == pytest.approx(0.15, rel=0.03) and abs(g.mean()) < 0.01
    u = many(
        np.arange(n),
        np.zeros((n, 1, 2)),
        np.zeros(n, int),
        np.zeros(n, int),
        np.full((n, 1), 0.1),
        np.zeros((n, 1)),
    )
    assert np.mean(np.any(u != 0, axis=(1, 2))) == pytest.approx(0.1, abs=0.01)
    cfg = Config()
    eps, sig = schedule_arrays(cfg.ddpg, np.array([0, 700, 1499]), cfg.attacker)
    for j, k in enumerate((0, 700, 1499)):
        assert (eps[j], sig[j]) == pytest.approx(schedule(cfg.ddpg, k, cfg.attacker))


def test_training_layouts_are_their_own_stream():
    cfg = Config()
    train_sc = {
        training_scenario(cfg, s, k).sorted_obstacles().tobytes()
        for s in range(3)
        for k in range(20)
    }
    eval_sc = {
        episode_scenario(cfg, s, k).sorted_obstacles().tobytes()
        for s in range(3)
        for k in range(20)
    }
    assert len(train_sc) == 60 and not train_sc & eval_sc
    again = training_scenario(cfg, 1, 2).sorted_obstacles()
    assert np.array_equal(training_scenario(cfg, 1, 2).sorted_obstacles(), again)


def _cli(out: Path, episodes: int, *extra: str) -> list[str]:
    sets = [x for kv in SMALL for x in ("--set", kv)]
    return [
        "train",
        "--stage",
        "stage1",
        "--seeds",
        "0-3",
        "--out",
        str(out),
        "--episodes",
        str(episodes),
        *sets,
        "--no-progress",
        "--procs",
        "1",  # one process: the group checkpoint is OUT/checkpoint.pt (test_groups.py: more)
        *extra,
    ]


def test_kill_9_and_resume_k4_matches_uninterrupted_run(tmp_path):
    from uavmj.cli import main

    episodes = 15
    assert main(_cli(tmp_path / "full", episodes)) == 0
    out = tmp_path / "killed"
    proc = start_uavmj(*_cli(out, episodes))
    log = out / "seed_3" / "episodes.csv"
    # past the checkpoint of episode 3, before the end
    kill_9_when(proc, lambda: log.exists() and len(log.read_text().splitlines()) - 1 >= 5, 90)
    assert load_checkpoint(out / "checkpoint.pt")["episode"] < episodes
    assert main([*_cli(out, episodes), "--resume"]) == 0
    for seed in range(4):
        full, res = tmp_path / "full" / f"seed_{seed}", out / f"seed_{seed}"
        r = rows(res / "episodes.csv")
        assert [x["episode"] for x in r] == [str(k) for k in range(episodes)]
        assert rows(full / "episodes.csv") == r
        assert load_policy(full).param_hash() == load_policy(res).param_hash()
    wf, wk = nets(tmp_path / "full" / "checkpoint.pt", 2), nets(out / "checkpoint.pt", 2)
    assert all(torch.equal(wf[k], wk[k]) for k in wf)


def test_kill_9_mid_episode_and_resume_matches_uninterrupted_run(tmp_path):
    """stage 3 (both UAVs fly) with evaluations: the run is killed after a checkpoint that holds
    running worlds mid-episode; the resumed run ends with the uninterrupted run's episode and
    evaluation logs, policies and weights (no barrier: the batch state is in the checkpoint)."""
    from uavmj.cli import main

    episodes = 12
    extra = ["--stage", "stage3", "--eval-every", "4", "--eval-episodes", "3"]
    # started towards the left wall: episodes of 18 to 40 steps, so seeds end out of step
    extra += ["--set", "attacker.start_heading_rad=2.0"]
    assert main([*_cli(tmp_path / "full", episodes), *extra]) == 0
    out = tmp_path / "killed"
    proc = start_uavmj(*_cli(out, episodes), *extra)
    ck_path, seen = out / "checkpoint.pt", {"mtime": None, "ck": None}

    def mid_episode_checkpoint() -> bool:
        mtime = ck_path.stat().st_mtime_ns if ck_path.exists() else None
        if mtime is None or mtime == seen["mtime"]:
            return False
        seen["mtime"] = mtime
        ck = seen["ck"] = load_checkpoint(ck_path)
        running = ck["env"]["c/ids"].numpy()
        return bool(len(running) and (ck["trainer"]["ep_step"].numpy()[running] > 0).any())

    kill_9_when(proc, mid_episode_checkpoint, 120, poll=0.005)
    ck = seen["ck"]
    assert ck["episode"] < episodes
    assert main([*_cli(out, episodes), *extra, "--resume"]) == 0
    for seed in range(4):
        full, res = tmp_path / "full" / f"seed_{seed}", out / f"seed_{seed}"
        r = rows(res / "episodes.csv")
        assert [x["episode"] for x in r] == [str(k) for k in range(episodes)]
        assert rows(full / "episodes.csv") == r
        assert rows(full / "evals.csv") == rows(res / "evals.csv")
        assert [int(x["episode"]) for x in rows(res / "evals.csv")] == [4, 8, 12]
        for name in ("policy.pt", "policy_best.pt"):
            assert load_policy(full / name).param_hash() == load_policy(res / name).param_hash()
    wf, wk = nets(tmp_path / "full" / "checkpoint.pt", 1), nets(out / "checkpoint.pt", 1)
    assert all(torch.equal(wf[k], wk[k]) for k in wf)


def test_per_seed_opponents_and_fine_tuning_from_one_seed(tmp_path):
    cfg = small(3)
    s1 = train(RunSpec("stage1", tmp_path / "s1", cfg, seeds=(0, 1), progress=False))
    opp = str(tmp_path / "s1" / "seed_{seed}")
    s2 = train(
        RunSpec(
            "stage2",
            tmp_path / "s2",
            cfg,
            seeds=(0, 1),
            opponent=opp,
            init_actor=opp,
            progress=False,
        )
    )
    assert s2.done
    ck = load_checkpoint(tmp_path / "s2" / "checkpoint.pt")
    h = [load_policy(tmp_path / "s1" / f"seed_{k}").param_hash() for k in (0, 1)]
    assert ck["opponent_hash"] == h and h[0] != h[1]
    with pytest.raises(PolicyError, match="a group of 2 seeds"):  # a group's state is no policy
        load_policy(tmp_path / "s1" / "checkpoint.pt")
    # fine-tune seed 1 alone from its slice of the stage-1 group
    ft = train(
        RunSpec(
            "stage1",
            tmp_path / "ft",
            small(2, "ddpg.learning_starts=0"),
            seed=1,
            init_agent=tmp_path / "s1" / "seed_1",
            progress=False,
        )
    )
    src = load_checkpoint(tmp_path / "s1" / "checkpoint.pt")["buffer"]
    assert ft.done and s1.per_seed[1].updates > 0
    dst = load_checkpoint(tmp_path / "ft" / "checkpoint.pt")["buffer"]
    # 120 transitions came along, 80 new ones fill the 150 (80 alone without the carry)
    assert int(src["size"][1]) == 120 and int(dst["size"][0]) == 150


@pytest.mark.parametrize("stage,algo", [("duel", "maddpg"), ("stage1", "ddpg")])
def test_dynamic_model_and_maddpg_go_through_the_same_trainer(tmp_path, stage, algo):
    cfg = small(3, "sim.model='dynamic'" if stage == "stage1" else "sim.max_steps=30")
    res = train(RunSpec(stage, tmp_path / "r", cfg, algo=algo, seeds=(0, 1), progress=False))
    assert res.done and res.updates > 0
    for k in (0, 1):
        assert len(rows(tmp_path / "r" / f"seed_{k}" / "episodes.csv")) == 3


def test_curriculum_with_seeds(tmp_path):
    from uavmj.cli import main

    sets = [x for kv in SMALL for x in ("--set", kv)]
    args = [
        "curriculum",
        "--seeds",
        "0,2",
        "--out",
        str(tmp_path),
        "--episodes",
        "2",
        *sets,
        "--no-progress",
        "--procs",
        "1",  # one process: the group checkpoints are OUT/groups/<run>/
    ]
    assert main(args) == 0
    for k in (0, 2):
        for name in ("stage1", "stage2", "stage3_transfer", "stage3_scratch", "maddpg"):
            d = tmp_path / f"seed_{k}" / name
            assert (d / "run.json").is_file() and len(rows(d / "episodes.csv")) == 2
    assert (tmp_path / "groups" / "stage2" / "checkpoint.pt").is_file()
    assert main(args) == 0  # finished: skipped
