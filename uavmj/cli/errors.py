"""How a ``uavmj`` command ends on an error: one line on stderr and an exit status.

``uavmj <command>: error: <message>``, exit 2 for bad input (the project's own errors, a missing
or unwritable file), 1 for other failures (training diverged, a disk error, no GL backend) and
130 for Ctrl-C. Any other exception is a bug and keeps its traceback. ``uavmj --debug`` or
``UAVMJ_DEBUG=1`` shows the traceback of every error.

Errors are recognised by their class's qualified name, so that this module imports nothing
heavy (``uavmj --help`` stays free of torch).

The argument checks run before a command does any work (docs/design.md §9): output paths
(:func:`check_out_file` with its suffixes, :func:`check_out_dir`, :func:`check_distinct`), seeds
and counts (:func:`seed_int`, :func:`count_int`), what a request needs of this machine's memory
and disk (:func:`check_memory`, :func:`check_disk`), and a warning for a setting that would
make a run absurdly slow (:func:`warn_slow_substeps`).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import resource
import shutil
import sys
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path

from uavmj.sim.fields import decimal_int
from uavmj.sim.layouts import SEED_LIMIT

__all__ = [
    "BAD_INPUT",
    "FAILURE",
    "FIGURE_SUFFIXES",
    "INTERRUPTED",
    "JSON_SUFFIXES",
    "MAX_EPISODES",
    "MD_SUFFIXES",
    "SCENARIO_SUFFIXES",
    "SLOW_SUBSTEPS",
    "STILL_SUFFIXES",
    "SUBSTEP_COST_S",
    "SUBSTEP_WORLD_COST_S",
    "UsageError",
    "add_quiet",
    "available_disk",
    "available_memory",
    "check_disk",
    "check_distinct",
    "check_in_paths",
    "check_memory",
    "check_out_dir",
    "check_out_file",
    "count_int",
    "debug_enabled",
    "error_line",
    "exit_status",
    "nonnegative_int",
    "positive_int",
    "seed_int",
    "warn_slow_substeps",
]

BAD_INPUT = 2
FAILURE = 1
INTERRUPTED = 130


class UsageError(ValueError):
    """A command-line value is unusable (exit 2); the message names the option."""


#: errors that mean the input (arguments, config, files given) is wrong: exit 2
_BAD_INPUT = frozenset(
    {
        "uavmj.cli.errors.UsageError",
        "uavmj.sim.fields.ConfigError",
        "uavmj.sim.scenarios.ScenarioError",
        "uavmj.sim.locks.FolderLockedError",
        "uavmj.sim.inputs.InputFileError",
        "uavmj.tasks.stages.StageError",
        "uavmj.agents.policy.PolicyError",
        "uavmj.agents.checkpoint.CheckpointError",
        "uavmj.agents.networks.ShapeMismatchError",
        "uavmj.experiments.seeds.SweepError",
        "uavmj.experiments.report.ReportError",
        "uavmj.experiments.protocol.ProtocolError",
        "uavmj.experiments.status.StatusError",
        "uavmj.experiments.distributed.RayUnavailableError",
        "uavmj.experiments.distributed.RayAddressError",
        "uavmj.cli.render.RenderCommandError",
    }
)
#: the project's errors that are failures of a correct request: exit 1
_FAILURE = frozenset(
    {
        "uavmj.agents.ddpg.NonFiniteError",
        "uavmj.render.backend.RenderBackendError",
    }
)
#: file errors that mean a path given is wrong: exit 2 (other OSErrors: 1)
_BAD_PATH = (
    FileNotFoundError,
    FileExistsError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
)
#: errnos of a path that cannot name a file at all (a symlink loop, a name or path too long):
#: exit 2 like the classes above
_BAD_PATH_ERRNOS = frozenset({errno.ELOOP, errno.ENAMETOOLONG})


def _names(exc: BaseException) -> set[str]:
    return {f"{c.__module__}.{c.__qualname__}" for c in type(exc).__mro__}


def exit_status(exc: BaseException) -> int | None:
    """The exit status of ``exc`` (2, 1 or 130), or None for an unexpected exception (a bug)."""
    if isinstance(exc, KeyboardInterrupt):
        return INTERRUPTED
    names = _names(exc)
    if names & _BAD_INPUT:
        return BAD_INPUT
    if names & _FAILURE:
        return FAILURE
    if isinstance(exc, _BAD_PATH) or (isinstance(exc, OSError) and exc.errno in _BAD_PATH_ERRNOS):
        return BAD_INPUT
    if isinstance(exc, OSError):
        return FAILURE
    return None


def error_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line."""
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted"
    if isinstance(exc, OSError) and exc.strerror and exc.filename is not None:
        text = f"{exc.filename}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def debug_enabled(flag: bool = False) -> bool:
    """``--debug`` given, or ``UAVMJ_DEBUG`` set to something other than ``""`` / ``0``."""
    return flag or os.environ.get("UAVMJ_DEBUG", "").strip() not in ("", "0")


