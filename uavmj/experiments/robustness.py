"""Where the policies hold and where they break: robustness and sim-to-sim tables
(``uavmj robustness``, :mod:`uavmj.cli.robustness`).

**Robustness**: the rows of :data:`ROBUST_ROWS` (the paper's protocol rows,
:mod:`uavmj.experiments.protocol`) evaluated under each condition of :data:`CONDITIONS`: the
dynamic (MuJoCo actuator) model with its servo and damping gains (``dynamics.speed_gain_per_s``,
``yaw_gain_per_s``, ``side_slip_damping_per_s``) scaled by 1, 0.3 and 0.1, and the kinematic
model with lidar range noise and ray dropout (``lidar.range_noise_std_m``,
``lidar.dropout_prob``, docs/design.md §3.9). Every cell flies the same results layouts as
``uavmj reproduce`` (cached in ``out/robustness/<condition>/``).

**Sim-to-sim**: policies trained on each model (two multi-seed curricula), each evaluated on
both models; a cell is the mean over that curriculum's seeds with its interval.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uavmj.experiments.fmt import pct
from uavmj.experiments.protocol import ROWS, Row
from uavmj.experiments.report import points_text
from uavmj.experiments.reproduce import Source, evaluate_rows, paired_difference
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.config import Config
from uavmj.sim.locks import holds_folder

__all__ = [
    "CONDITIONS",
    "ROBUST_ROWS",
    "Condition",
    "gain_overrides",
    "robustness",
    "sim_to_sim",
]


@dataclass(frozen=True)
class Condition:
    """An evaluation world: ``overrides`` (``section.key=value``) on the default config."""

    name: str
    description: str
    overrides: tuple[str, ...]


def gain_overrides(factor: float, config: Config | None = None) -> tuple[str, ...]:
    """The dynamic model with its servo and damping gains scaled by ``factor``."""
    dyn = (config or Config()).dynamics
    return (
        "sim.model=dynamic",
        f"dynamics.speed_gain_per_s={dyn.speed_gain_per_s * factor:g}",
        f"dynamics.yaw_gain_per_s={dyn.yaw_gain_per_s * factor:g}",
        f"dynamics.side_slip_damping_per_s={dyn.side_slip_damping_per_s * factor:g}",
    )


CONDITIONS: tuple[Condition, ...] = (
    Condition("kinematic", "kinematic model (nominal)", ("sim.model=kinematic",)),
    *(
        Condition(f"dynamic_gains_x{f:g}", f"dynamic model, gains x{f:g}", gain_overrides(f))
        for f in (1.0, 0.3, 0.1, 0.03)
    ),
    *(
        Condition(
            f"lidar_noise_{m:g}m",
            f"lidar range noise {m:g} m (std)",
            ("sim.model=kinematic", f"lidar.range_noise_std_m={m:g}"),
        )
        for m in (100, 400, 1000, 3000)
    ),
    *(
        Condition(
            f"lidar_dropout_{p:g}",
            f"lidar ray dropout {p:.0%}",
            ("sim.model=kinematic", f"lidar.dropout_prob={p:g}"),
        )
        for p in (0.1, 0.3, 0.6)
    ),
)
#: the rows each condition evaluates
ROBUST_ROWS: tuple[str, ...] = (
    "stage1",
    "stage2",
    "stage3_transfer",
    "maddpg_attacker_vs_ddpg_defender",
    "ddpg_attacker_vs_maddpg_defender",
)


def _rows(ids: tuple[str, ...]) -> list[Row]:
    by_id = {r.id: r for r in ROWS}
    return [by_id[i] for i in ids]


def _fmt(row: dict) -> str:
    lo, hi = row["ci95"]
    return f"{pct(row['mean'], 1)} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _markdown(intro: str, first: str, rows: tuple[str, ...], body: list[tuple[str, dict]]) -> str:
    """A table of ``rows`` (columns) for each ``(label, {row id: row})`` of ``body``."""
    lines = [intro, "", f"| {first} | " + " | ".join(rows) + " |", "|---" * (len(rows) + 1) + "|"]
    lines += [f"| {label} | " + " | ".join(_fmt(t[r]) for r in rows) + " |" for label, t in body]
    return "\n".join(lines) + "\n"


def _change(d: dict) -> str:
    return points_text(d) + f" (worst seed {100 * min(d['per_seed'].values()):+.1f})"


def changes(table: dict[str, dict[str, dict]], nominal: str) -> dict[str, dict[str, dict]]:
    """Each condition's rows minus the ``nominal`` condition's, paired by seed
    (:func:`~uavmj.experiments.reproduce.paired_difference`): ``{condition: {row id: diff}}``."""
    base = table[nominal]
    return {
        c: {r: paired_difference(t[r], base[r]) for r in t}
        for c, t in table.items()
        if c != nominal and all(len(t[r]["per_seed"]) > 1 for r in t)
    }


@holds_folder("out")
def robustness(
    out: Path,
    *,
    runs: Path | None,
    episodes: int = 2000,
    conditions: tuple[Condition, ...] = CONDITIONS,
    rows: tuple[str, ...] = ROBUST_ROWS,
    shipped_dir: Path | None = None,
    progress: bool = True,
) -> dict:
    """Evaluate ``rows`` under each condition for the policies of ``runs`` (None: the shipped
    ones); writes ``out/robustness.json`` and ``out/robustness.md``."""
    out = Path(out)
    src = Source(runs, shipped_dir)
    table = {}
    for c in conditions:
        table[c.name] = evaluate_rows(
            _rows(rows),
            src,
            out,
            episodes=episodes,
            overrides=c.overrides,
            tag=f"robustness/{c.name}",
            progress=progress,
            desc=c.name,
        )
    nominal = conditions[0].name
    diffs = changes(table, nominal)
    result = {
        "episodes": episodes,
        "seeds": list(src.seeds),
        "shipped": runs is None,
        "nominal": nominal,
        "change_from_nominal": diffs,
        "conditions": [
            {"name": c.name, "description": c.description, "overrides": list(c.overrides)}
            for c in conditions
        ],
        "table": {c: list(t.values()) for c, t in table.items()},
    }
    intro = (
        f"Seeds {', '.join(map(str, src.seeds))}; {episodes:,} results layouts per cell; the "
        "reported side's win rate (the defender's in stage 2), mean and 95% interval."
    )
    body = [(c.description, table[c.name]) for c in conditions]
    text = _markdown(intro, "condition", rows, body)
    if diffs:
        text += (
            f"\nChange from the first condition ({conditions[0].description}), paired by seed: "
            "mean in points [Student-t 95% interval] (the worst seed's change).\n\n"
            f"| condition | {' | '.join(rows)} |\n" + "|---" * (len(rows) + 1) + "|\n"
        )
        text += "".join(
            f"| {c.description} | " + " | ".join(_change(diffs[c.name][r]) for r in rows) + " |\n"
            for c in conditions
            if c.name in diffs
        )
    atomic_write_json(out / "robustness.json", result)
    atomic_write_text(out / "robustness.md", text)
    return result


@holds_folder("out")
def sim_to_sim(
    out: Path,
    *,
    kinematic_runs: Path,
    dynamic_runs: Path,
    episodes: int = 2000,
    rows: tuple[str, ...] = ROBUST_ROWS,
    progress: bool = True,
) -> dict:
    """Policies trained on each model, evaluated on both: ``out/sim_to_sim.{json,md}``."""
    out = Path(out)
    table: dict[str, dict[str, dict]] = {}
    for trained, runs in (("kinematic", kinematic_runs), ("dynamic", dynamic_runs)):
        src = Source(Path(runs))
        for model in ("kinematic", "dynamic"):
            table[f"{trained}->{model}"] = evaluate_rows(
                _rows(rows),
                src,
                out,
                episodes=episodes,
                model=model,
                tag=f"sim_to_sim/trained_{trained}/on_{model}",
                progress=progress,
                desc=f"{trained} -> {model}",
            )
    # what flying on the other model costs each set of policies, paired by seed
    gaps = {
        f"{trained}->{other}": changes(
            {"own": table[f"{trained}->{trained}"], "other": table[f"{trained}->{other}"]}, "own"
        ).get("other")
        for trained, other in (("kinematic", "dynamic"), ("dynamic", "kinematic"))
    }
    gaps = {key: g for key, g in gaps.items() if g is not None}
    result = {
        "episodes": episodes,
        "table": {k: list(v.values()) for k, v in table.items()},
        "change_to_other_model": gaps,
    }
    intro = (
        f"{episodes:,} results layouts per cell and seed; mean over each curriculum's seeds and "
        "its 95% interval."
    )
    body = [(f"{key} ({len(t[rows[0]]['seeds'])} seeds)", t) for key, t in table.items()]
    text = _markdown(intro, "trained on -> flown on", rows, body)
    if gaps:
        text += (
            "\nFlown on the other model minus flown on the model it trained on, paired by seed: "
            "mean in points [Student-t 95% interval] (the worst seed's change).\n\n"
            f"| policies | {' | '.join(rows)} |\n" + "|---" * (len(rows) + 1) + "|\n"
        )
        text += "".join(
            f"| {key} | " + " | ".join(_change(g[r]) for r in rows) + " |\n"
            for key, g in gaps.items()
        )
    atomic_write_json(out / "sim_to_sim.json", result)
    atomic_write_text(out / "sim_to_sim.md", text)
    return result
