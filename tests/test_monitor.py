"""Noise-free evaluations during training (evals.csv, policy_best.pt) and fine-tuning
(init_agent). The training runs are tiny real stage-1 runs (test_agents.tiny_config); the
evaluations fly the actor on the real stage 1, batched."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.test_agents import (
    _assert_same_nets,
    _csv_rows,
    _final_weights,
    one_torch_thread,  # noqa: F401  (autouse fixture)
    tiny_config,
)
from uavmj.agents.checkpoint import CheckpointError, load_checkpoint
from uavmj.agents.policy import load_policy, read_policy_file
from uavmj.agents.training import RunSpec, train
from uavmj.batch import run_episodes
from uavmj.sim.layouts import selection_scenario
from uavmj.sim.scenarios import episode_scenario

EVAL_SEED = 77
EVAL_EPISODES = 40


def _spec(out: Path, **kw) -> RunSpec:
    # the shipped stage-1 actor, retrained in short episodes with fast learning rates: its
    # win rate on the real stage 1 moves between evaluations
    cfg = tiny_config(
        episodes=12,
        checkpoint_every=4,
        learning_starts=8,
        actor_hidden=[128, 64],
        critic_hidden=[32, 32],
    )
    base = dict(
        stage="stage1",
        out=out,
        config=cfg,
        seed=5,
        progress=False,
        init_actor="shipped:stage1_attacker",
    )
    base.update(kw)
    return RunSpec(**base)


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_evaluations_log_and_best_policy(tmp_path):
    out = tmp_path / "run"
    train(_spec(out, eval_every=4, eval_episodes=EVAL_EPISODES, eval_seed=EVAL_SEED))
    rows = _rows(out / "evals.csv")
    assert [int(r["episode"]) for r in rows] == [4, 8, 12]
    labels = [
        "attacker_out_of_bounds",
        "attacker_hit_obstacle",
        "intercepted",
        "target_reached",
        "timeout",
    ]
    rates = []
    for r in rows:
        assert sum(int(r[k]) for k in labels) == EVAL_EPISODES
        # stage 1: the attacker wins only by reaching the target
        rates.append(int(r["target_reached"]) / EVAL_EPISODES)
        assert float(r["win_rate"]) == pytest.approx(rates[-1])
        assert float(r["ci95_lo"]) <= rates[-1] <= float(r["ci95_hi"])
    # best: the first highest, flagged once per improvement
    best_i = int(np.argmax(rates))
    flags = [r["best"] == "1" for r in rows]
    running = [rates[i] > max(rates[:i], default=-1.0) for i in range(len(rates))]
    assert flags == running and flags[best_i]

    best = read_policy_file(out / "policy_best.pt")
    assert best["episodes"] == int(rows[best_i]["episode"])
    assert best["eval"]["win_rate"] == pytest.approx(rates[best_i])
    # the kept actor flown again, independently of the trainer, on the selection layouts
    # (not the results layouts of the same seed) gives the logged win rate
    config = _spec(out).config
    layouts = [selection_scenario(config, EVAL_SEED, k) for k in range(EVAL_EPISODES)]
    assert not np.array_equal(
        layouts[0].obstacles, episode_scenario(config, EVAL_SEED, 0).obstacles
    )
    res = run_episodes(
        "stage1",
        load_policy(out / "policy_best.pt"),
        EVAL_EPISODES,
        scenarios=layouts,
        config=config,
        progress=False,
    )
    assert res["outcomes"]["target_reached"] / EVAL_EPISODES == pytest.approx(rates[best_i])
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["best"][0] == {"episode": best["episodes"], "win_rate": pytest.approx(rates[best_i])}
    if best_i != len(rows) - 1:  # the last actor is not the kept one
        assert not torch.equal(
            load_policy(out / "policy.pt").actor.net[0].weight,
            load_policy(out / "policy_best.pt").actor.net[0].weight,
        )


def test_evaluations_leave_training_and_resume_unchanged(tmp_path):
    evals = dict(eval_every=4, eval_episodes=EVAL_EPISODES, eval_seed=EVAL_SEED)
    train(_spec(tmp_path / "plain"))
    train(_spec(tmp_path / "full", **evals))
    _assert_same_nets(_final_weights(tmp_path / "plain"), _final_weights(tmp_path / "full"))
    assert _csv_rows(tmp_path / "plain" / "episodes.csv") == _csv_rows(
        tmp_path / "full" / "episodes.csv"
    )
    # stopped after the evaluation at episode 8 (checkpoint there), then resumed
    part = tmp_path / "part"
    train(_spec(part, stop_after=8, **evals))
    assert [int(r["episode"]) for r in _rows(part / "evals.csv")] == [4, 8]
    train(_spec(part, resume=True, **evals))
    assert _rows(part / "evals.csv") == _rows(tmp_path / "full" / "evals.csv")
    a, b = (read_policy_file(d / "policy_best.pt") for d in (part, tmp_path / "full"))
    assert a["episodes"] == b["episodes"]
    assert all(torch.equal(a["actor"][k], b["actor"][k]) for k in a["actor"])
    _assert_same_nets(_final_weights(part), _final_weights(tmp_path / "full"))


def test_init_agent_starts_from_the_checkpoint(tmp_path):
    cfg = tiny_config(episodes=6, checkpoint_every=3)
    src = tmp_path / "src"
    train(RunSpec(stage="stage1", out=src, config=cfg, progress=False))
    source = load_checkpoint(src / "checkpoint.pt")
    n = int(source["buffer"]["size"][0])

    # no updates (learning_starts above what the buffer will hold): the networks stay the source's
    frozen = tiny_config(episodes=1, checkpoint_every=1, learning_starts=5000)
    ft = tmp_path / "ft"
    res = train(
        RunSpec(
            stage="stage1",
            out=ft,
            config=frozen,
            progress=False,
            init_agent=src,
            seed=9,
        )
    )
    assert res.updates == 0
    _assert_same_nets(source["agent"]["stacked"]["nets"], _final_weights(ft))
    after = load_checkpoint(ft / "checkpoint.pt")["buffer"]
    assert int(after["size"][0]) > n  # the source's transitions, then this run's
    assert torch.equal(after["data"][0, :n], source["buffer"]["data"][0, :n])

    with pytest.raises(CheckpointError, match="stage = 'stage1'"):
        train(
            RunSpec(
                stage="stage3",
                out=tmp_path / "bad",
                config=frozen,
                progress=False,
                init_agent=src / "checkpoint.pt",
            )
        )
    with pytest.raises(ValueError, match="exclude each other"):
        RunSpec(stage="stage1", out=tmp_path / "x", init_agent=src, init_actor=src).validate()
    with pytest.raises(ValueError, match="eval_every = -1"):
        RunSpec(stage="stage1", out=tmp_path / "x", eval_every=-1).validate()


def test_cli_passes_fine_tune_and_eval_flags(tmp_path):
    import argparse

    from uavmj.cli.train import add_arguments, spec_from_args

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(
        [
            "--stage",
            "stage2",
            "--attacker",
            "shipped:stage1_attacker",
            "--init-agent",
            str(tmp_path),
            "--eval-every",
            "25",
            "--eval-episodes",
            "300",
            "--eval-seed",
            "4",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    spec = spec_from_args(args)
    assert spec.init_agent == str(tmp_path) and spec.init_actor is None
    assert (spec.eval_every, spec.eval_episodes, spec.eval_seed) == (25, 300, 4)


def test_fine_tune_log_continues_the_source_curve_and_best_is_the_run_policy(tmp_path):
    from uavmj.agents.policy import resolve_policy_path, run_policy
    from uavmj.agents.runlog import episode_rows
    from uavmj.experiments.plots import read_curve

    cfg = tiny_config(episodes=5, checkpoint_every=5)
    src, ft = tmp_path / "src", tmp_path / "ft"
    train(RunSpec(stage="stage1", out=src, config=cfg, progress=False))
    train(
        RunSpec(
            stage="stage1",
            out=ft,
            config=replace_episodes(cfg, 3),
            progress=False,
            init_agent=src / "checkpoint.pt",
        )
    )
    own = _rows(ft / "episodes.csv")
    chained = episode_rows(ft)
    assert [{**r, "segment": "0"} for r in _rows(src / "episodes.csv")] == chained[:5]
    assert [int(r["episode"]) for r in chained] == list(range(8))
    assert [r["segment"] for r in chained] == ["0"] * 5 + ["1"] * 3
    strip = ("episode", "segment")
    assert [{k: v for k, v in r.items() if k not in strip} for r in chained[5:]] == [
        {k: v for k, v in r.items() if k not in strip} for r in own
    ]
    curve = read_curve(ft)
    assert list(curve["episode"]) == list(range(8)) and curve["starts"] == [5.0]
    assert read_curve(src)["starts"] == []

    # a run directory stands for its best policy once it kept one
    assert run_policy(ft) == ft / "policy.pt" == resolve_policy_path(ft)
    (ft / "policy_best.pt").write_bytes((src / "policy.pt").read_bytes())
    assert run_policy(ft) == ft / "policy_best.pt" == resolve_policy_path(ft)
    assert run_policy(ft, "policy_attacker.pt") == ft / "policy_attacker.pt"


def replace_episodes(cfg, n):
    from uavmj.sim.config import replace

    return replace(cfg, ddpg={"episodes": n})


def test_prior_weight_pulls_the_actor_to_the_pilot():
    from tests.test_agents import random_batch
    from uavmj.agents.ddpg import DDPG
    from uavmj.sim.config import replace
    from uavmj.tasks.heuristics import optimal_heading_attacker

    pilot = optimal_heading_attacker()
    batch = random_batch(n=256, seed=1)
    # observations with a marked optimal ray, as the tasks give them
    obs = batch.obs.numpy().copy()
    obs[:, 4:] = np.abs(obs[:, 4:]) % 1.0
    obs[np.arange(len(obs)), 4 + np.arange(len(obs)) % 7] = 2.0
    batch = batch._replace(obs=torch.from_numpy(obs))
    target = pilot(obs)

    def gap(weight: float) -> float:
        torch.manual_seed(0)
        cfg = replace(tiny_config(actor_lr=3e-3, prior_weight=weight), ddpg={}).ddpg
        agent = DDPG(11, 2, cfg, prior=pilot if weight > 0 else None)
        for _ in range(300):
            agent.update(batch)
        with torch.no_grad():
            mu = agent.actor(batch.obs).numpy()
        return float(np.mean((mu - target) ** 2))

    pulled, free = gap(5.0), gap(0.0)
    assert pulled < 0.1 and pulled < 0.2 * free, (pulled, free)
    with pytest.raises(ValueError, match="needs a prior"):
        DDPG(11, 2, tiny_config(prior_weight=1.0).ddpg)
    with pytest.raises(ValueError, match="MADDPG needs 0"):
        train(
            RunSpec(
                stage="duel",
                algo="maddpg",
                out=Path("/nonexistent/never-written"),
                config=tiny_config(prior_weight=1.0),
                progress=False,
            )
        )


def test_curriculum_finetune_runs_continue_their_source_runs(tmp_path):
    from tests.test_agents import _real_overrides
    from uavmj.agents.runlog import episode_rows
    from uavmj.cli import main
    from uavmj.experiments.protocol import policy_file
    from uavmj.sim.config import load_config

    args = [*_real_overrides(9), "--finetune", "--eval-episodes", "20"]
    assert main(["curriculum", "--out", str(tmp_path), *args]) == 0
    for name, source in (
        ("stage1_finetune", "stage1"),
        ("stage3_transfer_finetune", "stage3_transfer"),
        ("stage3_scratch_finetune", "stage3_scratch"),
    ):
        run = tmp_path / name
        cfg = load_config(run / "config.toml")
        assert cfg.ddpg.learning_starts == 0 and cfg.ddpg.epsilon_start == 0.02
        n = 2 if name == "stage1_finetune" else 3  # 9 x 4/15 and 9 / 3, rounded
        assert cfg.ddpg.episodes == n
        assert cfg.ddpg.prior_weight == (0.5 if name == "stage1_finetune" else 0.0)
        assert len(_rows(run / "evals.csv")) == 1  # the end-of-run evaluation
        assert int(_rows(run / "evals.csv")[0]["episode"]) == n
        assert (run / "policy_best.pt").is_file()
        assert len(episode_rows(run)) == 9 + n  # continues the source's curve
        assert Path(load_policy_meta(run)["init_agent"]) == tmp_path / source
    # the paper rows fly the runs' last actors, the beyond-the-paper rows the selected ones
    ft = policy_file(tmp_path, "stage1_finetune_attacker")
    assert ft == tmp_path / "stage1_finetune" / "policy_best.pt" and ft.is_file()
    assert policy_file(tmp_path, "stage1_attacker") == tmp_path / "stage1" / "policy.pt"
    assert policy_file(tmp_path, "stage3_scratch_finetune_attacker").is_file()
    assert policy_file(tmp_path, "maddpg_attacker") == tmp_path / "maddpg" / "policy_attacker.pt"


def load_policy_meta(run: Path) -> dict:
    import json

    return json.loads((run / "run.json").read_text())


def test_the_git_revision_is_read_once_per_process(monkeypatch):
    """A long process records the revision it started with, not one committed meanwhile."""
    import subprocess

    from uavmj.agents import runlog

    runlog._git_revision_once.cache_clear()
    calls = []
    real = subprocess.run

    def counting(*a, **k):
        calls.append(a[0])
        return real(*a, **k)

    monkeypatch.setattr(runlog.subprocess, "run", counting)
    first = runlog.git_revision()
    n = len(calls)
    first["commit"] = "changed by a caller"
    second = runlog.git_revision()
    assert len(calls) == n and n >= 1  # no second git call
    assert second["commit"] != "changed by a caller"  # each caller gets its own copy
    runlog._git_revision_once.cache_clear()
