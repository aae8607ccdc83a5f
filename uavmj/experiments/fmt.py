"""Number formatting shared by the experiments' tables and logs."""

from __future__ import annotations

import math

__all__ = ["pct"]


def pct(x: float | None, digits: int = 2, scale: float = 100.0) -> str:
    """``x`` (a share; with ``scale=1`` already in %) as ``12.34%``; None or NaN -> ``-``."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{scale * x:.{digits}f}%"
