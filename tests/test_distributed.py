"""Chunked evaluation on Ray merges into the local result; chunking and spec helpers.

The Ray tests start a local two-CPU instance (skipped when Ray is not installed:
``pip install 'uavmj[ray]'``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from uavmj.experiments.distributed import _absolute_spec, chunk_bounds, map_ray
from uavmj.experiments.evaluation import evaluate
from uavmj.sim.config import Config, apply_overrides


@pytest.mark.parametrize("episodes,chunks", [(12, 3), (10, 3), (5, 8), (1, 1), (7, 7)])
def test_chunk_bounds_cover_every_episode_once(episodes, chunks):
    bounds = chunk_bounds(episodes, chunks)
    covered = [k for start, count in bounds for k in range(start, start + count)]
    assert covered == list(range(episodes))
    assert len(bounds) == min(chunks, episodes)
    sizes = [c for _, c in bounds]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1


def test_chunk_bounds_errors():
    with pytest.raises(ValueError, match="episodes"):
        chunk_bounds(0, 2)
    with pytest.raises(ValueError, match="chunks"):
        chunk_bounds(4, 0)


def test_existing_relative_paths_become_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("pol.pt").write_bytes(b"x")
    assert _absolute_spec("pol.pt") == str(tmp_path / "pol.pt")
    assert _absolute_spec("shipped:stage1") == "shipped:stage1"
    assert _absolute_spec("heuristic") == "heuristic"
    assert _absolute_spec("missing.pt") == "missing.pt"  # load_policy reports it in the worker
    assert _absolute_spec(None) is None


def test_map_ray_without_work_needs_no_cluster():
    assert map_ray(chunk_bounds, []) == []


def test_chunked_ray_evaluation_equals_the_local_run():
    """12 episodes of stage 3 (scripted pilots, varied outcomes) as 3 Ray tasks on a new local
    instance give the same per-episode outcomes as one local run (starts moved closer together
    to keep the episodes short)."""
    pytest.importorskip("ray")
    starts = ["attacker.start_x_km=60", "attacker.start_y_km=50"]
    cfg = apply_overrides(Config(), [*starts, "defender.start_x_km=80", "defender.start_y_km=60"])
    kw = dict(episodes=12, backend="single", seed=3, config=cfg)
    local = evaluate("stage3", **kw)
    chunked = evaluate("stage3", address="local", chunks=3, **kw)
    assert chunked["episode_outcomes"] == local["episode_outcomes"]
    assert len(set(local["episode_outcomes"])) >= 2  # a meaningful comparison
    for key in ("outcomes", "env_steps", "mean_episode_length", "attacker_win_rate"):
        assert chunked[key] == local[key], key


def test_crossplay_on_ray_equals_local():
    pytest.importorskip("ray")
    from uavmj.experiments.crossplay import crossplay

    cfg = apply_overrides(
        Config(),
        [
            "attacker.start_x_km=60",
            "attacker.start_y_km=50",
            "defender.start_x_km=80",
            "defender.start_y_km=60",
        ],
    )
    kw = dict(episodes=6, backend="single", seed=5, config=cfg, stage="stage3")
    pair = ([("h", "heuristic")], [("h", "heuristic")])
    local = crossplay(*pair, **kw)
    remote = crossplay(*pair, address="local", chunks=2, **kw)
    assert remote["cells"]["h"]["h"]["outcomes"] == local["cells"]["h"]["h"]["outcomes"]
