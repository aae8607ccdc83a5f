"""The defence block of the results (issue 30, part 3): ``results/defence/results.json``.

Built from two finished experiments on the same seeds (docs/design.md §12, §3.10):

* ``runs``: a multi-seed curriculum whose ``stage2`` trained **with the radar**
  (``observation.radar = "defender"`` in its ``config.toml``) against each seed's stage-1
  attacker, with each seed's ``stage3_transfer`` attacker beside it;
* ``team``: ``uavmj team --runs RUNS --kinds shared,guard,pn --set observation.radar=defender``
  on that curriculum (``team.json``): the radar defenders retrained in stage 4 against the
  stage-3 attacker (``team<N>_shared``, from the radar stage-2 defender), the scripted guard
  and PN on the same layouts, and the attackers retrained against each of them.

The rows (:data:`DEFENCE_ROWS`) report the defender's win rate, except the ``adapted`` rows and
the radar teams' rows, which report the attacker's (as the team table does). ``stage2_radar``
is evaluated here (the results layouts, cached in ``out/evals/``); the others are the team
experiment's cells, each seed's rate recomputed from its outcome counts for the side the row
reports. Every row has the fields of ``results.json`` (``per_seed`` with ``seed``, ``rate``,
``episodes``, ``outcomes``, ``policies``; ``mean``, ``ci95`` over seeds, ...). ``paired`` holds
the radar defender minus the guard by seed, and ``targets`` the issue's four targets, each
with its measured value and whether it is met.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uavmj.experiments.fmt import pct
from uavmj.experiments.protocol import ProtocolError, Row, check_layouts, seed_dirs
from uavmj.experiments.report import seed_row_stats
from uavmj.experiments.reproduce import (
    RESULTS_SEED,
    Source,
    evaluate_rows,
    paired_difference,
)
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.config import load_config
from uavmj.sim.inputs import RESULT_FILE_LIMIT, load_json_file
from uavmj.sim.locks import holds_folder
from uavmj.sim.outcomes import ATTACKER_WINS, DEFENDER_WINS

__all__ = ["DEFENCE_ROWS", "RADAR", "DefenceRow", "defence_results"]

#: the setting every run and evaluation of the block has
RADAR = "observation.radar=defender"


@dataclass(frozen=True)
class DefenceRow:
    """One row: its id, what it says, the team cell it reads (``(kind, N, attacker)``; None:
    evaluated here) and whose win rate it reports."""

    id: str
    description: str
    cell: tuple[str, int, str] | None
    side: str


DEFENCE_ROWS: tuple[DefenceRow, ...] = (
    DefenceRow("stage2_radar", "stage 2: the radar defender wins against the stage-1 attacker "
               "it trained against", None, "defender"),
    DefenceRow("stage4_radar", "stage 4: the radar defender, retrained against the stage-3 "
               "attacker, wins against it", ("shared", 1, "stage3"), "defender"),
    DefenceRow("guard_vs_stage3", "the scripted radar guard wins against the stage-3 attacker",
               ("guard", 1, "stage3"), "defender"),
    DefenceRow("pn_vs_stage3", "scripted proportional navigation (N = 3) wins against the "
               "stage-3 attacker", ("pn", 1, "stage3"), "defender"),
    DefenceRow("adapted_vs_stage4_radar", "the stage-3 attacker retrained against the stage-4 "
               "radar defender beats it", ("shared", 1, "retrained"), "attacker"),
    DefenceRow("adapted_vs_guard", "the stage-3 attacker retrained against the scripted guard "
               "beats it", ("guard", 1, "retrained"), "attacker"),
    *(
        DefenceRow(f"radar_team{n}_vs_{who}", f"{n} radar defenders trained as a team "
                   f"(shared parameters): the {text} beats them", ("shared", n, att), "attacker")
        for n in (2, 3)
        for who, att, text in (("stage3", "stage3", "stage-3 attacker"),
                               ("adapted", "retrained", "attacker retrained against the team"))
    ),
)  # fmt: skip

#: the issue's targets: (what, row or (a, b) paired, "ge"/"le", threshold)
TARGETS: tuple[tuple[str, str | tuple[str, str], str, float], ...] = (
    ("the radar defender against its stage-1 attacker", "stage2_radar", "ge", 0.60),
    ("the stage-4 radar defender minus the guard, paired by seed",
     ("stage4_radar", "guard_vs_stage3"), "ge", 0.05),
    ("an adapted attacker against one radar defender", "adapted_vs_stage4_radar", "le", 0.60),
    ("an adapted attacker against three radar defenders", "radar_team3_vs_adapted", "le", 0.50),
)  # fmt: skip


def _radar_on(config_file: Path) -> bool:
    return load_config(config_file).observation.radar == "defender"


def _team_row(row: DefenceRow, team: dict) -> dict | None:
    """``row`` from the team experiment's cell, each seed's rate for ``row.side``."""
    kind, n, attacker = row.cell
    cell = next(
        (r for r in team["rows"] if (r["kind"], r["count"], r["attacker"]) == (kind, n, attacker)),
        None,
    )
    if cell is None:
        return None
    wins = DEFENDER_WINS if row.side == "defender" else ATTACKER_WINS
    per_seed = []
    for c in cell["per_seed"]:
        if "outcomes" not in c:
            raise ProtocolError(
                f"team.json row {cell['id']} has no per-seed outcomes: rerun uavmj team "
                "--no-train on it (its cached cells hold them)"
            )
        won = sum(v for k, v in c["outcomes"].items() if k in wins)
        per_seed.append({"seed": c["seed"], "rate": won / c["episodes"], "episodes": c["episodes"],
                         "outcomes": c["outcomes"], "policies": c["policies"]})  # fmt: skip
    return {
        "id": row.id,
        "block": "defence",
        "description": row.description,
        "stage": "stage3",
        "team_cell": cell["id"],
        "count": n,
        "side": row.side,
        "paper": None,
        "seeds": [c["seed"] for c in per_seed],
        "per_seed": per_seed,
        **seed_row_stats(per_seed),
    }


def _targets(rows: dict[str, dict], paired: dict[tuple[str, str], dict]) -> list[dict]:
    out = []
    for text, what, sense, threshold in TARGETS:
        if isinstance(what, tuple):
            value = paired[what]["mean"] if what in paired else None
            name = f"{what[0]} - {what[1]}"
        else:
            value = rows[what]["mean"] if what in rows else None
            name = what
        met = (
            None if value is None else (value >= threshold if sense == "ge" else value <= threshold)
        )
        out.append({"target": text, "of": name, "sense": ">=" if sense == "ge" else "<=",
                    "threshold": threshold, "value": value, "met": met})  # fmt: skip
    return out


@holds_folder("out")
def defence_results(
    runs: str | Path,
    team: str | Path,
    out: str | Path,
    *,
    episodes: int = 10_000,
    progress: bool = True,
) -> dict:
    """Evaluate ``stage2_radar``, read the team experiment, write ``out/results.json`` and
    ``out/results.md`` (module docstring); returns the ``results.json`` dict."""
    runs, team_dir, out = Path(runs).absolute(), Path(team).absolute(), Path(out)
    seeds = seed_dirs(runs)
    for d in seeds.values():
        cfg = d / "stage2" / "config.toml"
        if not cfg.is_file() or not _radar_on(cfg):
            raise ProtocolError(
                f"{cfg}: the block needs a stage 2 trained with {RADAR} (train it with "
                f"uavmj curriculum --only stage2 --set {RADAR})"
            )
    team_file = team_dir / "team.json"
    if not team_file.is_file():
        raise ProtocolError(f"{team_file} is missing: run uavmj team --runs {runs} first")
    table = load_json_file(team_file, "team results", RESULT_FILE_LIMIT)
    if Path(table.get("runs", "")) != runs:
        raise ProtocolError(f"{team_file} was made on {table.get('runs')}, not on {runs}")
    if RADAR not in table.get("overrides", []):
        raise ProtocolError(f"{team_file} was made without --set {RADAR}")
    if sorted(table.get("seeds", [])) != sorted(seeds):
        raise ProtocolError(f"{team_file} holds seeds {table.get('seeds')}, {runs} {sorted(seeds)}")
    check_layouts(RESULTS_SEED)
    stage2 = Row("stage2_radar", "defence", DEFENCE_ROWS[0].description, "stage2",
                 "stage1_attacker", "stage2_defender", "defender", None)  # fmt: skip
    evaluated = evaluate_rows([stage2], Source(runs), out, episodes=episodes, overrides=(RADAR,),
                              progress=progress, desc="defence")  # fmt: skip
    rows: dict[str, dict] = {"stage2_radar": evaluated["stage2_radar"]}
    for row in DEFENCE_ROWS[1:]:
        got = _team_row(row, table)
        if got is not None:
            rows[row.id] = got
    pairs = [("stage4_radar", "guard_vs_stage3"), ("stage4_radar", "pn_vs_stage3"),
             ("adapted_vs_stage4_radar", "adapted_vs_guard")]  # fmt: skip
    paired = {(a, b): paired_difference(rows[a], rows[b]) for a, b in pairs
              if a in rows and b in rows}  # fmt: skip
    result = {
        "rows": list(rows.values()),
        "paired": [{"a": a, "b": b, **d} for (a, b), d in paired.items()],
        "targets": _targets(rows, paired),
        "runs": str(runs),
        "team": str(team_dir),
        "algo": table.get("algo", "ddpg"),
        "seeds": sorted(seeds),
        "episodes": {"stage2_radar": episodes, "team": table.get("eval_episodes")},
        "results_seed": RESULTS_SEED,
    }
    atomic_write_json(out / "results.json", result)
    atomic_write_text(out / "results.md", defence_markdown(result))
    return result


def defence_markdown(result: dict) -> str:
    """The block as a table: each row's mean [interval] and whose rate; then the targets."""
    lines = [
        f"Defence block: seeds {result['seeds']}, {result['algo'].upper()} runs, "
        f"results layouts (seed {result['results_seed']}); mean over seeds [Student-t 95%].",
        "",
        "| id | what | side | mean [95%] |",
        "|---|---|---|---|",
    ]
    for r in result["rows"]:
        ci = r["ci95"]
        cell = pct(r["mean"], 1) + (f" [{pct(ci[0], 1)}, {pct(ci[1], 1)}]" if ci else "")
        lines.append(f"| `{r['id']}` | {r['description']} | {r['side']} | {cell} |")
    lines += ["", "| target | threshold | measured | met |", "|---|---|---|---|"]
    for t in result["targets"]:
        v = "-" if t["value"] is None else pct(t["value"], 1)
        met = "-" if t["met"] is None else ("yes" if t["met"] else "no")
        lines.append(f"| {t['target']} | {t['sense']} {pct(t['threshold'], 0)} | {v} | {met} |")
    return "\n".join(lines) + "\n"
