"""The team experiment's table and figure (:mod:`uavmj.experiments.team`, ``team.md`` and
``team.png``) from its ``team.json`` dict."""

from __future__ import annotations

from pathlib import Path

from uavmj.experiments.fmt import pct
from uavmj.experiments.report import points_text
from uavmj.experiments.team_kinds import ATTACKER_TEXT, ATTACKERS, KINDS, kind_text, row_id

__all__ = ["team_figure", "team_markdown"]


def team_markdown(result: dict) -> str:
    """The attacker's win rate per team (rows) and team size (columns), both attackers."""
    counts = result["counts"]
    by = {(r["kind"], r["count"], r["attacker"]): r for r in result["rows"]}
    missing = {x["id"] for x in result.get("not_trained", [])}
    lines = [
        f"Attacker's win rate against N defenders: mean over seeds {result['seeds']} "
        f"[Student-t 95% interval over seeds, cut to [0, 100]%; per-seed values and a "
        "percentile-bootstrap interval in team.json]; "
        f"{result['eval_episodes']} results layouts per "
        f"seed and cell (seed {result['results_seed']}); every run {result['episodes_per_run']} "
        "episodes, no selection; settings: the curriculum's"
        + (f", with {', '.join(result['overrides'])}" if result.get("overrides") else "")
        + ".",
        "",
        "| defenders | attacker | " + " | ".join(f"N = {n}" for n in counts) + " |",
        "|---|---|" + "---|" * len(counts),
    ]
    for kind in KINDS:
        for attacker in ATTACKERS:
            cells = []
            for n in counts:
                r = by.get((kind, n, attacker))
                if r is None:
                    cells.append("not trained yet" if row_id(kind, n, attacker) in missing else "-")
                    continue
                ci = r["ci95"]
                cells.append(
                    pct(r["mean"], 1)
                    + (f" [{pct(ci[0], 1)}, {pct(ci[1], 1)}]" if ci is not None else "")
                )
            if all(c == "-" for c in cells):
                continue
            who = "stage-3" if attacker == "stage3" else "retrained vs this team"
            text = kind_text(kind, result.get("algo", "ddpg"))
            lines.append(f"| {text} | {who} | " + " | ".join(cells) + " |")
    if result.get("paired"):
        lines += [
            "",
            "Paired by seed, the attacker's win rate in a minus b (points; below 0: team a holds "
            "better) [Student-t 95% interval over seeds] (seeds above / below / at 0):",
            "",
            "| a - b | difference | seeds |",
            "|---|---|---|",
        ]
        for d in result["paired"]:
            lines.append(
                f"| {d['description']} | {points_text(d)} | "
                f"{d['above']} / {d['below']} / {d['zero']} |"
            )
    if missing:
        runs = sorted({Path(r).name for x in result["not_trained"] for r in x["unfinished_runs"]})
        lines += ["", f"Not trained yet (runs unfinished in some seed): {', '.join(runs)}."]
    return "\n".join(lines) + "\n"


def team_figure(path: Path, result: dict) -> None:
    """The attacker's win rate against N defenders, a line per kind, both attackers."""
    # matplotlib loads slowly: only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after choosing the Agg backend

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, attacker in zip(axes, ATTACKERS, strict=True):
        for kind in KINDS:
            rows = [r for r in result["rows"] if r["kind"] == kind and r["attacker"] == attacker]
            if not rows:
                continue
            x = [r["count"] for r in rows]
            y = [100 * r["mean"] for r in rows]
            lo = [100 * (r["mean"] - r["ci95"][0]) if r["ci95"] else 0 for r in rows]
            hi = [100 * (r["ci95"][1] - r["mean"]) if r["ci95"] else 0 for r in rows]
            ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, label=kind)
        ax.set_title(f"vs the {ATTACKER_TEXT[attacker]} attacker")
        ax.set_xlabel("defenders N")
        ax.set_xticks(result["counts"])
    axes[0].set_ylabel("attacker win rate (%)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
