"""uavmj status: where the runs under a folder stand, read back from real runs' files."""

from __future__ import annotations

import csv
import json

import pytest
from helpers import set_flags

from uavmj.cli import main
from uavmj.experiments.status import (
    PACE_EPISODES,
    _pace_s,
    duration_text,
    folder_status,
    last_logged_rows,
    time_left_s,
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``uavmj train --seeds 0,1``: two seeds of stage 1, 3 episodes each."""
    out = tmp_path_factory.mktemp("status") / "learn2"
    argv = ["train", "--stage", "stage1", "--seeds", "0,1", "--procs", "1", "--episodes", "3",
            "--out", str(out), "--no-progress", *set_flags()]  # fmt: skip
    assert main(argv) == 0
    return out


def _rows(log):
    with log.open(newline="") as f:
        return list(csv.DictReader(f))


def test_status_of_a_multi_seed_run_matches_its_logs(trained, capsys):
    (s,) = folder_status(trained)
    assert s["name"] == "learn2" and s["seeds"] == [0, 1] and s["done"] == 2
    assert s["episodes"] == 3 and s["episodes_min"] == s["episodes_max"] == 3
    lasts = [_rows(trained / f"seed_{k}" / "episodes.csv")[-1] for k in (0, 1)]
    assert [r["updates"] for r in s["runs"]] == [int(float(x["updates"])) for x in lasts]
    assert s["success100_mean"] == pytest.approx(sum(float(x["success100"]) for x in lasts) / 2)
    assert s["no_updates"] == [k for k, x in zip((0, 1), lasts, strict=True) if x["updates"] == "0"]
    assert main(["status", str(trained), "--seeds", "--json", str(trained.parent / "st.json")]) == 0
    out = capsys.readouterr().out
    assert "| learn2 | 2 | 2/2 | 3 (3) |" in out and "| learn2 | 1 | done | 3/3 |" in out
    assert out.splitlines()[2].endswith(" | done |")  # nothing left to train
    assert json.loads((trained.parent / "st.json").read_text())["runs"][0]["done"] == 2


def test_an_interrupted_run_shows_its_newest_episode_and_groups_are_skipped(trained, tmp_path):
    import shutil

    root = tmp_path / "runs"
    # a curriculum-like folder: seed_<k>/stage1/ and a group checkpoint folder with a run.json
    for k in (0, 1):
        shutil.copytree(trained / f"seed_{k}", root / f"seed_{k}" / "stage1")
    (root / "groups" / "seeds_0-1" / "stage1").mkdir(parents=True)
    (root / "groups" / "seeds_0-1" / "stage1" / "run.json").write_text("{}")
    info = root / "seed_1" / "stage1" / "run.json"
    info.write_text(info.read_text().replace('"status": "done"', '"status": "running"'))
    log = root / "seed_1" / "stage1" / "episodes.csv"
    rows = _rows(log)
    with log.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows[:2])  # the run has logged 2 of its 3 episodes
    summary = {s["name"]: s for s in folder_status(root)}
    assert set(summary) == {"stage1"}
    s = summary["stage1"]
    assert s["done"] == 1 and (s["episodes_min"], s["episodes_max"]) == (2, 3)
    assert [r["status"] for r in s["runs"]] == ["done", "running"]
    # time left: seed 1's second episode took wall_s[1] - wall_s[0], its third should too
    seed0 = float(_rows(trained / "seed_0" / "episodes.csv")[-1]["wall_s"])
    assert s["wall_s"] == max(seed0, float(rows[1]["wall_s"]))
    assert s["left_s"] == pytest.approx(float(rows[1]["wall_s"]) - float(rows[0]["wall_s"]))


def test_time_left_is_the_slowest_unfinished_seed_at_its_recent_pace(tmp_path):
    def run(status, done, budget, pace):
        return {"status": status, "episodes_done": done, "episodes": budget, "pace_s": pace}

    runs = [run("done", 1500, 1500, 2.0), run("running", 500, 1500, 1.2),
            run("running", 1000, 1500, 3.0)]  # fmt: skip
    assert time_left_s(runs) == pytest.approx(max(1.2 * 1000, 3.0 * 500))
    assert time_left_s(runs[:1]) == 0.0
    assert time_left_s([*runs, run("running", 0, 1500, None)]) is None  # nothing to go by
    # the pace is that of the newest PACE_EPISODES episodes of the log, not of the whole run
    log = tmp_path / "episodes.csv"
    walls = [0.5 * e for e in range(150)] + [150 * 0.5 + 2.0 * k for k in range(1, 151)]
    log.write_text("episode,wall_s\n" + "".join(f"{e},{w}\n" for e, w in enumerate(walls)))
    assert _pace_s(last_logged_rows(log, PACE_EPISODES + 1)) == pytest.approx(2.0)
    assert [duration_text(x) for x in (None, 40.4, 720, 11_100)] == ["-", "40 s", "12 min",
                                                                    "3 h 05 min"]  # fmt: skip


def test_a_folder_without_runs_is_one_line(tmp_path, capsys):
    assert main(["status", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds no training run" in err[0]
    assert main(["status", str(tmp_path / "nope")]) == 2
    assert "folder:" in capsys.readouterr().err
