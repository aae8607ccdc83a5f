"""K seeds as several OS processes, one group of seeds each (``uavmj train --seeds``,
``uavmj curriculum --seeds``; docs/design.md §10).

The groups are planned in :mod:`uavmj.experiments.seeds` (by default one per CPU this process
may run on: ``--seeds 0-15`` on 2 CPUs gives ``seeds_0-7`` and ``seeds_8-15``). Each group is
one ``spawn``-ed process running :func:`uavmj.agents.training.train` on its seeds (the K-seed
trainer, one torch thread by default). Two processes of K/2 seeds ran 16 seeds 1.3x faster than
one process on 2 quiet cores, but slower where other work takes the CPUs (docs/performance.md:
then ``--procs 1``).

Layout of ``train`` with several groups (each seed's files as in one process)::

    OUT/seed_<k>/                       config.toml, run.json, episodes.csv, policy.pt, ...
    OUT/groups/<group>/checkpoint.pt    the group's checkpoint (e.g. groups/seeds_0-7/)
    OUT/groups.json                     the grouping, so that a resume uses the same one

and of ``curriculum``: ``OUT/seed_<k>/<run>/`` and ``OUT/groups/<group>/<run>/checkpoint.pt``
(the layout of ``uavmj sweep``). With one group nothing changes: ``OUT/checkpoint.pt``
(curriculum: ``OUT/groups/<run>/``) and no ``groups.json``, so runs begun in one process go on
in one.

The parent shows one progress bar for all groups (episodes over all seeds, seed-updates/s), fed
through a queue by each child's ``RunSpec.on_progress``; the children show none. A child that
fails stops the others (SIGTERM; their checkpoints let ``--resume`` continue) and its exception
is raised in the parent, so the command ends with the usual one-line error; Ctrl-C stops all
children. A child whose parent has gone (``kill -9``) stops at its next episode.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing
import os
import pickle
import queue as queue_module
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from uavmj.agents.training import RunResult, RunSpec, train
from uavmj.experiments.seeds import GROUPS_FILE, GroupError, group_name, read_groups, write_groups
from uavmj.sim.locks import folder_lock

__all__ = ["GroupRunner", "group_specs", "train_groups"]

_POLL_S = 0.2  # how often the parent looks at its children while no message comes


# ----------------------------------------------------------------------------- the children
def _relocate(path: Any, root: Path, name: str) -> Path | None:
    """Where ``path`` of the one-process layout under ``root`` is for group ``name``: ``root``
    itself -> ``root/groups/name``, ``root/groups/X`` -> ``root/groups/name/X``; None for a
    path outside ``root``."""
    path = Path(path).absolute()
    base = root / "groups"
    if path == root:
        return base / name
    try:
        return base / name / path.relative_to(base)
    except ValueError:
        return None


def _grouped_checkpoint(path: Any, group: tuple[int, ...]) -> Any:
    """``init_agent`` for ``group``: a run folder trained in several processes (it holds a
    ``groups.json``) -> the checkpoint of its group that holds all of ``group``'s seeds;
    anything else as it is."""
    if path is None or not Path(path).is_dir():
        return path
    recorded = read_groups(path)
    if recorded is None:
        return path
    for g in recorded:
        if set(group) <= set(g):
            return Path(path) / "groups" / group_name(g) / "checkpoint.pt"
    raise GroupError(
        f"--init-agent {path}: its seeds were trained in groups "
        f"{', '.join(group_name(g) for g in recorded)}, and none holds all of "
        f"{group_name(group)}: give the --procs it was trained with"
    )


def _per_seed_slice(value: Any, seeds: tuple[int, ...], group: tuple[int, ...]) -> Any:
    """A per-seed list of ``seeds`` cut down to ``group``; anything else as it is."""
    if isinstance(value, (list, tuple)):
        return [value[seeds.index(s)] for s in group]
    return value


def group_specs(
    spec: RunSpec, groups: Sequence[tuple[int, ...]], root: Path | None = None
) -> list[RunSpec]:
    """One :class:`RunSpec` per group: its seeds, its own group folder (see
    :func:`_relocate`; ``root`` is the output folder, default ``spec.out``), the seeds'
    directories of ``spec``, no progress bar of its own."""
    root = Path(root if root is not None else spec.out).absolute()
    seeds = spec.seed_list()
    seed_out = spec.seed_out or str(Path(spec.out) / "seed_{seed}")
    label = spec.name or spec.stage
    out = []
    for g in groups:
        name = group_name(g)
        where = _relocate(spec.out, root, name)
        if where is None:
            raise ValueError(f"the run folder {spec.out} is not under {root}")
        out.append(
            dataclasses.replace(
                spec,
                out=where,
                seeds=tuple(g),
                seed_out=seed_out,
                opponent=_per_seed_slice(spec.opponent, seeds, g),
                opponent_pool=tuple(_per_seed_slice(p, seeds, g) for p in spec.opponent_pool),
                init_actor=_per_seed_slice(spec.init_actor, seeds, g),
                init_agent=_grouped_checkpoint(
                    _relocate(spec.init_agent, root, name) or spec.init_agent, g
                )
                if spec.init_agent is not None
                else None,
                progress=False,
                name=f"{label}/{name}",
            )
        )
    return out


class _Progress:
    """A child's ``RunSpec.on_progress``: its counters into the parent's queue. Stops the child
    (SystemExit) when the parent has gone, e.g. after ``kill -9``."""

    def __init__(self, q: Any, index: int) -> None:
        self.q, self.index, self.parent = q, index, os.getpid()

    def __call__(self, stats: dict[str, Any]) -> None:
        if os.getppid() != self.parent:
            raise SystemExit(f"group {self.index}: the parent process has gone")
        self.q.put(("progress", self.index, stats))


class _RemoteTraceback(Exception):
    """A child's traceback, shown as the cause of its exception raised in the parent."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def _portable(exc: BaseException) -> BaseException | None:
    """``exc`` if it survives pickling (to be raised in the parent), else None."""
    try:
        return pickle.loads(pickle.dumps(exc))
    except Exception:
        return None


