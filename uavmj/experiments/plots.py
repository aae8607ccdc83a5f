"""Figures like the paper: training curves (Figs. 6-8), outcomes (Fig. 12), cross-play (Fig. 13).

The library of ``uavmj plot`` (:mod:`uavmj.cli.plot`). Matplotlib with the Agg backend (no
display), imported when the first figure is drawn.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uavmj.agents.runlog import episode_rows, read_episode_log
from uavmj.sim.fields import shown
from uavmj.sim.inputs import RESULT_FILE_LIMIT, InputFileError, load_json_file
from uavmj.sim.outcomes import OUTCOMES

__all__ = [
    "plot_crossplay",
    "plot_curves",
    "plot_outcomes",
    "pyplot",
    "read_crossplay",
    "read_curve",
    "read_outcomes",
    "save_figure",
]


def pyplot():
    """``matplotlib.pyplot`` on the file-only Agg backend (no display needed)."""
    import matplotlib  # matplotlib: slow to import, only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: after choosing the Agg backend

    return plt


def save_figure(fig, out: str | Path, **savefig_kwargs) -> Path:
    """Lay out ``fig``, write it to ``out`` (folders made), close it; returns the path."""
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, **savefig_kwargs)
    pyplot().close(fig)
    return out


def read_curve(run_dir: str | Path, column: str = "mean100_return") -> dict[str, np.ndarray]:
    """Columns of a run's ``episodes.csv`` as float arrays (``episode``, ``column``, ``success``).

    Duel runs log one return column per side (``mean100_return_attacker`` ...); ``column``
    falls back to the first column that starts with it. A run directory that fine-tuned
    another run (``init_agent``) continues that run's curve
    (:func:`uavmj.agents.runlog.episode_rows`).
    """
    path = Path(run_dir)
    if path.is_dir():
        rows = episode_rows(path)
        path = path / "episodes.csv"
    else:
        if not os.path.lexists(path):
            raise FileNotFoundError(f"no episodes.csv at {path}")
        rows = list(read_episode_log(path))
    if rows and None in rows[-1].values():
        rows = rows[:-1]  # a row still being written by a running training
    if not rows:
        raise InputFileError(f"episode log {path} has no episodes")
    keys = [k for k in rows[0] if k is not None]
    col = column if column in keys else next((k for k in keys if k.startswith(column)), None)
    if col is None:
        raise InputFileError(
            f"episode log {path} has no column {column!r}; columns: {', '.join(keys)}"
        )
    if "episode" not in keys:
        raise InputFileError(f"episode log {path} has no column 'episode'")
    out = {"episode": _numbers(rows, "episode", path), "value": _numbers(rows, col, path)}
    if "success" in keys:
        out["success"] = _numbers(rows, "success", path)
    out["column"] = col
    # episodes where a fine-tuning run takes over (a chained log, see episode_rows)
    seg = [r.get("segment", "0") for r in rows]
    out["starts"] = [float(rows[i]["episode"]) for i in range(1, len(rows)) if seg[i] != seg[i - 1]]
    return out


def _numbers(rows: list[dict], key: str, path: Path) -> np.ndarray:
    """Column ``key`` of CSV ``rows`` as floats, or an error naming the file and the row."""
    try:
        return np.array([float(r[key]) for r in rows])
    except (TypeError, ValueError):
        for i, r in enumerate(rows):
            try:
                float(r[key])
            except (TypeError, ValueError):
                raise InputFileError(
                    f"episode log {path}: data row {i + 1}: {key} = {shown(r[key])} is not a number"
                ) from None
        raise


def read_outcomes(path: str | Path) -> dict:
    """An evaluation JSON (``uavmj eval --json``) for :func:`plot_outcomes`: a JSON object with
    ``episodes`` and ``outcomes`` (label -> count; a label left out counts 0)."""
    where = f"evaluation file {path}"
    r = load_json_file(path, "evaluation file", RESULT_FILE_LIMIT)
    if not _count(r.get("episodes")):
        raise InputFileError(f"{where}: episodes = {shown(r.get('episodes'))} must be a count")
    counts = r.get("outcomes")
    if not isinstance(counts, dict):
        raise InputFileError(f"{where}: outcomes must be an object of outcome counts")
    for label in OUTCOMES:
        if not _count(counts.get(label, 0)):
            raise InputFileError(
                f"{where}: outcomes.{label} = {shown(counts[label])} must be a count"
            )
    return {**r, "outcomes": {label: counts.get(label, 0) for label in OUTCOMES}}


def read_crossplay(path: str | Path) -> dict[str, dict]:
    """The tables of a cross-play JSON (``uavmj crossplay --json`` writes ``{"tables": {model:
    table}}``; one bare table reads as ``{"": table}``), each checked for
    :func:`plot_crossplay`."""
    where = f"cross-play file {path}"
    data = load_json_file(path, "cross-play file", RESULT_FILE_LIMIT)
    tables = data.get("tables", {"": data})
    if not isinstance(tables, dict) or not tables:
        raise InputFileError(f"{where}: tables must be an object of model -> table")
    for model, table in tables.items():
        _check_table(table, f"{where}: tables.{model}" if model else where)
    return tables


def _check_table(table: Any, where: str) -> None:
    if not isinstance(table, dict):
        raise InputFileError(f"{where} must be an object with attackers, defenders, cells")
    for key in ("attackers", "defenders"):
        names = table.get(key)
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise InputFileError(f"{where}: {key} must be a list of names")
    cells = table.get("cells")
    for a in table["attackers"]:
        for d in table["defenders"]:
            row = cells.get(a) if isinstance(cells, dict) else None
            cell = row.get(d) if isinstance(row, dict) else None
            if not isinstance(cell, dict):
                raise InputFileError(f"{where}: cells.{a}.{d} is missing")
            rate, ci = cell.get("attacker_win_rate"), cell.get("attacker_win_ci95")
            ok = _rate(rate) and isinstance(ci, list) and len(ci) == 2 and all(map(_rate, ci))
            if not ok:
                raise InputFileError(
                    f"{where}: cells.{a}.{d} needs attacker_win_rate and attacker_win_ci95 "
                    f"[lo, hi] in [0, 1]; it has {shown(rate)} and {shown(ci)}"
                )


def _count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _rate(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 1


def plot_curves(
    runs: Sequence[tuple[str, str | Path]],
    out: str | Path,
    *,
    column: str = "mean100_return",
    title: str | None = None,
) -> Path:
    """Mean of the last 100 episode returns against episode for each ``(label, run_dir)``,
    on one axes (e.g. transfer vs non-transfer, paper Fig. 8)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for label, run in runs:
        c = read_curve(run, column)
        (line,) = ax.plot(c["episode"], c["value"], label=label, lw=1.6)
        for x in c["starts"]:
            ax.axvline(x, color=line.get_color(), ls=":", lw=1.2)
            ax.annotate(
                "fine-tuning",
                (x, 0.02),
                xycoords=("data", "axes fraction"),
                xytext=(3, 0),
                textcoords="offset points",
                fontsize=8,
                color=line.get_color(),
            )
    ax.set_xlabel("episode")
    ax.set_ylabel("mean return of the last 100 episodes")
    ax.grid(alpha=0.3)
    ax.legend()
    if title:
        ax.set_title(title)
    return save_figure(fig, out)


