"""The paper's results table over training seeds, beside the paper's (``uavmj reproduce``,
:mod:`uavmj.cli.reproduce`).

Unless ``shipped`` it first trains the whole curriculum for every seed at once
(:mod:`uavmj.agents.curriculum`, ``DIR/seed_<k>/<run>/``) into ``runs``, or evaluates the
curriculum already there; with ``shipped`` it flies the policies in ``uavmj/assets/policies``
(one representative seed's, see :func:`representative_seed`). Every row of
:data:`~uavmj.experiments.protocol.ROWS` is evaluated for every seed on the same ``episodes``
results layouts (10,000 as in the paper; :mod:`uavmj.sim.layouts`, never used for training or
selection), and the rows are written to ``out/results.json``::

    {"rows": [{"id", "block", "description", "stage", "side", "paper",
               "seeds", "per_seed": [{"seed", "rate", "episodes", "ci95_wilson", "outcomes",
                                      "policies": {"attacker": sha256, "defender": sha256}}],
               "mean", "ci95", "ci_method", "outcomes"}, ...],
     "transfer": {...}, "paired": [...], "updated_seeds_only": {...} or None,
     "episodes", "results_seed", "model", "seeds", "shipped"}

``rate`` is the attacker's win rate except where ``side`` is the defender (``stage2``, the
defence rows). ``mean`` is over seeds with a two-sided 95% Student-t interval over seeds; with
one seed (or a scripted pilot alone) the interval is Wilson's over episodes and ``ci_method``
says so. ``outcomes`` are pooled over seeds. ``transfer`` pairs the transfer and non-transfer
stage-3 arms by seed, for the win rate and for the training episodes to a success threshold;
``paired`` gives the contrasts of :data:`PAIRED` the same way. ``updated_seeds_only`` repeats
the paper rows over the seeds whose stage-1 run made any update (a reading aid that conditions
on the training log, labelled so).

With ``algo`` other than DDPG (``uavmj reproduce --algo td3``) the curriculum's one-side runs are
that algorithm's (checked in each ``run.json``; the duel stays MADDPG's) and the rows are
:func:`~uavmj.experiments.protocol.recipe_rows`: block ``beyond_<algo>``, ids prefixed
(``td3_stage1``, ...); ``transfer`` and ``paired`` pair those ids by seed and name them (``a``,
``b``), and the file records ``algo``. The default writes what it always wrote.

Each (row, seed) evaluation is cached in ``out/evals/<row>/seed_<k>.json`` under the SHA-256
of its policy files, so an interrupted reproduce resumes and a re-run costs nothing. The
Markdown: :mod:`uavmj.experiments.results_md`; shipping a seed's policies:
:mod:`uavmj.experiments.ship`.
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

from tqdm import tqdm

from uavmj.agents.curriculum import run_curriculum
from uavmj.agents.presets import build_config
from uavmj.agents.runlog import RUN_INFO_LIMIT, machine_info
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.fmt import pct
from uavmj.experiments.plots import plot_curves, plot_outcomes
from uavmj.experiments.protocol import (
    HEURISTIC,
    POLICIES,
    ROWS,
    ProtocolError,
    Row,
    cached_evaluation,
    check_algorithm,
    check_equal_budget,
    check_finished,
    check_layouts,
    check_stage2_opponent,
    policy_file,
    recipe_block,
    recipe_rows,
    row_id,
    seed_dirs,
    sha256_file,
)
from uavmj.experiments.report import (
    bootstrap_ci,
    episodes_to_threshold,
    mean_ci,
    pooled_outcomes,
    read_run,
    seed_row_stats,
)
from uavmj.experiments.report import plot_curves as plot_seed_bands
from uavmj.experiments.results_md import ci_text, results_markdown
from uavmj.experiments.ship import policies_dir
from uavmj.experiments.status import last_logged_row
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.config import Config, apply_overrides
from uavmj.sim.inputs import load_json_file
from uavmj.sim.locks import holds_folder
from uavmj.sim.stats import wilson_interval

__all__ = [
    "DEFAULT_SEEDS",
    "RESULTS_SEED",
    "Source",
    "evaluate_rows",
    "pooled_outcomes",
    "ROWS",
    "paired_difference",
    "reproduce",
]

#: the training seeds when none are given
DEFAULT_SEEDS = tuple(range(10))
#: the results layouts' seed (results stream, :mod:`uavmj.sim.layouts`)
RESULTS_SEED = 0
#: training success threshold of the episodes-to-threshold contrast
THRESHOLD = 0.9

# Further contrasts paired by seed: (row a, row b, what a - b measures). Each pair shares the
# opponent side, so the difference is one policy's against another's on the same seed.
PAIRED: tuple[tuple[str, str, str], ...] = (
    ("stage2", "stage2_pursuit",
     "the stage-2 defender minus pure pursuit, both against the seed's stage-1 attacker"),
    ("stage3_transfer", "stage3_scripted_vs_ddpg_defender",
     "the stage-3 transfer attacker minus the scripted attacker, against the stage-2 defender"),
    ("stage3_transfer_vs_pursuit", "stage3_transfer",
     "the stage-3 transfer attacker against pure pursuit minus against the stage-2 defender "
     "(above 0: the trained defender holds better than pursuit)"),
)  # fmt: skip


# ----------------------------------------------------------------------------- sources
class Source:
    """Where each seed's policies are: a curriculum folder, or the shipped files."""

    def __init__(self, runs: Path | None, shipped_dir: Path | None = None):
        self.shipped = runs is None
        if self.shipped:
            root = Path(shipped_dir or policies_dir())
            meta = {}
            for name in POLICIES:
                p = root / f"{name}.json"
                if (root / f"{name}.pt").is_file() and os.path.lexists(p):
                    meta[name] = load_json_file(p, "provenance file", RUN_INFO_LIMIT)
            seeds = {m.get("seed") for m in meta.values()}
            if not meta:
                raise ProtocolError(
                    f"the shipped policies in {root} carry no provenance (NAME.json): they "
                    "predate the multi-seed protocol; train and ship a set with uavmj reproduce "
                    "--seeds 0-9 --ship"
                )
            if len(seeds) != 1:
                raise ProtocolError(
                    f"the shipped policies in {root} come from seeds {sorted(map(str, seeds))}:"
                    " one seed's set is needed (ship with uavmj reproduce --ship)"
                )
            self.root, self.meta = root, meta
            self.seeds = {int(seeds.pop()): root}
        else:
            self.seeds = seed_dirs(runs)

    def subset(self, seeds: list[int]) -> Source:
        """The same policies, for ``seeds`` only."""
        sub = copy.copy(self)
        sub.seeds = {s: d for s, d in self.seeds.items() if s in seeds}
        return sub

    def file(self, seed: int, name: str) -> Path:
        if self.shipped:
            return self.root / f"{name}.pt"
        return policy_file(self.seeds[seed], name)

    def has(self, seed: int, name: str) -> bool:
        return self.file(seed, name).is_file()


