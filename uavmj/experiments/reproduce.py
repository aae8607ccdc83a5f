"""The paper's results table, rebuilt from our policies, beside the paper's (``uavmj reproduce``,
:mod:`uavmj.cli.reproduce`).

Unless ``shipped`` it first runs the whole curriculum (:mod:`uavmj.agents.curriculum`) into
``runs``; with ``shipped`` it uses the policies in ``uavmj/assets/policies``. Then it
evaluates every row with ``episodes`` Monte Carlo episodes (10,000 as in the paper), on layouts
drawn from ``(seed, episode)``, and writes ``results.json``, ``results.md`` and the figures into
``out``. :func:`ship` copies a finished curriculum's policies, configs, training logs and
evaluation JSONs into the package's ``assets/policies``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from uavmj.agents.curriculum import run_curriculum
from uavmj.agents.presets import build_config
from uavmj.agents.runlog import episode_rows, write_episode_rows
from uavmj.assets import path as asset_path
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.plots import plot_curves, plot_outcomes
from uavmj.sim.atomic import atomic_write_json, atomic_write_text

#: shipped name -> (run directory, file in it, side)
SHIPPED = {
    "stage1_attacker": ("stage1", "policy.pt", "attacker"),
    "stage2_defender": ("stage2", "policy.pt", "defender"),
    "stage3_transfer_attacker": ("stage3_transfer", "policy.pt", "attacker"),
    "stage3_scratch_attacker": ("stage3_scratch", "policy.pt", "attacker"),
    "maddpg_attacker": ("maddpg", "policy_attacker.pt", "attacker"),
    "maddpg_defender": ("maddpg", "policy_defender.pt", "defender"),
}

#: (row id, description, stage, attacker, defender, which rate, paper's value in %)
ROWS = (
    (
        "stage1",
        "stage 1: attacker reaches the target",
        "stage1",
        "stage1_attacker",
        None,
        "attacker",
        99.29,
    ),
    (
        "stage1_heuristic",
        "stage 1: scripted optimal-heading attacker (baseline)",
        "stage1",
        "heuristic",
        None,
        "attacker",
        None,
    ),
    (
        "stage2",
        "stage 2: defender wins against the stage-1 attacker",
        "stage2",
        "stage1_attacker",
        "stage2_defender",
        "defender",
        55.54,
    ),
    (
        "stage2_heuristic",
        "stage 2: pure-pursuit defender vs the stage-1 attacker (baseline)",
        "stage2",
        "stage1_attacker",
        "heuristic",
        "defender",
        None,
    ),
    (
        "stage3_transfer",
        "stage 3: attacker (transfer) beats the stage-2 defender",
        "stage3",
        "stage3_transfer_attacker",
        "stage2_defender",
        "attacker",
        87.56,
    ),
    (
        "stage3_scratch",
        "stage 3: attacker (non-transfer) beats the stage-2 defender",
        "stage3",
        "stage3_scratch_attacker",
        "stage2_defender",
        "attacker",
        86.05,
    ),
    (
        "attack_ddpg_vs_maddpg",
        "cross-play attack: DDPG-transfer attacker vs MADDPG defender",
        "duel",
        "stage3_transfer_attacker",
        "maddpg_defender",
        "attacker",
        94.2,
    ),
    (
        "attack_maddpg_vs_ddpg",
        "cross-play attack: MADDPG attacker vs DDPG defender",
        "duel",
        "maddpg_attacker",
        "stage2_defender",
        "attacker",
        45.2,
    ),
    (
        "defence_ddpg_vs_maddpg",
        "cross-play defence: DDPG defender vs MADDPG attacker",
        "duel",
        "maddpg_attacker",
        "stage2_defender",
        "defender",
        54.8,
    ),
    (
        "defence_maddpg_vs_ddpg",
        "cross-play defence: MADDPG defender vs DDPG-transfer attacker",
        "duel",
        "stage3_transfer_attacker",
        "maddpg_defender",
        "defender",
        6.8,
    ),
)


def policies_dir() -> Path:
    """Where shipped policies live in the installed package."""
    return asset_path("policies")


def run_dir(runs: Path, run: str) -> Path:
    """``runs/<run>_finetune`` if the curriculum fine-tuned ``run``, else ``runs/<run>``."""
    ft = Path(runs) / f"{run}_finetune"
    return ft if (ft / "episodes.csv").is_file() else Path(runs) / run


def policy_specs(runs: Path | None) -> dict[str, str]:
    """Shipped name -> SPEC: files of a curriculum directory
    (:func:`~uavmj.agents.policy.run_policy`), or ``shipped:NAME``."""
    if runs is None:
        return {name: f"shipped:{name}" for name in SHIPPED}
    from uavmj.agents.policy import run_policy  # torch: only when policies are looked up

    specs = {}
    for name, (run, fname, _) in SHIPPED.items():
        specs[name] = str(run_policy(run_dir(runs, run), fname))
    return specs


def ship(runs: Path, dest: Path | None = None, evaluations: dict | None = None) -> list[Path]:
    """Copy a finished curriculum's policies (:func:`~uavmj.agents.policy.run_policy`), with
    their config,
    training log (continuing the log of the run a run fine-tuned), evaluations during training
    and Monte Carlo evaluation, to ``dest``."""
    from uavmj.agents.policy import run_policy  # torch: only when shipping

    dest = Path(dest or policies_dir())
    dest.mkdir(parents=True, exist_ok=True)
    written = []
    for name, (run, fname, _) in SHIPPED.items():
        src = run_dir(runs, run)
        policy = run_policy(src, fname)
        if not policy.is_file():
            raise FileNotFoundError(f"{policy} is missing: finish the curriculum first")
        shutil.copyfile(policy, dest / f"{name}.pt")
        shutil.copyfile(src / "config.toml", dest / f"{name}.toml")
        write_episode_rows(episode_rows(src), dest / f"{run}_episodes.csv")
        if (src / "evals.csv").is_file():
            shutil.copyfile(src / "evals.csv", dest / f"{run}_evals.csv")
        written.append(dest / f"{name}.pt")
        if evaluations and name in evaluations:
            atomic_write_json(dest / f"{name}.eval.json", evaluations[name])
    return written


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}%"


def results_markdown(rows: list[dict], episodes: int, model: str) -> str:
    lines = [
        f"Monte Carlo evaluation, {episodes} episodes per row, {model} model; layouts drawn "
        "from (seed, episode), so every row meets the same layouts.",
        "",
        "| row | ours | 95% CI | paper |",
        "|---|---|---|---|",
    ]
    for r in rows:
        lo, hi = r["ci95"]
        lines.append(
            f"| {r['description']} | {_pct(100 * r['rate'])} | "
            f"{100 * lo:.2f}-{100 * hi:.2f}% | {_pct(r['paper'])} |"
        )
    return "\n".join(lines) + "\n"


def reproduce(
    out: Path,
    *,
    shipped: bool,
    runs: Path,
    episodes: int = 10_000,
    seed: int = 0,
    model: str | None = None,
    preset: str = "paper",
    train_episodes: int | None = None,
    train: bool = True,
    finetune: bool = True,
    progress: bool = True,
) -> dict:
    """Train (unless ``shipped`` or not ``train``), evaluate every row of :data:`ROWS`, write
    ``out``. With ``train=False`` the curriculum already in ``runs`` is evaluated as it is."""
    out = Path(out)
    if not shipped and train:
        config = build_config(preset, episodes=train_episodes)
        run_curriculum(Path(runs), config, seed=seed, finetune=finetune)
    specs = policy_specs(None if shipped else Path(runs))
    specs["heuristic"] = "heuristic"
    from uavmj.agents.policy import resolve_policy  # torch: only when the rows are evaluated

    for _row_id, _desc, _stage, att, dfd, _side, _paper in ROWS:  # every file, before any row
        resolve_policy(specs[att], "attacker")
        if dfd:
            resolve_policy(specs[dfd], "defender")
    rows, evals = [], {}
    for row_id, desc, stage, att, dfd, side, paper in ROWS:
        r = evaluate(
            stage,
            attacker=specs[att],
            defender=specs[dfd] if dfd else None,
            episodes=episodes,
            model=model,
            seed=seed,
            progress=progress,
        )
        r.pop("episode_outcomes", None)
        rate = r[f"{side}_win_rate"]
        rows.append(
            {
                "id": row_id,
                "description": desc,
                "stage": stage,
                "attacker": att,
                "defender": dfd,
                "side": side,
                "rate": rate,
                "ci95": r[f"{side}_win_ci95"],
                "paper": paper,
                "evaluation": r,
            }
        )
        evals[row_id] = r
        print(f"{desc}: {100 * rate:.2f}% (paper {_pct(paper)})")
    model_name = rows[0]["evaluation"]["model"]
    result = {
        "episodes": episodes,
        "seed": seed,
        "model": model_name,
        "shipped": shipped,
        "rows": rows,
    }
    atomic_write_json(out / "results.json", result)
    atomic_write_text(out / "results.md", results_markdown(rows, episodes, model_name))
    _figures(out, rows, None if shipped else Path(runs))
    return result


def _figures(out: Path, rows: list[dict], runs: Path | None) -> None:
    plot_outcomes(
        [(r["id"], r["evaluation"]) for r in rows],
        out / "outcomes.png",
        title="outcomes per row (paper Fig. 12)",
    )
    logs = {}
    for run in ("stage1", "stage2", "stage3_transfer", "stage3_scratch"):
        path = run_dir(runs, run) if runs else policies_dir() / f"{run}_episodes.csv"
        if path.exists():
            logs[run] = path
    for run, fig in (("stage1", "curve_stage1.png"), ("stage2", "curve_stage2.png")):
        if run in logs:
            plot_curves([(run, logs[run])], out / fig, title=f"{run} training")
    if "stage3_transfer" in logs and "stage3_scratch" in logs:
        plot_curves(
            [("transfer", logs["stage3_transfer"]), ("non-transfer", logs["stage3_scratch"])],
            out / "curve_stage3.png",
            title="stage 3: transfer vs non-transfer",
        )
