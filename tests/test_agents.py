"""Tests of uavmj.agents: buffer, networks, DDPG/MADDPG updates, transfer, checkpoints, resume.

The training tests run the real kinematic tasks with tiny settings (:func:`tiny_config`: 30-step
episodes, a 400-transition buffer, updates from 64 transitions), through the one K-seed trainer
(``tests/test_multiseed.py`` has its K > 1 guarantees).
"""

from __future__ import annotations

import copy
import csv
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import kill_9_when, start_uavmj

from uavmj.agents.buffer import Batch
from uavmj.agents.checkpoint import CheckpointError, load_checkpoint
from uavmj.agents.ddpg import DDPG, NonFiniteError
from uavmj.agents.exploration import StackedNoise, linear_decay, noise_scale, schedule
from uavmj.agents.maddpg import MADDPG
from uavmj.agents.networks import Actor, ShapeMismatchError, param_hash, soft_update
from uavmj.agents.policy import PolicyError, export_policy, load_policy
from uavmj.agents.training import RunSpec, episode_seed, train
from uavmj.sim.config import Config, replace

OBS = 11
ACT = 2
SIDES = ("attacker", "defender")


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Training uses one thread; so do these tests (two threads crawl on a shared 2-core box)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


# ----------------------------------------------------------------------------- small runs
def tiny_config(**ddpg) -> Config:
    """The real tasks with short episodes, a small buffer and early, fast learning."""
    values = dict(
        buffer_size=400,
        learning_starts=64,
        batch_size=32,
        actor_lr=1e-3,
        critic_lr=1e-3,
        tau=0.05,
        target_update_every=1,
        episodes=40,
        checkpoint_every=10,
        actor_hidden=[32, 32],
        critic_hidden=[32, 32],
    )
    values.update(ddpg)
    return replace(Config(), ddpg=values, sim={"max_steps": 30})


def random_batch(n=64, obs_shape=(OBS,), act_shape=(ACT,), reward_shape=(), seed=0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.rand(n, *obs_shape, generator=g),
        action=torch.rand(n, *act_shape, generator=g) * 2 - 1,
        reward=torch.randn(n, *reward_shape, generator=g),
        discount=(torch.rand(n, generator=g) > 0.2).float(),
        next_obs=torch.rand(n, *obs_shape, generator=g),
    )


# ----------------------------------------------------------------------------- networks
def test_paper_network_sizes():
    agent = DDPG(OBS, ACT, Config().ddpg)
    actor_shapes = [tuple(p.shape) for p in agent.actor.parameters()]
    critic_shapes = [tuple(p.shape) for p in agent.critic.parameters()]
    assert actor_shapes == [(128, 11), (128,), (64, 128), (64,), (2, 64), (2,)]
    assert critic_shapes == [(128, 13), (128,), (64, 128), (64,), (1, 64), (1,)]
    out = agent.actor(torch.randn(5, OBS) * 100)
    assert out.shape == (5, 2) and out.abs().max() <= 1.0
    m = MADDPG(OBS, ACT, Config().ddpg)
    assert [tuple(p.shape) for p in m.actors[0].parameters()] == actor_shapes
    assert tuple(next(m.critics[0].parameters()).shape) == (128, 2 * OBS + 2 * ACT)


def test_soft_update_is_tau_mixing():
    torch.manual_seed(0)
    src, tgt = Actor(4, 2, (8,)), Actor(4, 2, (8,))
    tau = 0.01
    pairs = zip(src.parameters(), tgt.parameters(), strict=True)
    expected = [tau * s.detach() + (1 - tau) * t.detach() for s, t in pairs]
    soft_update(tgt, src, tau)
    for e, t in zip(expected, tgt.parameters(), strict=True):
        torch.testing.assert_close(t.detach(), e, rtol=0, atol=1e-7)


# ----------------------------------------------------------------------------- updates
def _fixed_batch_losses(agent, batch, n_updates=150):
    hashes = {k: param_hash(m) for k, m in agent.modules().items()}
    first = agent.update(batch)
    for _ in range(n_updates):
        last = agent.update(batch)
    changed = {k: param_hash(m) != hashes[k] for k, m in agent.modules().items()}
    return first, last, changed


