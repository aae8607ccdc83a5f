"""Per arm, means and 95% intervals over the seeds of a sweep (``uavmj report``,
:mod:`uavmj.cli.report`).

Example::

    uavmj report sweeps/paper10 --threshold 0.9

For each arm (a curriculum run: ``stage1``, ``stage2``, ``stage3_transfer``, ...) and each seed
folder ``SWEEP/seed_<s>/<arm>/`` it reads ``episodes.csv`` (and ``eval.json`` if present) and
reports over the seeds:

- **final success**: the share of successes in the last ``--window`` (100) training episodes;
- **episodes to threshold**: the first episode count ``n >= window`` at which the share of
  successes in episodes ``n - window + 1 .. n`` reaches ``--threshold`` (0.9); seeds that never
  reach it are counted apart ("reached k/n") and left out of the mean;
- **eval win rate** (from ``eval.json``): the learner's Monte Carlo win rate (the defender's for
  ``stage2``, the attacker's otherwise; MADDPG: the attacker's);

each as the mean over seeds with a two-sided 95% Student-t interval
``mean +- t(0.975, n - 1) s / sqrt(n)`` (none for one seed). The transfer contrast
``stage3_transfer - stage3_scratch`` is paired by seed. Training curves (``curves_<stage>.png``):
the mean over seeds of the logged mean-of-last-100 return and success rate against episode, with
the 95% t-band, one figure per stage, transfer and non-transfer on the same axes.

:func:`write_report` writes ``report.md``, ``report.json`` and the PNGs into a folder (default:
the sweep folder).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from uavmj.agents.curriculum import CURRICULUM, RUN_NAMES
from uavmj.agents.runlog import read_episode_log, read_run_info
from uavmj.experiments import fmt
from uavmj.experiments.plots import pyplot, save_figure
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.fields import shown
from uavmj.sim.inputs import RESULT_FILE_LIMIT, InputFileError, load_json_file
from uavmj.tasks.stages import STAGES


class ReportError(ValueError):
    """The report cannot be made as asked (the message says why)."""


__all__ = [
    "ReportError",
    "bootstrap_ci",
    "build_report",
    "episodes_to_threshold",
    "final_rate",
    "mean_ci",
    "read_sweep",
    "t_method",
    "write_report",
]

SEED_DIR = re.compile(r"^seed_(\d+)$")
TRANSFER_PAIR = ("stage3_transfer", "stage3_scratch")


# ----------------------------------------------------------------------------- statistics
def t_quantile(p: float, df: int) -> float:
    """The ``p`` quantile of Student's t with ``df`` degrees of freedom."""
    from scipy.stats import t  # scipy: slow to import (about 0.9 s), only for intervals

    return float(t.ppf(p, df))


def mean_ci(values, level: float = 0.95, bounds: tuple[float, float] | None = None) -> dict:
    """``{"n", "mean", "std", "ci95": [lo, hi] or None, "clipped", "values"}`` of finite
    ``values``.

    The interval is Student's t: ``mean +- t((1 + level) / 2, n - 1) * std / sqrt(n)`` with the
    sample standard deviation (``ddof=1``); None when fewer than two values. ``bounds``: the
    range the mean cannot leave (``(0, 1)`` for a rate); the interval is cut to it (its coverage
    can only grow) and ``clipped`` says whether that changed it.
    """
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    n = len(vals)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci95": None, "clipped": False, "values": []}
    arr = np.asarray(vals)
    mean = float(arr.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "std": None, "ci95": None, "clipped": False, "values": vals}
    std = float(arr.std(ddof=1))
    half = t_quantile((1 + level) / 2, n - 1) * std / math.sqrt(n)
    lo, hi = mean - half, mean + half
    clipped = False
    if bounds is not None:
        clipped = lo < bounds[0] or hi > bounds[1]
        lo, hi = max(lo, float(bounds[0])), min(hi, float(bounds[1]))
    return {"n": n, "mean": mean, "std": std, "ci95": [lo, hi], "clipped": clipped, "values": vals}


