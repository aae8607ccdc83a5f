"""Run logs a user can plot: one CSV row per episode, ``run.json``, optional TensorBoard.

``episodes.csv`` columns (single learner; the duel has ``_attacker`` / ``_defender`` variants)::

    episode, return, r_distance, r_lidar, r_speed, r_heading, r_sparse (each weighted reward
    part of uavmj.tasks.rules.reward summed over the episode; they add up to return), steps,
    outcome, success, mean100_return (the paper's curve: mean of the last 100 returns),
    success100, epsilon, sigma, updates (the seed's total), critic_loss, actor_loss (means over
    the episode's updates), env_steps, wall_s

The duel's parts are ``r_attacker_<term>`` then ``r_defender_<term>``. The K-seed trainer
(:mod:`uavmj.agents.trainer`) writes one such file per seed, the parts from
:attr:`uavmj.batch.BatchEnv.term_returns`.

The header is written with the first row; on resume the rows of episodes after the checkpoint
are dropped, so that no episode appears twice.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import os
import platform
import shutil
import subprocess
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import uavmj
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.fields import shown
from uavmj.sim.inputs import InputFileError, load_json_file, read_csv_rows
from uavmj.sim.learner_config import DDPGConfig

__all__ = [
    "EPISODE_LOG_ROWS",
    "RUN_INFO_FIELDS",
    "RUN_INFO_LIMIT",
    "EpisodeLog",
    "copy_run_folder",
    "episode_number",
    "episode_rows",
    "git_revision",
    "machine_info",
    "read_episode_log",
    "read_run_info",
    "read_run_info_if_any",
    "update_run_info",
    "write_episode_rows",
]


def git_revision() -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the source tree uavmj runs from.

    Read once per process: a long process (a curriculum, ``uavmj team``) runs the code it loaded
    at its start, so a commit made while it trains must not be recorded for its later runs."""
    return dict(_git_revision_once())


