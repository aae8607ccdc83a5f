"""Cross-play matrices and the figures."""

from __future__ import annotations

import csv
import json

import imageio.v3 as iio
import numpy as np
import pytest

from uavmj.cli import main
from uavmj.cli.crossplay import parse_entries
from uavmj.experiments.crossplay import crossplay, markdown_table
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.plots import plot_curves, plot_outcomes, read_curve


def still(obs):
    return np.zeros(np.shape(obs)[:-1] + (2,))


def test_parse_entries():
    assert parse_entries("a=x.pt, heuristic") == [("a", "x.pt"), ("heuristic", "heuristic")]
    with pytest.raises(ValueError, match="unique"):
        parse_entries("a=x,a=y")
    with pytest.raises(ValueError, match="at least one"):
        parse_entries(" , ")


def test_crossplay_cells_equal_single_evaluations():
    table = crossplay(
        [("h", "heuristic")],
        [("h", "heuristic"), ("still", still)],
        episodes=3,
        backend="single",
        seed=4,
    )
    assert table["attackers"] == ["h"] and table["defenders"] == ["h", "still"]
    ref = evaluate(
        "duel", attacker="heuristic", defender=still, episodes=3, backend="single", seed=4
    )
    cell = table["cells"]["h"]["still"]
    assert cell["outcomes"] == ref["outcomes"]
    assert sum(cell["outcomes"].values()) == 3
    md = markdown_table(table)
    assert md.count("\n") == 2 and "| h |" in md


def _write_run(path, successes):
    path.mkdir(parents=True)
    with (path / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "return", "success", "mean100_return"])
        for i, s in enumerate(successes):
            w.writerow([i, 10 * s, s, np.mean([10 * x for x in successes[max(0, i - 99) : i + 1]])])


def test_curves_png(tmp_path):
    _write_run(tmp_path / "a", [0] * 50 + [1] * 150)
    _write_run(tmp_path / "b", [0] * 100 + [1] * 100)
    c = read_curve(tmp_path / "a")
    assert c["value"][-1] == pytest.approx(10.0) and len(c["episode"]) == 200
    out = plot_curves(
        [("transfer", tmp_path / "a"), ("scratch", tmp_path / "b")], tmp_path / "c.png"
    )
    img = iio.imread(out)
    assert img.ndim == 3 and img.shape[0] > 100
    # the two curves use different colours: more than a few distinct colours in the image
    assert len(np.unique(img.reshape(-1, img.shape[-1]), axis=0)) > 20


def test_outcomes_and_crossplay_png_from_cli(tmp_path):
    r = evaluate("stage1", episodes=2, backend="single")
    (tmp_path / "e.json").write_text(json.dumps(r))
    assert (
        main(["plot", "outcomes", f"s1={tmp_path / 'e.json'}", "--out", str(tmp_path / "o.png")])
        == 0
    )
    assert iio.imread(tmp_path / "o.png").shape[0] > 50
    assert (
        main(
            [
                "crossplay",
                "--attackers",
                "heuristic",
                "--defenders",
                "heuristic",
                "--episodes",
                "2",
                "--backend",
                "single",
                "--quiet",
                "--json",
                str(tmp_path / "x.json"),
                "--png",
                str(tmp_path / "x.png"),
            ]
        )
        == 0
    )
    data = json.loads((tmp_path / "x.json").read_text())
    assert data["tables"]["kinematic"]["cells"]["heuristic"]["heuristic"]["episodes"] == 2
    assert (
        main(["plot", "crossplay", str(tmp_path / "x.json"), "--out", str(tmp_path / "y.png")]) == 0
    )
    assert iio.imread(tmp_path / "y.png").shape[0] > 50


def test_plot_outcomes_direct(tmp_path):
    r = {
        "episodes": 4,
        "outcomes": {
            "target_reached": 3,
            "timeout": 1,
            "intercepted": 0,
            "attacker_passed_defender": 0,
            "attacker_hit_obstacle": 0,
            "attacker_out_of_bounds": 0,
            "defender_hit_obstacle": 0,
            "defender_out_of_bounds": 0,
        },
    }
    out = plot_outcomes([("a", r)], tmp_path / "o.png")
    assert out.exists()