def _row_available(row: Row, src: Source) -> bool:
    return all(src.has(s, p) for s in src.seeds for p in row.policies)


def _check_protocol(rows: list[Row], src: Source, algo: str) -> None:
    """The protocol's rules for the rows about to be evaluated (:mod:`.protocol`)."""
    from uavmj.agents.policy import load_policy  # torch: only when rows are evaluated

    check_layouts(RESULTS_SEED)
    for seed, d in src.seeds.items():
        if not src.shipped:
            check_algorithm(d, sorted({p for row in rows for p in row.policies}), algo)
        for row in rows:
            if row.id == row_id(algo, "stage2"):
                attacker = load_policy(src.file(seed, "stage1_attacker"), side="attacker")
                if src.shipped:
                    want = src.meta["stage2_defender"].get("opponent_sha256")
                    if want != sha256_file(src.file(seed, "stage1_attacker")):
                        raise ProtocolError(
                            "the shipped stage2_defender did not train against the shipped "
                            "stage1_attacker (opponent_sha256 differs)"
                        )
                else:
                    check_stage2_opponent(d, attacker.param_hash())
            if row.stage == "duel" and not src.shipped:
                check_equal_budget(d, row.policies)


# ----------------------------------------------------------------------------- evaluation
def _spec(src: Source, seed: int, name: str | None) -> str | None:
    if name is None:
        return None
    return HEURISTIC if name == HEURISTIC else str(src.file(seed, name))


