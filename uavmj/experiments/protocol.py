"""The results protocol: which policies each row flies, and the checks that make a row fair.

One seed's curriculum (:mod:`uavmj.agents.curriculum`) holds the policies of :data:`POLICIES`;
a multi-seed curriculum holds one such set per seed in ``DIR/seed_<k>/<run>/`` (``uavmj
curriculum --seeds``, ``uavmj sweep``). Every row of :data:`ROWS` is evaluated for every seed
on the same results layouts, and the rows fall in three labelled blocks:

- ``paper``: the paper's recipe alone (Table 5, 1500 episodes a run, the last actor of each run;
  no fine-tuning, no selection). Stage 2 is evaluated against the stage-1 attacker it trained
  against (checked by weight hash, :func:`check_stage2_opponent`); the DDPG-against-MADDPG rows
  pit last actors of runs with the same budget against each other (:func:`check_equal_budget`).
- ``baseline``: the scripted pilots (the optimal-heading attacker, the pure-pursuit defender)
  under the same protocol: against each seed's trained policies, on the same layouts.
- ``beyond``: our additions (the fine-tuning runs with the pilot prior and best-actor selection
  on the selection layouts), only where they were trained.
- ``beyond_<algo>`` ("beyond: <algo> recipe"): the paper's rows for a curriculum whose one-side
  runs (stages 1-3) another algorithm trained, e.g. TD3 (``uavmj sweep --algo td3``, then
  ``uavmj reproduce --algo td3``): :func:`recipe_rows`, ids prefixed (``td3_stage1``, ...); the
  duel stays MADDPG's. Its baselines fly that algorithm's policies under prefixed ids too.

Layouts: training, selection and results layouts come from disjoint streams by construction
(:mod:`uavmj.sim.layouts`, asserted by :func:`check_layouts`).
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from uavmj.agents.algorithms import algorithm, default_algorithm, single_algorithms
from uavmj.agents.runlog import machine_info, read_run_info_if_any
from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.config import load_config
from uavmj.sim.inputs import RESULT_FILE_LIMIT, load_json_file
from uavmj.sim.layouts import PURPOSES, assert_disjoint, padded_entropy
from uavmj.tasks.stages import stage_spec

__all__ = [
    "HEURISTIC",
    "POLICIES",
    "ROWS",
    "PolicyRef",
    "ProtocolError",
    "Row",
    "cached_evaluation",
    "check_equal_budget",
    "check_finished",
    "check_algorithm",
    "check_layouts",
    "check_stage2_opponent",
    "one_side_algorithm",
    "policy_file",
    "recipe_block",
    "recipe_rows",
    "row_id",
    "seed_dirs",
    "sha256_file",
]

HEURISTIC = "heuristic"
SEED_DIR = re.compile(r"^seed_(\d+)$")


class ProtocolError(ValueError):
    """A row cannot be evaluated under the protocol (the message says which rule broke)."""


@dataclass(frozen=True)
class PolicyRef:
    """Where one seed's curriculum keeps a policy: ``<run>/<file>``, flying ``side``."""

    run: str
    file: str
    side: str
    block: str  # "paper" or "beyond"


#: policy name -> where it lives in one seed's curriculum (also the shipped names)
POLICIES: dict[str, PolicyRef] = {
    "stage1_attacker": PolicyRef("stage1", "policy.pt", "attacker", "paper"),
    "stage2_defender": PolicyRef("stage2", "policy.pt", "defender", "paper"),
    "stage3_transfer_attacker": PolicyRef("stage3_transfer", "policy.pt", "attacker", "paper"),
    "stage3_scratch_attacker": PolicyRef("stage3_scratch", "policy.pt", "attacker", "paper"),
    "maddpg_attacker": PolicyRef("maddpg", "policy_attacker.pt", "attacker", "paper"),
    "maddpg_defender": PolicyRef("maddpg", "policy_defender.pt", "defender", "paper"),
    "stage1_finetune_attacker": PolicyRef(
        "stage1_finetune", "policy_best.pt", "attacker", "beyond"
    ),
    "stage3_transfer_finetune_attacker": PolicyRef(
        "stage3_transfer_finetune", "policy_best.pt", "attacker", "beyond"
    ),
    "stage3_scratch_finetune_attacker": PolicyRef(
        "stage3_scratch_finetune", "policy_best.pt", "attacker", "beyond"
    ),
}


