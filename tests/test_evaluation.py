"""Wilson intervals, evaluation summaries and the eval command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uavmj.cli import main
from uavmj.experiments.evaluation import episode_scenarios, evaluate
from uavmj.sim.outcomes import OUTCOMES
from uavmj.sim.scenarios import Scenario, save_scenarios
from uavmj.sim.stats import summarize, wilson_interval


def score_test_interval(k: int, n: int, z: float = 1.959963984540054):
    """Invert the score test numerically: all p with |k/n - p| <= z sqrt(p (1 - p) / n)."""
    grid = np.linspace(0.0, 1.0, 2_000_001)
    ok = np.abs(k / n - grid) <= z * np.sqrt(grid * (1 - grid) / n)
    inside = grid[ok]
    return inside.min(), inside.max()


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (50, 100), (9929, 10000), (1, 7)])
def test_wilson_matches_inverted_score_test(k, n):
    lo, hi = wilson_interval(k, n)
    rlo, rhi = score_test_interval(k, n)
    assert lo == pytest.approx(rlo, abs=2e-6)
    assert hi == pytest.approx(rhi, abs=2e-6)
    assert lo <= k / n <= hi


def test_wilson_bad_input():
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(5, 3)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_summary_counts_and_rates():
    counts = {"target_reached": 7, "intercepted": 2, "timeout": 1}
    s = summarize(counts, mean_episode_length=10.0, wall_seconds=2.0, env_steps=100)
    assert s["episodes"] == 10 and sum(s["outcomes"].values()) == 10
    assert set(s["outcomes"]) == set(OUTCOMES)
    assert s["attacker_win_rate"] == 0.7 and s["defender_win_rate"] == 0.2
    assert s["attacker_win_ci95"] == list(wilson_interval(7, 10))
    with pytest.raises(ValueError, match="unknown outcome"):
        summarize({"won": 1}, mean_episode_length=1, wall_seconds=1, env_steps=1)


def test_episode_layouts_do_not_depend_on_chunking():
    from uavmj.sim.config import Config

    cfg = Config()
    whole = episode_scenarios(cfg, 7, 0, 6)
    parts = episode_scenarios(cfg, 7, 0, 2) + episode_scenarios(cfg, 7, 2, 4)
    for a, b in zip(whole, parts, strict=True):
        np.testing.assert_array_equal(a.obstacles, b.obstacles)
    other = episode_scenarios(cfg, 8, 0, 1)[0]
    assert not np.array_equal(other.obstacles, whole[0].obstacles)


@pytest.mark.parametrize("stage", ["stage1", "stage2", "stage3", "duel"])
def test_single_backend_counts_sum_to_episodes(stage):
    r = evaluate(stage, episodes=4, backend="single", seed=1)
    assert r["episodes"] == 4 and sum(r["outcomes"].values()) == 4
    assert r["env_steps"] >= 4 and math.isfinite(r["mean_episode_length"])
    assert len(r["episode_outcomes"]) == 4


def test_scenario_file_replays_the_same_layouts(tmp_path):
    from uavmj.sim.config import Config

    layouts = episode_scenarios(Config(), 3, 0, 3)
    path = save_scenarios(tmp_path / "s.jsonl", layouts)
    a = evaluate("stage2", episodes=5, scenarios=path, backend="single", seed=0)
    b = evaluate("stage2", episodes=5, scenarios=path, backend="single", seed=99)
    assert a["episode_outcomes"] == b["episode_outcomes"]
    # episode 3 uses line 0 again: the same layout gives the same outcome
    assert a["episode_outcomes"][3] == a["episode_outcomes"][0]


def test_eval_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(
        [
            "eval",
            "--stage",
            "stage1",
            "--episodes",
            "3",
            "--backend",
            "single",
            "--quiet",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    data = json.loads(out.read_text())
    for key in (
        "episodes",
        "outcomes",
        "attacker_win_rate",
        "attacker_win_ci95",
        "defender_win_rate",
        "wall_seconds",
        "env_steps",
    ):
        assert key in data
    assert data["episodes"] == 3
    assert "attacker win rate" in capsys.readouterr().out


def test_bad_spec_errors():
    from uavmj.agents.policy import PolicyError

    with pytest.raises(PolicyError):
        evaluate("stage1", attacker="heuristic:defender", episodes=1, backend="single")
    with pytest.raises(PolicyError, match="does not exist"):
        evaluate("stage1", attacker="/nonexistent/policy.pt", episodes=1, backend="single")
    with pytest.raises(ValueError, match="stage"):
        evaluate("stage9", episodes=1)


def test_fixed_scenario_object_is_accepted(tmp_path):
    sc = Scenario(np.array([[50.0, 40.0, 5.0]]))
    path = save_scenarios(tmp_path / "one.jsonl", [sc])
    r = evaluate("stage1", episodes=2, scenarios=path, backend="single")
    assert r["episode_outcomes"][0] == r["episode_outcomes"][1]


@pytest.mark.parametrize("stage", ["stage1", "stage2", "stage3", "duel"])
def test_batch_backend_equals_single_backend(stage):
    kw = dict(episodes=6, seed=11)
    single = evaluate(stage, backend="single", **kw)
    batch = evaluate(stage, backend="batch", batch_size=4, **kw)
    assert batch["episode_outcomes"] == single["episode_outcomes"]
    assert batch["env_steps"] == single["env_steps"]


def test_heuristic_pair_200_episodes_batched():
    r = evaluate("stage3", episodes=200, seed=0)
    assert r["episodes"] == 200 and sum(r["outcomes"].values()) == 200
    lo, hi = r["attacker_win_ci95"]
    assert lo <= r["attacker_win_rate"] <= hi


# ----------------------------------------------------------------------------- the run's config
NINE_RAYS = ["--set", "lidar.n_rays=9", "--set", "attacker.max_speed_kmps=0.4"]


@pytest.mark.parametrize("backend", ["batch", "single"])
def test_scripted_pilots_use_the_run_config(tmp_path, capsys, backend):
    """``--set lidar.n_rays=9`` crashed with an IndexError: the pilots came from the default
    config. Now both sides fly with the run's rays and speeds."""
    out = tmp_path / "r.json"
    argv = ["eval", "--stage", "stage3", "--episodes", "3", "--quiet", "--backend", backend]
    assert main([*argv, *NINE_RAYS, "--json", str(out)]) == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["episodes"] == 3
    from uavmj.experiments.evaluation import resolve_spec
    from uavmj.sim.config import load_config

    cfg = load_config(None, ["lidar.n_rays=9"])
    for spec in ("heuristic", "heuristic:defender", "scripted", None):
        pilot = resolve_spec(spec, "defender", cfg)
        assert pilot.obs_dim == 13 and pilot(np.zeros(13)).shape == (2,)