@functools.cache
def _git_revision_once() -> dict[str, Any]:
    cwd = Path(uavmj.__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10
        )
        if sha.returncode != 0:
            return {"commit": None, "dirty": None}
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return {"commit": sha.stdout.strip(), "dirty": bool(status.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def machine_info() -> dict[str, Any]:
    """``{"cpu", "torch", "torch_cpu_capability"}`` of the machine this process runs on.

    Training and evaluation are bit-identical only on the same kind of CPU: the float kernels
    torch picks (``torch_cpu_capability``: AVX2, AVX512, ...) round differently, a run's first
    critic losses differ in the sixth digit and its trajectories diverge from there, and an
    evaluation of 10,000 layouts can flip a few close episodes (README, Reproducibility)."""
    return dict(_machine_once())


@functools.cache
def _machine_once() -> dict[str, Any]:
    # torch is slow to import and this module is read by commands that never load it
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
    }


#: the files of a seed's run folder besides its policies (``policy*.pt``): what a finished run
#: needs to be skipped and read without its group checkpoint (its replay buffers)
RUN_RECORDS = ("run.json", "config.toml", "episodes.csv", "evals.csv")


def copy_run_folder(src: str | Path, dst: str | Path) -> None:
    """Copy a seed's run folder ``src`` to ``dst``: its records (:data:`RUN_RECORDS`) and
    policy files, nothing else (no checkpoint, no TensorBoard folder)."""
    src, dst = Path(src), Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        if f.name in RUN_RECORDS or (f.name.startswith("policy") and f.suffix == ".pt"):
            shutil.copy2(f, dst / f.name)


def update_run_info(path: str | Path, **fields: Any) -> dict:
    """Merge ``fields`` into the JSON file ``path`` (created if absent), atomically; a file
    there that is not a ``run.json`` (:func:`read_run_info`) is an error, not overwritten."""
    path = Path(path)
    info = read_run_info_if_any(path) or {}
    info.update(fields)
    atomic_write_json(path, info)
    return info


class EpisodeLog:
    """Appends one row per episode to ``path`` (CSV), optionally mirrored to TensorBoard.

    Args:
        path: the CSV file.
        resume_from: on resume, the checkpoint's episode count: rows with ``episode >=`` it are
            dropped (they were logged after the checkpoint and will be run again).
        tensorboard: a directory for TensorBoard event files, or None. Needs the
            ``tensorboard`` package; without it a warning is given and only the CSV is written.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        resume_from: int | None = None,
        tensorboard: str | Path | None = None,
    ) -> None:
        self.path = Path(path)
        self.columns: list[str] | None = None
        if resume_from is not None and self.path.is_file():
            self._truncate(resume_from)
        elif self.path.exists():
            self.path.unlink()
        self._tb = None
        if tensorboard is not None:
            try:  # optional, and it loads torch and tensorboard: only when asked for
                from torch.utils.tensorboard import SummaryWriter

                self._tb = SummaryWriter(str(tensorboard))
            except ImportError:
                warnings.warn(
                    "tensorboard is not installed: logging to CSV only", RuntimeWarning, 2
                )

    def _truncate(self, episodes: int) -> None:
        with self.path.open(newline="") as f:
            rows = list(csv.reader(line for line in f if line.endswith("\n")))
        if not rows:
            return
        self.columns = rows[0]
        # only whole rows: a last line without its newline is the row being appended when the
        # run was killed (its episode number may be cut short: "1" of "12")
        keep = [
            r
            for r in rows[1:]
            if len(r) == len(self.columns) and r[0].isdigit() and int(r[0]) < episodes
        ]
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(self.columns)
        writer.writerows(keep)
        atomic_write_text(self.path, buf.getvalue())

    def write(self, row: dict[str, Any]) -> None:
        """Append ``row``; the first row fixes the columns (later rows must have the same)."""
        new = self.columns is None
        if new:
            self.columns = list(row)
        elif list(row) != self.columns:
            raise ValueError(
                f"episode log {self.path}: row keys {list(row)} differ from the header "
                f"{self.columns}"
            )
        with self.path.open("a", newline="") as f:
            writer = csv.writer(f)
            if new:
                writer.writerow(self.columns)
            writer.writerow([_fmt(v) for v in row.values()])
        if self._tb is not None:
            step = int(row["episode"])
            for k, v in row.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "episode":
                    self._tb.add_scalar(k, v, step)

    def sync(self) -> None:
        """Flush the rows written so far to disk (before a checkpoint that counts them)."""
        if not self.path.is_file():
            return
        with self.path.open("rb") as f:
            os.fsync(f.fileno())

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()


#: Largest ``run.json`` read: 1 MiB, about 500 times the largest a run writes (2 kB, a team
#: MADDPG run's).
RUN_INFO_LIMIT = 1 << 20
#: Most rows of an ``episodes.csv``: the largest ``ddpg.episodes`` allowed (each row at most
#: :data:`uavmj.sim.inputs.CSV_ROW_LIMIT` bytes).
EPISODE_LOG_ROWS = next(
    f.metadata["hi"] for f in dataclasses.fields(DDPGConfig) if f.name == "episodes"
)


#: The ``run.json`` fields uavmj reads and the JSON types each may hold (null: absent). A
#: field not listed (a later version's) is kept as it is; a listed one of another type is an
#: error naming it, so that no reader meets a list where it expects a count.
_COUNT, _NAME, _NUMBER = "a count (an integer of at least 0)", "a string", "a number"
RUN_INFO_FIELDS: dict[str, str] = {
    **dict.fromkeys(("seed", "episodes", "episodes_done", "env_steps", "updates"), _COUNT),
    **dict.fromkeys(("status", "algo", "stage", "learner", "preset"), _NAME),
    **dict.fromkeys(("opponent", "init_actor", "init_agent"), _NAME),
    **dict.fromkeys(("wall_s", "success100"), _NUMBER),
    "mean100": "an object",
    "group": "an object",
    "extended": "a list",
    "opponent_hash": "a string or a list",
}


def _json_is(value: Any, kind: str) -> bool:
    if value is None:
        return True
    if kind == _COUNT:
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0
    if kind == _NUMBER:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == _NAME:
        return isinstance(value, str)
    if kind == "a list":
        return isinstance(value, list)
    if kind == "an object":
        return isinstance(value, dict)
    return isinstance(value, (str, list))


def read_run_info(path: str | Path) -> dict[str, Any]:
    """A run's ``run.json`` as a dict: a regular file of at most :data:`RUN_INFO_LIMIT` bytes
    holding a JSON object whose fields of :data:`RUN_INFO_FIELDS` have their types (``group``
    with ``seeds`` a list of counts), else :class:`~uavmj.sim.inputs.InputFileError` naming
    the file and the field."""
    info = load_json_file(path, "run file", RUN_INFO_LIMIT)
    bad = [
        (k, info[k], kind) for k, kind in RUN_INFO_FIELDS.items() if not _json_is(info.get(k), kind)
    ]
    group = info.get("group") or {} if not bad else {}
    seeds = group.get("seeds")
    if seeds is not None and not (
        isinstance(seeds, list) and all(_json_is(s, _COUNT) and s is not None for s in seeds)
    ):
        bad.append(("group.seeds", seeds, "a list of counts"))
    if not _json_is(group.get("out"), _NAME):
        bad.append(("group.out", group["out"], _NAME))
    if bad:
        key, value, kind = bad[0]
        raise InputFileError(f"run file {path}: {key} = {shown(value)} must be {kind}")
    return info


def read_run_info_if_any(path: str | Path) -> dict[str, Any] | None:
    """:func:`read_run_info` of ``path``, or None where nothing is there (a FIFO, a folder or a
    dangling symlink there is an error naming it, not "no run.json")."""
    return read_run_info(path) if os.path.lexists(path) else None


def read_episode_log(path: str | Path) -> Iterator[dict[str, str]]:
    """The rows of an ``episodes.csv`` (``csv.DictReader``), streamed with the bounds of
    :func:`uavmj.sim.inputs.read_csv_rows`; a last row without its newline (the run was killed
    while writing it, or is writing it now) is left out."""
    return read_csv_rows(path, "episode log", EPISODE_LOG_ROWS, torn_tail=True)


def episode_number(row: dict[str, str], path: str | Path) -> int:
    """The ``episode`` column of an ``episodes.csv`` row, or an error naming the file."""
    text = row.get("episode") or ""
    if not text.strip().isdigit():
        raise InputFileError(f"episode log {path}: episode = {text[:40]!r} is not a count")
    return int(text)


def episode_rows(run_dir: str | Path, _seen: frozenset[Path] = frozenset()) -> list[dict[str, str]]:
    """The ``episodes.csv`` rows of a run, preceded by those of the run it fine-tuned.

    A run started with ``init_agent`` (``run.json``) continues another run's training, so its
    curve continues that run's: the source's rows come first (followed back recursively) and
    this run's episodes are numbered on from the source's last. Columns are this run's, plus
    ``segment`` (0 for the first run of the chain, 1 for its fine-tuning, ...) when there is a
    chain. A chain that leads back to a run already in it is an error.
    """
    run_dir = Path(run_dir)
    path = run_dir / "episodes.csv"
    if not os.path.lexists(path):
        raise FileNotFoundError(f"no episodes.csv at {path}")
    rows = list(read_episode_log(path))
    info_path = run_dir / "run.json"
    info = read_run_info(info_path) if os.path.lexists(info_path) else {}
    source = info.get("init_agent")
    if not source:
        return rows
    if not isinstance(source, str):
        raise InputFileError(f"run file {info_path}: init_agent = {source!r} is not a path")
    source = Path(source)
    if source.suffix == ".pt":
        source = source.parent
    if not source.is_absolute() and not source.is_dir():
        source = run_dir / source
    seen = _seen | {run_dir.resolve()}
    if source.resolve() in seen:
        raise InputFileError(
            f"run file {info_path}: init_agent {source} leads back to a run of its own chain"
        )
    before = episode_rows(source, seen)
    offset = episode_number(before[-1], source / "episodes.csv") + 1 if before else 0
    segment = int(before[-1].get("segment", 0)) + 1 if before else 0
    columns = list(rows[0]) if rows else [k for k in before[0] if k != "segment"] if before else []
    out = [{**{k: r.get(k, "") for k in columns}, "segment": r.get("segment", "0")} for r in before]
    for r in rows:
        episode = episode_number(r, path) + offset
        out.append({**r, "episode": str(episode), "segment": str(segment)})
    return out


def write_episode_rows(rows: list[dict[str, str]], path: str | Path) -> Path:
    """Write :func:`episode_rows` as one CSV file, atomically."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else [])
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())
    return Path(path)


def _fmt(v: Any) -> Any:
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return v
