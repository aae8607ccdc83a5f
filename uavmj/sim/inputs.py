"""Reading input files safely: regular files only, a size bound, strict UTF-8, JSON limits.

Every file a command reads as input (scenario files, TOML configs, run logs, result JSON) comes
through here, so that a FIFO, a device, a symlink loop or a binary file ends in one named error
instead of a hang, an unbounded read, a misleading "does not exist" or a traceback:

- :func:`check_regular_file` stats the path (following symlinks) *before* opening it and names
  what it is when it is not a regular file (a FIFO, a character device such as ``/dev/zero``, a
  directory, a symlink loop, a dangling symlink); :func:`open_input` then opens it with
  ``O_NONBLOCK`` (a FIFO swapped in between cannot block) and checks again on the open file;
- a size bound per kind of file (the constants beside each reader, docs/design.md §9.2):
  the whole file for configs and JSON, each line for JSON lines and CSV, and the line count;
- text is strict UTF-8 (a binary file is named as such, with the offset of the first bad byte);
- JSON: at most :data:`MAX_JSON_DEPTH` levels of nesting, no key twice in one object, and no
  integer longer than Python converts (4300 digits); a long but convertible integer reaches the
  field checks, which name the field and its range.

Each function takes ``error``, the exception class to raise (default :class:`InputFileError`),
so that a caller keeps its own error class (``ScenarioError``, ``ConfigError``,
``PolicyError``); the message always names ``what`` and the path.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import json
import os
import re
import stat
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = [
    "CSV_ROW_LIMIT",
    "MAX_JSON_DEPTH",
    "RESULT_FILE_LIMIT",
    "InputFileError",
    "check_regular_file",
    "decode_text",
    "iter_input_lines",
    "json_depth_exceeds",
    "load_json_file",
    "open_input",
    "parse_json",
    "read_csv_rows",
    "read_input_bytes",
    "read_input_text",
]

#: Deepest JSON nesting accepted. uavmj's own files nest at most 6 levels (a cross-play table:
#: tables -> model -> attacker -> defender -> field); Python's JSON parser gives up near 1000.
MAX_JSON_DEPTH = 64
#: Largest result JSON read (an evaluation, a cross-play table, a run's eval.json): 64 MiB,
#: about 70 times the largest result file uavmj writes (results/robustness.json, 0.9 MB).
RESULT_FILE_LIMIT = 64 << 20


class InputFileError(ValueError):
    """An input file is unusable: not a regular file, too large, not text, not valid JSON or
    not of the expected shape; the message names the file (exit 2 at the command line)."""


Error = type[Exception]


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _os_error(e: OSError, path: Path, what: str, error: Error) -> Exception:
    """The named error for an ``OSError`` of stat or open on ``path``."""
    if e.errno == errno.ENOENT:
        if os.path.islink(path):
            return error(f"{what} {path} is a symlink to {os.readlink(path)}, which does not exist")
        return error(f"{what} {path} does not exist")
    if e.errno == errno.ELOOP:
        return error(f"{what} {path} is a symlink loop (its links never reach a file)")
    if e.errno == errno.ENAMETOOLONG:
        return error(f"{what} {str(path)[:60]}...: the path is too long ({e.strerror})")
    if e.errno == errno.ENOTDIR:
        return error(f"{what} {path}: a part of the path is a file, not a folder")
    if e.errno in (errno.EACCES, errno.EPERM):
        return error(f"{what} {path} cannot be read (permission denied)")
    return error(f"{what} {path} cannot be read ({e.strerror or e})")


def check_regular_file(
    path: str | Path, what: str, error: Error = InputFileError
) -> os.stat_result:
    """``os.stat`` of ``path`` if it is a regular file (after symlinks), else ``error`` naming
    what it is; nothing is opened, so a FIFO cannot block."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise _os_error(e, path, what, error) from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} {path} is {_kind(st.st_mode)}, not a regular file")
    return st


