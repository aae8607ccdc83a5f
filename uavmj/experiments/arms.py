"""Learning arms compared over seeds (issue 28): each arm's stage-1 policies flown under the
protocol, with the statistics of Agarwal et al. (2021) beside the mean.

An arm is a folder of ``seed_<k>/`` run folders (or of ``seed_<k>/<run>/``, with ``run``),
each holding the **last** ``policy.pt`` of its run: no best-actor selection, no pilot prior.
Every seed flies the same results layouts (``RESULTS_SEED``, 10,000 episodes by default), in
the protocol's world, with only the observation options its run was trained with
(:func:`flown_config`: a memory arm's policies read their previous actions). Per
arm: the mean with its Student-t interval, the interquartile mean (``scipy.stats.trim_mean``
0.25) with a bootstrap interval over seeds (``scipy.stats.bootstrap``, percentile), the seeds
below 90% ("dead or weak"), and the probability of improvement over a baseline arm, P(X > Y)
over all (seed of X, seed of Y) pairs, ties counting a half, with its bootstrap interval.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uavmj.agents.runlog import read_run_info_if_any
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.protocol import cached_evaluation, seed_dirs, sha256_file
from uavmj.experiments.report import mean_ci
from uavmj.experiments.reproduce import RESULTS_SEED
from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.config import Config, config_to_dict, load_config, replace
from uavmj.sim.layouts import selection_scenario
from uavmj.sim.locks import holds_folder

__all__ = [
    "WEAK",
    "arm_row",
    "arm_seeds",
    "compare_arms",
    "flown_config",
    "iqm",
    "probability_of_improvement",
    "profile",
]

#: a seed below this win rate is "dead or weak"
WEAK = 0.90
#: the layouts an arm can be flown on: the reported ones, or the selection stream
LAYOUTS = ("results", "selection")
#: the selection stream's seed for picking an arm
SELECTION_SEED = 0
_BOOT = {"n_resamples": 10_000, "confidence_level": 0.95, "method": "percentile"}


def iqm(rates, axis: int = -1):
    """The interquartile mean: the mean of the middle half (``trim_mean(rates, 0.25)``)."""
    from scipy.stats import trim_mean  # scipy is slow to import: only for the statistics

    out = trim_mean(np.asarray(rates, float), 0.25, axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def _boot(stat: Callable, *samples, seed: int = 0) -> list[float] | None:
    if min(len(s) for s in samples) < 2:
        return None
    from scipy.stats import bootstrap  # scipy is slow to import: only for the statistics

    res = bootstrap(
        tuple(np.asarray(s, float) for s in samples),
        stat,
        vectorized=True,
        rng=np.random.default_rng(seed),
        **_BOOT,
    )
    return [float(res.confidence_interval.low), float(res.confidence_interval.high)]


def probability_of_improvement(x, y, axis: int = -1):
    """P(X > Y) over all pairs of seeds of arm X and arm Y, ties counting a half (over the
    last axis; leading axes are resamples)."""
    x = np.moveaxis(np.asarray(x, float), axis, -1)[..., :, None]
    y = np.moveaxis(np.asarray(y, float), axis, -1)[..., None, :]
    out = ((x > y) + 0.5 * (x == y)).mean((-2, -1))
    return float(out) if np.ndim(out) == 0 else out


def profile(rates, taus: np.ndarray) -> np.ndarray:
    """The performance profile: the share of seeds whose rate exceeds each ``tau``."""
    return (np.asarray(rates, float)[:, None] > np.asarray(taus)[None, :]).mean(0)


def arm_row(arm_id: str, algo: str, cells: list[dict], baseline: list[float] | None) -> dict:
    """The results row of one arm from its per-seed cells (``seed``, ``rate``, ...)."""
    rates = [c["rate"] for c in cells]
    stat = mean_ci(rates, bounds=(0, 1))
    row = {
        "id": arm_id,
        "algo": algo,
        "seeds": [c["seed"] for c in cells],
        "per_seed": cells,
        "mean": stat["mean"],
        "ci95": stat["ci95"],
        "iqm": iqm(rates),
        "iqm_ci95": _boot(iqm, rates),
        "dead_or_weak": int(sum(r < WEAK for r in rates)),
    }
    if baseline is not None:
        row["p_improvement"] = probability_of_improvement(rates, baseline)
        row["p_improvement_ci95"] = _boot(probability_of_improvement, rates, baseline)
    return row


def arm_seeds(folder: Path, run: str | None = None) -> dict[int, Path]:
    """Seed -> the run folder holding that seed's ``policy.pt``."""
    dirs = seed_dirs(folder)
    return {s: d / run if run else d for s, d in dirs.items()}


def flown_config(run_dir: Path) -> tuple[Config, dict]:
    """The config a run's policy is flown in: the protocol's default world and rules, with the
    ``observation`` section of the run's ``config.toml`` (memory, radar: what the policy's
    inputs are), and that section where it differs from the default ({} otherwise)."""
    base = Config()
    file = Path(run_dir) / "config.toml"
    if not file.is_file():
        return base, {}
    observation = config_to_dict(load_config(file))["observation"]
    default = config_to_dict(base)["observation"]
    changed = {k: v for k, v in observation.items() if v != default[k]}
    return (replace(base, observation=changed) if changed else base), changed


