"""Damaged, non-finite and mistyped policy files and checkpoints for the error tests
(``tests/test_errors.py``'s ``files`` fixture, ``tests/test_file_integrity.py``).

Every file is written as uavmj writes one (:func:`uavmj.agents.files.write_checked`, with its
checksum), so that what is wrong with it is only what its name says.
"""

from __future__ import annotations

import io
import struct
import zipfile
from pathlib import Path

#: the header fields of a policy file -> hostile values, as ``file stem: (field, value)``
HEADER_FUZZ = {
    "obs_str": ("obs_dim", "11"),
    "obs_neg": ("obs_dim", -3),
    "obs_bool": ("obs_dim", True),
    "obs_huge": ("obs_dim", 10**12),
    "act3": ("act_dim", 3),
    "hidden_huge": ("hidden", [100000, 100000]),
    "hidden_str": ("hidden", "128"),
    "hidden_empty": ("hidden", []),
    "hidden_float": ("hidden", [8.5]),
    "hidden_misfit": ("hidden", [16]),
    "actor_list": ("actor", [1, 2, 3]),
    "config_list": ("config", [1]),
    "lidar_list": ("config", {"lidar": [7]}),
    "side_int": ("side", 5),
    "episodes_neg": ("episodes", -1),
}


def policy_payload(obs: int = 11, hidden: tuple[int, ...] = (8,), side: str = "attacker"):
    """The dict :func:`uavmj.agents.policy.export_policy` writes, of a seeded random actor."""
    import torch

    from uavmj.agents.networks import Actor
    from uavmj.agents.policy import POLICY_FORMAT, POLICY_VERSION

    torch.manual_seed(0)
    actor = Actor(obs, 2, hidden)
    return {
        "format": POLICY_FORMAT, "version": POLICY_VERSION, "side": side, "stage": "stage1",
        "algo": "ddpg", "obs_dim": obs, "act_dim": 2, "hidden": list(hidden),
        "actor": {k: v.clone() for k, v in actor.state_dict().items()}, "episodes": 1,
        "config": {"lidar": {"n_rays": obs - 4}}, "git": None,
    }  # fmt: skip


def checkpoint_payload(actor: dict, hidden=(8,)) -> dict:
    """A one-seed DDPG stage-1 checkpoint's header and current actor (what
    :func:`uavmj.agents.policy.load_policy` reads from a ``checkpoint.pt``)."""
    import torch

    return {
        "algo": "ddpg", "stage": "stage1", "learner": "attacker", "obs_dim": 11, "act_dim": 2,
        "seeds": [0], "seed": 0, "episode": 1, "env_steps": torch.zeros(1, dtype=torch.int64),
        "agent": {"stacked": {}, "nets": {"actor": actor}}, "buffer": {}, "rng": {},
        "history": [], "config": {"ddpg": {"actor_hidden": list(hidden)}},
    }  # fmt: skip


def member_offset(data: bytes, suffix: str, at: float = 0.5) -> int:
    """The offset of the byte ``at`` (a fraction) into the zip member ending in ``suffix``
    (``data.pkl``: the pickled header; ``data/0``: the first tensor's bytes)."""
    z = zipfile.ZipFile(io.BytesIO(data))
    info = next(i for i in z.infolist() if i.filename.endswith(suffix))
    name_len, extra_len = struct.unpack_from("<HH", data, info.header_offset + 26)
    start = info.header_offset + 30 + name_len + extra_len  # after the local file header
    assert data[start : start + info.file_size] == z.read(info)  # the member's stored bytes
    return start + int(at * (info.file_size - 1))


def flipped(data: bytes, offset: int) -> bytes:
    """``data`` with the bits of byte ``offset`` inverted."""
    out = bytearray(data)
    out[offset] ^= 0xFF
    return bytes(out)


def make_bad_torch_files(d: Path) -> None:
    """Write the damaged, non-finite and mistyped files of the error table into ``d``."""
    import torch

    from uavmj.agents.checkpoint import save_checkpoint
    from uavmj.agents.files import write_checked

    good = policy_payload()
    nan = policy_payload()
    nan["actor"]["net.0.weight"][3, 4] = float("nan")
    write_checked(d / "nan.pt", nan)
    inf = policy_payload()
    inf["actor"]["net.2.bias"][1] = float("inf")
    write_checked(d / "inf.pt", inf)
    nan_def = policy_payload(side="defender")
    nan_def["actor"]["net.2.weight"][0, 0] = float("-inf")
    write_checked(d / "nan_def.pt", nan_def)
    team = d / "team_nan"
    team.mkdir()
    write_checked(team / "policy_defender_0.pt", policy_payload(side="defender"))
    write_checked(team / "policy_defender_1.pt", nan_def)

    write_checked(d / "ok.pt", good)
    data = (d / "ok.pt").read_bytes()
    (d / "flip_head.pt").write_bytes(flipped(data, member_offset(data, "data.pkl")))
    (d / "flip_data.pt").write_bytes(flipped(data, member_offset(data, "data/0")))
    (d / "flip_end.pt").write_bytes(flipped(data, len(data) - 1))
    for stem, (key, value) in HEADER_FUZZ.items():
        write_checked(d / f"{stem}.pt", {**good, key: value})
    write_checked(d / "weights_int.pt", {**good, "actor": {
        k: v.to(torch.int32) for k, v in good["actor"].items()}})  # fmt: skip

    for name, actor, hidden in (
        ("ck_nan", nan["actor"], (8,)),
        ("ck_huge", good["actor"], (100000, 100000)),
        ("ck_ok", good["actor"], (8,)),
    ):
        (d / name).mkdir()
        save_checkpoint(d / name / "checkpoint.pt", checkpoint_payload(actor, hidden))
    ck = (d / "ck_ok" / "checkpoint.pt").read_bytes()
    (d / "ck_flip").mkdir()
    (d / "ck_flip" / "checkpoint.pt").write_bytes(flipped(ck, member_offset(ck, "data/0")))
