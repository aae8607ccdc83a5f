"""Shipping one seed's policies into ``assets/policies`` with their provenance
(``uavmj reproduce --ship``), and which seed to ship."""

from __future__ import annotations

import shutil
from pathlib import Path

from uavmj.agents.runlog import episode_rows, read_run_info, write_episode_rows
from uavmj.assets import path as asset_path
from uavmj.experiments.protocol import (
    POLICIES,
    ProtocolError,
    policy_file,
    seed_dirs,
    sha256_file,
    trained_against,
)
from uavmj.sim.atomic import atomic_write_json

__all__ = ["policies_dir", "representative_seed", "ship"]


def policies_dir() -> Path:
    """Where shipped policies live in the installed package."""
    return asset_path("policies")


def representative_seed(results: dict) -> int:
    """The median seed of stage-3 transfer: the seed whose win rate is the lower median of the
    seeds' rates (ties: the smaller seed)."""
    row = next(r for r in results["rows"] if r["id"] == "stage3_transfer")
    cells = sorted(row["per_seed"], key=lambda c: (c["rate"], c["seed"]))
    return int(cells[(len(cells) - 1) // 2]["seed"])


def _provenance(name: str, seed: int, seed_dir: Path, shipped_file: Path) -> dict:
    ref = POLICIES[name]
    run = seed_dir / ref.run
    info = read_run_info(run / "run.json")
    opp = trained_against(run)
    opp_path = opp["path"]
    opp_sha = None
    if opp_path and Path(opp_path).is_file():
        opp_sha = sha256_file(Path(opp_path))
    return {
        "name": name,
        "seed": seed,
        "algo": info.get("algo"),
        "stage": info.get("stage"),
        "side": ref.side,
        "block": ref.block,
        "sha256": sha256_file(shipped_file),
        "opponent": None if not opp_sha else opp_path,
        "opponent_sha256": opp_sha,
        "opponent_param_hash": opp["param_hash"],
        "init_actor": info.get("init_actor"),
        "init_agent": info.get("init_agent"),
        "episodes": info.get("episodes"),
        "preset": info.get("preset"),
        "git": info.get("git"),
    }


def ship(runs: Path, dest: Path | None = None, *, seed: int | None = None) -> list[Path]:
    """Copy one seed's policies (default: the only seed) of a curriculum to ``dest`` (default the
    package's ``assets/policies``), each with its config (``NAME.toml``), provenance
    (``NAME.json``: seed, algo, stage, sha256, opponent_sha256, ...) and its run's training log
    (``<run>_episodes.csv``, ``<run>_evals.csv``). Older shipped files are replaced."""
    src = seed_dirs(Path(runs))
    if seed is None:
        if len(src) != 1:
            raise ProtocolError(f"{runs} holds seeds {sorted(src)}: say which one to ship")
        seed = next(iter(src))
    if seed not in src:
        raise FileNotFoundError(f"{runs} holds no seed_{seed}/")
    d = src[seed]
    dest = Path(dest or policies_dir())
    dest.mkdir(parents=True, exist_ok=True)
    names = [n for n, ref in POLICIES.items() if ref.block == "paper"]
    names += [
        n for n, ref in POLICIES.items() if ref.block == "beyond" and policy_file(d, n).is_file()
    ]
    for name in names:
        if not policy_file(d, name).is_file():
            raise FileNotFoundError(
                f"{policy_file(d, name)} is missing: finish the curriculum first"
            )
    for old in dest.glob("*"):
        if old.suffix in (".pt", ".json", ".toml", ".csv") and old.is_file():
            old.unlink()
    written = []
    for name in names:
        ref = POLICIES[name]
        run = d / ref.run
        target = dest / f"{name}.pt"
        shutil.copyfile(policy_file(d, name), target)
        shutil.copyfile(run / "config.toml", dest / f"{name}.toml")
        atomic_write_json(dest / f"{name}.json", _provenance(name, seed, d, target))
        write_episode_rows(episode_rows(run), dest / f"{ref.run}_episodes.csv")
        if (run / "evals.csv").is_file():
            shutil.copyfile(run / "evals.csv", dest / f"{ref.run}_evals.csv")
        written.append(target)
    return written
