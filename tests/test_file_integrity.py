"""Policy files and checkpoints are checked on load: a checksum of every byte, finite tensors,
typed and bounded header fields (docs/design.md §10). The one-line errors of the command line
are rows of ``tests/test_errors.py``; these are the cases a row cannot express.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import time
import zipfile
from pathlib import Path

import pytest
import torch
from bad_files import (
    checkpoint_payload,
    flipped,
    make_bad_torch_files,
    member_offset,
    policy_payload,
)

from tests.test_agents import one_torch_thread, tiny_config  # noqa: F401  (autouse fixture)
from uavmj.agents import files
from uavmj.agents.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from uavmj.agents.files import CHECKSUM_PREFIX, write_checked
from uavmj.agents.policy import PolicyError, load_policy
from uavmj.agents.training import RunSpec, train
from uavmj.assets import path as asset_path
from uavmj.cli import main

ROOT = Path(__file__).resolve().parents[1]
TRAILER = len(CHECKSUM_PREFIX) + 64


def _offsets(data: bytes) -> dict[str, int]:
    """Named offsets all over a torch zip file: its pickled header, each tensor's bytes, the
    zip records that carry no data (a local header's time stamp, the central directory), the
    zip's end and the checksum."""
    z = zipfile.ZipFile(io.BytesIO(data))
    out = {f"header {a}": member_offset(data, "data.pkl", a) for a in (0.0, 0.5, 1.0)}
    for info in z.infolist():
        if "/data/" in info.filename and info.file_size:
            name = info.filename.rsplit("/", 1)[-1]
            out[f"tensor {name} first"] = member_offset(data, f"data/{name}", 0.0)
            out[f"tensor {name} last"] = member_offset(data, f"data/{name}", 1.0)
    central = data.rindex(b"PK\x01\x02")
    eocd = len(data) - TRAILER - 22
    assert data[eocd : eocd + 4] == b"PK\x05\x06"
    out.update({
        "first byte": 0, "local header time stamp": 10, "central directory time stamp":
        central + 12, "end record": eocd + 8, "comment length": eocd + 20,
        "checksum prefix": len(data) - TRAILER, "last byte": len(data) - 1,
    })  # fmt: skip
    return out


def _strip_checksum(data: bytes) -> bytes:
    """The file as ``torch.save`` wrote it, before its checksum was appended."""
    assert data[-TRAILER:].startswith(CHECKSUM_PREFIX)
    return data[: -TRAILER - 2] + b"\x00\x00"


@pytest.fixture
def fresh_notes(monkeypatch):
    monkeypatch.setattr(files, "_NOTED", set())


def test_every_flipped_byte_of_a_policy_is_caught(tmp_path, fresh_notes):
    path = tmp_path / "p.pt"
    write_checked(path, policy_payload())
    good = path.read_bytes()
    ref = load_policy(path).param_hash()
    named = _offsets(good)
    offsets = {**named, **{f"byte {i}": i for i in range(0, len(good), 17)}}
    for where, offset in offsets.items():
        path.write_bytes(flipped(good, offset))
        with pytest.raises(PolicyError, match="p.pt"):
            load_policy(path)
            pytest.fail(f"a flip at {where} (offset {offset}) loaded")
    # without the checksum (a file written before it) the same flip in a weight loads, wrong
    legacy = _strip_checksum(good)
    path.write_bytes(flipped(legacy, named["tensor 0 first"]))
    assert load_policy(path).param_hash() != ref


@pytest.fixture(scope="module")
def run_checkpoint(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ck") / "run"
    train(RunSpec(stage="stage1", out=out, config=tiny_config(episodes=2, checkpoint_every=1),
                  progress=False))  # fmt: skip
    return out


def test_every_flipped_byte_of_a_checkpoint_is_caught(run_checkpoint, tmp_path, fresh_notes):
    good = (run_checkpoint / "checkpoint.pt").read_bytes()
    z = zipfile.ZipFile(io.BytesIO(good))
    biggest = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    named = _offsets(good)
    named["largest tensor (the replay)"] = member_offset(good, biggest.filename, 0.5)
    offsets = {**named, **{f"byte {i}": i for i in range(0, len(good), len(good) // 40)}}
    path = tmp_path / "checkpoint.pt"
    for where, offset in offsets.items():
        path.write_bytes(flipped(good, offset))
        with pytest.raises(CheckpointError, match="checkpoint.pt"):
            load_checkpoint(path)
            pytest.fail(f"a flip at {where} (offset {offset}) loaded")
    # a resume reads it before it builds anything
    (run_checkpoint / "checkpoint.pt").write_bytes(flipped(good, named["tensor 0 first"]))
    spec = RunSpec(stage="stage1", out=run_checkpoint, resume=True, progress=False,
                   config=tiny_config(episodes=3, checkpoint_every=1))  # fmt: skip
    try:
        with pytest.raises(CheckpointError, match="is damaged: its bytes do not match"):
            train(spec)
    finally:
        (run_checkpoint / "checkpoint.pt").write_bytes(good)
    # without the checksum the replay's bytes can change unseen
    path.write_bytes(flipped(_strip_checksum(good), named["largest tensor (the replay)"]))
    assert load_checkpoint(path)["format"] == "uavmj-checkpoint"


def test_a_file_without_a_checksum_loads_with_one_note(tmp_path, capsys, fresh_notes):
    old, other = tmp_path / "old.pt", tmp_path / "other.pt"
    torch.save(policy_payload(), old)  # as uavmj wrote policies before the checksum
    torch.save(policy_payload(), other)
    write_checked(tmp_path / "new.pt", policy_payload())
    for _ in range(2):
        load_policy(old)
        load_policy(tmp_path / "new.pt")
    err = capsys.readouterr().err.splitlines()
    assert err == [
        f"uavmj: note: policy file {old} has no checksum (written before uavmj stored one): "
        "damage to it cannot be detected"
    ]
    assert main(["eval", "--attacker", str(other), "--episodes", "2", "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"uavmj: note: policy file {other} has no")
    ck = tmp_path / "checkpoint.pt"
    torch.save({"format": "uavmj-checkpoint", "version": 2,
                **checkpoint_payload(policy_payload()["actor"])}, ck)  # fmt: skip
    assert load_policy(ck).obs_dim == 11 and load_checkpoint(ck)["episode"] == 1
    assert capsys.readouterr().err.count("note: checkpoint") == 1


def test_the_shipped_policies_carry_checksums_and_their_old_tensors(capsys, fresh_notes):
    """The shipped files were re-saved with the checksum: without it each is, byte for byte,
    the file whose SHA-256 the 16-seed results record for seed 5 (the seed shipped)."""
    results = json.loads((ROOT / "results" / "results.json").read_text())
    recorded = {}
    for row in results["rows"]:
        for entry in (e for e in row["per_seed"] if e["seed"] == 5):
            for side in (s for s in ("attacker", "defender") if row[s] is not None):
                recorded.setdefault(row[side], entry["policies"][side])
    root = asset_path("policies")
    shipped = sorted(p.stem for p in root.glob("*.pt"))
    assert len(shipped) == 6 and set(shipped) <= set(recorded)
    for name in shipped:
        data = (root / f"{name}.pt").read_bytes()
        old = _strip_checksum(data)
        assert hashlib.sha256(old).hexdigest() == recorded[name], name
        new_t = torch.load(io.BytesIO(data), weights_only=True)
        old_t = torch.load(io.BytesIO(old), weights_only=True)
        assert new_t.keys() == old_t.keys() and new_t["actor"].keys() == old_t["actor"].keys()
        for k, v in old_t["actor"].items():
            assert v.dtype == new_t["actor"][k].dtype and torch.equal(v, new_t["actor"][k])
        meta = json.loads((root / f"{name}.json").read_text())
        assert meta["sha256"] == hashlib.sha256(data).hexdigest(), name
        load_policy(f"shipped:{name}")
        assert capsys.readouterr().err == ""  # checked: no note
    sha = {n: json.loads((root / f"{n}.json").read_text())["sha256"] for n in shipped}
    opp = {n: json.loads((root / f"{n}.json").read_text())["opponent_sha256"] for n in shipped}
    assert opp["stage2_defender"] == sha["stage1_attacker"]
    assert opp["stage3_transfer_attacker"] == opp["stage3_scratch_attacker"] == sha[
        "stage2_defender"]  # fmt: skip


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("bad")
    make_bad_torch_files(d)
    return d


def test_a_non_finite_start_or_opponent_leaves_no_run_behind(bad, capsys):
    for argv in (
        ["--stage", "stage1", "--init-actor", f"{bad}/nan.pt"],
        ["--stage", "stage1", "--init-agent", f"{bad}/ck_nan"],
        ["--stage", "stage3", "--defender", f"{bad}/nan_def.pt"],
    ):
        run = bad / "never"
        assert main(["train", *argv, "--out", str(run), "--no-progress"]) == 2
        assert "non-finite" in capsys.readouterr().err
        assert not run.exists(), argv  # no folder, no run.json saying "running"
    # a pool's member is read before the run's files are written
    out = bad / "pool"
    spec = RunSpec(stage="stage2", out=out, config=tiny_config(episodes=2), progress=False,
                   opponent_pool=(str(bad / "nan.pt"),))  # fmt: skip
    with pytest.raises(PolicyError, match="nan.pt holds non-finite numbers"):
        train(spec)
    assert not (out / "run.json").exists()


def _policy_with(**fields) -> dict:
    return {**policy_payload(), **fields}


@pytest.mark.parametrize(
    "fields,match",
    [
        ({"obs_dim": 11.0}, "obs_dim = 11.0"),
        ({"obs_dim": None}, "obs_dim = None"),
        ({"act_dim": "2"}, "act_dim = '2'"),
        ({"hidden": {"0": 8}}, "hidden = {'0': 8}"),
        ({"hidden": [8, -1]}, r"hidden\[1\] = -1"),
        ({"hidden": [4096, 4096, 4096]}, "do not fit"),  # allowed widths, the file's are 8
        ({"actor": {**policy_payload()["actor"], "net.0.weight": "w"}}, "net.0.weight is a str"),
        ({"actor": {}}, "holds 0 tensors, 2 layers need 4"),
        ({"hidden": [1] * 10**5}, "holds 4 tensors .*100001 layers need 200002"),
        ({"side": "both"}, "side = 'both'"),
        ({"stage": ["stage1"]}, "stage = \\['stage1'\\]"),
        ({"uav": "attacker_2"}, "uav = 'attacker_2'"),
        ({"git": 7}, "git = 7 must be a string or null"),
        ({"config": {"lidar": "7"}}, "config.lidar"),
        ({"obs_dim": 10**400}, "obs_dim = 1000000"),
    ],
)
def test_policy_header_fuzz_is_an_error_before_any_allocation(tmp_path, fields, match):
    path = tmp_path / "p.pt"
    write_checked(path, _policy_with(**fields))
    t0 = time.perf_counter()
    with pytest.raises(PolicyError, match=match):
        load_policy(path)
    assert time.perf_counter() - t0 < 2.0  # nothing of the stated sizes was built


@pytest.mark.parametrize(
    "fields,match",
    [
        ({"learner": 5}, "learner = 5 must be a string"),
        ({"seeds": "0"}, "seeds = '0'"),
        ({"seeds": [-1]}, r"seeds\[0\] = -1"),
        ({"episode": -2}, "episode = -2"),
        ({"agent": [1]}, "agent = \\[1\\] must be a dict"),
        ({"agent": {"nets": [1]}}, "agent.nets"),
        ({"obs_dim": "11"}, "obs_dim = '11'"),
        ({"config": {"ddpg": [1]}}, "config.ddpg"),
        ({"config": {"ddpg": {"actor_hidden": [0]}}}, r"actor_hidden\[0\] = 0"),
        ({"act_dim": 7}, "act_dim = 7 must be 2"),
    ],
)
def test_checkpoint_header_fuzz_is_an_error(tmp_path, fields, match):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {**checkpoint_payload(policy_payload()["actor"]), **fields})
    with pytest.raises((PolicyError, CheckpointError), match=match):
        load_policy(path)


def test_the_checksum_is_the_zip_comment_over_every_byte_before_it(tmp_path):
    """An independent reading of the format: the archive comment is the SHA-256 of the rest."""
    path = write_checked(tmp_path / "p.pt", policy_payload())
    data = path.read_bytes()
    comment = zipfile.ZipFile(path).comment
    assert comment == data[-TRAILER:] and comment.startswith(CHECKSUM_PREFIX)
    assert comment[len(CHECKSUM_PREFIX) :].decode() == hashlib.sha256(data[:-TRAILER]).hexdigest()
    assert struct.unpack("<H", data[-TRAILER - 2 : -TRAILER]) == (TRAILER,)
