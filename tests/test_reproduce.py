"""uavmj reproduce on a small fake curriculum, and shipping its policies."""

from __future__ import annotations

import json

import pytest
import torch

from uavmj.agents.networks import Actor
from uavmj.agents.policy import export_policy, load_policy
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.reproduce import ROWS, SHIPPED, reproduce, ship
from uavmj.sim.config import Config, config_to_dict, dump_config


@pytest.fixture()
def curriculum(tmp_path):
    """A curriculum directory with random actors in the agents' layout."""
    runs = tmp_path / "runs"
    torch.manual_seed(0)
    cfg = Config()
    for _name, (run, fname, side) in SHIPPED.items():
        d = runs / run
        d.mkdir(parents=True, exist_ok=True)
        export_policy(
            d / fname,
            Actor(11, 2, (16, 8)),
            side=side,
            stage=run,
            algo="ddpg",
            config=config_to_dict(cfg),
            episodes=3,
        )
        dump_config(cfg, d / "config.toml")
        (d / "episodes.csv").write_text(
            "episode,return,success,mean100_return\n0,-1,0,-1\n1,2,1,0.5\n"
        )
    return runs


def test_reproduce_rows_match_direct_evaluations(curriculum, tmp_path):
    out = tmp_path / "results"
    result = reproduce(out, shipped=False, runs=curriculum, episodes=3, train=False, progress=False)
    assert [r["id"] for r in result["rows"]] == [r[0] for r in ROWS]
    row = next(r for r in result["rows"] if r["id"] == "stage2")
    ref = evaluate(
        "stage2",
        attacker=str(curriculum / "stage1" / "policy.pt"),
        defender=str(curriculum / "stage2" / "policy.pt"),
        episodes=3,
    )
    assert row["rate"] == ref["defender_win_rate"]
    assert row["evaluation"]["outcomes"] == ref["outcomes"]
    data = json.loads((out / "results.json").read_text())
    assert data["rows"][0]["paper"] == 99.29
    md = (out / "results.md").read_text()
    assert "99.29%" in md and "86.05%" in md
    for fig in ("outcomes.png", "curve_stage1.png", "curve_stage3.png"):
        assert (out / fig).is_file()


def test_ship_copies_loadable_policies(curriculum, tmp_path):
    dest = tmp_path / "policies"
    written = ship(curriculum, dest, evaluations={"stage1_attacker": {"episodes": 1}})
    assert len(written) == len(SHIPPED)
    for name, (_, _, side) in SHIPPED.items():
        p = load_policy(dest / f"{name}.pt", side=side)
        assert p.side == side
        assert (dest / f"{name}.toml").is_file()
    assert json.loads((dest / "stage1_attacker.eval.json").read_text()) == {"episodes": 1}
    with pytest.raises(FileNotFoundError, match="finish the curriculum"):
        ship(tmp_path / "nothing", dest)