def test_ddpg_update_changes_parameters_and_fits_a_fixed_batch():
    torch.manual_seed(0)
    agent = DDPG(OBS, ACT, tiny_config(actor_hidden=[128, 64], critic_hidden=[128, 64]).ddpg)
    first, last, changed = _fixed_batch_losses(agent, random_batch())
    assert changed == {
        "actor": True,
        "critic": True,
        "actor_target": False,  # targets move only through update_targets()
        "critic_target": False,
    }
    assert last["critic_loss"] < 0.1 * first["critic_loss"]
    assert last["actor_loss"] < first["actor_loss"]  # Q(s, mu(s)) rises
    agent.update_targets()
    assert param_hash(agent.actor_target) != param_hash(copy.deepcopy(agent.actor))


def test_maddpg_update_changes_parameters_and_fits_a_fixed_batch():
    torch.manual_seed(0)
    agent = MADDPG(OBS, ACT, tiny_config(actor_hidden=[128, 64], critic_hidden=[128, 64]).ddpg)
    batch = random_batch(obs_shape=(2, OBS), act_shape=(2, ACT), reward_shape=(2,))
    first, last, changed = _fixed_batch_losses(agent, batch)
    for side in SIDES:
        assert changed[f"{side}_actor"] and changed[f"{side}_critic"]
        assert not changed[f"{side}_actor_target"] and not changed[f"{side}_critic_target"]
        assert last[f"{side}_critic_loss"] < 0.1 * first[f"{side}_critic_loss"]
        assert last[f"{side}_actor_loss"] < first[f"{side}_actor_loss"]


def test_terminal_discount_stops_bootstrap():
    """With reward 0 and discount 0 the target is exactly 0; with discount 1 it is gamma Q'."""
    torch.manual_seed(0)
    cfg = tiny_config(critic_lr=1e-9, actor_lr=1e-9).ddpg
    agent = DDPG(OBS, ACT, cfg)
    batch = random_batch(n=8)
    batch = batch._replace(reward=torch.zeros(8), discount=torch.tensor([0.0, 1.0] * 4))
    with torch.no_grad():
        q = agent.critic(batch.obs, batch.action)
        next_q = agent.critic_target(batch.next_obs, agent.actor_target(batch.next_obs))
    y = cfg.gamma * batch.discount * next_q
    loss = agent.update(batch)["critic_loss"]
    assert loss == pytest.approx(float(((q - y) ** 2).mean()), rel=1e-5)
    assert torch.all(y[0::2] == 0)


def test_update_nan_guard():
    agent = DDPG(OBS, ACT, tiny_config().ddpg)
    batch = random_batch()
    batch = batch._replace(reward=torch.full_like(batch.reward, math.nan))
    before = param_hash(agent.critic)
    with pytest.raises(NonFiniteError, match="critic loss is nan"):
        agent.update(batch)
    assert param_hash(agent.critic) == before


# ----------------------------------------------------------------------------- exploration
def test_exploration_schedule_units():
    cfg = Config()
    eps0, sig0 = schedule(cfg.ddpg, 0, cfg.attacker)
    eps_end, sig_end = schedule(cfg.ddpg, cfg.ddpg.episodes - 1, cfg.attacker)
    assert (eps0, sig0) == pytest.approx((0.1, 0.15))  # sigma 3 m/s^2 / a_max 20 m/s^2
    assert (eps_end, sig_end) == (0.0, 0.0)
    assert linear_decay(3.0, 0.0, 749, 1499) == pytest.approx(1.5)
    assert noise_scale(cfg.defender) == pytest.approx(1 / 20)
    noise = StackedNoise([0])
    mu = np.array([[[0.99, 0.0]]])
    acts = np.concatenate(
        [noise(np.zeros(1, int), mu, np.zeros(1, int), np.array([t]), np.zeros((1, 1)),
               np.full((1, 1), 0.15))[:, 0] for t in range(500)]
    )  # fmt: skip
    assert acts.max() <= 1.0 and acts.min() >= -1.0
    assert acts[:, 1].std() == pytest.approx(0.15, rel=0.15)