def _recorded_preset(arm: dict) -> str | None:
    """The preset every seed's ``run.json`` of ``arm`` records ("a, b" where they differ)."""
    seeds = arm_seeds(Path(arm["folder"]), arm.get("run"))
    found = {(read_run_info_if_any(d / "run.json") or {}).get("preset") for d in seeds.values()}
    found.discard(None)
    return ", ".join(sorted(found)) or None


@holds_folder("out")
def compare_arms(
    arms: list[dict],
    out: Path,
    *,
    episodes: int = 10_000,
    baseline: str | None = None,
    layouts: str = "results",
    progress: bool = True,
) -> dict:
    """Fly every arm's seeds on the same results layouts and write ``out/results.json``
    (``{"rows": [...]}``) and ``out/profile.png``.

    ``arms``: ``{"id", "algo", "folder", "run" (optional), "preset" (optional)}`` each.
    ``baseline``: the arm id the probability of improvement is measured against.
    ``layouts``: ``"results"`` (what is reported) or ``"selection"``: the selection stream of
    ``SELECTION_SEED`` (docs/design.md §11), for picking an arm without looking at the results
    layouts.
    """
    if layouts not in LAYOUTS:
        raise ValueError(f"layouts = {layouts!r} is not allowed: one of {', '.join(LAYOUTS)}")
    out = Path(out)
    scenarios = None
    if layouts == "selection":
        config = Config()
        scenarios = [selection_scenario(config, SELECTION_SEED, e) for e in range(episodes)]
    cells: dict[str, list[dict]] = {}
    todo = [
        (a, s, d)
        for a in arms
        for s, d in sorted(arm_seeds(Path(a["folder"]), a.get("run")).items())
    ]
    bar = tqdm(total=len(todo), desc="arms", unit="eval", disable=not progress)
    for arm, seed, run_dir in todo:
        policy = run_dir / "policy.pt"
        digest = sha256_file(policy)
        config, observation = flown_config(run_dir)
        key = {
            "arm": arm["id"],
            "policy": digest,
            "episodes": episodes,
            "results_seed": RESULTS_SEED,
            **({"layouts": layouts} if scenarios else {}),  # the results caches keep their keys
            **({"observation": observation} if observation else {}),
        }

        def fly(policy=policy, digest=digest, seed=seed, config=config) -> dict:
            r = evaluate(
                "stage1",
                attacker=str(policy),
                episodes=episodes,
                seed=RESULTS_SEED,
                scenarios=scenarios,
                config=config,
            )
            return {
                "seed": seed,
                "rate": r["attacker_win_rate"],
                "episodes": episodes,
                "outcomes": r["outcomes"],
                "policies": {"attacker": digest},
            }

        cell = cached_evaluation(out / "evals" / arm["id"] / f"seed_{seed}.json", key, fly)
        cells.setdefault(arm["id"], []).append(
            {k: cell[k] for k in ("seed", "rate", "episodes", "outcomes", "policies")}
        )
        bar.update()
    bar.close()
    base = None if baseline is None else [c["rate"] for c in cells[baseline]]
    rows = []
    for arm in arms:
        row = arm_row(
            arm["id"], arm["algo"], cells[arm["id"]], None if arm["id"] == baseline else base
        )
        row["preset"] = arm.get("preset") or _recorded_preset(arm)
        rows.append(row)
    result = {
        "episodes": episodes,
        "results_seed": RESULTS_SEED,
        **({"layouts": layouts, "selection_seed": SELECTION_SEED} if scenarios else {}),
        "baseline": baseline,
        "rows": rows,
    }
    atomic_write_json(out / "results.json", result)
    _plot_profiles(rows, out / "profile.png")
    return result


def _plot_profiles(rows: list[dict], path: Path) -> None:
    """The performance profiles with a bootstrap band (the seeds resampled)."""
    import matplotlib  # slow to import: only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # slow to import: only when a figure is drawn

    taus = np.linspace(0.0, 1.0, 201)
    fig, ax = plt.subplots(figsize=(6, 4))
    rng = np.random.default_rng(0)
    for row in rows:
        rates = np.array([c["rate"] for c in row["per_seed"]])
        draws = rates[rng.integers(0, len(rates), size=(2000, len(rates)))]
        band = np.stack([profile(d, taus) for d in draws])
        lo, hi = np.quantile(band, [0.025, 0.975], axis=0)
        ax.plot(taus * 100, profile(rates, taus), label=f"{row['id']} ({len(rates)} seeds)")
        ax.fill_between(taus * 100, lo, hi, alpha=0.2)
    ax.set_xlabel("stage-1 win rate tau (%)")
    ax.set_ylabel("share of seeds above tau")
    ax.set_xlim(50, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
