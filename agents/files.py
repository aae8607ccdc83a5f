"""Reading and writing the torch files uavmj writes (checkpoints, policy exports): one checked
header, a checksum of every byte, finite tensors.

Both are ``torch.save`` dicts with ``"format"`` and ``"version"`` keys, read with
``weights_only=True``; a file that is missing, truncated, foreign, of another version or short
of a key raises the caller's error class with a message naming the file and what is wrong.

The checksum (docs/design.md §9): :func:`write_checked` stores the SHA-256 of the file's bytes
in the zip archive's comment, the file's last bytes (``uavmj-sha256:<64 hex digits>``), so that
the digest covers everything before it (the pickled header, every tensor, the zip records) and
any zip reader, ``torch.load`` included, still reads the file. :func:`read_versioned` checks it
before unpickling anything: a changed byte anywhere, the comment included, is an error. A file
written before the checksum existed (a plain zip end) loads with a one-line note on stderr, once
per file per process. Every floating-point tensor a file holds must be finite.
"""

from __future__ import annotations

import hashlib
import os
import struct
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import torch

from uavmj.sim.atomic import atomic_write

__all__ = ["CHECKSUM_PREFIX", "nonfinite", "read_versioned", "write_checked"]

#: what the archive comment of a checked file starts with; 64 hex digits follow
CHECKSUM_PREFIX = b"uavmj-sha256:"
_TRAILER = len(CHECKSUM_PREFIX) + 64
_EOCD = b"PK\x05\x06"  # the zip's end-of-central-directory record: 22 bytes + its comment
_EOCD_SIZE = 22
_CHUNK = 1 << 20

#: files already noted as carrying no checksum (resolved paths), once per process
_NOTED: set[str] = set()


class _HashingWriter:
    """A pass-through writer that hashes what it writes, holding back the last two bytes (the
    zip's comment length, 0 as ``torch.save`` writes it) so that :meth:`finish` can replace them
    and append the digest as the comment."""

    def __init__(self, f: IO[bytes]) -> None:
        self.f, self.sha, self.tail = f, hashlib.sha256(), b""

    def _out(self, data: bytes | memoryview) -> None:
        self.f.write(data)
        self.sha.update(data)

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        if len(view) >= 2:
            if self.tail:
                self._out(self.tail)
            self._out(view[:-2])
            self.tail = bytes(view[-2:])  # torch reuses its buffer: copy
        else:
            joined = self.tail + bytes(view)
            if len(joined) > 2:
                self._out(joined[:-2])
            self.tail = joined[-2:]
        return len(view)

    def flush(self) -> None:
        self.f.flush()

    def finish(self) -> None:
        if self.tail != b"\x00\x00":
            raise RuntimeError("torch.save did not end its file with an empty zip comment")
        self._out(struct.pack("<H", _TRAILER))
        self.f.write(CHECKSUM_PREFIX + self.sha.hexdigest().encode())


def write_checked(path: str | Path, payload: dict) -> Path:
    """``torch.save(payload)`` to ``path`` atomically, with the SHA-256 of the file's bytes as
    its zip comment (the module docstring)."""

    def write(f: IO[bytes]) -> None:
        w = _HashingWriter(f)
        torch.save(payload, w)
        w.finish()

    return atomic_write(path, write)


def _checksum(f: IO[bytes], size: int) -> tuple[str, str] | None:
    """``(stored, computed)`` hex digests of a checked file open as ``f``; None for a file
    that ends as ``torch.save`` ends one (no checksum); ``("", "")`` for any other end."""
    if size >= _EOCD_SIZE + _TRAILER:
        f.seek(size - _EOCD_SIZE - _TRAILER)
        end = f.read(_EOCD_SIZE + _TRAILER)
        eocd, comment = end[:_EOCD_SIZE], end[_EOCD_SIZE:]
        if comment.startswith(CHECKSUM_PREFIX):
            ok = eocd[:4] == _EOCD and eocd[-2:] == struct.pack("<H", _TRAILER)
            stored = comment[len(CHECKSUM_PREFIX) :].decode("ascii", "replace")
            if not ok:
                return "", ""
            sha, left = hashlib.sha256(), size - _TRAILER
            f.seek(0)
            while left > 0:
                chunk = f.read(min(_CHUNK, left))
                if not chunk:
                    break
                sha.update(chunk)
                left -= len(chunk)
            return stored, sha.hexdigest()
    if size >= _EOCD_SIZE:
        f.seek(size - _EOCD_SIZE)
        end = f.read(_EOCD_SIZE)
        if end[:4] == _EOCD and end[-2:] == b"\x00\x00":
            return None
    return "", ""


