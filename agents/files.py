"""Reading the torch files uavmj writes (checkpoints, policy exports): one checked header.

Both are ``torch.save`` dicts with ``"format"`` and ``"version"`` keys, read with
``weights_only=True``; a file that is missing, truncated, foreign, of another version or short
of a key raises the caller's error class with a message naming the file and what is wrong.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import torch

__all__ = ["read_versioned"]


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
) -> dict:
    """Load ``path`` and check its header.

    Args:
        what: how messages name the file (``"checkpoint"``, ``"policy file"``).
        fmt: the expected ``"format"`` value; version: the expected ``"version"``.
        required: keys the dict must hold.
        error: the exception class raised.
        unreadable_hint: appended to the message of an unreadable file.
        format_hints: ``{found format: hint}`` appended when the file has another format.
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{what} {path} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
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
            + (format_hints or {}).get(found, "")
        )
    if data.get("version") != version:
        raise error(
            f"{what} {path} has version {data.get('version')!r}; this uavmj reads version {version}"
        )
    missing = [k for k in required if k not in data]
    if missing:
        raise error(f"{what} {path} lacks {', '.join(missing)}")
    return data
