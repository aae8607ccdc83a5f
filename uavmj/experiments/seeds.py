"""Seed ranges and groups of seeds: ``--seeds`` text, consecutive groups, their names and record.

A run of K seeds (``uavmj train --seeds``, ``uavmj curriculum --seeds``, ``uavmj sweep``) is cut
into consecutive groups of sorted seeds whose sizes differ by at most one, the first ones one
longer (:func:`split_seeds` by number of groups, :func:`seed_groups` by largest group). Each
group trains all its seeds at once (:mod:`uavmj.agents.trainer`, seed-independent, so the
grouping changes no seed's results) and keeps its checkpoint in ``groups/<name>/``
(:func:`group_name`: ``seeds_0-7``). A run trained in several processes records its grouping in
``OUT/groups.json`` (:func:`write_groups`), because a group's checkpoint continues exactly its
seeds: a resume with another grouping is refused (:class:`GroupError`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from uavmj.experiments.distributed import chunk_bounds
from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.fields import decimal_int
from uavmj.sim.inputs import load_json_file
from uavmj.sim.layouts import SEED_LIMIT

__all__ = [
    "GROUPS_FILE",
    "GroupError",
    "MAX_SEEDS",
    "SweepError",
    "available_cpus",
    "default_group_size",
    "format_seeds",
    "group_name",
    "parse_seeds",
    "plan_groups",
    "read_groups",
    "seed_groups",
    "split_seeds",
    "write_groups",
]

GROUPS_FILE = "groups.json"
#: Largest ``groups.json`` read: 1 MiB, about 12 times the largest one uavmj writes (1000
#: seeds in 1000 groups, 86 kB).
GROUPS_FILE_LIMIT = 1 << 20
#: the most seeds one ``--seeds`` may name: every seed is a member of the stacked learners with
#: its own replay (about 10 MB at the paper's buffer) and world, so a thousand is already far
#: past any machine's sweep (16 here); the bound stops a typo such as ``0-99999999`` before a
#: range of 10**8 integers is built
MAX_SEEDS = 1000
GROUPS_FORMAT = "uavmj-groups"


class SweepError(ValueError):
    """Seeds, runs or a sweep cannot be used as asked (the message says why)."""


class GroupError(SweepError):
    """Seeds cannot be cut into processes as asked, or a run resumed with another grouping."""


# ----------------------------------------------------------------------------- ranges
def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,5"``, ``"4"`` or mixtures (``"0-2,7"``) -> sorted distinct seeds.

    Every seed is in ``[0, 2**32)`` (:data:`~uavmj.sim.layouts.SEED_LIMIT`) and at most
    :data:`MAX_SEEDS` are named, both checked before a range is built (:class:`SweepError`).
    """
    seeds: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            lo, sep, hi = part.partition("-") if not part.startswith("-") else (part, "", "")
            lo, hi = decimal_int(lo), decimal_int(hi if sep else lo)
        except ValueError:
            raise SweepError(
                f"--seeds {text!r}: {part!r} is not a seed or range (examples: 0-9, 0,3,5, 4)"
            ) from None
        if lo > hi:
            raise SweepError(f"seed range {part!r} runs backwards")
        if lo < 0 or hi >= SEED_LIMIT:
            raise SweepError(
                f"--seeds {text!r}: seeds must be non-negative integers below 2**32 = {SEED_LIMIT}"
            )
        if hi - lo + 1 <= MAX_SEEDS:
            seeds.update(range(lo, hi + 1))
        if hi - lo + 1 > MAX_SEEDS or len(seeds) > MAX_SEEDS:
            raise SweepError(
                f"--seeds {text!r} names more than {MAX_SEEDS} seeds: at most {MAX_SEEDS}"
            )
    if not seeds:
        raise SweepError(f"--seeds {text!r} names no seed")
    return sorted(seeds)


def format_seeds(seeds: Sequence[int], sep: str = ",") -> str:
    """``0-15`` for a range, ``0,3,5`` otherwise (as ``--seeds`` reads them)."""
    seeds = sorted(seeds)
    if len(seeds) > 1 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return sep.join(map(str, seeds))


def group_name(seeds: Sequence[int]) -> str:
    """``seeds_0-7`` for a range, ``seeds_0_3_5`` otherwise: the group's folder in ``groups/``."""
    return "seeds_" + format_seeds(seeds, "_")


