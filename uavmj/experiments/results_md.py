"""The results of ``uavmj reproduce`` as Markdown (``results.md``)."""

from __future__ import annotations

from uavmj.experiments.fmt import pct

__all__ = ["BLOCK_TITLES", "block_title", "ci_text", "results_markdown"]


def ci_text(row: dict) -> str:
    """A row's 95% interval in %: ``12.34, 56.78``."""
    lo, hi = row["ci95"]
    return f"{100 * lo:.2f}, {100 * hi:.2f}"


BLOCK_TITLES = {
    "paper": "The paper's recipe (Table 5, 1500 episodes a run, last actors; no fine-tuning)",
    "baseline": "Scripted pilots under the same protocol",
    "beyond": "Beyond the paper: fine-tuned with the pilot prior and best-actor selection",
}
#: the block of the paper's rows trained by another one-side algorithm: ``beyond_<algo>``
RECIPE_PREFIX = "beyond_"


def block_title(block: str) -> str:
    """The heading of a block: :data:`BLOCK_TITLES`, or that of ``beyond_<algo>``."""
    if block in BLOCK_TITLES or not block.startswith(RECIPE_PREFIX):
        return BLOCK_TITLES[block]
    name = block[len(RECIPE_PREFIX) :].upper()
    return (
        f"Beyond the paper: the {name} recipe (stages 1-3 trained by {name}, Table 5's shared "
        "numbers; the duel MADDPG's; last actors, no fine-tuning, no selection)"
    )


def _table_lines(title: str, rows: list[dict]) -> list[str]:
    lines = [f"### {title}", "",
             "| row | ours | 95% interval | bootstrap 95% | per seed | paper |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        per = " ".join(f"{100 * c['rate']:.1f}" for c in r["per_seed"])
        boot = r.get("ci95_bootstrap")
        boot_text = f"[{100 * boot[0]:.2f}, {100 * boot[1]:.2f}]" if boot else "-"
        lines.append(
            f"| {r['description']} | {pct(r['mean'])} | [{ci_text(r)}] ({r['ci_method']}) | "
            f"{boot_text} | {per} | {pct(r['paper'], scale=1)} |"
        )
    return lines + [""]


def _transfer_lines(t: dict | None) -> list[str]:
    if not t or t["win_rate_difference"]["mean"] is None:
        return []
    d = t["win_rate_difference"]
    ci = d["ci95"]
    whose = f"{t['algo'].upper()} recipe: t" if t.get("algo") else "T"
    lines = [
        f"{whose}ransfer minus non-transfer (stage-3 win rate, paired by seed, {len(t['seeds'])} "
        f"seeds): {100 * d['mean']:+.2f} points"
        + (f" [{100 * ci[0]:+.2f}, {100 * ci[1]:+.2f}] (Student t)" if ci else "")
        + (
            f", bootstrap [{100 * d['ci95_bootstrap'][0]:+.2f}, "
            f"{100 * d['ci95_bootstrap'][1]:+.2f}]"
            if d.get("ci95_bootstrap")
            else ""
        )
        + f"; transfer better on {t['transfer_better_seeds']} of {len(t['seeds'])} seeds, "
        f"worse on {t.get('transfer_worse_seeds', '-')}, tied on {t.get('tied_seeds', '-')}."
    ]
    e = t.get("episodes_to_threshold")
    if e:
        dd = e["difference"]
        lines.append("")
        lines.append(
            f"Training episodes to a {e['threshold']:.0%} success share over {e['window']} "
            f"episodes: reached by {e['reached']['stage3_transfer']} transfer and "
            f"{e['reached']['stage3_scratch']} non-transfer seeds"
            + (
                f"; transfer minus non-transfer over the {dd['n']} seeds that reached it "
                f"in both: {dd['mean']:+.0f} episodes"
                + (f" [{dd['ci95'][0]:+.0f}, {dd['ci95'][1]:+.0f}]" if dd["ci95"] else "")
                if dd["n"]
                else ""
            )
            + "."
        )
    return lines


def _paired_lines(paired: list[dict] | None) -> list[str]:
    if not paired:
        return []
    lines = ["", "| paired by seed (a - b) | mean | 95% interval (t) | bootstrap 95% | "
             "above / below / at 0 |", "|---|---|---|---|---|"]  # fmt: skip
    for p in paired:
        ci, boot = p["ci95"], p["ci95_bootstrap"]
        lines.append(
            f"| {p['description']} | {100 * p['mean']:+.2f} points | "
            + (f"[{100 * ci[0]:+.2f}, {100 * ci[1]:+.2f}]" if ci else "-")
            + " | "
            + (f"[{100 * boot[0]:+.2f}, {100 * boot[1]:+.2f}]" if boot else "-")
            + f" | {p['above']} / {p['below']} / {p['zero']} |"
        )
    return lines + [""]


def results_markdown(result: dict) -> str:
    """The results as Markdown: a table per block, then the transfer contrast, then the
    reading aid over the seeds that updated."""
    seeds = result["seeds"]
    lines = [
        f"{result['model']} model; every row evaluated on the same {result['episodes']:,} "
        f"results layouts (seed {result['results_seed']}) for each training seed "
        f"({', '.join(map(str, seeds))}){' (shipped policies)' if result['shipped'] else ''}. "
        "Mean over seeds with its 95% interval (see the interval column's method; a Student-t "
        "interval is cut to the rate's range [0, 100]%, and says so) and a percentile-bootstrap "
        "95% interval over seeds (10,000 resamples), which stays inside the seeds' range and "
        "suits seeds that split into learners and non-learners; per-seed values in "
        "results.json.",
        "",
    ]
    # another algorithm's recipe where the paper's would be: first, before the baselines
    recipes = [r["block"] for r in result["rows"] if r["block"] not in BLOCK_TITLES]
    for block in dict.fromkeys(["paper", *recipes, *BLOCK_TITLES]):
        rows = [r for r in result["rows"] if r["block"] == block]
        if rows:
            lines += _table_lines(block_title(block), rows)
    lines += _transfer_lines(result.get("transfer"))
    lines += _paired_lines(result.get("paired"))
    u = result.get("updated_seeds_only")
    if u:
        algo = result.get("algo")
        recipe = f"the {algo.upper()} recipe" if algo else "the paper's recipe"
        lines += [""] + _table_lines(
            f"Reading aid, not a protocol row: {recipe} over the {len(u['seeds'])} "
            f"seeds whose stage-1 run made any update (left out: seeds "
            f"{', '.join(map(str, u['left_out']))}; this conditions on the training log)",
            u["rows"],
        )
        lines += _transfer_lines(u.get("transfer"))
        lines += _paired_lines(u.get("paired"))
    return "\n".join(lines) + "\n"
