"""Training resume safety: the scenario-file position, a changed ``ddpg.episodes`` (``--extend``),
damaged or foreign checkpoints, and directory fsyncs after the atomic replace.

The runs are tiny real stage-1 runs (test_agents.tiny_config)."""

from __future__ import annotations

import dataclasses
import json
import os
import stat
from pathlib import Path

import pytest
import torch

from tests.test_agents import (
    _assert_same_nets,
    _csv_rows,
    _final_weights,
    one_torch_thread,  # noqa: F401  (autouse fixture)
    tiny_config,
)
from uavmj.agents.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from uavmj.agents.exploration import schedule
from uavmj.agents.runlog import machine_info
from uavmj.agents.training import RunSpec, train
from uavmj.sim.config import Config, replace


def _small(out: Path, config: Config, **kw) -> RunSpec:
    return RunSpec(
        stage=kw.pop("stage", "stage1"),
        out=out,
        config=config,
        progress=False,
        **kw,
    )


# ----------------------------------------------------------------------------- scenario files
def test_resume_goes_on_in_the_scenario_file(tmp_path):
    """Episode k flies line k mod 3 of the file, whether or not the run was interrupted."""
    from uavmj.sim.scenarios import episode_scenario

    layouts = tmp_path / "three.jsonl"
    starts = [(2.5, 2.5, 0.785), (8.0, 3.0, 0.5), (3.0, 12.0, 1.2)]  # km, km, rad
    lines = [
        {
            "obstacles": episode_scenario(Config(), 7, k).to_dict()["obstacles"],
            "attacker": {"x": x, "y": y, "heading": h, "speed": 0.17},
        }
        for k, (x, y, h) in enumerate(starts)
    ]
    layouts.write_text("".join(json.dumps(line) + "\n" for line in lines))
    cfg = replace(
        Config(),
        sim={"max_steps": 30},
        ddpg={
            "episodes": 7,
            "checkpoint_every": 2,
            "buffer_size": 400,
            "learning_starts": 50,
            "batch_size": 16,
        },
    )

    def spec(out: Path, **kw) -> RunSpec:
        return RunSpec(stage="stage1", out=out, config=cfg, scenario=layouts, progress=False, **kw)

    train(spec(tmp_path / "full"))
    part = tmp_path / "part"
    assert not train(spec(part, stop_after=4)).done
    assert load_checkpoint(part / "checkpoint.pt")["scenario_index"] == [4]
    assert train(spec(part, resume=True)).done
    full_rows = _csv_rows(tmp_path / "full" / "episodes.csv")
    assert _csv_rows(part / "episodes.csv") == full_rows
    _assert_same_nets(_final_weights(tmp_path / "full"), _final_weights(part))


# ----------------------------------------------------------------------------- --extend
def test_changing_episodes_on_resume_needs_extend(tmp_path, capsys):
    out = tmp_path / "run"
    train(_small(out, tiny_config(episodes=6, checkpoint_every=3), stop_after=3))
    longer = tiny_config(episodes=10, checkpoint_every=3)
    with pytest.raises(CheckpointError, match=r"ddpg.episodes = 6, now 10.*--extend"):
        train(_small(out, longer, resume=True))
    with pytest.raises(ValueError, match="needs resume"):
        _small(out, longer, extend=True).validate()

    capsys.readouterr()
    res = train(_small(out, longer, resume=True, extend=True))
    printed = capsys.readouterr().out
    assert "ddpg.episodes 6 -> 10" in printed
    assert "epsilon 0.1 -> 0 and sigma 3 -> 0 m/s^2 over 10 episodes, reaching 0 at episode 9" in (
        printed
    )
    assert "over 6 episodes, reaching 0 at episode 5" in printed  # the old one, for comparison
    assert res.done and res.episodes == 10
    rows = _csv_rows(out / "episodes.csv")
    assert [int(r["episode"]) for r in rows] == list(range(10))
    cfg = longer.ddpg
    for k in (0, 2):  # the first session: the old schedule
        old = schedule(tiny_config(episodes=6).ddpg, k, Config().attacker)
        assert float(rows[k]["epsilon"]) == pytest.approx(old[0], rel=1e-5)
    for k in (3, 9):  # from the resumed episode on: the new one, ending at 0
        assert float(rows[k]["epsilon"]) == pytest.approx(
            schedule(cfg, k, Config().attacker)[0], rel=1e-5, abs=1e-12
        )
    assert float(rows[9]["epsilon"]) == 0.0 and float(rows[9]["sigma"]) == 0.0
    info = json.loads((out / "run.json").read_text())
    assert info["episodes"] == 10 and info["extended"] == [{"at_episode": 3, "from": 6, "to": 10}]
    # the checkpoint now holds the new length: resuming again needs no --extend
    train(_small(out, longer, resume=True))