# ----------------------------------------------------------------------------- argument checks
#: the most episodes (and scenario lines) one option may ask for: episode ``k``'s layout is drawn
#: from the 32-bit word ``k`` (:data:`uavmj.sim.layouts.SEED_LIMIT`)
MAX_EPISODES = SEED_LIMIT
#: suffixes of each kind of output file (checked before any work by :func:`check_out_file`):
#: a figure (``--png``, ``plot --out``: formats matplotlib writes without extras), a still
#: frame (imageio), a JSON result, a Markdown table, a scenario file (JSON lines)
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
STILL_SUFFIXES = (".png", ".jpg", ".jpeg")
JSON_SUFFIXES = (".json",)
MD_SUFFIXES = (".md",)
SCENARIO_SUFFIXES = (".jsonl", ".ndjson")


def _int_between(lo: int, hi: int, text: str, what: str = "") -> int:
    try:
        value = decimal_int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < lo:
        raise argparse.ArgumentTypeError(f"{value} must be at least {lo}{what}")
    if value > hi:
        raise argparse.ArgumentTypeError(f"{value} is too large: at most {hi}{what}")
    return value


def _int_at_least(minimum: int, text: str) -> int:
    return _int_between(minimum, sys.maxsize, text)


def add_quiet(parser, dest: str = "quiet") -> None:
    """The progress-bar switch of every command: ``--quiet``, also spelt ``--no-progress``
    (``parser`` an argparse parser or argument group; ``args.<dest>`` is True when given)."""
    parser.add_argument(
        "--quiet", "--no-progress", dest=dest, action="store_true", help="no progress bar"
    )


def positive_int(text: str) -> int:
    """argparse ``type=``: an integer >= 1."""
    return _int_at_least(1, text)


def nonnegative_int(text: str) -> int:
    """argparse ``type=``: an integer >= 0."""
    return _int_at_least(0, text)


def seed_int(text: str) -> int:
    """argparse ``type=``: a seed, an integer in ``[0, 2**32)`` (one word of a layout's
    entropy, :data:`uavmj.sim.layouts.SEED_LIMIT`)."""
    return _int_between(0, SEED_LIMIT - 1, text, " (a seed is an integer in [0, 2**32))")


def count_int(text: str) -> int:
    """argparse ``type=``: a number of episodes or layouts, in ``[1, 2**32]`` (episode ``k``'s
    layout is drawn from the 32-bit word ``k``)."""
    return _int_between(1, MAX_EPISODES, text, " (an episode's index is a 32-bit word)")


def int_in_range(lo: int, hi: int):
    """argparse ``type=``: an integer in ``[lo, hi]``, else "'X' is not allowed: an integer in
    [lo, hi]"."""

    def parse(text: str) -> int:
        try:
            value = decimal_int(text)
        except ValueError:
            value = lo - 1
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed: an integer in [{lo}, {hi}]")
        return value

    return parse


# ----------------------------------------------------------------------------- output paths
def _show(path: str | Path) -> str:
    """A path for an error line: a very long one is shortened (its length said)."""
    text = str(path)
    return text if len(text) <= 120 else f"{text[:60]}...{text[-40:]} ({len(text)} characters)"


