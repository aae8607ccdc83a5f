"""The timeout study (``uavmj loops``): loops found in headings, winding numbers, the classes,
and the command on a policy that circles."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import uavmj  # noqa: F401  (MUJOCO_GL=egl)
from uavmj.experiments.loops import EpisodeTrace, classify, find_loops, winding_number

OFFSETS = np.radians(np.linspace(-60, 60, 7))


def test_a_steady_turn_of_two_and_a_half_turns_holds_two_loops():
    heading = np.mod(np.linspace(0.0, 5 * np.pi, 501), 2 * np.pi)  # wrapped, as the physics
    loops = find_loops(heading)
    assert len(loops) == 2
    (a0, b0), (a1, b1) = loops
    assert (a0, b0) == (0, 200) and a1 == b0  # 5 pi over 500 steps: 2 pi every 200
    assert b1 == 400


def test_weaving_and_turning_back_make_no_loop():
    t = np.arange(600)
    assert find_loops(np.mod(3.0 * np.sin(t / 20.0), 2 * np.pi)) == []  # +-3 rad, never 2 pi
    half = np.concatenate([np.linspace(0, 1.5 * np.pi, 100), np.linspace(1.5 * np.pi, 0, 100)])
    assert find_loops(np.mod(half, 2 * np.pi)) == []
    left_then_right = np.concatenate([np.linspace(0, -2.2 * np.pi, 300)])
    assert len(find_loops(left_then_right)) == 1


def test_winding_number_of_squares():
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    assert winding_number(square, np.array([1.0, 1.0])) == 1
    assert winding_number(square[::-1], np.array([1.0, 1.0])) == -1
    assert winding_number(square, np.array([3.0, 1.0])) == 0
    twice = np.concatenate([square, square])
    assert winding_number(twice, np.array([1.0, 1.0])) == 2


def _trace(xy: np.ndarray, heading: np.ndarray, obstacles) -> EpisodeTrace:
    n = len(xy)
    rays = np.ones((n, 7))
    rays[:, 3] = 2.0  # the mark straight ahead
    return EpisodeTrace(
        episode=0, xy=xy, heading=heading, speed=np.full(n, 0.34), rays=rays,
        actions=np.zeros((n - 1, 2)), obstacles=np.asarray(obstacles, float),
        target=np.array([95.0, 75.0]), target_radius=5.0,
    )  # fmt: skip


def test_classes_of_hand_made_paths():
    s = np.linspace(0, 2.2 * np.pi, 300)
    circle = np.stack([40 + 8 * np.cos(s), 40 + 8 * np.sin(s)], 1)
    t = _trace(circle, np.mod(s + np.pi / 2, 2 * np.pi), [[40, 40, 4], [70, 20, 4]])
    assert classify(t, OFFSETS) == "loop"
    (lp,) = t.loops
    assert lp["around_obstacle"] and lp["to_obstacle_edge_km"] == pytest.approx(-4, abs=0.5)
    assert lp["follows_mark"] == 1.0  # mark ahead, no turn commanded
    # near the target (3 km from its edge), then away to 20 km: turned away
    x = np.concatenate([np.linspace(60, 92, 100), np.linspace(92, 70, 100)])
    y = np.concatenate([np.linspace(40, 68, 100), np.linspace(68, 60, 100)])
    head = np.concatenate([np.full(100, 0.7), np.full(100, 3.5)])
    t = _trace(np.stack([x, y], 1), head, [[20, 20, 4]])
    gap = math.hypot(92 - 95, 68 - 75) - 5
    assert gap < 15 and classify(t, OFFSETS) == "turned_away"
    t = _trace(np.stack([np.linspace(3, 60, 500), np.linspace(3, 50, 500)], 1),
               np.full(500, 0.7), [[20, 30, 4]])  # fmt: skip
    assert classify(t, OFFSETS) == "detour"


def test_the_single_task_trace_ends_as_the_batch_episode():
    from uavmj.batch.driver import run_episodes
    from uavmj.experiments.loops import fly_trace
    from uavmj.sim.config import Config
    from uavmj.sim.outcomes import OUTCOMES
    from uavmj.tasks.heuristics import optimal_heading_attacker

    cfg = Config()
    pilot = optimal_heading_attacker(cfg)
    res = run_episodes("stage1", pilot, 2, seed=0, progress=False)
    for e in range(2):
        t = fly_trace(pilot, cfg, 0, e)
        assert t.outcome == OUTCOMES[res["outcome_codes"][e]]
        assert len(t.actions) == res["lengths"][e] == len(t.xy) - 1


def test_loops_command_on_a_circling_policy(tmp_path, capsys):
    import torch

    from uavmj.agents.networks import Actor
    from uavmj.agents.policy import export_policy
    from uavmj.cli import main

    actor = Actor(11, 2, (8,))
    with torch.no_grad():
        for p in actor.parameters():
            p.zero_()
        actor.net[-1].bias.copy_(torch.tensor([0.0, math.atanh(0.95)]))  # 0.95 of the turn rate
    for seed in (3, 4):  # two seeds: the merged row is the sum of the per-seed ones
        export_policy(tmp_path / "arm" / f"seed_{seed}" / "policy.pt", actor, side="attacker",
                      stage="stage1", algo="ddpg", config={}, episodes=1)  # fmt: skip
    out = tmp_path / "out"
    rc = main(["loops", "--arm", f"circle=ddpg:{tmp_path / 'arm'}", "--episodes", "2",
               "--traces", "1", "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    res = json.loads((out / "loops.json").read_text())
    (arm,) = res["arms"]
    assert arm["timeouts"] == 4 and arm["traced"] == 2 and arm["classes"]["loop"] == 2
    assert arm["loops"]["count"] > 20  # circling at about a 0.9-km radius all episode
    assert arm["loops"]["around_obstacle"] == 0.0  # the start corner is clear of obstacles
    assert arm["pilot_wins_traced"] == 2
    per_seed = [s["loops"] for s in arm["per_seed"]]
    assert [s["seed"] for s in arm["per_seed"]] == [3, 4]
    assert arm["loops"]["count"] == sum(s["count"] for s in per_seed)
    hist = arm["loops"]["marked_ray_hist"]
    assert hist == [a + b for a, b in zip(*(s["marked_ray_hist"] for s in per_seed), strict=True)]
    assert len(hist) == 7 and sum(hist) == arm["loops"]["count"]
    assert arm["loops"]["median_to_obstacle_edge_km"] is not None
    assert (out / "loops.png").stat().st_size > 1000
    assert "loop 100%" in capsys.readouterr().out


def test_a_memory_arm_is_traced_and_its_pilot_flies_the_paper_observation(tmp_path, capsys):
    """A policy trained with memory (19 inputs: the 11 and four previous actions) is traced in
    its own observation; the rays recorded are the 7 lidar numbers, not the memory after them,
    and the pilot beside it flies the same layouts on the paper's 11 numbers."""
    import torch

    from uavmj.agents.networks import Actor
    from uavmj.agents.policy import export_policy
    from uavmj.cli import main
    from uavmj.experiments.arms import flown_config
    from uavmj.experiments.loops import loop_study

    actor = Actor(19, 2, (8,))
    with torch.no_grad():
        for p in actor.parameters():
            p.zero_()
        actor.net[-1].bias.copy_(torch.tensor([0.0, math.atanh(0.95)]))  # circles
    run = tmp_path / "arm" / "seed_0"
    export_policy(run / "policy.pt", actor, side="attacker", stage="stage1", algo="td3",
                  config={"observation": {"previous_actions": 4}}, episodes=1)  # fmt: skip
    (run / "config.toml").write_text("[observation]\nprevious_actions = 4\n")
    out = tmp_path / "out"
    rc = main(["loops", "--arm", f"mem=td3:{tmp_path / 'arm'}", "--episodes", "1",
               "--traces", "1", "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    (arm,) = json.loads((out / "loops.json").read_text())["arms"]
    assert arm["timeouts"] == 1 and arm["classes"]["loop"] == 1
    assert arm["pilot_wins_traced"] == 1  # the paper's pilot wins the layout the policy circled

    from uavmj.agents.policy import load_policy

    cfg, changed = flown_config(run)
    assert changed == {"previous_actions": 4}
    study = loop_study(load_policy(run / "policy.pt", side="attacker"), config=cfg,
                       episodes=1, max_traces=1)  # fmt: skip
    (trace,) = study["traces"]
    assert trace.rays.shape == (len(trace.xy), 7)  # the lidar, without the 8 memory numbers
