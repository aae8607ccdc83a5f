"""Config fields with allowed ranges and docstrings, validated on construction."""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import field
from typing import Any

__all__ = ["ConfigError", "Validated", "decimal_int", "range_text", "ranged", "shown"]

#: an integer as TOML writes one in decimal: ASCII digits, a sign, ``_`` between digits
_DECIMAL = re.compile(r"[+-]?[0-9](?:_?[0-9])*", re.ASCII)


def decimal_int(text: str) -> int:
    """``text`` (surrounding blanks dropped) as an integer written in decimal as TOML writes
    one (``-0``, ``1_000``), else ValueError: no ``0x10``, ``1e3`` or non-ASCII digits, which
    Python's ``int`` would take or refuse differently than a config file does."""
    text = str(text).strip()
    if not _DECIMAL.fullmatch(text):
        raise ValueError(f"{text!r} is not a decimal integer")
    return int(text)


class ConfigError(ValueError):
    """A config value, key or file is invalid; the message names the dotted key."""


def ranged(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    doc: str = "",
    choices: tuple | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Any:
    """A dataclass field with its allowed range (inclusive unless ``*_open``) and a docstring."""
    meta = {
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "doc": doc,
        "choices": choices,
    }
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


def range_text(meta: dict) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    left = "(" if meta["lo_open"] else "["
    right = ")" if meta["hi_open"] else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}"


def shown(value: Any) -> str:
    """``repr(value)`` for a message, but an integer of more than 20 digits or a string of more
    than 60 characters as its start and its length (a 400-digit value would fill the
    terminal)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**20:
        text = str(value)
        return f"{text[:8]}... (an integer of {len(text.lstrip('-'))} digits)"
    if isinstance(value, str) and len(value) > 60:
        return f"{value[:40]!r}... ({len(value)} characters)"
    return repr(value)


def _check_scalar(key: str, value: Any, meta: dict, kind: type) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {shown(value)} must be true or false")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {shown(value)} must be a string, {range_text(meta)}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{key} = {shown(value)} is not allowed: {range_text(meta)}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key} = {shown(value)} must be a number in {range_text(meta)}")
    if kind is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise ConfigError(
                    f"{key} = {shown(value)} must be an integer in {range_text(meta)}"
                )
            value = int(value)
    else:
        try:
            value = float(value)
        except OverflowError:  # an integer beyond any float
            raise ConfigError(
                f"{key} = {shown(value)} is out of range: allowed {range_text(meta)}"
            ) from None
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key} = {shown(value)} must be finite, in {range_text(meta)}")
    lo, hi = meta["lo"], meta["hi"]
    bad = (lo is not None and (value < lo or (meta["lo_open"] and value == lo))) or (
        hi is not None and (value > hi or (meta["hi_open"] and value == hi))
    )
    if bad:
        raise ConfigError(f"{key} = {shown(value)} is out of range: allowed {range_text(meta)}")
    return value


class Validated:
    """Mixin: validates and normalises every field against its metadata after construction."""

    _prefix: str = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            key = f"{self._prefix}{f.name}" if self._prefix else f.name
            value = getattr(self, f.name)
            meta = f.metadata
            if not meta:
                continue
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            if isinstance(default, tuple):
                if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
                    raise ConfigError(f"{key} = {value!r} must be a list of numbers")
                kind = type(default[0]) if default else float
                checked = tuple(
                    _check_scalar(f"{key}[{i}]", v, meta, kind) for i, v in enumerate(value)
                )
                if not checked:
                    raise ConfigError(f"{key} must not be empty")
                object.__setattr__(self, f.name, checked)
            else:
                object.__setattr__(self, f.name, _check_scalar(key, value, meta, type(default)))
        self._check_relations()

    def _check_relations(self) -> None:
        """Cross-field checks; subclasses override."""