def plot_outcomes(
    results: Sequence[tuple[str, dict]], out: str | Path, *, title: str | None = None
) -> Path:
    """Stacked outcome shares per evaluation (paper Fig. 12); ``results`` as ``(label, json)``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 0.9 + 0.6 * len(results)), dpi=120)
    colors = plt.get_cmap("tab10").colors
    labels = [label for label, _ in results]
    left = np.zeros(len(results))
    for i, outcome in enumerate(OUTCOMES):
        share = np.array([r["outcomes"][outcome] / max(r["episodes"], 1) for _, r in results])
        if not share.any():
            continue
        ax.barh(labels, share * 100, left=left * 100, color=colors[i % 10], label=outcome)
        for y, (s, x0) in enumerate(zip(share, left, strict=True)):
            if s > 0.06:
                ax.text(
                    (x0 + s / 2) * 100,
                    y,
                    f"{100 * s:.1f}%",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white",
                )
        left += share
    ax.set_xlim(0, 100)
    ax.set_xlabel("share of episodes (%)")
    ax.invert_yaxis()
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.25), ncol=4, fontsize=7)
    if title:
        ax.set_title(title)
    return save_figure(fig, out, bbox_inches="tight")


def plot_crossplay(table: dict, out: str | Path, *, title: str | None = None) -> Path:
    """Attacker win-rate matrix (rows attackers, columns defenders) with 95% intervals."""
    plt = pyplot()
    atts, defs = table["attackers"], table["defenders"]
    rate = np.array([[table["cells"][a][d]["attacker_win_rate"] for d in defs] for a in atts])
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(defs), 1.2 + 0.8 * len(atts)), dpi=120)
    im = ax.imshow(rate * 100, vmin=0, vmax=100, cmap="RdYlBu_r")
    for i, a in enumerate(atts):
        for j, d in enumerate(defs):
            cell = table["cells"][a][d]
            lo, hi = cell["attacker_win_ci95"]
            ax.text(
                j,
                i,
                f"{100 * rate[i, j]:.1f}%\n[{100 * lo:.1f}, {100 * hi:.1f}]",
                ha="center",
                va="center",
                fontsize=8,
            )
    ax.set_xticks(range(len(defs)), defs, rotation=20, ha="right")
    ax.set_yticks(range(len(atts)), atts)
    ax.set_xlabel("defender")
    ax.set_ylabel("attacker")
    fig.colorbar(im, ax=ax, label="attacker win rate (%)")
    ax.set_title(title or f"attacker win rate, {table.get('episodes', '?')} episodes per cell")
    return save_figure(fig, out)
