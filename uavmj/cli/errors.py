"""How a ``uavmj`` command ends on an error: one line on stderr and an exit status.

``uavmj <command>: error: <message>``, exit 2 for bad input (the project's own errors, a missing
or unwritable file), 1 for other failures (training diverged, a disk error, no GL backend) and
130 for Ctrl-C. Any other exception is a bug and keeps its traceback. ``uavmj --debug`` or
``UAVMJ_DEBUG=1`` shows the traceback of every error.

Errors are recognised by their class's qualified name, so that this module imports nothing
heavy (``uavmj --help`` stays free of torch).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

__all__ = [
    "BAD_INPUT",
    "FAILURE",
    "INTERRUPTED",
    "UsageError",
    "check_out_dir",
    "check_out_file",
    "debug_enabled",
    "error_line",
    "exit_status",
    "positive_int",
    "nonnegative_int",
    "add_quiet",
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
    if isinstance(exc, _BAD_PATH):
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
def _int_at_least(minimum: int, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"{value} must be at least {minimum}")
    return value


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


def int_in_range(lo: int, hi: int):
    """argparse ``type=``: an integer in ``[lo, hi]``, else "'X' is not allowed: an integer in
    [lo, hi]"."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = lo - 1
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed: an integer in [{lo}, {hi}]")
        return value

    return parse


def _writable_ancestor(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` if it is a writable directory, else None."""
    p = path.absolute().parent
    while not p.exists():
        p = p.parent
    return p if p.is_dir() and os.access(p, os.W_OK | os.X_OK) else None


def check_out_dir(path: str | Path | None, flag: str = "--out") -> None:
    """A directory to write into: not an existing file, and creatable (:class:`UsageError`)."""
    if path is None:
        return
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise UsageError(f"{flag} {p} is an existing file, but a directory is expected")
        if not os.access(p, os.W_OK | os.X_OK):
            raise UsageError(f"{flag} {p}: the directory cannot be written")
        return
    if _writable_ancestor(p) is None:
        raise UsageError(f"{flag} {p}: the directory cannot be created (no writable parent)")


def check_out_file(path: str | Path | None, flag: str = "--out") -> None:
    """A file to write: not an existing directory, its folder creatable (:class:`UsageError`)."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{flag} {p} is a directory, but a file is expected")
    if p.exists():
        if not os.access(p, os.W_OK) or not os.access(p.parent, os.W_OK | os.X_OK):
            raise UsageError(f"{flag} {p}: the file cannot be written")
        return
    if _writable_ancestor(p) is None:
        raise UsageError(f"{flag} {p}: the file cannot be written (no writable folder)")