def t_method(stat: dict) -> str:
    """How :func:`mean_ci` made ``stat``'s interval, in words (a rate's, cut to [0, 100]%)."""
    return f"Student t over {stat['n']} seeds" + (", cut to [0, 100]%" if stat["clipped"] else "")


def points_text(d: dict) -> str:
    """A difference of rates (:func:`mean_ci`'s dict) in points with its interval:
    ``+1.2 [-0.3, +2.7]``, the interval left out when there is none."""
    text = f"{100 * d['mean']:+.1f}"
    if d["ci95"] is not None:
        text += f" [{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}]"
    return text


def bootstrap_ci(
    values, level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> list[float] | None:
    """Percentile-bootstrap interval of the mean of finite ``values``: the ``(1 -+ level) / 2``
    quantiles of the means of ``resamples`` resamples with replacement (NumPy generator
    ``seed``, so it is reproducible); None when fewer than two values. It stays inside the
    values' range, so it suits skewed or two-peaked seeds (a seed that never learns)."""
    arr = np.asarray([float(v) for v in values if v is not None and math.isfinite(float(v))])
    if len(arr) < 2:
        return None
    rng = np.random.default_rng(seed)
    means = arr[rng.integers(0, len(arr), size=(resamples, len(arr)))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return [float(lo), float(hi)]


def pooled_outcomes(cells: list[dict]) -> dict[str, int]:
    """The outcome counts of evaluation cells (``{"outcomes": {label: count}}``), summed."""
    pooled: dict[str, int] = {}
    for c in cells:
        for k, v in c["outcomes"].items():
            pooled[k] = pooled.get(k, 0) + int(v)
    return pooled


def seed_row_stats(cells: list[dict]) -> dict:
    """The over-seeds part of a results row, from its per-seed cells (each with ``rate`` in
    [0, 1] and ``outcomes``): ``mean``, ``std``, ``ci95`` (Student t, cut to [0, 1]; None for
    one seed), ``ci_method``, ``ci95_bootstrap`` (None for one seed) and the pooled
    ``outcomes``. The one definition of these fields for reproduce's, team's and defence's
    rows."""
    rates = [c["rate"] for c in cells]
    stat = mean_ci(rates, bounds=(0, 1))
    return {
        "mean": stat["mean"],
        "std": stat["std"],
        "ci95": stat["ci95"],
        "ci_method": t_method(stat) if stat["ci95"] is not None else None,
        "ci95_bootstrap": bootstrap_ci(rates),
        "outcomes": pooled_outcomes(cells),
    }


def final_rate(successes, window: int = 100) -> float | None:
    """Share of successes among the last ``window`` episodes (all of them if fewer)."""
    s = list(successes)[-window:]
    return float(np.mean(s)) if s else None


def episodes_to_threshold(successes, threshold: float = 0.9, window: int = 100) -> int | None:
    """The first episode count ``n >= window`` whose last ``window`` episodes have a success
    share ``>= threshold``; None if never."""
    s = np.asarray(list(successes), dtype=float)
    if len(s) < window:
        return None
    c = np.concatenate([[0.0], np.cumsum(s)])
    shares = (c[window:] - c[:-window]) / window  # shares[i]: episodes i+1 .. i+window
    hit = np.flatnonzero(shares >= threshold - 1e-12)
    return int(hit[0] + window) if hit.size else None


# ----------------------------------------------------------------------------- reading
def _truthy(x: str) -> bool:
    return str(x).strip().lower() in ("true", "1", "1.0", "yes")


def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def read_run(run_dir: Path) -> dict | None:
    """One run folder's episodes (successes, curve columns), run.json and eval.json; a file
    that is not what it should be raises :class:`~uavmj.sim.inputs.InputFileError` naming
    it."""
    log = run_dir / "episodes.csv"
    if not os.path.lexists(log):
        return None
    rows = [r for r in read_episode_log(log) if (r.get("episode") or "").strip().isdigit()]
    rows.sort(key=lambda r: int(r["episode"]))
    info_file = run_dir / "run.json"
    info = read_run_info(info_file) if os.path.lexists(info_file) else {}
    for key in ("stage", "status"):
        if not isinstance(info.get(key, ""), str):
            raise InputFileError(f"run file {info_file}: {key} = {shown(info[key])} is not a name")
    cols = rows[0].keys() if rows else []
    curves = {}
    for c in cols:
        if c == "mean100_return":
            curves["return"] = [_float(r[c]) for r in rows]
        elif c and c.startswith("mean100_"):
            curves[f"return_{c[len('mean100_') :]}"] = [_float(r[c]) for r in rows]
    if "success100" in cols:
        curves["success"] = [_float(r["success100"]) for r in rows]
    ev = None
    eval_file = run_dir / "eval.json"
    if os.path.lexists(eval_file):
        ev = load_json_file(eval_file, "evaluation file", RESULT_FILE_LIMIT)
        _check_eval(ev, eval_file)
    return {
        "successes": [_truthy(r.get("success", "")) for r in rows],
        "curves": curves,
        "info": info,
        "eval": ev,
    }


def _check_eval(ev: dict, path: Path) -> None:
    """The fields of an ``eval.json`` the report reads: win rates in [0, 1], an episode
    count."""
    for key, value in ev.items():
        if not key.endswith("_win_rate"):
            continue
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not ok or not 0 <= value <= 1:
            raise InputFileError(
                f"evaluation file {path}: {key} = {shown(value)} must be in [0, 1]"
            )
    n = ev.get("episodes")
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 0):
        raise InputFileError(f"evaluation file {path}: episodes = {shown(n)} must be a count >= 0")


def read_sweep(folder: Path) -> dict[str, dict[int, dict]]:
    """``{arm: {seed: read_run(...)}}`` of every ``seed_<s>/<arm>/episodes.csv`` in ``folder``."""
    folder = Path(folder)
    arms: dict[str, dict[int, dict]] = {}
    for seed_dir in sorted(folder.iterdir()) if folder.is_dir() else []:
        m = SEED_DIR.match(seed_dir.name)
        if not m or not seed_dir.is_dir():
            continue
        for run_dir in sorted(seed_dir.iterdir()):
            data = read_run(run_dir) if run_dir.is_dir() else None
            if data is not None and data["successes"]:
                arms.setdefault(run_dir.name, {})[int(m.group(1))] = data
    order = {n: i for i, n in enumerate(RUN_NAMES)}
    return {
        a: dict(sorted(arms[a].items()))
        for a in sorted(arms, key=lambda a: (order.get(a, len(order)), a))
    }


def _stage_of(arm: str, runs: dict[int, dict]) -> str:
    for r in runs.values():
        if r["info"].get("stage"):
            return r["info"]["stage"]
    return next((s.stage for s in CURRICULUM if s.name == arm), "?")


def _eval_rate(stage: str, ev: dict | None) -> float | None:
    if not ev:
        return None
    if stage not in STAGES:
        return None
    return ev.get(f"{STAGES[stage].judged_side}_win_rate")


# ----------------------------------------------------------------------------- the report
def build_report(folder: Path, *, threshold: float = 0.9, window: int = 100) -> dict:
    """The report's data (see the module docstring)."""
    if not 0 < threshold <= 1:
        raise ReportError(f"threshold = {threshold} must be in (0, 1]")
    if window < 1:
        raise ReportError(f"window = {window} must be >= 1")
    arms = read_sweep(folder)
    if not arms:
        raise FileNotFoundError(f"{folder} holds no seed_<s>/<run>/episodes.csv")
    out: dict = {
        "sweep": str(folder),
        "threshold": threshold,
        "window": window,
        "arms": {},
        "contrasts": {},
    }
    per_seed: dict[str, dict[int, dict]] = {}
    for arm, runs in arms.items():
        stage = _stage_of(arm, runs)
        rows = {}
        for seed, r in runs.items():
            rows[seed] = {
                "episodes": len(r["successes"]),
                "final_success": final_rate(r["successes"], window),
                "episodes_to_threshold": episodes_to_threshold(r["successes"], threshold, window),
                "eval_win_rate": _eval_rate(stage, r["eval"]),
                "eval_episodes": (r["eval"] or {}).get("episodes"),
                "status": r["info"].get("status"),
            }
        per_seed[arm] = rows
        ett = [v["episodes_to_threshold"] for v in rows.values()]
        evals = [v["eval_win_rate"] for v in rows.values() if v["eval_win_rate"] is not None]
        out["arms"][arm] = {
            "stage": stage,
            "seeds": sorted(rows),
            "episodes": sorted({v["episodes"] for v in rows.values()}),
            "final_success": mean_ci((v["final_success"] for v in rows.values()), bounds=(0, 1)),
            "episodes_to_threshold": {
                **mean_ci(ett),
                "reached": sum(x is not None for x in ett),
                "of": len(ett),
            },
            "eval_win_rate": mean_ci(evals, bounds=(0, 1)) if evals else None,
            "eval_side": STAGES[stage].judged_side if stage in STAGES else None,
            "eval_episodes": sorted(
                {v["eval_episodes"] for v in rows.values() if v["eval_episodes"]}
            ),
            "per_seed": {str(s): v for s, v in rows.items()},
        }
    a, b = TRANSFER_PAIR
    if a in per_seed and b in per_seed:
        common = sorted(set(per_seed[a]) & set(per_seed[b]))
        contrast = {"seeds": common}
        for key in ("final_success", "episodes_to_threshold", "eval_win_rate"):
            diffs = [
                per_seed[a][s][key] - per_seed[b][s][key]
                for s in common
                if per_seed[a][s][key] is not None and per_seed[b][s][key] is not None
            ]
            contrast[key] = mean_ci(diffs) if diffs else None
        out["contrasts"][f"{a} - {b}"] = contrast
    return out


def _fmt(stat: dict | None, *, pct: bool, floor: float | None = None) -> str:
    """``mean [lo, hi]``; rate intervals are shown clipped to [0, 100]% and episode counts to
    ``floor`` and above (``report.json`` keeps the raw t-interval)."""
    if not stat or stat.get("mean") is None:
        return "-"

    def f(x: float) -> str:
        return fmt.pct(x, 1) if pct else f"{x:.0f}"

    def g(x: float) -> str:
        return f"{100 * x:.1f}" if pct else f"{x:.0f}"

    if stat.get("ci95") is None:
        return f"{f(stat['mean'])} (n={stat['n']})"
    lo, hi = stat["ci95"]
    if pct:
        lo, hi = max(lo, 0.0), min(hi, 1.0)
    elif floor is not None:
        lo = max(lo, floor)
    return f"{f(stat['mean'])} [{g(lo)}, {g(hi)}]"


def _fmt_diff(stat: dict | None, *, pct: bool) -> str:
    if not stat or stat.get("mean") is None:
        return "-"
    scale, unit = (100, " pp") if pct else (1, "")
    m = scale * stat["mean"]
    if stat.get("ci95") is None:
        return f"{m:+.1f}{unit} (n={stat['n']})"
    lo, hi = (scale * x for x in stat["ci95"])
    if pct:  # a difference of two rates lies in [-100, 100] pp
        lo, hi = max(lo, -100.0), min(hi, 100.0)
    return f"{m:+.1f}{unit} [{lo:+.1f}, {hi:+.1f}] (n={stat['n']})"


def markdown(rep: dict) -> str:
    """The report as a markdown table (and the paired transfer contrast)."""
    thr, w = rep["threshold"], rep["window"]
    lines = [
        f"Sweep `{rep['sweep']}`: mean over seeds [95% t-interval]; success is the share in "
        f"the last {w} training episodes; episodes to {thr:.0%} is the first episode at which "
        f"the last {w} episodes reach {thr:.0%} success (mean over the seeds that reached it). "
        "Intervals of rates are shown clipped to [0, 100]% (report.json keeps them raw).",
        "",
        f"| arm | stage | seeds | episodes | final success (last {w}) | "
        f"episodes to {thr:.0%} | reached | eval win rate |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for arm, a in rep["arms"].items():
        ett = a["episodes_to_threshold"]
        ev = _fmt(a["eval_win_rate"], pct=True)
        if a["eval_win_rate"]:
            ev += f" ({a['eval_side']}, {'/'.join(map(str, a['eval_episodes']))} ep.)"
        eps = "/".join(map(str, a["episodes"]))
        lines.append(
            f"| {arm} | {a['stage']} | {len(a['seeds'])} | {eps} | "
            f"{_fmt(a['final_success'], pct=True)} | {_fmt(ett, pct=False, floor=w)} | "
            f"{ett['reached']}/{ett['of']} | {ev} |"
        )
    for name, c in rep["contrasts"].items():
        lines += [
            "",
            f"Paired by seed, `{name}` (seeds {', '.join(map(str, c['seeds']))}): final success "
            f"{_fmt_diff(c['final_success'], pct=True)}; episodes to {thr:.0%} "
            f"{_fmt_diff(c['episodes_to_threshold'], pct=False)}; eval win rate "
            f"{_fmt_diff(c['eval_win_rate'], pct=True)}.",
        ]
    return "\n".join(lines) + "\n"


def plot_curves(folder: Path, out_dir: Path) -> list[Path]:
    """One PNG per stage: mean over seeds of each arm's curves with a 95% t-band."""
    plt = pyplot()

    arms = read_sweep(folder)
    by_stage: dict[str, list[str]] = {}
    for arm, runs in arms.items():
        by_stage.setdefault(_stage_of(arm, runs), []).append(arm)
    written = []
    for stage, names in by_stage.items():
        fig, (ax_r, ax_s) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
        for arm in names:
            runs = arms[arm]
            keys = sorted({k for r in runs.values() for k in r["curves"]})
            for key in keys:
                seqs = [r["curves"][key] for r in runs.values() if key in r["curves"]]
                length = min(len(s) for s in seqs)
                y = np.asarray([s[:length] for s in seqs], dtype=float)
                x = np.arange(1, length + 1)
                if key in ("return", "success"):
                    label = arm
                    if key == "success" and stage in STAGES and STAGES[stage].learner is None:
                        label += " (attacker wins)"
                else:
                    label = f"{arm} ({key.split('_', 1)[1]})"
                ax = ax_s if key == "success" else ax_r
                m = y.mean(axis=0)
                (line,) = ax.plot(x, m, label=f"{label}, {len(seqs)} seeds", lw=1.4)
                if len(seqs) > 1:
                    half = (
                        t_quantile(0.975, len(seqs) - 1)
                        * y.std(axis=0, ddof=1)
                        / math.sqrt(len(seqs))
                    )
                    ax.fill_between(x, m - half, m + half, color=line.get_color(), alpha=0.2, lw=0)
        ax_r.set_ylabel("mean return of the last 100 episodes")
        ax_s.set_ylabel("success rate of the last 100")
        ax_s.set_xlabel("episode")
        ax_s.set_ylim(-0.02, 1.02)
        ax_r.set_title(f"{stage}: mean over seeds, band 95% t-interval")
        for ax in (ax_r, ax_s):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best")
        written.append(save_figure(fig, Path(out_dir) / f"curves_{stage}.png", dpi=110))
    return written


def write_report(
    folder: Path,
    out_dir: Path | None = None,
    *,
    threshold: float = 0.9,
    window: int = 100,
    plots: bool = True,
) -> dict:
    """Build the report and write ``report.md``, ``report.json`` and the curves; returns it."""
    folder = Path(folder)
    out_dir = Path(out_dir) if out_dir is not None else folder
    rep = build_report(folder, threshold=threshold, window=window)
    rep["figures"] = [str(p) for p in plot_curves(folder, out_dir)] if plots else []
    md = markdown(rep)
    if rep["figures"]:
        md += "\n" + "\n".join(f"![{Path(p).stem}]({Path(p).name})" for p in rep["figures"]) + "\n"
    rep["markdown"] = md
    atomic_write_text(out_dir / "report.md", md)
    atomic_write_json(out_dir / "report.json", rep)
    return rep
