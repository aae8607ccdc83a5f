"""Cross-play: the attacker win rate of every attacker against every defender (paper Fig. 13).

The library of ``uavmj crossplay`` (:mod:`uavmj.cli.crossplay`). Each attacker and defender is
a ``(label, SPEC)`` pair (SPEC: path, run directory, ``shipped:NAME``, ``heuristic``). Every cell
flies the same layouts (episode k from ``(seed, k)`` or scenario line k), in the ``duel`` task by
default (both policies deterministic; the attacker's lidar sees the defender as in stage 3).
Computed once per UAV model (``uavmj crossplay --models``), the matrices give the kinematic <->
dynamic table of policies trained on one model and flown on the other.
"""

from __future__ import annotations

from pathlib import Path

from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.fmt import pct
from uavmj.sim.config import Config, replace
from uavmj.sim.scenarios import load_scenarios

__all__ = ["crossplay", "markdown_table"]


def crossplay(
    attackers: list[tuple[str, str]],
    defenders: list[tuple[str, str]],
    *,
    episodes: int = 1000,
    model: str | None = None,
    seed: int = 0,
    scenarios: str | Path | None = None,
    stage: str = "duel",
    config=None,
    backend: str = "batch",
    progress: bool = False,
    address: str | None = None,
    chunks: int | None = None,
) -> dict:
    """The matrix ``cells[attacker][defender]`` of evaluation summaries (see ``evaluate``).

    With ``address`` each cell's episodes run as Ray tasks
    (:mod:`uavmj.experiments.distributed`). Every policy and the scenario file are checked
    against the run's config before the first cell runs."""
    run_config = config if config is not None else Config()
    if model is not None and model != run_config.sim.model:
        run_config = replace(run_config, sim={"model": model})
    if isinstance(scenarios, (str, Path)):
        load_scenarios(scenarios, run_config)
    from uavmj.agents.policy import resolve_policy  # torch: only when the command runs

    for side, entries in (("attacker", attackers), ("defender", defenders)):
        for _label, spec in entries:
            resolve_policy(spec, side, run_config, flag=f"--{side}s")
    cells: dict[str, dict[str, dict]] = {}
    for a_label, a_spec in attackers:
        cells[a_label] = {}
        for d_label, d_spec in defenders:
            r = evaluate(
                stage,
                attacker=a_spec,
                defender=d_spec,
                episodes=episodes,
                model=model,
                seed=seed,
                scenarios=scenarios,
                config=config,
                backend=backend,
                progress=progress,
                address=address,
                chunks=chunks,
            )
            r.pop("episode_outcomes", None)
            cells[a_label][d_label] = r
    any_cell = next(iter(next(iter(cells.values())).values()))
    return {
        "stage": stage,
        "model": any_cell["model"],
        "episodes": episodes,
        "seed": seed,
        "scenarios": str(scenarios) if scenarios else None,
        "attackers": [a for a, _ in attackers],
        "defenders": [d for d, _ in defenders],
        "specs": {**{a: s for a, s in attackers}, **{d: s for d, s in defenders}},
        "cells": cells,
    }


def markdown_table(table: dict) -> str:
    """Rows attackers, columns defenders: attacker win rate and its 95% interval."""
    defs = table["defenders"]
    head = "| attacker \\ defender | " + " | ".join(defs) + " |"
    lines = [head, "|" + "---|" * (len(defs) + 1)]
    for a in table["attackers"]:
        row = []
        for d in defs:
            c = table["cells"][a][d]
            lo, hi = c["attacker_win_ci95"]
            row.append(f"{pct(c['attacker_win_rate'], 1)} [{100 * lo:.1f}, {100 * hi:.1f}]")
        lines.append(f"| {a} | " + " | ".join(row) + " |")
    return "\n".join(lines)