# ----------------------------------------------------------------------------- learning
def test_updates_start_at_learning_starts_then_one_per_env_step(tmp_path):
    """Table 5 per seed: no update before the buffer holds ``learning_starts``, then one a step;
    the logged losses are finite means over each episode's updates."""
    result = train(
        RunSpec(
            stage="stage1", out=tmp_path / "run", config=tiny_config(episodes=5), progress=False
        )
    )
    assert result.done and result.episodes == 5
    assert result.updates == result.env_steps - 64 + 1
    rows = _csv_rows(tmp_path / "run" / "episodes.csv")
    assert rows[0]["updates"] == "0" and math.isnan(float(rows[0]["critic_loss"]))
    assert int(rows[-1]["updates"]) == result.updates
    assert all(math.isfinite(float(r["critic_loss"])) for r in rows[3:])


# ----------------------------------------------------------------------------- transfer
def _stage1_policy(tmp_path) -> Path:
    res = train(
        RunSpec(
            stage="stage1",
            out=tmp_path / "s1",
            config=tiny_config(episodes=8),
            progress=False,
        )
    )
    return res.policies["attacker"]


def test_transfer_stage2_defender_starts_from_stage1_actor(tmp_path):
    s1 = _stage1_policy(tmp_path)
    source = load_policy(s1)
    # no updates happen (learning starts beyond the run), so the exported actor is the start
    res = train(
        RunSpec(
            stage="stage2",
            out=tmp_path / "s2",
            config=tiny_config(episodes=1, learning_starts=5000),
            opponent=s1,
            init_actor=s1,
            progress=False,
        )
    )
    assert res.updates == 0
    defender = load_policy(res.policies["defender"], side="defender")
    assert defender.side == "defender" and defender.stage == "stage2"
    assert defender.param_hash() == source.param_hash()
    # and the agent-level API copies into the target too
    agent = DDPG(OBS, ACT, tiny_config().ddpg)
    agent.init_actor(source.actor.state_dict(), what="test")
    assert param_hash(agent.actor) == param_hash(agent.actor_target) == source.param_hash()


def test_frozen_opponent_unchanged_by_training(tmp_path):
    opponent = load_policy(_stage1_policy(tmp_path), side="attacker")
    before = opponent.param_hash()
    calls = []

    def counted(obs):
        calls.append(len(obs))
        return opponent(obs)

    counted.actor = opponent.actor  # noqa: B018 (an attribute the trainer may read)
    res = train(
        RunSpec(
            stage="stage2",
            out=tmp_path / "s2",
            config=tiny_config(episodes=4, learning_starts=32),
            opponent=counted,
            progress=False,
        )
    )
    assert res.updates > 20
    assert sum(calls) == res.env_steps  # called on every active world's state, every step
    assert opponent.param_hash() == before
    assert not any(p.requires_grad for p in opponent.actor.parameters())


def test_shape_mismatch_is_explained(tmp_path):
    path = export_policy(
        tmp_path / "p.pt",
        Actor(22, 2, (128, 64)),
        side="attacker",
        stage="stage1",
        algo="ddpg",
        config={},
        episodes=0,
    )
    agent = DDPG(OBS, ACT, Config().ddpg)
    with pytest.raises(ShapeMismatchError, match=r"net\.0\.weight: saved shape \(128, 22\)"):
        agent.init_actor(load_policy(path).actor.state_dict(), what=str(path))
    with pytest.raises(PolicyError, match="flies the attacker"):
        load_policy(path, side="defender")


