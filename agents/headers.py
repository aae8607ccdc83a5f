"""Checks of the header fields of policy files and checkpoints, before anything is allocated.

A file's ``obs_dim``, ``act_dim`` and hidden widths decide the sizes of the network built from
it, so they are checked for type and range first (sizes bounded by the config's own ranges:
observations of at most ``4 + lidar.n_rays`` plus the radar numbers, the longest action
history and the team-mates' numbers of the largest team, the widths of ``ddpg.actor_hidden``),
and the saved weights are compared with the shapes those sizes give on torch's ``meta`` device
(no memory) before a real network is built, so that what is allocated is never more than what
the file holds. Errors name the file and the field.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from uavmj.agents.networks import Actor, shape_problems
from uavmj.sim import names
from uavmj.sim.config import MAX_PREVIOUS_ACTIONS, DefenderConfig, LidarConfig
from uavmj.sim.learner_config import DDPGConfig
from uavmj.tasks.memory import ACTION_FIELDS
from uavmj.tasks.rules import RADAR_FIELDS, TEAM_FIELDS

__all__ = [
    "ACT_DIM",
    "MAX_OBS_DIM",
    "WIDTHS",
    "build_actor",
    "check_checkpoint_header",
    "check_policy_header",
]


def _bounds(cls: type, name: str) -> tuple[int, int]:
    meta = next(f.metadata for f in dataclasses.fields(cls) if f.name == name)
    return int(meta["lo"]), int(meta["hi"])


#: every UAV's action: (acceleration, turn rate) in [-1, 1]^2
ACT_DIM = 2
#: the longest observation a config allows: the 4 + lidar.n_rays numbers, the radar numbers
#: (docs/design.md §3.10), the longest action history (§3.12), and a defender's team-mates'
#: numbers in the largest team (§12)
MAX_OBS_DIM = (
    4
    + _bounds(LidarConfig, "n_rays")[1]
    + RADAR_FIELDS
    + ACTION_FIELDS * MAX_PREVIOUS_ACTIONS
    + TEAM_FIELDS * (_bounds(DefenderConfig, "count")[1] - 1)
)
#: the allowed hidden-layer widths (ddpg.actor_hidden's range)
WIDTHS = _bounds(DDPGConfig, "actor_hidden")


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _int_in(where: str, key: str, value: Any, lo: int, hi: int | None, error: type) -> int:
    if not _is_int(value) or value < lo or (hi is not None and value > hi):
        span = f"in [{lo}, {hi}]" if hi is not None else f"of at least {lo}"
        raise error(f"{where}: {key} = {_show(value)} must be an integer {span}")
    return value


def _sizes(where: str, obs_dim: Any, act_dim: Any, hidden: Any, error: type, key: str) -> tuple:
    """``(obs_dim, act_dim, hidden)`` checked for type and range."""
    obs = _int_in(where, "obs_dim", obs_dim, 1, MAX_OBS_DIM, error)
    if not _is_int(act_dim) or act_dim != ACT_DIM:
        raise error(f"{where}: act_dim = {_show(act_dim)} must be {ACT_DIM} (a UAV's action)")
    if not isinstance(hidden, (list, tuple)) or not hidden:
        raise error(f"{where}: {key} = {_show(hidden)} must be a non-empty list of widths")
    lo, hi = WIDTHS
    for i, w in enumerate(hidden):
        _int_in(where, f"{key}[{i}]", w, lo, hi, error)
    return obs, act_dim, tuple(hidden)


def build_actor(
    where: str, obs_dim: Any, act_dim: Any, hidden: Any, state: Any, error: type, key: str
) -> Actor:
    """An :class:`Actor` of the checked sizes holding ``state``; ``error`` names ``where`` and
    the first wrong size, or every tensor that does not fit, before the network is built."""
    sizes = _sizes(where, obs_dim, act_dim, hidden, error, key)
    fits = f"{where}: its weights do not fit obs_dim {sizes[0]}, act_dim {sizes[1]}, {key} "
    need = 2 * (len(sizes[2]) + 1)  # a weight and a bias per layer
    if isinstance(state, Mapping) and len(state) != need:  # (before a long list is built)
        shown = ", ".join(repr(str(k)) for k in list(state)[:3])
        raise error(
            fits + f"{_show(list(sizes[2]))}: the file holds {len(state)} tensors"
            + (f" ({shown}{', ...' if len(state) > 3 else ''})" if shown else "")
            + f", {len(sizes[2]) + 1} layers need {need}"
        )  # fmt: skip
    with torch.device("meta"):
        shapes = Actor(*sizes).state_dict()
    problems = shape_problems(shapes, state)
    if problems:
        more = f"; and {len(problems) - 4} more" if len(problems) > 4 else ""
        raise error(fits + f"{list(sizes[2])}: " + "; ".join(problems[:4]) + more)
    actor = Actor(*sizes)
    actor.load_state_dict(state)
    return actor


_KIND_NAMES = {
    None: "null",
    str: "a string",
    int: "an integer",
    float: "a number",
    dict: "a dict",
    list: "a list",
    tuple: "a list",
    torch.Tensor: "a tensor",
}


def _typed(where: str, data: Mapping, fields: dict[str, tuple], error: type) -> None:
    """Each present key of ``fields`` has one of its types (``None`` allows a null)."""
    for key, kinds in fields.items():
        if key not in data:
            continue
        value = data[key]
        ok = any(
            (value is None) if k is None else (_is_int(value) if k is int else isinstance(value, k))
            for k in kinds
        )
        if not ok:
            kind_names = (_KIND_NAMES.get(k, getattr(k, "__name__", "")) for k in kinds)
            want = " or ".join(dict.fromkeys(kind_names))
            raise error(f"{where}: {key} = {_show(value)} must be {want}")


def check_policy_header(path: Path, data: dict, error: type) -> None:
    """The fields of a policy file (``uavmj.agents.policy``'s format) have their types and
    ranges; the weights are checked against the sizes by :func:`build_actor`."""
    where = f"policy file {path}"
    _typed(
        where,
        data,
        {"side": (str,), "stage": (str,), "algo": (str,), "actor": (dict,), "episodes": (int,),
         "config": (dict,), "git": (str, None), "uav": (str,)},
        error,
    )  # fmt: skip
    if data["side"] not in names.SIDES:
        raise error(f"{where}: side = {_show(data['side'])} must be one of {list(names.SIDES)}")
    if "uav" in data:
        try:
            uav_side = names.side(data["uav"])
        except ValueError:
            uav_side = None
        if uav_side != data["side"]:
            raise error(
                f"{where}: uav = {_show(data['uav'])} is not a UAV name of the {data['side']} side"
            )
    _int_in(where, "episodes", data.get("episodes", 0), 0, None, error)
    lidar = data.get("config", {}).get("lidar", {})
    if not isinstance(lidar, dict):
        raise error(f"{where}: config.lidar = {_show(lidar)} must be a dict")
    _sizes(where, data["obs_dim"], data["act_dim"], data["hidden"], error, "hidden")


def check_checkpoint_header(path: Path, data: dict, error: type) -> None:
    """The fields of a checkpoint (``uavmj.agents.checkpoint``'s format) have their types."""
    where = f"checkpoint {path}"
    _typed(
        where,
        data,
        {"algo": (str,), "stage": (str,), "learner": (str,), "obs_dim": (int,),
         "act_dim": (int,), "seeds": (list, tuple), "seed": (int, None), "episode": (int,),
         "env_steps": (torch.Tensor,), "agent": (dict,), "buffer": (dict,), "rng": (dict,),
         "history": (list,), "trainer": (dict, None), "env": (dict,), "config": (dict,),
         "best": (list,), "scenario_index": (list,), "wall_s": (float, int)},
        error,
    )  # fmt: skip
    _int_in(where, "episode", data["episode"], 0, None, error)
    for i, s in enumerate(data.get("seeds", [])):
        _int_in(where, f"seeds[{i}]", s, 0, None, error)
    if "obs_dim" in data:
        _int_in(where, "obs_dim", data["obs_dim"], 1, MAX_OBS_DIM, error)
    nets = data["agent"].get("nets", {})
    if not isinstance(nets, dict) or not all(isinstance(v, dict) for v in nets.values()):
        raise error(f"{where}: agent.nets = {_show(nets)} must be a dict of state dicts")