def test_crossplay_and_scenarios_use_the_run_config(tmp_path, capsys):
    out = tmp_path / "cp.json"
    argv = ["crossplay", "--attackers", "heuristic", "--defenders", "h=scripted", "--episodes"]
    argv += ["2", "--quiet", "--json", str(out), *NINE_RAYS]
    assert main(argv) == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["tables"]["kinematic"]["cells"]["heuristic"]["h"]
    # a start speed of 0.38 km/s is valid only with the faster attacker
    path = tmp_path / "fast.jsonl"
    start = {"x": 2.5, "y": 2.5, "heading": 0.8, "speed": 0.38}
    path.write_text(json.dumps({"obstacles": [[50, 40, 4]], "attacker": start}) + "\n")
    argv = ["eval", "--episodes", "1", "--quiet", "--scenarios", str(path)]
    assert main(argv) == 2
    assert "'attacker'.speed = 0.38" in capsys.readouterr().err
    assert main([*argv, *NINE_RAYS]) == 0


def test_evaluate_checks_scenario_objects_against_the_config():
    from uavmj.sim.scenarios import ScenarioError

    clash = Scenario(np.array([[50.0, 40.0, 5.0], [52.0, 40.0, 5.0]]))
    with pytest.raises(ScenarioError, match="scenario 0: field 'obstacles\\[1\\]' overlaps"):
        evaluate("stage1", episodes=1, scenarios=[clash], backend="single")
    from uavmj.sim.config import load_config

    cfg = load_config(None, ["obstacles.allow_overlap=true"])
    r = evaluate("stage1", episodes=1, scenarios=[clash], backend="single", config=cfg)
    assert r["episodes"] == 1
