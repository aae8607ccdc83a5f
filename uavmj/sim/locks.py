"""One writer per folder: an advisory lock held for the whole of a run (docs/design.md §9).

``with folder_lock(folder):`` takes an exclusive ``flock`` on ``folder/.uavmj.lock``
(:data:`LOCK_FILE`, created with the folder if need be) and writes the holder into it as JSON
(``pid``, ``host``, ``started``, ``command``). A second writer, in another process or another
thread, is refused at once with :class:`FolderLockedError` naming the folder and the holder's
pid; it waits for nothing and writes nothing. The kernel drops a ``flock`` when its process
dies, so a lock left by a killed run is free: the next writer takes it over and says so in one
note on stderr (the file still names the dead holder).

Nesting: locks are per folder, not per tree. A thread that holds a folder may take it again
(re-entrant: the command line takes its ``--out`` early, and the library function it calls
takes the same folder), and the runs inside take their own sub-folders (a curriculum's stages,
a group's folders, a sweep's jobs, in this process or in children), so nothing waits on
itself. A process never hands a lock to its children: each child locks what it writes.

On release the file is removed (while still locked), and a folder the lock created is removed
again if nothing was written into it. Where the filesystem cannot lock (some network mounts),
the run goes on unlocked after a note.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import inspect
import json
import os
import socket
import stat
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "LOCK_FILE",
    "FolderLockedError",
    "folder_lock",
    "folder_locks",
    "holds_folder",
    "read_holder",
]

#: the lock file inside a locked folder (ignored by git and by the results snapshot scripts)
LOCK_FILE = ".uavmj.lock"
#: how long a refused writer waits for the holder's record to appear (the holder writes it
#: right after taking the lock), seconds
_RECORD_WAIT_S = 1.0
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)  # a symlink planted as the lock file is not followed


class FolderLockedError(RuntimeError):
    """Another writer holds the folder; the message names the folder and the holder's pid."""


@dataclass
class _Held:
    fd: int | None  # None: the filesystem cannot lock, held in this process only
    pid: int  # a forked child must not take its parent's entry for its own
    thread: int
    depth: int
    created: bool  # the folder was made for this lock


_held: dict[str, _Held] = {}
_guard = threading.Lock()


def read_holder(folder: str | Path) -> dict[str, Any] | None:
    """The record in ``folder``'s lock file (``pid``, ``host``, ``started``, ``command``), or
    None when there is none or it is unreadable. Says nothing about whether it is still held."""
    try:  # a record is one short line: a FIFO or a device there is no record (and no hang)
        fd = os.open(Path(folder) / LOCK_FILE, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        return _parse(os.pread(fd, 4096, 0))
    except OSError:
        return None
    finally:
        os.close(fd)


def _who(rec: dict[str, Any] | None) -> str:
    if rec is None:
        return "pid unknown"
    host = f" on {rec['host']}" if rec.get("host") else ""
    since = f", since {rec['started']}" if rec.get("started") else ""
    return f"pid {rec['pid']}{host}{since}"


def _record() -> bytes:
    rec = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": " ".join(sys.argv)[:500],
    }
    return (json.dumps(rec) + "\n").encode()


def _parse(raw: bytes) -> dict[str, Any] | None:
    try:
        data = json.loads(raw.decode())
    except (UnicodeDecodeError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("pid"), int) else None


def _refuse(folder: Path, lock: Path) -> FolderLockedError:
    """The error for a folder another process holds, once its record can be read."""
    deadline = time.monotonic() + _RECORD_WAIT_S
    rec = read_holder(folder)
    while rec is None and time.monotonic() < deadline:
        time.sleep(0.02)
        rec = read_holder(folder)
    return FolderLockedError(
        f"{folder} is in use by another writer ({_who(rec)}; lock file {lock}): wait for it "
        "to finish, or write elsewhere"
    )


class _Busy(Exception):
    """Another process holds the lock (turned into :class:`FolderLockedError` by the caller)."""