def _size_text(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n} bytes"


def _too_large(what: str, path: Path, size: int | None, limit: int, error: Error) -> Exception:
    held = "more" if size is None else _size_text(size)
    return error(f"{what} {path} holds {held}; at most {_size_text(limit)} is read from a {what}")


@contextlib.contextmanager
def open_input(
    path: str | Path, what: str, limit: int | None, error: Error = InputFileError
) -> Iterator[IO[bytes]]:
    """Open a regular file for binary reading (:func:`check_regular_file`), refused if it holds
    more than ``limit`` bytes (None: no whole-file bound, for files read a line at a time)."""
    path = Path(path)
    st = check_regular_file(path, what, error)
    if limit is not None and st.st_size > limit:
        raise _too_large(what, path, st.st_size, limit, error)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise _os_error(e, path, what, error) from None
    with os.fdopen(fd, "rb") as f:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):  # replaced between the stat and the open
            raise error(f"{what} {path} is {_kind(mode)}, not a regular file")
        try:
            yield f
        except OSError as e:  # a read that fails: /proc/self/mem (EIO), a disk error
            raise error(f"{what} {path} cannot be read ({e.strerror or e})") from None


def read_input_bytes(
    path: str | Path, what: str, limit: int, error: Error = InputFileError
) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (:func:`open_input`)."""
    with open_input(path, what, limit, error) as f:
        data = f.read(limit + 1)
    if len(data) > limit:  # it grew after the stat
        raise _too_large(what, Path(path), None, limit, error)
    return data


def decode_text(data: bytes, where: str, error: Error = InputFileError) -> str:
    """``data`` as strict UTF-8; ``where`` (a file, ``file:line``) prefixes the error."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(
            f"{where} is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}): a "
            "binary file?"
        ) from None
    if "\x00" in text:
        raise error(f"{where} holds a NUL byte at offset {text.index(chr(0))}: a binary file?")
    return text