def _child(spec: RunSpec, index: int, q: Any) -> None:
    """One group's process: train its seeds, then send the result (or the exception)."""
    os.environ.setdefault("OMP_NUM_THREADS", str(spec.threads))
    try:
        result = train(spec)
    except SystemExit:
        return  # the parent has gone (see _Progress)
    except BaseException as e:  # KeyboardInterrupt too: the parent decides
        q.put(("error", index, _portable(e), f"{type(e).__name__}: {e}", traceback.format_exc()))
        return
    q.put(("done", index, result))


# ----------------------------------------------------------------------------- the parent
class _Bar:
    """The parent's one progress bar over all groups (made once every group has started, so
    that a resumed run's bar starts at its episodes done)."""

    def __init__(self, n_groups: int, total: int, desc: str, enabled: bool) -> None:
        self.stats: list[dict[str, Any] | None] = [None] * n_groups
        self.total, self.desc, self.enabled = total, desc, enabled
        self.t0 = time.perf_counter()
        self.bar = None

    def update(self, index: int, stats: dict[str, Any]) -> None:
        self.stats[index] = stats
        if not self.enabled or any(s is None for s in self.stats):
            return
        done = sum(s["episodes"] for s in self.stats)
        if self.bar is None:
            self.bar = tqdm(
                total=self.total,
                initial=done,
                desc=self.desc,
                unit="ep",
                dynamic_ncols=True,
                mininterval=0.5,
            )
        self.bar.update(done - self.bar.n)
        el = max(time.perf_counter() - self.t0, 1e-9)
        wins = [s["success"] for s in self.stats if not math.isnan(s["success"])]
        win = f"win100={sum(wins) / len(wins):.0%} " if wins else ""
        self.bar.set_postfix_str(
            f"{win}steps/s={sum(s['env_steps'] for s in self.stats) / el:.0f} "
            f"seed-upd/s={sum(s['updates'] for s in self.stats) / el:.0f}"
        )

    def write(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line)
        elif self.enabled:
            print(line, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _stop(procs: list[Any]) -> None:
    """Stop the children still running (SIGTERM, then SIGKILL after 10 s) and reap them all."""
    for p in procs:
        if p.is_alive():
            with contextlib.suppress(OSError):
                p.terminate()
    deadline = time.monotonic() + 10
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            with contextlib.suppress(OSError):
                p.kill()
            p.join()


def _raise_child_error(name: str, exc: BaseException | None, line: str, tb: str) -> None:
    if exc is None:  # it did not pickle: a bug of the child, keep its traceback
        raise RuntimeError(f"group {name}: {line}") from _RemoteTraceback(tb)
    raise exc from _RemoteTraceback(tb)


def _run_children(specs: list[RunSpec], *, total: int, desc: str, progress: bool) -> list:
    """Run one spawned process per spec; returns their :class:`RunResult` and last progress
    counters, in order. The first failure stops the others and is raised here."""
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    bar = _Bar(len(specs), total, desc, progress)
    specs = [dataclasses.replace(s, on_progress=_Progress(q, i)) for i, s in enumerate(specs)]
    procs = [
        ctx.Process(target=_child, args=(s, i, q), name=f"uavmj {s.name}", daemon=True)
        for i, s in enumerate(specs)
    ]
    results: list[RunResult | None] = [None] * len(specs)
    exited_at: dict[int, float] = {}
    try:
        for p in procs:
            p.start()
        while any(r is None for r in results):
            try:
                msg = q.get(timeout=_POLL_S)
            except queue_module.Empty:
                msg = None
            if msg is not None:
                kind, i = msg[0], msg[1]
                if kind == "progress":
                    bar.update(i, msg[2])
                    if msg[2].get("note"):
                        bar.write(msg[2]["note"])
                elif kind == "done":
                    results[i] = msg[2]
                else:
                    _stop(procs)
                    if isinstance(msg[2], KeyboardInterrupt):
                        raise KeyboardInterrupt
                    _raise_child_error(group_name(specs[i].seed_list()), *msg[2:])
                continue
            now = time.monotonic()
            for i, p in enumerate(procs):
                if results[i] is None and p.exitcode is not None:
                    # its last message may still be in the queue: give it a moment
                    if now - exited_at.setdefault(i, now) > 2.0:
                        _stop(procs)
                        raise RuntimeError(
                            f"the process of group {group_name(specs[i].seed_list())} (pid "
                            f"{p.pid}) ended with exit code {p.exitcode} before finishing; its "
                            "checkpoint lets --resume continue"
                        )
    except BaseException:
        _stop(procs)
        raise
    finally:
        bar.close()
    for p in procs:
        p.join()
    return [(r, s) for r, s in zip(results, bar.stats, strict=True)]


def _combine(out: Path, parts: list, wall: float) -> RunResult:
    """One :class:`RunResult` of all groups: sums, means over seeds, rates over ``wall``."""
    results = [r for r, _ in parts]
    stats = [s or {} for _, s in parts]
    per_seed = [x for r in results for x in r.per_seed]
    sides = list(per_seed[0].mean100)
    updates = sum(s.get("updates", 0) for s in stats)
    steps = sum(s.get("env_steps", 0) for s in stats)
    world = sum(s.get("world_steps", 0) for s in stats)
    idle = sum(s.get("idle_steps", 0) for s in stats)
    start = min(r.episodes - r.session_episodes for r in results)
    end = min(r.episodes for r in results)

    def mean(values: list[float]) -> float:
        ok = [v for v in values if not math.isnan(v)]
        return sum(ok) / len(ok) if ok else math.nan

    return RunResult(
        out=out,
        episodes=end,
        env_steps=sum(r.env_steps for r in results),
        updates=sum(r.updates for r in results),
        wall_s=wall,
        mean100={side: mean([r.mean100[side] for r in per_seed]) for side in sides},
        success100=mean([r.success100 for r in per_seed]),
        policies=per_seed[0].policies,
        env_steps_per_s=steps / wall if steps else math.nan,
        updates_per_s=updates / wall if updates else math.nan,
        done=all(r.done for r in results),
        session_episodes=end - start,
        per_seed=per_seed,
        idle_fraction=idle / world if world else 0.0,
        processes=len(results),
    )


def train_groups(
    spec: RunSpec,
    groups: Sequence[tuple[int, ...]],
    *,
    root: str | Path | None = None,
    progress: bool | None = None,
) -> RunResult:
    """Train ``spec``'s seeds as one process per group (see the module docstring).

    Args:
        spec: the whole run (all seeds; ``spec.out`` its folder, or with ``root`` a run folder
            ``root/groups/<run>`` of the curriculum's layout).
        groups: the groups (:func:`~uavmj.experiments.seeds.plan_groups`); one group trains
            in this process, as :func:`~uavmj.agents.training.train` does, in ``spec.out``.
        root: the output folder the groups' folders go under (default ``spec.out``).
        progress: show the one bar (default ``spec.progress``).

    Returns one :class:`RunResult` over all groups: ``wall_s`` and the rates over this call's
    wall time, ``idle_fraction`` over all groups' world-steps, ``per_seed`` in seed order.
    """
    groups = [tuple(sorted(g)) for g in groups]
    if sorted(s for g in groups for s in g) != sorted(spec.seed_list()):
        raise ValueError(f"groups {groups} do not cover the seeds {list(spec.seed_list())}")
    if len(groups) == 1:
        return train(
            dataclasses.replace(spec, init_agent=_grouped_checkpoint(spec.init_agent, groups[0]))
        )
    spec.validate()
    root_path = Path(root if root is not None else spec.out).absolute()
    # the parent holds the root folder, each child its group folder and its seeds' folders
    with folder_lock(root_path):
        return _train_groups(spec, groups, root_path, progress)


def _train_groups(
    spec: RunSpec, groups: list[tuple[int, ...]], root_path: Path, progress: bool | None
) -> RunResult:
    recorded = read_groups(root_path)
    if recorded is not None and recorded != groups:
        raise GroupError(
            f"{root_path} was begun in groups {', '.join(map(group_name, recorded))} "
            f"({GROUPS_FILE}), not {', '.join(map(group_name, groups))}: give the --procs and "
            "--seeds it was begun with"
        )
    specs = group_specs(spec, groups, root_path)
    if not spec.resume:
        for s in specs:
            ck = Path(s.out) / "checkpoint.pt"
            if ck.exists():
                raise GroupError(
                    f"{spec.out} already holds a run ({ck}): pass --resume to continue it, or "
                    "choose another --out"
                )
    if recorded is None:
        write_groups(root_path, groups)
    label = spec.name or spec.stage
    end = spec.config.ddpg.episodes
    if spec.stop_after is not None:
        end = min(end, spec.stop_after)
    t0 = time.perf_counter()
    parts = _run_children(
        specs,
        total=len(spec.seed_list()) * end,
        desc=f"{label} ({len(spec.seed_list())} seeds, {len(groups)} processes)",
        progress=spec.progress if progress is None else progress,
    )
    return _combine(Path(spec.out), parts, time.perf_counter() - t0)


class GroupRunner:
    """``run_curriculum``'s ``train_fn`` for several processes: each run of the curriculum as
    :func:`train_groups` with the groups' folders under ``root`` (``root/groups/<group>/<run>/``),
    the grouping recorded in ``root/groups.json`` when the first run starts."""

    def __init__(self, root: str | Path, groups: Sequence[tuple[int, ...]]) -> None:
        self.root = Path(root).absolute()
        self.groups = [tuple(sorted(g)) for g in groups]

    def __call__(self, spec: RunSpec) -> RunResult:
        if len(self.groups) == 1:
            return train(spec)
        # the grouping is recorded by train_groups as the first run starts (not before: a
        # command that fails before any training records none)
        for sub in group_specs(spec, self.groups, self.root):
            if sub.init_agent is not None:
                ck = Path(sub.init_agent)
                ck = ck / "checkpoint.pt" if ck.suffix != ".pt" else ck
                if not ck.is_file():
                    raise FileNotFoundError(
                        f"curriculum run {spec.name} needs {ck}: run {ck.parent.name} first "
                        "(it has not finished)"
                    )
        return train_groups(spec, self.groups, root=self.root)
