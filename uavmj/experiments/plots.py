"""Figures like the paper: training curves (Figs. 6-8), outcomes (Fig. 12), cross-play (Fig. 13).

The library of ``uavmj plot`` (:mod:`uavmj.cli.plot`). Matplotlib with the Agg backend (no
display), imported when the first figure is drawn.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from uavmj.agents.runlog import episode_rows
from uavmj.sim.outcomes import OUTCOMES

__all__ = [
    "plot_crossplay",
    "plot_curves",
    "plot_outcomes",
    "pyplot",
    "read_curve",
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
        if not path.is_file():
            raise FileNotFoundError(f"no episodes.csv at {path}")
        with path.open() as f:
            rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} has no episodes")
    keys = rows[0].keys()
    col = column if column in keys else next((k for k in keys if k.startswith(column)), None)
    if col is None:
        raise ValueError(f"{path} has no column {column!r}; columns: {', '.join(keys)}")
    out = {
        "episode": np.array([float(r["episode"]) for r in rows]),
        "value": np.array([float(r[col]) for r in rows]),
    }
    if "success" in keys:
        out["success"] = np.array([float(r["success"]) for r in rows])
    out["column"] = col
    # episodes where a fine-tuning run takes over (a chained log, see episode_rows)
    seg = [r.get("segment", "0") for r in rows]
    out["starts"] = [float(rows[i]["episode"]) for i in range(1, len(rows)) if seg[i] != seg[i - 1]]
    return out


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