def read_input_text(path: str | Path, what: str, limit: int, error: Error = InputFileError) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes."""
    return decode_text(read_input_bytes(path, what, limit, error), f"{what} {path}", error)


def iter_input_lines(
    f: IO[bytes],
    where: str,
    line_limit: int,
    max_lines: int | None = None,
    error: Error = InputFileError,
) -> Iterator[tuple[int, str]]:
    """``(line number, text)`` of each line of ``f`` (from 1, the newline kept), each line read
    with a bound of ``line_limit`` bytes and decoded as strict UTF-8; more than ``max_lines``
    lines is an error. ``where`` names the file in errors."""
    lineno = 0
    while True:
        raw = f.readline(line_limit + 1)
        if not raw:
            return
        lineno += 1
        if len(raw) > line_limit:
            raise error(
                f"{where}:{lineno}: the line is longer than {_size_text(line_limit)}, the most "
                "a line may hold"
            )
        if max_lines is not None and lineno > max_lines:
            raise error(f"{where} has more than {max_lines:,} lines, the most allowed")
        yield lineno, decode_text(raw, f"{where}:{lineno}", error)


# ----------------------------------------------------------------------------- JSON
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_BRACKET = re.compile(r"[\[\]{}]")


def json_depth_exceeds(text: str, limit: int = MAX_JSON_DEPTH) -> bool:
    """Whether ``text`` nests brackets more than ``limit`` deep (strings left out); cheap when
    it holds few brackets."""
    if text.count("[") + text.count("{") <= limit:
        return False
    depth = 0
    for m in _BRACKET.finditer(_STRING.sub('""', text)):
        depth += 1 if m.group() in "[{" else -1
        if depth > limit:
            return True
    return False


def _unique_keys(where: str, error: Error):
    def hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in pairs:
            if key in out:
                raise error(f"{where}: key {key!r} appears twice in one object")
            out[key] = value
        return out

    return hook


def _int_parser(where: str, error: Error):
    most = sys.get_int_max_str_digits() or 4300

    def parse(text: str) -> int:
        digits = len(text.lstrip("-"))
        if digits > most:
            raise error(f"{where}: an integer of {digits} digits; no value can be that long")
        return int(text)

    return parse


def parse_json(text: str, where: str, error: Error = InputFileError) -> Any:
    """Parse JSON text with the limits of the module docstring; ``where`` (``file:line``)
    prefixes errors. NaN and Infinity parse (the field checks name them)."""
    return _parse(text, where, error, f"{where}: not valid JSON")


def _parse(text: str, where: str, error: Error, invalid: str) -> Any:
    if json_depth_exceeds(text):
        raise error(f"{where}: JSON nested more than {MAX_JSON_DEPTH} levels deep")
    try:
        return json.loads(
            text, object_pairs_hook=_unique_keys(where, error), parse_int=_int_parser(where, error)
        )
    except json.JSONDecodeError as e:
        at = f" at line {e.lineno}, column {e.colno}" if "\n" in text.rstrip("\n") else ""
        raise error(f"{invalid} ({e.msg}{at})") from None
    except RecursionError:
        raise error(f"{where}: JSON nested too deeply") from None


def load_json_file(
    path: str | Path,
    what: str,
    limit: int,
    error: Error = InputFileError,
    kind: type | None = dict,
) -> Any:
    """A JSON file of at most ``limit`` bytes (:func:`read_input_text`, :func:`parse_json`);
    with ``kind`` (default dict: a JSON object) its top level must be of that type."""
    where = f"{what} {path}"
    text = read_input_text(path, what, limit, error)
    data = _parse(text, where, error, f"{where} is not a JSON file")
    if kind is not None and not isinstance(data, kind):
        expected = "a JSON object" if kind is dict else f"a JSON {kind.__name__}"
        raise error(f"{where} holds a JSON {_json_type(data)}, but {expected} is expected")
    return data


def _json_type(v: Any) -> str:
    if isinstance(v, dict):
        return "object"
    if isinstance(v, list):
        return "array"
    if isinstance(v, str):
        return "string"
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    return "number"


# ----------------------------------------------------------------------------- CSV
#: Longest CSV row (line) accepted: 64 KiB, about 90 times the longest row uavmj logs (the
#: header of a team MADDPG run's episodes.csv, 724 bytes).
CSV_ROW_LIMIT = 64 << 10


def read_csv_rows(
    path: str | Path,
    what: str,
    max_rows: int | None = None,
    error: Error = InputFileError,
    row_limit: int = CSV_ROW_LIMIT,
    torn_tail: bool = False,
) -> Iterator[dict[str, str]]:
    """The rows of a CSV file with a header (``csv.DictReader``), streamed: each line at most
    ``row_limit`` bytes of UTF-8, at most ``max_rows`` rows after the header, each row with as
    many fields as the header. Memory is bounded by what the caller keeps.

    ``torn_tail``: a last line without its newline is left out: the row a writer was appending
    when it was killed (or is appending now: a log read while its run trains). uavmj's logs end
    every row with a newline, so only such a row lacks one."""
    where = f"{what} {path}"
    with open_input(path, what, None, error) as f:
        limit = None if max_rows is None else max_rows + 1
        lines = (
            text
            for _, text in iter_input_lines(f, where, row_limit, limit, error)
            if not torn_tail or text.endswith("\n")
        )
        reader = csv.DictReader(lines)
        try:
            for row in reader:
                header, extra = reader.fieldnames or [], row.get(None) or []
                missing = sum(row.get(k) is None for k in header)
                if missing or extra:
                    raise error(
                        f"{where}:{reader.line_num}: a row of {len(header) - missing + len(extra)}"
                        f" fields, but the header has {len(header)}"
                    )
                yield row
        except csv.Error as e:
            raise error(f"{where}:{reader.line_num}: not a CSV row ({e})") from None