@dataclass(frozen=True)
class Row:
    """One row of the results table: ``attacker`` / ``defender`` are :data:`POLICIES` names or
    :data:`HEURISTIC` (the scripted pilot); ``side`` is whose win rate the row reports."""

    id: str
    block: str
    description: str
    stage: str
    attacker: str
    defender: str | None
    side: str
    paper: float | None  # the paper's value in %, None where it has none

    @property
    def policies(self) -> tuple[str, ...]:
        """The trained policies the row flies (no heuristics)."""
        return tuple(p for p in (self.attacker, self.defender) if p not in (None, HEURISTIC))


ROWS: tuple[Row, ...] = (
    # the paper's recipe
    Row("stage1", "paper", "stage 1: the attacker reaches the target", "stage1",
        "stage1_attacker", None, "attacker", 99.29),
    Row("stage2", "paper", "stage 2: the defender wins against the stage-1 attacker it "
        "trained against", "stage2", "stage1_attacker", "stage2_defender", "defender", 55.54),
    Row("stage3_transfer", "paper", "stage 3: the transfer attacker beats the stage-2 defender",
        "stage3", "stage3_transfer_attacker", "stage2_defender", "attacker", 87.56),
    Row("stage3_scratch", "paper", "stage 3: the non-transfer attacker beats the stage-2 "
        "defender", "stage3", "stage3_scratch_attacker", "stage2_defender", "attacker", 86.05),
    Row("maddpg_attacker_vs_ddpg_defender", "paper", "cross-play: the MADDPG attacker beats the "
        "DDPG (stage-2) defender", "duel", "maddpg_attacker", "stage2_defender", "attacker",
        45.2),
    Row("ddpg_attacker_vs_maddpg_defender", "paper", "cross-play: the DDPG (stage-3 transfer) "
        "attacker beats the MADDPG defender", "duel", "stage3_transfer_attacker",
        "maddpg_defender", "attacker", 94.2),
    Row("ddpg_defender_vs_maddpg_attacker", "paper", "cross-play: the DDPG (stage-2) defender "
        "wins against the MADDPG attacker", "duel", "maddpg_attacker", "stage2_defender",
        "defender", 54.8),
    Row("maddpg_defender_vs_ddpg_attacker", "paper", "cross-play: the MADDPG defender wins "
        "against the DDPG (stage-3 transfer) attacker", "duel", "stage3_transfer_attacker",
        "maddpg_defender", "defender", 6.8),
    # the scripted pilots under the same protocol
    Row("stage1_scripted", "baseline", "stage 1: the scripted optimal-heading attacker",
        "stage1", HEURISTIC, None, "attacker", None),
    Row("stage2_pursuit", "baseline", "stage 2: the pure-pursuit defender against the stage-1 "
        "attacker", "stage2", "stage1_attacker", HEURISTIC, "defender", None),
    Row("stage3_scripted_vs_ddpg_defender", "baseline", "stage 3: the scripted attacker beats "
        "the stage-2 defender", "stage3", HEURISTIC, "stage2_defender", "attacker", None),
    Row("stage3_transfer_vs_pursuit", "baseline", "stage 3: the transfer attacker beats the "
        "pure-pursuit defender", "stage3", "stage3_transfer_attacker", HEURISTIC, "attacker",
        None),
    # beyond the paper: fine-tuned, with the pilot prior (stage 1) and best-actor selection
    Row("stage1_finetune", "beyond", "stage 1, fine-tuned with the pilot prior and selected: "
        "the attacker reaches the target", "stage1", "stage1_finetune_attacker", None,
        "attacker", None),
    Row("stage3_transfer_finetune", "beyond", "stage 3, fine-tuned and selected: the transfer "
        "attacker beats the stage-2 defender", "stage3", "stage3_transfer_finetune_attacker",
        "stage2_defender", "attacker", None),
    Row("stage3_scratch_finetune", "beyond", "stage 3, fine-tuned and selected: the "
        "non-transfer attacker beats the stage-2 defender", "stage3",
        "stage3_scratch_finetune_attacker", "stage2_defender", "attacker", None),
)  # fmt: skip


def one_side_algorithm(algo: str, what: str = "the curriculum's one-side runs") -> str:
    """``algo`` checked against the registry: a one-side algorithm (ProtocolError otherwise,
    saying that ``what`` need one)."""
    try:
        if not algorithm(algo).joint:
            return algo
    except ValueError as e:
        raise ProtocolError(str(e)) from None
    raise ProtocolError(
        f"algo = {algo!r} trains both sides: {what} need one of "
        + ", ".join(map(repr, single_algorithms()))
    )