# ----------------------------------------------------------------------------- policy files
def test_policy_export_round_trip_and_size(tmp_path):
    torch.manual_seed(0)
    actor = Actor(OBS, ACT, (128, 64))
    path = export_policy(
        tmp_path / "policy.pt",
        actor,
        side="defender",
        stage="stage2",
        algo="ddpg",
        config={"ddpg": {"gamma": 0.95}},
        episodes=7,
        git="abc",
    )
    assert path.stat().st_size < 100_000
    pol = load_policy(tmp_path)  # a run directory works too
    assert (pol.side, pol.stage, pol.algo, pol.obs_dim, pol.act_dim) == (
        "defender",
        "stage2",
        "ddpg",
        OBS,
        ACT,
    )
    assert pol.meta["episodes"] == 7 and pol.config == {"ddpg": {"gamma": 0.95}}
    obs = np.random.default_rng(0).random((4, OBS))
    with torch.no_grad():
        ref = actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(pol(obs), ref, rtol=0, atol=0)
    for row, expected in zip(obs, ref, strict=True):  # the NumPy single-row path
        np.testing.assert_allclose(pol(row), expected, rtol=0, atol=1e-6)
    with pytest.raises(PolicyError, match="length 11"):
        pol(np.zeros(5))


def test_policy_spec_errors(tmp_path):
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "nope.pt")
    with pytest.raises(PolicyError, match="no shipped policy 'nope'"):
        load_policy("shipped:nope")
    (tmp_path / "junk.pt").write_bytes(b"not a zip file at all")
    with pytest.raises(PolicyError, match="unreadable or truncated"):
        load_policy(tmp_path / "junk.pt")
    torch.save({"format": "something-else"}, tmp_path / "foreign.pt")
    with pytest.raises(PolicyError, match="is not a uavmj policy"):
        load_policy(tmp_path / "foreign.pt")
    pilot = load_policy("heuristic:attacker")
    assert pilot(np.array([0.1, 0.1, 0.1, 0.5, 1, 1, 1, 2, 1, 1, 1.0])).shape == (2,)
    with pytest.raises(PolicyError, match="flies the attacker"):
        load_policy("heuristic:attacker", side="defender")


# ----------------------------------------------------------------------------- checkpoints
def _final_weights(out: Path) -> dict:
    ck = load_checkpoint(out / "checkpoint.pt")
    return ck["agent"]["stacked"]["nets"]  # networks and targets of every seed


def _csv_rows(path: Path, drop=("wall_s",)) -> list[dict]:
    with path.open() as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def _assert_same_nets(a: dict, b: dict):
    assert a.keys() == b.keys()
    for name in a:
        for k in a[name]:
            assert torch.equal(a[name][k], b[name][k]), f"{name}.{k} differs"


@pytest.mark.parametrize("stage,algo", [("stage1", "ddpg"), ("duel", "maddpg")])
def test_resume_is_bit_identical(tmp_path, stage, algo):
    cfg = tiny_config(episodes=12, checkpoint_every=4)

    def spec(out, **kw):
        return RunSpec(
            stage=stage,
            algo=algo,
            out=out,
            config=cfg,
            seed=3,
            progress=False,
            **kw,
        )

    full = train(spec(tmp_path / "full"))
    part = train(spec(tmp_path / "part", stop_after=6))  # checkpoints at 4 and at the stop
    assert part.episodes == 6 and not part.done
    with pytest.raises(CheckpointError, match="pass --resume"):
        train(spec(tmp_path / "part"))
    resumed = train(spec(tmp_path / "part", resume=True))
    assert resumed.done and resumed.episodes == full.episodes == 12
    assert resumed.updates == full.updates and resumed.env_steps == full.env_steps
    _assert_same_nets(_final_weights(tmp_path / "full"), _final_weights(tmp_path / "part"))
    assert _csv_rows(tmp_path / "full" / "episodes.csv") == _csv_rows(
        tmp_path / "part" / "episodes.csv"
    )


def test_episode_seed_depends_on_seed_and_episode():
    seeds = {episode_seed(s, k) for s in range(3) for k in range(50)}
    assert len(seeds) == 150 and episode_seed(1, 2) == episode_seed(1, 2)