def _evaluate_cell(
    row: Row,
    seed: int | None,
    src: Source,
    out: Path,
    episodes: int,
    model: str | None,
    overrides: tuple[str, ...] = (),
    tag: str = "evals",
    duels: dict | None = None,
) -> dict:
    """One (row, seed) evaluation, from the cache ``out/<tag>/<row>/seed_<k>.json`` when its
    policies and settings match. ``overrides`` (``section.key=value``) change the evaluation
    world (robustness conditions). ``duels`` memoises the flown episodes by duel (stage, both
    policies' SHA-256, episodes, model, overrides), so that a row and its reverse (the same
    duel, the other side's win rate) fly the layouts once."""
    s = next(iter(src.seeds)) if seed is None else seed
    policies = {
        side: (None if name is None else HEURISTIC if name == HEURISTIC else
               sha256_file(src.file(s, name)))
        for side, name in (("attacker", row.attacker), ("defender", row.defender))
    }  # fmt: skip
    key = {
        "row": row.id,
        "policies": policies,
        "episodes": episodes,
        "results_seed": RESULTS_SEED,
        "model": model,
    }
    if overrides:
        key["overrides"] = list(overrides)
    cache = out / tag / row.id / f"seed_{'none' if seed is None else seed}.json"

    def fly() -> dict:
        config = apply_overrides(Config(), list(overrides)) if overrides else None
        return evaluate(
            row.stage,
            attacker=_spec(src, s, row.attacker),
            defender=_spec(src, s, row.defender),
            episodes=episodes,
            model=model,
            seed=RESULTS_SEED,
            config=config,
        )

    def compute() -> dict:
        if duels is None:
            r = fly()
        else:
            duel = json.dumps([row.stage, {k: v for k, v in key.items() if k != "row"}])
            if duel not in duels:
                duels[duel] = fly()
            r = duels[duel]
        return {
            "seed": seed,
            "rate": r[f"{row.side}_win_rate"],
            "episodes": episodes,
            "ci95_wilson": r[f"{row.side}_win_ci95"],
            "outcomes": r["outcomes"],
            "policies": policies,
            "model": r["model"],
        }

    return cached_evaluation(cache, key, compute)


def evaluate_rows(
    rows: list[Row],
    src: Source,
    out: Path,
    *,
    episodes: int,
    model: str | None = None,
    overrides: tuple[str, ...] = (),
    tag: str = "evals",
    progress: bool = True,
    desc: str = "reproduce",
) -> dict[str, dict]:
    """Every (row, seed) cell of ``rows`` (a scripted-only row once), aggregated per row:
    ``{row id: row dict}`` (see the module docstring for a row's fields)."""
    seed_list = list(src.seeds)
    if not src.shipped:  # a run still training exports its policy at every checkpoint
        for d in src.seeds.values():
            check_finished(d, sorted({p for row in rows for p in row.policies}))
    cells = [(r, s) for r in rows for s in (seed_list if r.policies else [None])]
    bar = tqdm(total=len(cells), desc=desc, unit="eval", disable=not progress)
    results: dict[str, list[dict]] = {}
    duels: dict[str, dict] = {}  # a row and its reverse fly the same episodes once
    for row, s in cells:
        bar.set_postfix_str(f"{row.id} seed {s}")
        results.setdefault(row.id, []).append(
            _evaluate_cell(row, s, src, out, episodes, model, overrides, tag, duels)
        )
        bar.update()
    bar.close()
    return {r.id: _aggregate(r, results[r.id], seed_list) for r in rows}


def _aggregate(row: Row, cells: list[dict], seeds: list[int]) -> dict:
    stats = seed_row_stats(cells)
    if stats["ci95"] is None:  # one cell: the interval over its episodes
        wins = round(cells[0]["rate"] * cells[0]["episodes"])
        stats["ci95"] = list(wilson_interval(wins, cells[0]["episodes"]))
        stats["ci_method"] = (
            "Wilson over episodes (a scripted pilot: no training seed)"
            if not row.policies
            else "Wilson over episodes (one seed: evaluation noise only)"
        )
    per_seed = [
        {k: c[k] for k in ("seed", "rate", "episodes", "ci95_wilson", "outcomes", "policies")}
        for c in cells
    ]
    return {
        "id": row.id,
        "block": row.block,
        "description": row.description,
        "stage": row.stage,
        "attacker": row.attacker,
        "defender": row.defender,
        "side": row.side,
        "paper": row.paper,
        "seeds": [] if not row.policies else list(seeds),
        "per_seed": per_seed,
        **stats,
        "model": cells[0]["model"],
    }


def stage1_updates(seed_dir: Path) -> int | None:
    """The number of network updates seed ``seed_dir``'s stage-1 run made (its log's last
    ``updates``); None without a log."""
    last = last_logged_row(seed_dir / POLICIES["stage1_attacker"].run / "episodes.csv")
    return int(float(last["updates"])) if last and last.get("updates") else None