def recipe_block(algo: str) -> str:
    """The block of the paper's rows when ``algo`` trained the one-side runs: ``paper`` for the
    paper's DDPG, else ``beyond_<algo>``."""
    return "paper" if one_side_algorithm(algo) == default_algorithm(False) else f"beyond_{algo}"


def row_id(algo: str, base: str) -> str:
    """The id of row ``base`` of :data:`ROWS` in ``algo``'s block: ``base`` for DDPG, else
    its ``ddpg`` words renamed ``algo`` and the whole prefixed with ``algo`` where it does not
    begin so already (``stage1`` -> ``td3_stage1``, ``maddpg_attacker_vs_ddpg_defender`` ->
    ``td3_maddpg_attacker_vs_td3_defender``, ``ddpg_attacker_vs_maddpg_defender`` ->
    ``td3_attacker_vs_maddpg_defender``)."""
    if recipe_block(algo) == "paper":
        return base
    ddpg = default_algorithm(False)
    renamed = "_".join(algo if w == ddpg else w for w in base.split("_"))
    return renamed if renamed.startswith(f"{algo}_") else f"{algo}_{renamed}"


def recipe_rows(algo: str) -> tuple[Row, ...]:
    """The rows of a curriculum whose one-side runs ``algo`` trained: :data:`ROWS` for the
    paper's DDPG; else every paper and baseline row that flies a trained policy, renamed
    (:func:`row_id`; "DDPG" in the text becomes the algorithm's name, and the text says whose
    recipe), the paper rows in block :func:`recipe_block`, then the scripted stage-1 row as
    it is (it flies no trained policy). No fine-tuned rows: the fine-tuning runs tune DDPG's
    settings."""
    block = recipe_block(algo)
    if block == "paper":
        return ROWS
    name = algo.upper()
    rows = [
        Row(
            row_id(algo, r.id),
            block if r.block == "paper" else r.block,
            f"{name} recipe, " + re.sub(r"\bDDPG\b", name, r.description),
            r.stage,
            r.attacker,
            r.defender,
            r.side,
            r.paper,
        )
        for r in ROWS
        if r.block in ("paper", "baseline") and r.policies
    ]
    return (*rows, *(r for r in ROWS if r.block == "baseline" and not r.policies))


def check_algorithm(seed_dir: Path, names: tuple[str, ...] | list[str], algo: str) -> None:
    """Raise :class:`ProtocolError` unless every run behind the policies ``names`` was trained
    by ``algo``, or by the joint default (MADDPG) for the duel, as its ``run.json`` records (a
    ``run.json`` without ``algo`` predates the registry: the paper's DDPG or MADDPG)."""
    for name in names:
        run = Path(policy_file(seed_dir, name)).parent
        info = _run_info(run)
        joint = stage_spec(info.get("stage", "stage1")).joint
        want = default_algorithm(True) if joint else algo
        got = info.get("algo") or default_algorithm(joint)
        if got != want:
            raise ProtocolError(
                f"{run} was trained by {got} (run.json), not {want}: "
                + (
                    f"evaluate it with --algo {got}"
                    if not algorithm(got).joint
                    else "the duel must be MADDPG's"
                )
            )


def seed_dirs(runs: Path) -> dict[int, Path]:
    """``{seed: folder}`` of a curriculum: its ``seed_<k>/`` folders, or the folder itself as
    one seed (the seed its ``stage1/run.json`` records, else 0)."""
    runs = Path(runs)
    found = {
        int(m.group(1)): d
        for d in sorted(runs.iterdir()) if runs.is_dir()
        for m in [SEED_DIR.match(d.name)] if m and d.is_dir()
    } if runs.is_dir() else {}  # fmt: skip
    if found:
        return dict(sorted(found.items()))
    info = read_run_info_if_any(runs / "stage1" / "run.json") or {}
    return {int(info.get("seed") or 0): runs}


def policy_file(seed_dir: Path, name: str) -> Path:
    """The file of policy ``name`` in one seed's curriculum folder: a :data:`POLICIES` name, or
    ``run:<run>`` for the single learner's ``policy.pt`` of any run (the alternating rounds)."""
    if name.startswith("run:"):
        return Path(seed_dir) / name[len("run:") :] / "policy.pt"
    ref = POLICIES[name]
    return Path(seed_dir) / ref.run / ref.file


