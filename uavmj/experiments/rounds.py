"""The round x round matrix of alternating rounds (``uavmj curriculum --rounds R``, then
``uavmj rounds``, :mod:`uavmj.cli.rounds`).

Round ``i``'s policy (:func:`uavmj.agents.curriculum.round_name`: the attacker in odd rounds,
the defender in even ones) is flown against every round ``j`` of the other side, for every seed,
on the results layouts of ``uavmj reproduce``; cell ``(i, j)`` is round ``i``'s win rate (its
own side's), mean over seeds with its interval. ``j = i - 1`` is the opponent round ``i`` trained
against; ``j < i - 1`` are earlier opponents, ``j > i`` later ones. A pair whose attacker is
round 1 (the stage-1 attacker, which never saw a defender) flies in ``stage2`` (its lidar blind
to the defender, as in its own training and in stage 2); every other pair in ``stage3`` (the
attacker's lidar sees the defender, as in rounds 3 and later).

What the matrix answers: **improving** if each round beats its own opponent and also the earlier
ones; **cycling** if a round beats its own opponent but loses to (does worse than the same side's
earlier rounds against) an earlier opponent; **converging** if the rates against the own opponent
settle and later rounds hardly differ from one another.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uavmj.agents.curriculum import round_name, round_side
from uavmj.experiments.plots import pyplot, save_figure
from uavmj.experiments.protocol import Row
from uavmj.experiments.report import points_text
from uavmj.experiments.reproduce import Source, evaluate_rows, paired_difference
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.locks import holds_folder

__all__ = ["matrix_rows", "round_matrix"]


def _pair_row(i: int, j: int, pool: bool = False) -> Row:
    """Round ``i``'s policy against round ``j``'s (``round_side(i) != round_side(j)``)."""
    att, dfd = (i, j) if round_side(i) == "attacker" else (j, i)
    return Row(
        id=f"round{i}_vs_round{j}",
        block="rounds",
        description=f"round {i} ({round_side(i)}) against round {j} ({round_side(j)})",
        stage="stage2" if att == 1 else "stage3",
        attacker=f"run:{round_name(att, pool)}",
        defender=f"run:{round_name(dfd, pool)}",
        side=round_side(i),
        paper=None,
    )


def matrix_rows(rounds: int, pool: bool = False) -> list[Row]:
    """Every (round, other-side round) pair of ``rounds`` rounds as a :class:`Row` (the rounds
    trained against pools with ``pool``)."""
    return [
        _pair_row(i, j, pool)
        for i in range(1, rounds + 1)
        for j in range(1, rounds + 1)
        if round_side(i) != round_side(j)
    ]


@holds_folder("out")
def round_matrix(
    out: Path,
    *,
    runs: Path,
    rounds: int,
    episodes: int = 2000,
    progress: bool = True,
    pool: bool = False,
) -> dict:
    """Evaluate the matrix for every seed of ``runs``; writes ``out/rounds.json``,
    ``out/rounds.md`` and ``out/rounds.png`` (the mean matrix). ``pool``: the rounds trained
    against pools (``uavmj curriculum --pool``)."""
    out = Path(out)
    src = Source(Path(runs))
    rows = matrix_rows(rounds, pool)
    tag = "rounds_pool" if pool else "rounds"
    table = evaluate_rows(rows, src, out, episodes=episodes, tag=tag, progress=progress, desc=tag)
    mean = np.full((rounds, rounds), np.nan)
    for i in range(1, rounds + 1):
        for j in range(1, rounds + 1):
            if round_side(i) != round_side(j):
                mean[i - 1, j - 1] = table[f"round{i}_vs_round{j}"]["mean"]
    own = [table[f"round{i}_vs_round{i - 1}"] for i in range(2, rounds + 1)]
    # round i against round i - 2 (the same side's previous round), opponent by opponent
    later = [
        {"round": i, "earlier": i - 2, "opponent": j,
         **paired_difference(table[f"round{i}_vs_round{j}"], table[f"round{i - 2}_vs_round{j}"])}
        for i in range(3, rounds + 1)
        for j in range(1, rounds + 1)
        if round_side(j) != round_side(i)
    ]  # fmt: skip
    result = {
        "rounds": rounds,
        "episodes": episodes,
        "seeds": list(src.seeds),
        "runs": [round_name(r, pool) for r in range(1, rounds + 1)],
        "pool": pool,
        "cells": list(table.values()),
        "mean": mean.tolist(),
        "against_own_opponent": [
            {"round": i, "mean": r["mean"], "ci95": r["ci95"]} for i, r in enumerate(own, 2)
        ],
        "later_minus_earlier": later,
    }
    atomic_write_json(out / "rounds.json", result)
    atomic_write_text(out / "rounds.md", _markdown(result, table))
    _figure(out / "rounds.png", mean, len(src.seeds))
    return result


def _markdown(result: dict, table: dict[str, dict]) -> str:
    r = result["rounds"]
    head = "| round (learner) \\ opponent | " + " | ".join(str(j) for j in range(1, r + 1))
    lines = [
        f"Win rate of each round's policy (its own side's) against every round of the other "
        f"side; mean over seeds {', '.join(map(str, result['seeds']))} and 95% interval, "
        f"{result['episodes']:,} results layouts per cell and seed. Bold: the opponent it "
        "trained against.",
        "",
        head + " |",
        "|---" * (r + 1) + "|",
    ]
    for i in range(1, r + 1):
        cells = []
        for j in range(1, r + 1):
            row = table.get(f"round{i}_vs_round{j}")
            if row is None:
                cells.append("")
                continue
            lo, hi = row["ci95"]
            text = f"{100 * row['mean']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
            cells.append(f"**{text}**" if j == i - 1 else text)
        lines.append(f"| {i} ({round_side(i)}) | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Round i minus round i - 2 (the same side's previous round) against each opponent, "
        "paired by seed: mean in points [Student-t 95% interval over seeds] and the seeds "
        "above / below / at 0. Bold: the opponent round i trained against.",
        "",
        head + " |",
        "|---" * (r + 1) + "|",
    ]
    diffs = {(d["round"], d["opponent"]): d for d in result["later_minus_earlier"]}
    for i in range(3, r + 1):
        cells = []
        for j in range(1, r + 1):
            d = diffs.get((i, j))
            if d is None:
                cells.append("")
                continue
            text = f"{points_text(d)} ({d['above']}/{d['below']}/{d['zero']})"
            cells.append(f"**{text}**" if j == i - 1 else text)
        lines.append(f"| {i} - {i - 2} ({round_side(i)}) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _figure(path: Path, mean: np.ndarray, n_seeds: int) -> Path:
    plt = pyplot()
    r = mean.shape[0]
    fig, ax = plt.subplots(figsize=(1.2 + 0.75 * r, 0.9 + 0.7 * r), dpi=120)
    im = ax.imshow(100 * mean, vmin=0, vmax=100, cmap="viridis")
    for i in range(r):
        for j in range(r):
            if np.isfinite(mean[i, j]):
                ax.text(j, i, f"{100 * mean[i, j]:.0f}", ha="center", va="center",
                        color="white" if mean[i, j] < 0.6 else "black", fontsize=8,
                        fontweight="bold" if j == i - 1 else "normal")  # fmt: skip
    labels = [f"{k + 1}{'A' if round_side(k + 1) == 'attacker' else 'D'}" for k in range(r)]
    ax.set_xticks(range(r), labels)
    ax.set_yticks(range(r), labels)
    ax.set_xlabel("opponent round")
    ax.set_ylabel("learner round")
    ax.set_title(f"alternating rounds: win rate % (mean of {n_seeds} seeds)")
    fig.colorbar(im, ax=ax, fraction=0.046)
    return save_figure(fig, path, dpi=120)