def _not_a_lock(folder: Path, lock: Path, kind: str) -> FolderLockedError:
    return FolderLockedError(
        f"{folder}: its lock file {lock} is {kind}, not a regular file: remove it (uavmj makes "
        "a new one)"
    )


def _lock_file(folder: Path) -> int | None:
    """An fd holding the exclusive flock of ``folder``'s lock file, its record written; None
    where the filesystem cannot lock. Raises :class:`_Busy` when another process holds it."""
    lock = folder / LOCK_FILE
    for _ in range(100):
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | _NOFOLLOW, 0o644)
        except IsADirectoryError:
            raise _not_a_lock(folder, lock, "a directory") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # a FIFO or a device: no record fits there
            os.close(fd)
            raise _not_a_lock(folder, lock, "a FIFO or a device")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise _Busy from None
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):
                print(
                    f"uavmj: note: {lock}: the filesystem cannot lock ({e.strerror}); a second "
                    "writer to this folder will not be noticed",
                    file=sys.stderr,
                    flush=True,
                )
                return None
            raise
        # a holder removes the file while it still holds it: a lock on a removed (or replaced)
        # file guards nothing, so try again on the file the folder holds now
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    else:  # pragma: no cover - a folder whose lock file is replaced a hundred times running
        raise FolderLockedError(f"{folder}: its lock file {lock} keeps changing")
    old = _parse(os.pread(fd, 4096, 0))
    if old is not None and old.get("pid") != os.getpid():
        print(
            f"uavmj: note: {folder}: taking over the lock of {_who(old)}, which has ended",
            file=sys.stderr,
            flush=True,
        )
    os.ftruncate(fd, 0)
    os.pwrite(fd, _record(), 0)
    return fd


def _acquire(folder: Path) -> str:
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(folder)
    me, thread = os.getpid(), threading.get_ident()
    with _guard:
        held = _held.get(key)
        if held is not None and held.pid == me:
            if held.thread != thread:
                raise FolderLockedError(
                    f"{folder} is in use by another writer (another thread of this process, "
                    f"pid {me}): wait for it to finish, or write elsewhere"
                )
            held.depth += 1
            return key
        try:
            fd = _lock_file(folder)
        except _Busy:
            pass
        except BaseException:
            if created:
                with contextlib.suppress(OSError):
                    folder.rmdir()
            raise
        else:
            _held[key] = _Held(fd, me, thread, 1, created)
            return key
    raise _refuse(folder, folder / LOCK_FILE)  # outside the guard: it may wait for the record


def _release(key: str) -> None:
    with _guard:
        held = _held[key]
        held.depth -= 1
        if held.depth:
            return
        del _held[key]
        folder = Path(key)
        if held.fd is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(folder / LOCK_FILE)
            os.close(held.fd)
        if held.created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only if empty: the run wrote nothing


@contextlib.contextmanager
def folder_lock(folder: str | Path) -> Iterator[Path]:
    """Hold ``folder`` (made if need be) for one writer while the block runs (module
    docstring); yields the folder. Raises :class:`FolderLockedError` when another holds it."""
    folder = Path(folder)
    key = _acquire(folder)
    try:
        yield folder
    finally:
        _release(key)


@contextlib.contextmanager
def folder_locks(folders: Iterable[str | Path]) -> Iterator[None]:
    """:func:`folder_lock` on each of ``folders`` in order (repeats taken once); all are
    released if one is refused."""
    with contextlib.ExitStack() as stack:
        for f in dict.fromkeys(Path(f) for f in folders):
            stack.enter_context(folder_lock(f))
        yield


def holds_folder(param: str = "out") -> Callable[[Callable], Callable]:
    """Decorator: the function runs holding :func:`folder_lock` of its argument ``param``
    (a folder it writes; None locks nothing)."""

    def wrap(fn: Callable) -> Callable:
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def locked(*args: Any, **kwargs: Any) -> Any:
            bound = sig.bind(*args, **kwargs)
            bound.apply_defaults()
            folder = bound.arguments.get(param)
            if folder is None:
                return fn(*args, **kwargs)
            with folder_lock(folder):
                return fn(*args, **kwargs)

        return locked

    return wrap