def test_bad_checkpoints_give_clear_errors(tmp_path):
    out = tmp_path / "run"
    cfg = tiny_config(episodes=2, checkpoint_every=1)
    train(RunSpec(stage="stage1", out=out, config=cfg, progress=False))
    ck = out / "checkpoint.pt"
    good = ck.read_bytes()

    ck.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        train(
            RunSpec(
                stage="stage1",
                out=out,
                config=cfg,
                resume=True,
                progress=False,
            )
        )
    torch.save({"weights": torch.zeros(3)}, ck)
    with pytest.raises(CheckpointError, match="not a uavmj checkpoint"):
        load_checkpoint(ck)
    ck.write_bytes(good)
    with pytest.raises(CheckpointError, match="belongs to another run: stage = 'stage1'"):
        train(
            RunSpec(
                stage="stage3",
                out=out,
                config=cfg,
                resume=True,
                progress=False,
            )
        )
    other = tiny_config(episodes=2, checkpoint_every=1, batch_size=16)
    with pytest.raises(CheckpointError, match="ddpg.batch_size: checkpoint 32, now 16"):
        train(
            RunSpec(
                stage="stage1",
                out=out,
                config=other,
                resume=True,
                progress=False,
            )
        )
    foreign = tmp_path / "foreign.pt"
    torch.save({"format": "uavmj-checkpoint"}, foreign)
    with pytest.raises(PolicyError, match="a training checkpoint"):
        load_policy(foreign)
    # a real checkpoint.pt gives its current actor
    from_ck = load_policy(ck, side="attacker")
    assert from_ck.param_hash() == load_policy(out / "policy.pt").param_hash()


def test_nan_guard_stops_without_a_corrupt_checkpoint(tmp_path, monkeypatch):
    """A loss that turns NaN stops the run at the episode's end, naming the seed, and leaves the
    last good checkpoint."""
    from uavmj.agents.stacked import StackedDDPG

    out = tmp_path / "run"
    cfg = tiny_config(episodes=10, checkpoint_every=1)
    update = StackedDDPG.update
    calls = {"n": 0}

    def poisoned(self, batch, ready=None):
        calls["n"] += 1
        losses = update(self, batch, ready)
        if calls["n"] > 80:  # in episode 4 (30 steps each, updates from step 64)
            losses["critic_loss"] = losses["critic_loss"] * float("nan")
        return losses

    monkeypatch.setattr(StackedDDPG, "update", poisoned)
    with pytest.raises(NonFiniteError, match="seed 0: critic_loss is not finite in episode 4"):
        train(RunSpec(stage="stage1", out=out, config=cfg, progress=False))
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["episode"] == 4  # the last good one
    for nets in ck["agent"]["stacked"]["nets"].values():
        assert all(torch.isfinite(t).all() for t in nets.values())
    import json

    assert json.loads((out / "run.json").read_text())["status"].startswith("failed")


# ----------------------------------------------------------------------------- real tasks
def _real_overrides(episodes: int) -> list[str]:
    return [
        "--episodes",
        str(episodes),
        "--set",
        "sim.max_steps=30",
        "--set",
        "ddpg.buffer_size=400",
        "--set",
        "ddpg.learning_starts=100",
        "--set",
        "ddpg.batch_size=16",
        "--set",
        "ddpg.checkpoint_every=3",
        "--no-progress",
    ]


def test_kill_9_and_resume_matches_uninterrupted_run(tmp_path):
    """A real kinematic stage-1 run killed with SIGKILL mid-way and resumed equals a clean run."""
    from uavmj.cli import main

    episodes = 14
    args = _real_overrides(episodes)
    assert main(["train", "--stage", "stage1", "--out", str(tmp_path / "full"), *args]) == 0

    out = tmp_path / "killed"
    proc = start_uavmj("train", "--stage", "stage1", "--out", str(out), *args)
    log = out / "episodes.csv"
    # past the checkpoint of episode 3, before the end
    kill_9_when(proc, lambda: log.exists() and len(log.read_text().splitlines()) - 1 >= 5, 60)
    assert load_checkpoint(out / "checkpoint.pt")["episode"] < episodes

    assert main(["train", "--stage", "stage1", "--out", str(out), *args, "--resume"]) == 0
    _assert_same_nets(_final_weights(tmp_path / "full"), _final_weights(out))
    full_rows, resumed_rows = _csv_rows(tmp_path / "full" / "episodes.csv"), _csv_rows(log)
    assert [r["episode"] for r in resumed_rows] == [str(k) for k in range(episodes)]
    assert full_rows == resumed_rows