# ----------------------------------------------------------------------------- groups
def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def split_seeds(seeds: Sequence[int], procs: int) -> list[tuple[int, ...]]:
    """The sorted ``seeds`` cut into ``min(procs, len(seeds))`` consecutive groups."""
    seeds = sorted(seeds)
    return [tuple(seeds[a : a + c]) for a, c in chunk_bounds(len(seeds), procs)]


def seed_groups(seeds: Sequence[int], group_size: int) -> list[tuple[int, ...]]:
    """The sorted ``seeds`` cut into ``ceil(n / group_size)`` consecutive groups."""
    if group_size < 1:
        raise SweepError(f"group size = {group_size} must be at least 1")
    return split_seeds(seeds, -(-len(seeds) // group_size))


def default_group_size(n_seeds: int, cpus: int) -> int:
    """Seeds per group so that ``cpus`` groups cover ``n_seeds`` seeds (one task per CPU)."""
    return max(1, -(-n_seeds // max(1, cpus)))


# ----------------------------------------------------------------------------- the record
def read_groups(out: str | Path) -> list[tuple[int, ...]] | None:
    """The grouping ``out/groups.json`` recorded, or None when there is none."""
    path = Path(out) / GROUPS_FILE
    if not os.path.lexists(path):
        return None
    data = load_json_file(path, "groups file", GROUPS_FILE_LIMIT, GroupError)
    try:
        if data.get("format") != GROUPS_FORMAT:
            raise ValueError(f"format {data.get('format')!r}")
        return [tuple(int(s) for s in g["seeds"]) for g in data["groups"]]
    except (ValueError, KeyError, TypeError) as e:
        raise GroupError(
            f"{path} is not a uavmj groups file ({e}): repair or delete it (the runs are kept)"
        ) from None


def write_groups(out: str | Path, groups: Sequence[Sequence[int]]) -> Path:
    """Record the grouping in ``out/groups.json`` (atomically)."""
    seeds = sorted(s for g in groups for s in g)
    return atomic_write_json(
        Path(out) / GROUPS_FILE,
        {
            "format": GROUPS_FORMAT,
            "version": 1,
            "seeds": seeds,
            "procs": len(groups),
            "groups": [{"name": group_name(tuple(g)), "seeds": list(g)} for g in groups],
        },
    )


def plan_groups(
    out: str | Path,
    seeds: Sequence[int],
    procs: int | None = None,
    *,
    one_process: Sequence[Path] = (),
) -> list[tuple[int, ...]]:
    """The groups of a run of ``seeds`` in ``out``.

    Those ``out/groups.json`` recorded (a run begun in several processes); one group when a
    file of ``one_process`` exists (a run begun in one process: ``OUT/checkpoint.pt``); else
    ``procs`` groups (default one per CPU). Raises :class:`GroupError` for a ``procs`` outside
    1 .. len(seeds), and for a grouping or seed set that differs from the recorded one.
    """
    seeds = sorted(seeds)
    n = len(seeds)
    if procs is not None and not 1 <= procs <= n:
        raise GroupError(
            f"--procs {procs} is out of range: allowed 1 to {n} (at most one process per seed "
            f"of --seeds {format_seeds(seeds)})"
        )
    recorded = read_groups(out)
    if recorded is not None:
        begun = sorted(s for g in recorded for s in g)
        names = ", ".join(group_name(g) for g in recorded)
        if begun != seeds:
            raise GroupError(
                f"{out} holds a run of --seeds {format_seeds(begun)} in {len(recorded)} "
                f"processes ({names}; {GROUPS_FILE}), not --seeds {format_seeds(seeds)}: give "
                "its --seeds or choose another --out"
            )
        if procs is not None and procs != len(recorded):
            raise GroupError(
                f"{out} was begun with --procs {len(recorded)} ({names}; {GROUPS_FILE}), whose "
                f"group checkpoints continue it: give --procs {len(recorded)} or choose another "
                "--out"
            )
        return recorded
    found = [Path(p) for p in one_process if Path(p).is_file()]
    if found:
        if procs not in (None, 1):
            raise GroupError(
                f"{out} was begun with --procs 1 ({found[0]} holds all its seeds): give --procs "
                "1 or choose another --out"
            )
        return [tuple(seeds)]
    return split_seeds(seeds, available_cpus() if procs is None else procs)
