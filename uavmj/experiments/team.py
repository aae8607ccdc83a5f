"""Several defenders against one attacker, over seeds (``uavmj team``, :mod:`uavmj.cli.team`).

From a multi-seed curriculum (``uavmj curriculum --seeds`` / ``uavmj sweep``: ``RUNS/seed_<k>/``
with ``stage2`` and ``stage3_transfer``), for each seed ``k`` and team size ``N`` of
``counts``, kinds of defender teams (:data:`KINDS`; :data:`DEFAULT_KINDS` unless chosen) meet
two attackers:

=========  ====================================================================================
kind       the N defenders
=========  ====================================================================================
pursuit    the scripted pure-pursuit pilot on every defender
guard      the scripted radar guard (``scripted:guard``, docs/design.md §3.11) on every defender
pn         scripted proportional navigation (``scripted:pn``, N = 3) on every defender
flown      seed k's stage-2 defender (one-defender DDPG) on every defender, no retraining
shared     trained as a team with shared-parameter DDPG (run ``team<N>_shared``)
maddpg     trained as a team with MADDPG, an actor per defender (run ``team<N>_maddpg``, N >= 2)
=========  ====================================================================================

``algo`` (``uavmj team --algo td3``) trains the ``shared`` teams and the retrained attackers
with TD3 or SAC instead of DDPG (the same seam, :mod:`uavmj.agents.algorithms`); MADDPG stays
MADDPG. With ``--set observation.radar=defender`` every defender reads the radar numbers
(docs/design.md §3.10): on a curriculum whose stage 2 trained with them, ``shared`` with N = 1
is the radar defender of stage 4, and ``guard`` and ``pn`` are its scripted counterparts on
the same layouts.

The team runs are ``stage4`` (the defenders learn against seed k's stage-3 attacker, whose lidar
sees them, as it did when it learned), and every actor starts from seed k's stage-2 defender
(zero weights on the team-mates' numbers, :func:`uavmj.agents.networks.widen_inputs`), so a
team begins as ``flown`` flies and the runs measure what training as a team adds. Attackers:
``stage3``, seed k's ``stage3_transfer`` attacker, and ``retrained``: that attacker retrained
against the team (run ``attacker_vs_<kind><N>``, ``stage3``, starting from it). For ``flown``
with N = 1 the stage-3 attacker is its own retrained attacker (it trained against exactly that
defender). Every run has the same budget (``ddpg.episodes``, the paper's 1500 by default) and
settings (the curriculum's ``config.toml``; only ``defender.count`` and the episodes change),
and none is selected: each run's last actors fly, as in the paper-recipe rows of
``uavmj reproduce``.

Every cell (seed, kind, N, attacker) flies ``episodes`` results layouts of
:data:`~uavmj.experiments.reproduce.RESULTS_SEED` (never used for training or selection,
:mod:`uavmj.sim.layouts`), cached in ``OUT/evals/<cell>/seed_<k>.json`` by the policies'
SHA-256. A row gives the attacker's win rate: mean over seeds with a Student-t 95% interval,
per-seed rates, pooled outcome counts and interceptions by defender index. Output:
``OUT/team.json`` (``{"rows": [...]}``), ``OUT/team.md``, ``OUT/team.png``.

Two team runs are runs of the alternating rounds (:data:`SAME_AS_ROUND`): where the curriculum
has finished ``round4_defender`` / ``round5_attacker`` (``uavmj curriculum --rounds 5``), their
seed folders are copied in as ``team1_shared`` / ``attacker_vs_shared1`` and the trainer skips
them if their records match exactly (:func:`adopt_rounds`), which saves two of the runs.

Layout of the training (as ``uavmj curriculum --seeds``): ``OUT/seed_<k>/<run>/``, group
checkpoints in ``OUT/groups/[<group>/]<run>/``; rerunning the command resumes.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from uavmj.agents.policy import TeamPolicy, load_policy
from uavmj.agents.runlog import copy_run_folder, read_run_info_if_any
from uavmj.agents.training import RunResult, RunSpec, train
from uavmj.experiments.evaluation import evaluate
from uavmj.experiments.protocol import (
    ProtocolError,
    cached_evaluation,
    check_finished,
    check_layouts,
    one_side_algorithm,
    policy_file,
    seed_dirs,
    sha256_file,
)
from uavmj.experiments.report import seed_row_stats
from uavmj.experiments.reproduce import RESULTS_SEED, paired_difference
from uavmj.experiments.team_kinds import (
    ATTACKER_TEXT,
    ATTACKERS,
    DEFAULT_KINDS,
    KINDS,
    SCRIPTED,
    TRAINED,
    kind_text,
    row_id,
)
from uavmj.experiments.team_tables import team_figure, team_markdown
from uavmj.sim.atomic import atomic_write_json, atomic_write_text
from uavmj.sim.config import Config, apply_overrides, config_to_dict, load_config
from uavmj.sim.locks import holds_folder

__all__ = [
    "ATTACKERS",
    "DEFAULT_KINDS",
    "KINDS",
    "SAME_AS_ROUND",
    "TeamRun",
    "adopt_rounds",
    "team_cells",
    "team_markdown",
    "team_runs",
    "team_experiment",
]

HEURISTIC = SCRIPTED["pursuit"]
#: each seed's curriculum policies the experiment starts from (per-seed SPECs, see TeamRun)
_SEED_DIR = Path("{runs}") / "seed_{seed}"
ATTACKER = str(policy_file(_SEED_DIR, "stage3_transfer_attacker"))
DEFENDER_1V1 = str(policy_file(_SEED_DIR, "stage2_defender"))


@dataclass(frozen=True)
class TeamRun:
    """One training run of the experiment: ``stage`` with ``count`` defenders; ``opponent``
    and ``init`` are policy specs with ``{seed}`` (per seed) and ``{out}`` (this experiment's
    folder) / ``{runs}`` (the curriculum's) placeholders."""

    name: str
    stage: str
    algo: str
    count: int
    opponent: str | None
    init: str


def _team_name(kind: str, n: int) -> str:
    return f"team{n}_{kind}"


def _retrain_name(kind: str, n: int) -> str:
    return f"attacker_vs_{kind}{n}"


def defender_spec(kind: str, n: int) -> str | None:
    """The defenders of ``kind`` as a per-seed SPEC (None: the scripted pilot)."""
    return {
        "pursuit": None,
        "guard": SCRIPTED["guard"],
        "pn": SCRIPTED["pn"],
        "flown": DEFENDER_1V1,
        "shared": "{out}/seed_{seed}/" + _team_name("shared", n) + "/policy.pt",
        "maddpg": "{out}/seed_{seed}/" + _team_name("maddpg", n),
    }[kind]


def _scripted(spec: str | None) -> bool:
    """Whether a defender SPEC is one of the scripted pilots of :data:`SCRIPTED` (no file
    behind it)."""
    return spec in SCRIPTED.values()


def kinds_for(n: int, kinds: Sequence[str] = DEFAULT_KINDS) -> list[str]:
    """The kinds that exist for ``n`` defenders (MADDPG needs a team)."""
    return [k for k in kinds if not (k == "maddpg" and n < 2)]


def team_runs(
    counts: Sequence[int], kinds: Sequence[str] = DEFAULT_KINDS, algo: str = "ddpg"
) -> list[TeamRun]:
    """The training runs, in order: the teams first, then the retrained attackers; ``algo``
    trains the shared teams and the attackers."""
    runs = []
    for n in counts:
        for kind in kinds_for(n, kinds):
            if kind in TRAINED:
                who = algo if kind == "shared" else "maddpg"
                runs.append(TeamRun(_team_name(kind, n), "stage4", who, n, ATTACKER, DEFENDER_1V1))
    for n in counts:
        for kind in kinds_for(n, kinds):
            if kind == "flown" and n == 1:
                continue  # stage3_transfer trained against exactly this defender
            runs.append(
                TeamRun(_retrain_name(kind, n), "stage3", algo, n, defender_spec(kind, n), ATTACKER)
            )
    return runs


#: team runs that are runs of the alternating rounds (``uavmj curriculum --rounds 5``): the same
#: stage, frozen opponent, start and settings. Round 4 retrains the stage-2 defender against
#: the stage-3 attacker in stage 4 (``team1_shared``), round 5 the stage-3 attacker against
#: that defender (``attacker_vs_shared1``).
SAME_AS_ROUND: dict[str, str] = {
    _team_name("shared", 1): "round4_defender",
    _retrain_name("shared", 1): "round5_attacker",
}


def _finished(run: Path) -> bool:
    """Whether ``run`` has finished: its ``run.json`` says done (a run still training exports
    its policies at every checkpoint, so the files alone do not tell)."""
    return (read_run_info_if_any(run / "run.json") or {}).get("status") == "done"


def adopt_rounds(
    runs: Path,
    out: Path,
    seeds: Sequence[int],
    names: Sequence[str] | None = None,
    algo: str = "ddpg",
) -> list[str]:
    """Copy each finished curriculum round of :data:`SAME_AS_ROUND` (of the team runs
    ``names``, default all) into the team run it equals (``out/seed_<k>/<team run>/``) where
    that folder does not exist yet; return the ``seed_<k>/<team run>`` copied. The trainer
    then skips a copy only if its records match the team run exactly (opponent and start
    hashes, config; see :meth:`uavmj.agents.trainer.Trainer.recorded_finish`) and trains it
    anew otherwise. A round another algorithm trained than ``algo`` is not copied."""
    adopted = []
    for name, round_name in SAME_AS_ROUND.items():
        if names is not None and name not in names:
            continue
        for s in seeds:
            src, dst = runs / f"seed_{s}" / round_name, out / f"seed_{s}" / name
            if dst.exists() or not _finished(src):
                continue
            if (read_run_info_if_any(src / "run.json") or {}).get("algo", "ddpg") != algo:
                continue
            copy_run_folder(src, dst)
            adopted.append(f"seed_{s}/{name}")
    return adopted


def base_config(runs: Path, seed_dir: Path, overrides: Sequence[str] = ()) -> Config:
    """The curriculum's settings (its ``stage3_transfer/config.toml``), then ``overrides``."""
    path = seed_dir / "stage3_transfer" / "config.toml"
    if not path.is_file():
        raise ProtocolError(f"{path} is missing: {runs} holds no finished stage-3 run")
    return apply_overrides(load_config(path), list(overrides))


def _fill(spec: str | None, runs: Path, out: Path) -> str | None:
    return None if spec is None else spec.replace("{runs}", str(runs)).replace("{out}", str(out))


def run_specs(
    runs: Path,
    out: Path,
    seeds: Sequence[int],
    config: Config,
    counts: Sequence[int],
    kinds: Sequence[str] = DEFAULT_KINDS,
    algo: str = "ddpg",
    **options: Any,
) -> list[RunSpec]:
    """The :class:`RunSpec` of every training run (all seeds at once, resumable)."""
    specs = []
    for r in team_runs(counts, kinds, algo):
        cfg = apply_overrides(config, [f"defender.count={r.count}"])
        specs.append(
            RunSpec(
                stage=r.stage,
                out=out / "groups" / r.name,
                config=cfg,
                algo=r.algo,
                seeds=tuple(seeds),
                seed_out=str(out / "seed_{seed}" / r.name),
                opponent=_fill(r.opponent, runs, out),
                init_actor=_fill(r.init, runs, out),
                resume=True,
                name=r.name,
                **options,
            )
        )
    return specs


def train_runs(
    specs: Sequence[RunSpec], train_fn: Callable[[RunSpec], RunResult] = train
) -> dict[str, RunResult]:
    """Train (resume, or skip when done) each run in order; stop at one that stops early."""
    results = {}
    for spec in specs:
        for need in (spec.opponent, spec.init_actor):
            for path in spec.per_seed(need):
                if path is not None and not _scripted(str(path)) and not Path(path).exists():
                    raise FileNotFoundError(
                        f"team run {spec.name} needs {path}: train {Path(path).parent.name} "
                        "first (it has not finished)"
                    )
        results[spec.name] = r = train_fn(spec)
        if not r.done:
            break
    return results


# ----------------------------------------------------------------------------- evaluation
def team_cells(
    counts: Sequence[int], kinds: Sequence[str] = DEFAULT_KINDS
) -> list[tuple[str, int, str]]:
    """Every ``(kind, N, attacker)`` row of the table, in order."""
    return [(k, n, a) for k in kinds for n in counts if k in kinds_for(n, kinds) for a in ATTACKERS]


def _hashed_settings(cfg: Config) -> dict:
    """The config as the evaluation cache hashes it: the ``[observation]`` section (the radar
    option, docs/design.md §3.10) only when it is not the default, so that the evaluations
    cached before that section existed stay valid."""
    d = config_to_dict(cfg)
    if d["observation"] == config_to_dict(Config())["observation"]:
        del d["observation"]
    return d


def _attacker_file(runs: Path, out: Path, seed: int, kind: str, n: int, attacker: str) -> Path:
    if attacker == "stage3" or (kind == "flown" and n == 1):
        return policy_file(runs / f"seed_{seed}", "stage3_transfer_attacker")
    return out / f"seed_{seed}" / _retrain_name(kind, n) / "policy.pt"


def _defender_files(runs: Path, out: Path, seed: int, kind: str, n: int) -> list[Path]:
    spec = _fill(defender_spec(kind, n), runs, out)
    if spec is None or _scripted(spec):
        return []
    path = Path(spec.format(seed=seed))
    return sorted(path.glob("policy_defender_*.pt")) if path.is_dir() else [path]


def _cell_runs(out: Path, seed: int, kind: str, n: int, attacker: str) -> list[Path]:
    """The run folders of this experiment that cell ``(kind, n, attacker)`` of ``seed`` flies
    (its team run, its retrained attacker); the curriculum's policies are checked apart."""
    names = [_team_name(kind, n)] if kind in ("shared", "maddpg") else []
    if attacker == "retrained" and not (kind == "flown" and n == 1):
        names.append(_retrain_name(kind, n))
    return [out / f"seed_{seed}" / name for name in names]


def _cell(
    runs: Path,
    out: Path,
    seed: int,
    kind: str,
    n: int,
    attacker: str,
    config: Config,
    episodes: int,
) -> dict:
    """One evaluation (cached by the policies' SHA-256 and the settings)."""
    a_file = _attacker_file(runs, out, seed, kind, n, attacker)
    d_files = _defender_files(runs, out, seed, kind, n)
    for f in [a_file, *d_files]:
        if not f.is_file():
            raise ProtocolError(f"{f} is missing: train the team runs first (uavmj team)")
    cfg = apply_overrides(config, [f"defender.count={n}"])
    settings = json.dumps(_hashed_settings(cfg), sort_keys=True).encode()
    key = {
        "cell": [kind, n, attacker],
        "config_sha256": hashlib.sha256(settings).hexdigest(),
        "attacker": sha256_file(a_file),
        "defenders": [sha256_file(f) for f in d_files] or SCRIPTED.get(kind, HEURISTIC),
        "episodes": episodes,
        "results_seed": RESULTS_SEED,
    }
    cache = out / "evals" / f"{kind}{n}_{attacker}" / f"seed_{seed}.json"

    def compute() -> dict:
        d_spec = _fill(defender_spec(kind, n), runs, out)
        defender: Any = HEURISTIC if d_spec is None else d_spec.format(seed=seed)
        if kind == "maddpg":
            defender = load_policy(defender, side="defender")
            assert isinstance(defender, TeamPolicy)
        r = evaluate(
            "stage3",
            attacker=str(a_file),
            defender=defender,
            episodes=episodes,
            seed=RESULTS_SEED,
            config=cfg,
        )
        return {
            "seed": seed,
            "rate": r["attacker_win_rate"],
            "episodes": episodes,
            "ci95_wilson": r["attacker_win_ci95"],
            "outcomes": r["outcomes"],
            "interceptions": r["interceptions"],
            "policies": {"attacker": key["attacker"], "defenders": key["defenders"]},
        }

    return cached_evaluation(cache, key, compute)


@holds_folder("out")
def team_experiment(
    runs: str | Path,
    out: str | Path,
    *,
    seeds: Sequence[int] | None = None,
    counts: Sequence[int] = (1, 2, 3),
    kinds: Sequence[str] = DEFAULT_KINDS,
    algo: str = "ddpg",
    overrides: Sequence[str] = (),
    eval_episodes: int = 2000,
    skip_training: bool = False,
    train_fn: Callable[[RunSpec], RunResult] = train,
    progress: bool = True,
    check_specs: Callable[[list[RunSpec]], None] | None = None,
    **options: Any,
) -> dict:
    """Train what is missing (unless ``skip_training``), evaluate every cell, write the tables
    (module docstring). Returns the ``team.json`` dict. ``check_specs`` sees the runs before
    any trains (the command refuses those that would not fit this machine's memory)."""
    one_side_algorithm(algo, "the team runs")
    runs, out = Path(runs).absolute(), Path(out).absolute()
    found = seed_dirs(runs)
    seeds = sorted(found) if seeds is None else sorted(int(s) for s in seeds)
    missing = [s for s in seeds if s not in found]
    if missing:
        raise ProtocolError(f"{runs} has no seed_<k> folder for seeds {missing}")
    for s in seeds:  # the curriculum policies every run and row starts from
        check_finished(found[s], ("stage2_defender", "stage3_transfer_attacker"))
    config = base_config(runs, found[seeds[0]], overrides)
    # copying in a finished round is not training: --no-train takes them too, so that a fresh
    # clone's kept team runs (kept without these copies) evaluate to the whole table
    adopted = adopt_rounds(runs, out, seeds, [r.name for r in team_runs(counts, kinds, algo)], algo)
    if adopted and progress:
        print(f"team: from the curriculum's rounds 4-5: {', '.join(adopted)}", flush=True)
    if not skip_training:
        specs = run_specs(
            runs, out, seeds, config, counts, kinds, algo, progress=progress, **options
        )
        if check_specs is not None and specs:
            check_specs(specs)
        done = train_runs(specs, train_fn)
        if len(done) < len(specs):
            return {"rows": [], "stopped": True}
    check_layouts(RESULTS_SEED)  # the results layouts share no stream with training/selection
    cells, not_trained = [], []
    for cell in team_cells(counts, kinds):
        pending = sorted(
            {str(r.relative_to(out)) for s in seeds for r in _cell_runs(out, s, *cell)
             if not _finished(r)}
        )  # fmt: skip
        if not pending:
            cells.append(cell)
        elif skip_training:  # --no-train on a partial experiment: the finished cells only
            not_trained.append({"id": row_id(*cell), "unfinished_runs": pending})
        else:
            raise ProtocolError(
                f"{out / pending[0]} has not finished: run uavmj team again to resume"
            )
    bar = tqdm(total=len(cells) * len(seeds), desc="team", unit="eval", disable=not progress)
    rows = []
    for kind, n, attacker in cells:
        per = []
        for s in seeds:
            bar.set_postfix_str(f"{kind} N={n} vs {attacker} attacker, seed {s}")
            per.append(_cell(runs, out, s, kind, n, attacker, config, eval_episodes))
            bar.update()
        rows.append(
            {
                "id": row_id(kind, n, attacker),
                "kind": kind,
                "description": kind_text(kind, algo),
                "count": n,
                "attacker": attacker,
                "seeds": seeds,
                "per_seed": [
                    {
                        k: c[k]
                        for k in (
                            "seed",
                            "rate",
                            "episodes",
                            "outcomes",
                            "interceptions",
                            "policies",
                        )
                    }  # fmt: skip
                    for c in per
                ],
                **seed_row_stats(per),
                "interceptions": np.sum([c["interceptions"] for c in per], axis=0).tolist(),
            }
        )
    bar.close()
    result = {
        "rows": rows,
        "algo": algo,  # trained the shared teams and the retrained attackers
        "runs": str(runs),
        "seeds": seeds,
        "counts": list(counts),
        "eval_episodes": eval_episodes,
        "results_seed": RESULTS_SEED,
        "episodes_per_run": config.ddpg.episodes,
        "overrides": list(overrides),  # on the curriculum's settings
        "not_trained": not_trained,  # cells left out by --no-train: their runs have not finished
        "paired": paired_rows(rows),
    }
    atomic_write_json(out / "team.json", result)
    atomic_write_text(out / "team.md", team_markdown(result))
    team_figure(out / "team.png", result)
    return result


#: the comparisons of :func:`paired_rows`, (a, b, what a - b measures): kinds at one N
KIND_PAIRS = (
    ("flown", "pursuit", "the 1v1 DDPG defenders flown as a team minus pure pursuit"),
    ("shared", "flown", "what team training adds: shared-parameter DDPG minus the 1v1 flown team"),
    ("maddpg", "flown", "what team training adds: MADDPG minus the 1v1 flown team"),
    ("maddpg", "shared", "MADDPG minus shared-parameter DDPG"),
    ("guard", "pursuit", "the scripted radar guard minus pure pursuit"),
    ("pn", "guard", "proportional navigation minus the scripted guard"),
    ("shared", "guard", "the team-trained defenders minus the scripted radar guard"),
)


def paired_rows(rows: Sequence[dict]) -> list[dict]:
    """The attacker's win rate in one row minus another, paired by seed (negative: the first
    team holds better): for each attacker and N the kinds of :data:`KIND_PAIRS`; for each
    attacker and kind N defenders minus one defender; for each team the retrained attacker
    minus the stage-3 one (what the attacker regains by adapting to that team)."""
    by = {(r["kind"], r["count"], r["attacker"]): r for r in rows}
    counts = sorted({n for _, n, _ in by})
    pairs = []
    for attacker in ATTACKERS:
        who = ATTACKER_TEXT[attacker]
        for n in counts:
            for a, b, text in KIND_PAIRS:
                if (a, n, attacker) in by and (b, n, attacker) in by:
                    pairs.append((by[(a, n, attacker)], by[(b, n, attacker)],
                                  f"N = {n}, the {who} attacker: {text}"))  # fmt: skip
    for attacker in ATTACKERS:
        who = ATTACKER_TEXT[attacker]
        for kind in KINDS:
            for n in counts:
                if n > 1 and (kind, n, attacker) in by and (kind, 1, attacker) in by:
                    text = f"{kind}, the {who} attacker: {n} defenders minus 1"
                    pairs.append((by[(kind, n, attacker)], by[(kind, 1, attacker)], text))
    # does a team's hold survive an attacker retrained against it? (not for the one flown
    # defender: the stage-3 attacker trained against exactly it)
    for kind in KINDS:
        for n in counts:
            have = (kind, n, "retrained") in by and (kind, n, "stage3") in by
            if have and (kind, n) != ("flown", 1):
                text = f"{kind}, N = {n}: the retrained attacker minus the stage-3 attacker"
                pairs.append((by[(kind, n, "retrained")], by[(kind, n, "stage3")], text))
    return [
        {"a": a["id"], "b": b["id"], "description": text, **paired_difference(a, b)}
        for a, b, text in pairs
    ]