def _unusable(path: Path, flag: str, e: OSError) -> UsageError:
    """The :class:`UsageError` of a path that names no file (a symlink loop, a long name)."""
    reason = e.strerror or type(e).__name__
    if e.errno == errno.ELOOP:
        reason = f"a symlink loop ({reason})"
    elif e.errno == errno.ENAMETOOLONG:
        longest = max((len(os.fsencode(part)) for part in path.parts), default=0)
        reason = (
            f"{reason}: its longest name has {longest} bytes, the path "
            f"{len(os.fsencode(str(path)))} (at most {_pathconf('PC_NAME_MAX', 255)} a name and "
            f"{_pathconf('PC_PATH_MAX', 4096)} a path here)"
        )
    return UsageError(f"{flag} {_show(path)}: {reason}")


def _pathconf(name: str, default: int) -> int:
    try:
        return int(os.pathconf("/", name))
    except (OSError, ValueError, AttributeError):  # pragma: no cover - not POSIX
        return default


def _stat(path: Path, flag: str) -> os.stat_result | None:
    """``os.stat(path)``; None where nothing is there (or a parent is a file); a
    :class:`UsageError` naming ``flag`` where the path cannot name a file at all."""
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except PermissionError:
        raise UsageError(f"{flag} {_show(path)}: a folder on the way cannot be entered") from None
    except OSError as e:
        raise _unusable(path, flag, e) from None


def _can_create_in(folder: Path) -> bool:
    """Whether a file can be made in the existing directory ``folder``: tried with an empty
    temporary file, removed at once. ``os.access`` alone says yes to root on a read-only mount
    or in ``/proc``, where every write later fails (after the work it was to save)."""
    if not (os.path.isdir(folder) and os.access(folder, os.W_OK | os.X_OK)):
        return False
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=".uavmj-probe-")
    except OSError:
        return False
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(name)
    return True


def _writable_ancestor(path: Path, flag: str) -> Path | None:
    """The nearest existing ancestor of ``path`` if files can be made in it, else None."""
    p = path.absolute().parent
    while _stat(p, flag) is None:
        p = p.parent
    return p if _can_create_in(p) else None


def check_out_dir(path: str | Path | None, flag: str = "--out") -> None:
    """A directory to write into: not an existing file, and creatable (:class:`UsageError`)."""
    if path is None:
        return
    p = Path(path)
    st = _stat(p, flag)
    if st is not None:
        if not os.path.isdir(p):
            raise UsageError(f"{flag} {_show(p)} is an existing file, but a directory is expected")
        if not _can_create_in(p):
            raise UsageError(f"{flag} {_show(p)}: the directory cannot be written")
        return
    if _writable_ancestor(p, flag) is None:
        raise UsageError(f"{flag} {_show(p)}: the directory cannot be created (no writable parent)")


def _one_of(items: tuple[str, ...]) -> str:
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"


#: the files of a run folder that no output option may replace (the run's own records: its
#: state, logs and config, :data:`uavmj.agents.runlog.RUN_RECORDS`), and those of a sweep's
#: or a group's folder
RUN_RECORD_FILES = ("run.json", "config.toml", "episodes.csv", "evals.csv", "checkpoint.pt")
FOLDER_RECORD_FILES = ("sweep.json", "groups.json")


def _run_record(path: Path) -> str | None:
    """What ``path`` (an existing file) is if uavmj keeps a run's or a sweep's state in it
    (``status --json RUN/run.json`` would replace the run's record), else None."""
    name, folder = path.name, path.absolute().parent
    if name in FOLDER_RECORD_FILES:
        return f"the {name} record of {_show(folder)}"
    is_policy = name.startswith("policy") and path.suffix == ".pt"
    if (name in RUN_RECORD_FILES or is_policy) and os.path.lexists(folder / "run.json"):
        return f"a record of the run in {_show(folder)}"
    return None


