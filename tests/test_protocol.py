"""The three layout streams (training, selection, results) are disjoint by construction, and the
trainer's evaluations fly the selection layouts."""

from __future__ import annotations

import numpy as np
import pytest

from uavmj.agents.monitor import evaluate_actors
from uavmj.agents.policy import load_policy
from uavmj.agents.runlog import machine_info
from uavmj.batch import run_episodes
from uavmj.experiments.protocol import cached_evaluation, check_layouts
from uavmj.sim.config import Config
from uavmj.sim.layouts import (
    PURPOSES,
    STREAM_WORD,
    assert_disjoint,
    layout,
    layout_entropy,
    padded_entropy,
    selection_scenario,
)
from uavmj.sim.scenarios import episode_scenario, training_scenario


def test_each_purpose_has_its_own_last_entropy_word():
    assert_disjoint()
    check_layouts(0)
    pools = {p: {padded_entropy(p, s, k) for s in range(5) for k in range(50)} for p in PURPOSES}
    for p in PURPOSES:
        assert {pool[-1] for pool in pools[p]} == {STREAM_WORD[p]}
        for q in PURPOSES:
            if p != q:
                assert not pools[p] & pools[q]
    # numpy really pads: [seed, episode] is the stream [seed, episode, 0, 0]
    a = np.random.default_rng(layout_entropy("results", 3, 7)).random(4)
    b = np.random.default_rng([3, 7, 0, 0]).random(4)
    assert np.array_equal(a, b)


def test_streams_are_the_ones_training_and_evaluation_use():
    cfg = Config()
    for s, k in ((0, 0), (4, 17)):
        assert np.array_equal(layout(cfg, "results", s, k).obstacles,
                              episode_scenario(cfg, s, k).obstacles)  # fmt: skip
        assert np.array_equal(layout(cfg, "training", s, k).obstacles,
                              training_scenario(cfg, s, k).obstacles)  # fmt: skip
    # 300 layouts of each stream of one seed: no layout appears in two streams
    keys = {
        p: {layout(cfg, p, 5, k).obstacles.round(9).tobytes() for k in range(300)} for p in PURPOSES
    }
    assert all(len(v) == 300 for v in keys.values())
    assert not keys["results"] & keys["selection"]
    assert not keys["results"] & keys["training"]
    assert not keys["selection"] & keys["training"]


@pytest.mark.parametrize("bad", [-1, 2**32])
def test_seeds_outside_32_bits_are_refused(bad):
    with pytest.raises(ValueError, match=r"seed = .* is not allowed: an integer in \[0, 2\*\*32\)"):
        layout_entropy("selection", bad, 0)
    with pytest.raises(ValueError, match="purpose = 'test' is not allowed"):
        layout_entropy("test", 0, 0)


def test_evaluations_during_training_fly_the_selection_layouts():
    cfg = Config()
    policy = load_policy("shipped:stage1_attacker", side="attacker")
    n, seed = 60, 11
    got = evaluate_actors(
        "stage1", {"attacker": policy.actor}, config=cfg, opponent=None, episodes=n, seed=seed
    )
    sel = run_episodes(
        "stage1",
        policy,
        n,
        config=cfg,
        scenarios=[selection_scenario(cfg, seed, k) for k in range(n)],
        progress=False,
    )
    res = run_episodes("stage1", policy, n, config=cfg, seed=seed, progress=False)
    assert got["outcomes"] == sel["outcomes"]
    assert sel["lengths"].tolist() != res["lengths"].tolist()  # not the results layouts


def test_policies_of_unfinished_runs_are_refused(tmp_path):
    """A run still training exports its policy at every checkpoint: only run.json's status
    tells whether it is finished."""
    import json

    from uavmj.experiments.protocol import ProtocolError, check_finished

    run = tmp_path / "stage2"
    run.mkdir()
    (run / "policy.pt").write_bytes(b"x")
    with pytest.raises(ProtocolError, match="run.json is missing"):
        check_finished(tmp_path, ["stage2_defender"])
    (run / "run.json").write_text(json.dumps({"status": "running"}))
    with pytest.raises(ProtocolError, match=r"has not finished \(run.json status: running\)"):
        check_finished(tmp_path, ["stage2_defender"])
    (run / "run.json").write_text(json.dumps({"status": "done"}))
    check_finished(tmp_path, ["stage2_defender"])


def test_a_cached_evaluation_is_reused_only_for_its_own_key(tmp_path):
    cache = tmp_path / "evals" / "row" / "seed_0.json"
    calls = []

    def compute(rate):
        def run():
            calls.append(rate)
            return {"rate": rate}

        return run

    key = {"policies": {"attacker": "a" * 64}, "episodes": 10}
    first = cached_evaluation(cache, key, compute(0.25))
    assert first == {"key": key, "rate": 0.25, "machine": machine_info()}
    assert set(first["machine"]) == {"cpu", "torch", "torch_cpu_capability"}
    # same key: read back from the file, not recomputed
    assert cached_evaluation(cache, dict(key), compute(0.75))["rate"] == 0.25
    assert calls == [0.25]
    # another policy (or setting) recomputes and replaces the file
    other = {**key, "policies": {"attacker": "b" * 64}}
    assert cached_evaluation(cache, other, compute(0.75))["rate"] == 0.75
    assert calls == [0.25, 0.75]
    assert list(cache.parent.iterdir()) == [cache]