def check_finished(seed_dir: Path, names: tuple[str, ...] | list[str]) -> None:
    """Raise :class:`ProtocolError` unless the runs behind the policies ``names`` (as
    :func:`policy_file` takes them) have finished: a run still training exports its policy at
    every checkpoint, so the file alone does not tell."""
    for name in names:
        run = Path(policy_file(seed_dir, name)).parent
        status = _run_info(run).get("status")
        if status != "done":
            raise ProtocolError(
                f"{run} has not finished (run.json status: {status}): wait for it, or resume "
                "its training"
            )


def cached_evaluation(cache: Path, key: dict, compute: Callable[[], dict]) -> dict:
    """``{"key": key, **compute(), "machine": ...}``, read from ``cache`` when it holds this
    very key (the policies' SHA-256 and the settings), else computed and written there
    atomically with the machine that computed it (:func:`~uavmj.agents.runlog.machine_info`:
    a few close episodes of 10,000 can end otherwise on another kind of CPU)."""
    if os.path.lexists(cache):
        data = load_json_file(cache, "evaluation cache", RESULT_FILE_LIMIT)
        if data.get("key") == key:
            return data
    data = {"key": key, **compute(), "machine": machine_info()}
    atomic_write_json(cache, data)
    return data


def sha256_file(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _run_info(run_dir: Path) -> dict:
    path = Path(run_dir) / "run.json"
    info = read_run_info_if_any(path)
    if info is None:
        raise ProtocolError(f"{path} is missing: the run has not started")
    return info


def trained_against(run_dir: Path) -> dict:
    """``{"path", "param_hash"}`` of the frozen opponent a run trained against, from its
    ``run.json`` (the weight hash is the trainer's record, one per seed of its group)."""
    info = _run_info(run_dir)
    hashes = info.get("opponent_hash")
    if isinstance(hashes, list):
        seeds = (info.get("group") or {}).get("seeds") or [info.get("seed")]
        i = seeds.index(info.get("seed")) if info.get("seed") in seeds else len(hashes)
        hashes = hashes[i] if i < len(hashes) else None
    return {"path": info.get("opponent"), "param_hash": hashes}


def check_stage2_opponent(seed_dir: Path, attacker_param_hash: str) -> None:
    """Raise :class:`ProtocolError` unless the stage-2 defender of ``seed_dir`` trained against
    the attacker whose weights hash to ``attacker_param_hash`` (the stage-2 row's attacker)."""
    opp = trained_against(Path(seed_dir) / POLICIES["stage2_defender"].run)
    if opp["param_hash"] is None:
        raise ProtocolError(
            f"{seed_dir}/stage2/run.json records no opponent weights: cannot check that the "
            "stage-2 row flies the attacker its defender trained against"
        )
    if opp["param_hash"] != attacker_param_hash:
        raise ProtocolError(
            f"the stage-2 defender of {seed_dir} trained against {opp['path']}, not against "
            "the stage-1 attacker the stage-2 row would fly (their weights differ)"
        )


def check_equal_budget(seed_dir: Path, names: tuple[str, ...]) -> None:
    """Raise :class:`ProtocolError` unless the runs of policies ``names`` had the same training
    episodes and none of them was fine-tuned or selected (the cross-play rule)."""
    budgets = {}
    for name in names:
        ref = POLICIES[name]
        run = Path(seed_dir) / ref.run
        info = _run_info(run)
        if info.get("init_agent") or ref.file == "policy_best.pt":
            raise ProtocolError(f"{name} of {seed_dir} was fine-tuned or selected")
        budgets[name] = load_config(run / "config.toml").ddpg.episodes
    if len(set(budgets.values())) > 1:
        raise ProtocolError(
            f"unequal training budgets in {seed_dir}: "
            + ", ".join(f"{n} {e} episodes" for n, e in budgets.items())
        )


def check_layouts(results_seed: int) -> None:
    """Assert the three layout streams are disjoint (:func:`uavmj.sim.layouts.assert_disjoint`)
    and that the results layouts of ``results_seed`` are drawn from the results stream."""
    assert_disjoint()
    word = padded_entropy("results", results_seed, 0)[-1]
    others = {p: padded_entropy(p, 0, 0)[-1] for p in PURPOSES if p != "results"}
    assert word not in others.values(), f"results layouts share a stream with {others}"