def check_out_file(
    path: str | Path | None, flag: str = "--out", suffixes: Iterable[str] | None = None
) -> None:
    """A file to write: with one of ``suffixes`` (lower case, with the dot; None: any), not an
    existing directory, its folder creatable (:class:`UsageError` naming ``flag``)."""
    if path is None:
        return
    p = Path(path)
    st = _stat(p, flag)
    if st is not None and os.path.isdir(p):
        raise UsageError(f"{flag} {_show(p)} is a directory, but a file is expected")
    if suffixes is not None:
        allowed = tuple(suffixes)
        if p.suffix.lower() not in allowed:
            got = repr(p.suffix) if p.suffix else "none"
            raise UsageError(
                f"{flag} {_show(p)}: the file must end in {_one_of(allowed)} (its suffix: {got})"
            )
    if st is not None:
        record = _run_record(p)
        if record is not None:
            raise UsageError(
                f"{flag} {_show(p)} is {record}: writing there would replace it; give another path"
            )
        if not os.access(p, os.W_OK) or not _can_create_in(p.absolute().parent):
            raise UsageError(f"{flag} {_show(p)}: the file cannot be written")
        return
    if _writable_ancestor(p, flag) is None:
        raise UsageError(f"{flag} {_show(p)}: the file cannot be written (no writable folder)")


def check_in_paths(paths: Mapping[str, str | Path | None]) -> None:
    """A :class:`UsageError` naming the option if one of the ``{flag: path}`` inputs (None: not
    given) cannot name a file at all: a symlink loop, a name or path too long, a NUL byte. A
    missing or unreadable file is left to its reader, which says what it expected."""
    for flag, path in paths.items():
        if path is None:
            continue
        try:
            os.stat(path)
        except ValueError:  # an embedded NUL byte
            raise UsageError(f"{flag} {_show(path)!r}: a path holds no NUL byte") from None
        except OSError as e:
            if e.errno in _BAD_PATH_ERRNOS:
                raise _unusable(Path(path), flag, e) from None


def check_distinct(
    outputs: Mapping[str, str | Path | None], inputs: Mapping[str, str | Path | None] | None = None
) -> None:
    """A :class:`UsageError` if two of the ``{flag: path}`` outputs, or an output and one of the
    inputs, name one file or folder (after symlinks; None: not given), e.g. ``--json`` and
    ``--scenarios``: one would overwrite the other."""
    seen: dict[str, str] = {}
    for flag, path in (inputs or {}).items():
        if path is not None:
            seen.setdefault(os.path.realpath(os.path.abspath(os.fspath(path))), flag)
    inputs_seen = set(seen)
    for flag, path in outputs.items():
        if path is None:
            continue
        real = os.path.realpath(os.path.abspath(os.fspath(path)))
        if real in seen:
            first, second = (seen[real], flag) if real not in inputs_seen else (flag, seen[real])
            raise UsageError(
                f"{first} and {second} both name {_show(path)}: give each its own path"
            )
        seen[real] = flag


# ----------------------------------------------------------------------------- machine limits
def _gib(n: float) -> str:
    """``n`` bytes in GiB, MiB (from a tenth of one) or bytes."""
    for unit, size in (("GiB", 1024**3), ("MiB", 1024**2)):
        if n >= size / 10:
            return f"{n / size:.1f} {unit}"
    return f"{n:.0f} bytes"