def test_cli_extend_flag():
    import argparse

    from uavmj.cli.train import add_arguments, spec_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    spec = spec_from_args(
        parser.parse_args(["--out", "x", "--resume", "--extend", "--episodes", "9"])
    )
    assert spec.extend and spec.resume and spec.config.ddpg.episodes == 9
    assert not spec_from_args(parser.parse_args(["--out", "x"])).extend


def test_an_older_checkpoint_without_a_new_key_resumes(tmp_path):
    """A config key added after the checkpoint was written counts as its default."""
    out = tmp_path / "run"
    cfg = tiny_config(episodes=4, checkpoint_every=2)
    train(_small(out, cfg, stop_after=2))
    ck = load_checkpoint(out / "checkpoint.pt")
    del ck["config"]["ddpg"]["prior_weight"]
    del ck["scenario_index"]  # not written before the scenario position was saved
    save_checkpoint(out / "checkpoint.pt", ck)
    assert train(_small(out, cfg, resume=True)).done


# ----------------------------------------------------------------------------- bad checkpoints
def _resume_error(out: Path, **kw) -> str:
    with pytest.raises(CheckpointError) as info:
        train(_small(out, tiny_config(episodes=2, checkpoint_every=1), resume=True, **kw))
    return str(info.value)


def test_damaged_or_foreign_checkpoints_are_named(tmp_path):
    out = tmp_path / "run"
    train(_small(out, tiny_config(episodes=2, checkpoint_every=1)))
    ck = out / "checkpoint.pt"
    good = ck.read_bytes()
    expected = "expected a ddpg stage1 checkpoint (attacker, seed 0)"

    ck.write_bytes(good[: len(good) // 3])
    msg = _resume_error(out)
    assert f"checkpoint {ck} is unreadable or truncated" in msg and expected in msg

    ck.write_bytes(os.urandom(4096))
    msg = _resume_error(out)
    assert f"checkpoint {ck} is unreadable or truncated" in msg and expected in msg

    ck.write_bytes((out / "policy.pt").read_bytes())
    msg = _resume_error(out)
    assert "is not a uavmj checkpoint (format 'uavmj-policy'" in msg and "--init-actor" in msg

    # the right header, damaged contents
    ck.write_bytes(good)
    payload = load_checkpoint(ck)
    payload["buffer"] = {"junk": torch.zeros(3)}
    torch.save(payload, ck)
    msg = _resume_error(out)
    assert f"checkpoint {ck} is damaged" in msg and "ddpg stage1" in msg

    # another stage
    ck.write_bytes(good)
    msg = _resume_error(out, stage="stage3")
    assert "belongs to another run: stage = 'stage1', this run has stage = 'stage3'" in msg
    assert "the file is a ddpg stage1 checkpoint (attacker, seed 0, episode 2)" in msg
    assert "expected a ddpg stage3 checkpoint (attacker, seed 0)" in msg

    # another algorithm: a MADDPG duel run's checkpoint where a DDPG stage-1 run is resumed
    duel = tmp_path / "duel"
    train(_small(duel, tiny_config(episodes=2, checkpoint_every=1), stage="duel", algo="maddpg"))
    msg = _resume_error(duel)
    assert "algo = 'maddpg', this run has algo = 'ddpg'" in msg
    assert "the file is a maddpg duel checkpoint (attacker+defender, seed 0, episode 2)" in msg
    assert expected in msg


# ----------------------------------------------------------------------------- fsync
def test_atomic_writes_fsync_the_directory_after_the_rename(tmp_path, monkeypatch):
    from uavmj.agents.runlog import update_run_info
    from uavmj.sim.atomic import atomic_write_text

    events: list[tuple[str, int | str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        st = os.fstat(fd)
        events.append(("dir" if stat.S_ISDIR(st.st_mode) else "file", st.st_ino))
        real_fsync(fd)

    def rename(src, dst) -> None:
        events.append(("replace", Path(dst).name))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", rename)
    folder = tmp_path / "run"
    folder.mkdir()
    dir_ino = folder.stat().st_ino
    writes = {
        "checkpoint.pt": lambda: save_checkpoint(folder / "checkpoint.pt", {"episode": 0}),
        "run.json": lambda: update_run_info(folder / "run.json", status="done"),
        "result.txt": lambda: atomic_write_text(folder / "result.txt", "ok\n"),
    }
    for name, write in writes.items():
        events.clear()
        write()
        kinds = [e[0] for e in events]
        assert kinds == ["file", "replace", "dir"], (name, events)
        assert events[1] == ("replace", name) and events[2] == ("dir", dir_ino)

    # a training run's checkpoints and policy exports do the same, and the episode log reaches
    # the disk before the checkpoint that counts its rows
    events.clear()
    train(_small(tmp_path / "train", tiny_config(episodes=2, checkpoint_every=2)))
    names = [e[1] for e in events if e[0] == "replace"]
    assert "checkpoint.pt" in names and "policy.pt" in names
    for i, e in enumerate(events):
        if e[0] == "replace":
            assert events[i + 1] == ("dir", (tmp_path / "train").stat().st_ino)
    log_ino = (tmp_path / "train" / "episodes.csv").stat().st_ino
    ck_at = names.index("checkpoint.pt")
    replaces = [i for i, e in enumerate(events) if e[0] == "replace"]
    assert ("file", log_ino) in events[: replaces[ck_at]]


# ----------------------------------------------------------------------------- without checkpoint
def _seed_files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and "groups" not in p.relative_to(root).parts
    }


def test_a_finished_run_is_skipped_from_its_seed_folders_alone(tmp_path, capsys):
    """With the group checkpoint gone (a curriculum kept without its replay buffers), a run
    whose seed folders record it finished is skipped and left untouched; one whose records do
    not match (another config, a seed not done) is trained again from the start."""
    cfg = tiny_config(episodes=3, learning_starts=20)
    spec = RunSpec(
        stage="stage1",
        out=tmp_path / "groups" / "stage1",
        config=cfg,
        seeds=(0, 1),
        seed_out=str(tmp_path / "seed_{seed}" / "stage1"),
        progress=False,
    )
    first = train(spec)
    assert first.done
    (tmp_path / "groups" / "stage1" / "checkpoint.pt").unlink()
    before = _seed_files(tmp_path)
    capsys.readouterr()

    again = train(dataclasses.replace(spec, resume=True))
    assert again.done and again.session_episodes == 0
    assert [r.episodes for r in again.per_seed] == [3, 3]
    assert [r.updates for r in again.per_seed] == [r.updates for r in first.per_seed]
    assert [r.success100 for r in again.per_seed] == [r.success100 for r in first.per_seed]
    assert "finished (its seed folders record it): skipped" in capsys.readouterr().out
    assert _seed_files(tmp_path) == before
    assert not (tmp_path / "groups" / "stage1" / "checkpoint.pt").exists()

    # another config is another run: trained again, from the start
    other = train(dataclasses.replace(spec, resume=True, config=tiny_config(episodes=3, tau=0.1)))
    assert other.done and other.session_episodes == 3

    # another start (an actor transferred in): another run
    (tmp_path / "groups" / "stage1" / "checkpoint.pt").unlink()
    start = str(tmp_path / "seed_0" / "stage1" / "policy.pt")
    moved = tmp_path / "start.pt"
    moved.write_bytes(Path(start).read_bytes())
    init = dataclasses.replace(spec, config=tiny_config(episodes=3, tau=0.1), init_actor=str(moved))
    assert train(dataclasses.replace(init, resume=True)).session_episodes == 3
    (tmp_path / "groups" / "stage1" / "checkpoint.pt").unlink()
    info = json.loads((tmp_path / "seed_0" / "stage1" / "run.json").read_text())
    assert isinstance(info["init_actor_hash"], str)
    assert info["machine"] == machine_info()  # where it trained: exact on this kind of CPU
    assert train(dataclasses.replace(init, resume=True)).session_episodes == 0  # recorded

    # a seed whose run.json does not say done: the run is trained again
    info_path = tmp_path / "seed_1" / "stage1" / "run.json"
    info = json.loads(info_path.read_text())
    info_path.write_text(json.dumps({**info, "status": "running"}))
    redo = train(dataclasses.replace(init, resume=True))
    assert redo.session_episodes == 3