def _updated_block(
    rows: list[Row], src: Source, out: Path, episodes: int, model: str | None, algo: str
) -> dict | None:
    """The paper rows again over only the seeds whose stage-1 run made an update: a reading aid
    (it conditions on the training log, not on any evaluation), or None when that leaves out
    no seed or every seed. Every cell comes from the cache the rows filled."""
    if src.shipped:
        return None
    updated = [s for s, d in src.seeds.items() if (stage1_updates(d) or 0) > 0]
    if not updated or len(updated) == len(src.seeds):
        return None
    sub = src.subset(updated)
    paper = [r for r in rows if r.block == recipe_block(algo)]
    table = evaluate_rows(paper, sub, out, episodes=episodes, model=model, progress=False)
    return {
        "seeds": updated,
        "left_out": [s for s in src.seeds if s not in updated],
        "rows": list(table.values()),
        "transfer": _transfer(table, sub, algo),
        "paired": _paired(table, algo),
    }


def paired_difference(a: dict, b: dict) -> dict:
    """Row ``a`` minus row ``b``, seed by seed, over the seeds both hold: mean with its
    t-interval (cut to [-1, 1]) and bootstrap interval, and how many seeds are above, below
    or at 0."""
    ra = {c["seed"]: c["rate"] for c in a["per_seed"]}
    rb = {c["seed"]: c["rate"] for c in b["per_seed"]}
    seeds = sorted(set(ra) & set(rb) - {None})
    diffs = [ra[s] - rb[s] for s in seeds]
    return {
        "seeds": seeds,
        **mean_ci(diffs, bounds=(-1, 1)),
        "ci95_bootstrap": bootstrap_ci(diffs),
        "per_seed": {s: ra[s] - rb[s] for s in seeds},
        "above": sum(x > 0 for x in diffs),
        "below": sum(x < 0 for x in diffs),
        "zero": sum(x == 0 for x in diffs),
    }


def _paired(rows: dict[str, dict], algo: str) -> list[dict]:
    """:data:`PAIRED` over ``algo``'s rows (:func:`~uavmj.experiments.protocol.row_id`)."""
    prefix = "" if recipe_block(algo) == "paper" else f"{algo.upper()} recipe, "
    pairs = [(row_id(algo, a), row_id(algo, b), prefix + text) for a, b, text in PAIRED]
    return [
        {"a": a, "b": b, "description": text, **paired_difference(rows[a], rows[b])}
        for a, b, text in pairs
        if a in rows and b in rows and len(rows[a]["per_seed"]) > 1
    ]


def _transfer(rows: dict[str, dict], src: Source, algo: str) -> dict | None:
    """The transfer claim, paired by seed: win-rate difference and episodes to threshold (for
    another algorithm than DDPG: of its rows, named in ``algo``, ``a`` and ``b``)."""
    a, b = (row_id(algo, arm) for arm in ("stage3_transfer", "stage3_scratch"))
    if a not in rows or b not in rows:
        return None
    d = paired_difference(rows[a], rows[b])
    seeds = d.pop("seeds")
    named = {} if recipe_block(algo) == "paper" else {"algo": algo, "a": a, "b": b}
    out = {
        **named,
        "seeds": seeds,
        "transfer_better_seeds": d.pop("above"),
        "transfer_worse_seeds": d.pop("below"),
        "tied_seeds": d.pop("zero"),
        "win_rate_difference": d,
    }
    if src.shipped:
        return out
    ett = {}
    for arm in ("stage3_transfer", "stage3_scratch"):
        ett[arm] = {}
        for s in seeds:
            run = read_run(src.seeds[s] / arm)
            ett[arm][s] = (
                None if run is None else episodes_to_threshold(run["successes"], THRESHOLD)
            )
    both = [s for s in seeds if ett["stage3_transfer"][s] is not None
            and ett["stage3_scratch"][s] is not None]  # fmt: skip
    out["episodes_to_threshold"] = {
        "threshold": THRESHOLD,
        "window": 100,
        "per_seed": ett,
        "reached": {arm: sum(v is not None for v in ett[arm].values()) for arm in ett},
        "paired_seeds": both,
        "difference": mean_ci([ett["stage3_transfer"][s] - ett["stage3_scratch"][s] for s in both]),
    }
    return out