def _tensors(obj: Any, where: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    """``(dotted name, tensor)`` of every tensor in nested dicts, lists and tuples."""
    if isinstance(obj, torch.Tensor):
        yield where, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _tensors(v, f"{where}.{k}" if where else str(k))
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _tensors(v, f"{where}[{i}]")


def nonfinite(obj: Any) -> str | None:
    """``"actor.net.0.weight has 3 NaN/inf of 1408 values"`` for the first floating-point
    tensor in ``obj`` (nested dicts and lists) that is not all finite, else None."""
    for name, t in _tensors(obj):
        if not (t.is_floating_point() or t.is_complex()) or not t.numel():
            continue
        # NaN and inf carry through a sum, so a finite sum clears the tensor in one cheap pass
        # (a replay of 100 MB: 0.02 s against 0.4 s); a non-finite one may be an overflow
        if bool(torch.isfinite(t.sum())):
            continue
        bad = ~torch.isfinite(t)
        if bool(bad.any()):
            return f"{name} has {int(bad.sum())} NaN/inf of {t.numel()} values"
    return None


def read_versioned(
    path: str | Path,
    *,
    what: str,
    fmt: str,
    version: int,
    required: Iterable[str],
    error: type[Exception],
    unreadable_hint: str = "",
    format_hints: dict[str, str] | None = None,
    damaged_hint: str = "",
    check: Callable[[Path, dict], None] | None = None,
) -> dict:
    """Load ``path`` and check its checksum, header and tensors.

    Args:
        what: how messages name the file (``"checkpoint"``, ``"policy file"``).
        fmt: the expected ``"format"`` value; version: the expected ``"version"``.
        required: keys the dict must hold.
        error: the exception class raised.
        unreadable_hint: appended to the message of an unreadable file.
        format_hints: ``{found format: hint}`` appended when the file has another format.
        damaged_hint: appended to the message of a file whose checksum fails.
        check: the caller's checks of the loaded dict (raising ``error``), run before a file
            without a checksum is noted, so that a rejected file prints its error alone.
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{what} {path} does not exist")
    with open(path, "rb") as f:
        digests = _checksum(f, os.fstat(f.fileno()).st_size)
        if digests is not None and digests[0] and digests[0] != digests[1]:
            raise error(
                f"{what} {path} is damaged: its bytes do not match the SHA-256 checksum it was "
                "written with" + damaged_hint
            )
        f.seek(0)
        try:
            data = torch.load(f, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated zip, pickle of foreign objects, not a torch file
            first = str(e).splitlines()[0] if str(e) else ""
            raise error(
                f"{what} {path} is unreadable or truncated ({type(e).__name__}: {first})"
                + unreadable_hint
            ) from None
    if not isinstance(data, dict) or data.get("format") != fmt:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        kind = what.removesuffix(" file")
        raise error(
            f"{path} is not a uavmj {kind} (format {found!r}, expected {fmt!r})"
            + (format_hints or {}).get(found if isinstance(found, str) else "", "")
        )
    if digests is not None and not digests[0]:  # read by torch, but its end is not uavmj's
        raise error(
            f"{what} {path} is damaged: its last bytes are neither a uavmj checksum nor the end "
            "of a plain torch file" + damaged_hint
        )
    if data.get("version") != version:
        raise error(
            f"{what} {path} has version {data.get('version')!r}; this uavmj reads version {version}"
        )
    missing = [k for k in required if k not in data]
    if missing:
        raise error(f"{what} {path} lacks {', '.join(missing)}")
    bad = nonfinite(data)
    if bad is not None:
        raise error(f"{what} {path} holds non-finite numbers: {bad}")
    if check is not None:
        check(path, data)
    if digests is None:
        key = str(path.resolve())
        if key not in _NOTED:
            _NOTED.add(key)
            print(
                f"uavmj: note: {what} {path} has no checksum (written before uavmj stored "
                "one): damage to it cannot be detected",
                file=sys.stderr,
                flush=True,
            )
    return data