def test_curriculum_end_to_end_on_the_real_tasks(tmp_path, capsys):
    from uavmj.cli import main

    args = _real_overrides(2)
    assert main(["curriculum", "--out", str(tmp_path), *args]) == 0
    names = ["stage1", "stage2", "stage3_transfer", "stage3_scratch", "maddpg"]
    for name in names:
        assert (tmp_path / name / "run.json").is_file()
        assert (tmp_path / name / "config.toml").is_file()
        assert len(_csv_rows(tmp_path / name / "episodes.csv")) == 2
    s1 = load_policy(tmp_path / "stage1")
    assert load_policy(tmp_path / "stage2", side="defender").stage == "stage2"
    assert load_policy(tmp_path / "stage3_transfer", side="attacker").stage == "stage3"
    assert load_policy(tmp_path / "maddpg" / "policy_defender.pt", side="defender").algo == "maddpg"
    duel_ck = tmp_path / "maddpg" / "checkpoint.pt"
    assert load_policy(duel_ck, side="defender").param_hash() == (
        load_policy(tmp_path / "maddpg" / "policy_defender.pt").param_hash()
    )
    with pytest.raises(PolicyError, match="say which side"):
        load_policy(duel_ck)
    duel_cols = _csv_rows(tmp_path / "maddpg" / "episodes.csv")[0]
    assert {"return_attacker", "return_defender", "sigma_defender"} <= duel_cols.keys()
    # a second call finds every run finished and changes nothing
    before = s1.param_hash()
    assert main(["curriculum", "--out", str(tmp_path), *args]) == 0
    assert load_policy(tmp_path / "stage1").param_hash() == before
    assert len(_csv_rows(tmp_path / "stage3_scratch" / "episodes.csv")) == 2


# ----------------------------------------------------------------------------- CLI and presets
def _parse(argv):
    from uavmj.cli import build_parser

    return build_parser().parse_args(argv)


def test_cli_specs_and_presets(tmp_path):
    from uavmj.cli.train import spec_from_args

    s = spec_from_args(_parse(["train", "--stage", "stage2", "--attacker", "a.pt", "--out", "x"]))
    assert (s.stage, s.algo, s.opponent, s.init_actor) == ("stage2", "ddpg", "a.pt", "a.pt")
    assert s.config == Config() and s.threads == 1  # paper preset = Table 5 defaults
    s = spec_from_args(
        _parse(["train", "--stage", "stage2", "--attacker", "a.pt", "--init-actor", "none"]
               + ["--out", "x"])
    )  # fmt: skip
    assert s.init_actor is None
    s = spec_from_args(_parse(["train", "--algo", "maddpg", "--out", "x"]))
    assert (s.stage, s.algo) == ("duel", "maddpg")
    toml = tmp_path / "c.toml"
    toml.write_text("[ddpg]\nbatch_size = 128\nepisodes = 10\n")
    s = spec_from_args(
        _parse(["train", "--out", "x", "--preset", "tuned", "--config", str(toml)]
               + ["--set", "ddpg.gamma=0.9", "--episodes", "7", "--model", "dynamic"])
    )  # fmt: skip
    d = s.config.ddpg
    assert (d.learning_starts, d.batch_size, d.gamma, d.episodes) == (5000, 128, 0.9, 7)
    assert s.config.sim.model == "dynamic"
    with pytest.raises(ValueError, match="maddpg trains the duel"):
        spec_from_args(_parse(["train", "--stage", "stage1", "--algo", "maddpg", "--out", "x"]))
    with pytest.raises(ValueError, match="stage stage1 has none"):
        spec_from_args(_parse(["train", "--defender", "d.pt", "--out", "x"]))


def test_cli_reports_errors_without_traceback(tmp_path, capsys):
    from uavmj.cli import main

    rc = main(["train", "--stage", "stage2", "--attacker", str(tmp_path / "missing.pt")]
              + ["--out", str(tmp_path / "run"), "--no-progress"])  # fmt: skip
    assert rc == 2
    assert "missing.pt does not exist" in capsys.readouterr().err