@holds_folder("out")
def reproduce(
    out: Path,
    *,
    shipped: bool,
    runs: Path,
    episodes: int = 10_000,
    seeds: tuple[int, ...] | None = None,
    model: str | None = None,
    preset: str = "paper",
    train_episodes: int | None = None,
    train: bool = True,
    finetune: bool = False,
    progress: bool = True,
    shipped_dir: Path | None = None,
    train_fn=None,
    on_result=None,
    algo: str = "ddpg",
) -> dict:
    """Train (unless ``shipped`` or not ``train``), evaluate every available row for every seed,
    write ``out`` (see the module docstring).

    Args:
        seeds: the training seeds (default 0-9); the curriculum goes to ``runs/seed_<k>/``.
        finetune: also train the fine-tuning runs (the ``beyond`` rows).
        train_fn: how each curriculum run is trained (default :func:`uavmj.agents.training
            .train`; the command line passes its process-group runner).
        on_result: called after each curriculum run with its name and result.
        algo: the algorithm of the curriculum's one-side runs (stages 1-3; the duel is
            MADDPG's): the paper's ``ddpg``, or another whose rows form the block
            ``beyond_<algo>`` (see the module docstring).
    """
    out = Path(out)
    block = recipe_block(algo)  # a ProtocolError names the one-side algorithms
    if block != "paper" and (shipped or finetune):
        raise ProtocolError(
            f"algo = {algo!r}: "
            + ("the shipped policies are the paper recipe's (DDPG); evaluate a curriculum "
               "folder instead" if shipped else "the fine-tuning runs tune DDPG's settings")
        )  # fmt: skip
    if not shipped and train:
        config = build_config(preset, episodes=train_episodes)
        kwargs = {} if train_fn is None else {"train_fn": train_fn}
        run_curriculum(
            Path(runs),
            config,
            seeds=tuple(seeds if seeds is not None else DEFAULT_SEEDS),
            finetune=finetune,
            progress=progress,
            preset=preset,
            on_result=on_result,
            algo=algo,
            **kwargs,
        )
    src = Source(None if shipped else Path(runs), shipped_dir)
    if seeds is not None and not shipped:
        missing = sorted(set(seeds) - set(src.seeds))
        if missing:
            raise FileNotFoundError(f"{runs} holds no seed_{missing[0]}/: train it first")
        src = src.subset(list(seeds))
    rows = [r for r in recipe_rows(algo) if _row_available(r, src)]
    if not any(r.block == block for r in rows):
        recipe = "paper-recipe" if block == "paper" else f"{algo} recipe's"
        raise FileNotFoundError(f"{runs} holds none of the {recipe} policies: train first")
    _check_protocol(rows, src, algo)
    seed_list = list(src.seeds)
    table = evaluate_rows(rows, src, out, episodes=episodes, model=model, progress=progress)
    model_name = next(iter(table.values()))["model"]
    result = {
        "format": "uavmj-results",
        "version": 2,
        "episodes": episodes,
        "results_seed": RESULTS_SEED,
        "model": model_name,
        "seeds": seed_list,
        "shipped": shipped,
        **({} if block == "paper" else {"algo": algo}),
        "rows": list(table.values()),
        "transfer": _transfer(table, src, algo),
        "paired": _paired(table, algo),
        "updated_seeds_only": _updated_block(rows, src, out, episodes, model, algo),
        "machine": machine_info(),  # that wrote this file; each cached cell records its own
    }
    atomic_write_json(out / "results.json", result)
    atomic_write_text(out / "results.md", results_markdown(result))
    for row in result["rows"]:
        print(
            f"{row['id']}: {pct(row['mean'])} [{ci_text(row)}] (paper {pct(row['paper'], scale=1)})"
        )
    _figures(out, result, None if shipped else src)
    return result


def _figures(out: Path, result: dict, src: Source | None) -> None:
    plot_outcomes(
        [
            (r["id"], {"outcomes": r["outcomes"], "episodes": sum(r["outcomes"].values())})
            for r in result["rows"]
        ],  # fmt: skip
        out / "outcomes.png",
        title="outcomes per row, pooled over seeds (paper Fig. 12)",
    )
    folders = list(src.seeds.values()) if src is not None else []
    if folders and all(f.name.startswith("seed_") for f in folders):
        plot_seed_bands(folders[0].parent, out)  # curves_<stage>.png: mean and 95% t-band
        return
    root = folders[0] if folders else None

    def log(run: str) -> Path:
        return root / run if root else policies_dir() / f"{run}_episodes.csv"

    logs = {r: log(r) for r in ("stage1", "stage2", "stage3_transfer", "stage3_scratch")}
    logs = {k: v for k, v in logs.items() if v.exists()}
    for run, fig in (("stage1", "curve_stage1.png"), ("stage2", "curve_stage2.png")):
        if run in logs:
            plot_curves([(run, logs[run])], out / fig, title=f"{run} training")
    if "stage3_transfer" in logs and "stage3_scratch" in logs:
        plot_curves(
            [("transfer", logs["stage3_transfer"]), ("non-transfer", logs["stage3_scratch"])],
            out / "curve_stage3.png",
            title="stage 3: transfer vs non-transfer",
        )