def _meminfo(key: str) -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                name, _, rest = line.partition(":")
                if name == key:
                    return int(rest.split()[0]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _read_int(path: str) -> int | None:
    try:
        with open(path) as f:
            text = f.read().strip()
        return None if text == "max" else int(text)
    except (OSError, ValueError):
        return None


def available_memory() -> tuple[int, str]:
    """Bytes this process may still allocate, and where the number comes from: the least of
    the machine's available memory (``/proc/meminfo``'s MemAvailable, else ``os.sysconf``'s
    free pages), the address-space limit (``ulimit -v``) less what the process maps already,
    and the cgroup's ``memory.max`` less its ``memory.current``."""
    found: list[tuple[int, str]] = []
    avail = _meminfo("MemAvailable")
    if avail is not None:
        found.append((avail, "MemAvailable of /proc/meminfo"))
    else:  # pragma: no cover - not Linux
        try:
            found.append((os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "free pages"))
        except (ValueError, OSError, AttributeError):
            pass
    try:
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            mapped = 0
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith("VmSize:"):
                        mapped = int(line.split()[1]) * 1024
            found.append((max(0, soft - mapped), f"ulimit -v of {_gib(soft)}, less what is mapped"))
    except (OSError, ValueError):  # pragma: no cover - no /proc
        pass
    limit = _read_int("/sys/fs/cgroup/memory.max")
    if limit is not None:
        used = _read_int("/sys/fs/cgroup/memory.current") or 0
        found.append((max(0, limit - used), f"cgroup memory.max of {_gib(limit)}, less its use"))
    if not found:  # pragma: no cover - nothing readable: do not refuse
        return sys.maxsize, "unknown"
    return min(found)


def check_memory(need: int, what: str) -> None:
    """A :class:`UsageError` with the estimate if ``need`` bytes (``what`` needs them, e.g.
    ``"--seeds 0-15: 16 replay buffers of 1e+08 x 26 float32"``) exceed :func:`available_memory`."""
    avail, source = available_memory()
    if need > avail:
        raise UsageError(
            f"{what} need about {_gib(need)} of memory, but this machine has {_gib(avail)} "
            f"available ({source}): ask for less"
        )


def available_disk(path: str | Path) -> int:
    """Free bytes of the file system ``path`` would be written to (its nearest existing
    ancestor, ``shutil.disk_usage``)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def check_disk(need: int, path: str | Path, what: str) -> None:
    """A :class:`UsageError` with the estimate if ``need`` bytes (``what`` writes them to
    ``path``) exceed the free space of ``path``'s file system."""
    free = available_disk(path)
    if need > free:
        raise UsageError(
            f"{what} need about {_gib(need)} of disk, but {_show(path)}'s file system has "
            f"{_gib(free)} free: ask for less"
        )


# ----------------------------------------------------------------------------- slow settings
#: physics substeps per control step past which a dynamic run is "absurdly slow": 12.5 x the
#: finest step of the convergence study (80), which already agrees with finer ones to 0.03% of
#: the path (results/substeps.md), so more substeps buy no accuracy
SLOW_SUBSTEPS = 1000
#: seconds of one physics substep of one world, in a batch of ``worlds`` worlds:
#: ``SUBSTEP_COST_S + SUBSTEP_WORLD_COST_S / worlds``. The first is the full batch's, from the
#: dynamic rows of results/substeps.md (9,576 control steps/s at 80 substeps, 121,283 at 5:
#: (1/9576 - 1/121283) / 75 = 1.3e-6 s); the second what a small batch adds, measured here at
#: 1 and 64 worlds (30 and 2.9 us a world-substep)
SUBSTEP_COST_S = 1.3e-6
SUBSTEP_WORLD_COST_S = 28e-6


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= size:
            return f"{seconds / size:.1f} {unit}"
    return f"{seconds:.1f} s"


def warn_slow_substeps(
    config, command: str, control_steps: int, model: str | None = None, worlds: int = 1
) -> bool:
    """Print one warning line on stderr, with the estimated cost, if the dynamic model (``model``
    or ``config.sim.model``) steps more than :data:`SLOW_SUBSTEPS` physics substeps per control
    step; ``control_steps``: the world-steps the request flies at most, ``worlds`` at a time.
    The run goes on; returns whether it warned."""
    sim = config.sim
    if (model or sim.model) != "dynamic" or sim.n_substeps <= SLOW_SUBSTEPS:
        return False
    per_step = sim.n_substeps * (SUBSTEP_COST_S + SUBSTEP_WORLD_COST_S / max(1, worlds))
    print(
        f"uavmj {command}: warning: sim.sim_dt_s = {sim.sim_dt_s:g} s makes "
        f"{sim.n_substeps} physics substeps per {sim.ctrl_dt_s:g}-s control step (more than "
        f"{SLOW_SUBSTEPS} buy no accuracy, results/substeps.md): about {_duration(per_step)} "
        f"per control step and world, up to {_duration(per_step * control_steps)} for the "
        f"{control_steps} control steps asked",
        file=sys.stderr,
    )
    return True
