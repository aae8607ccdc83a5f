"""The algorithm seam: a third algorithm registered from outside the package trains through the
real command line, checkpoints, resumes after kill -9 bit for bit, and exports a policy that
``uavmj eval`` flies. Nothing under ``agents/`` or ``uavmj/`` names it."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from helpers import SMALL, kill_9_when, set_flags

from uavmj.agents.algorithms import ALGORITHMS, Algorithm, algorithm, register
from uavmj.agents.checkpoint import load_checkpoint
from uavmj.agents.policy import load_policy

#: DDPG with a Huber critic loss instead of the squared error: a learner of its own
TOY = """
import sys

import torch.nn.functional as F

from uavmj.agents.algorithms import ALGORITHMS, Algorithm, register
from uavmj.agents.stacked import StackedDDPG


class HuberDDPG(StackedDDPG):
    def _critic_loss(self, batch):
        import pathlib

        import torch

        pathlib.Path("huber_used").touch()  # the toy's own loss is what trains

        with torch.no_grad():
            next_q = self.critic_target(batch.next_obs, self.actor_target(batch.next_obs))
            y = batch.reward + self.cfg.gamma * batch.discount * next_q
        q = self.critic(batch.obs, batch.action)
        return F.huber_loss(q, y, reduction="none", delta=0.1).mean(1)


if "huber_ddpg" not in ALGORITHMS:  # run as a script, then imported as the learner's module
    register(Algorithm("huber_ddpg", joint=False, learner="toy_algo:HuberDDPG", section="ddpg",
                       losses=("critic_loss", "actor_loss"), summary="DDPG with a Huber critic"))

if __name__ == "__main__":
    from uavmj.cli import main

    sys.exit(main(sys.argv[1:]))
"""

EPISODES = 8


def toy_cli(tmp_path: Path, out: Path, algo: str = "huber_ddpg") -> list[str]:
    return [
        sys.executable,
        str(tmp_path / "toy_algo.py"),
        "train",
        "--stage",
        "stage1",
        "--algo",
        algo,
        "--seeds",
        "0-2",
        "--procs",
        "1",
        "--episodes",
        str(EPISODES),
        "--quiet",
        "--out",
        str(out),
        *set_flags(SMALL),
    ]


def rows(path: Path) -> list[dict]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


@pytest.fixture
def toy(tmp_path):
    (tmp_path / "toy_algo.py").write_text(textwrap.dedent(TOY))
    return tmp_path


def run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    proc = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


def test_a_registered_third_algorithm_trains_resumes_after_kill_9_and_flies(toy):
    full, killed = toy / "full", toy / "killed"
    run(toy_cli(toy, full), toy)
    proc = subprocess.Popen(
        toy_cli(toy, killed), cwd=toy, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    log = killed / "seed_2" / "episodes.csv"
    kill_9_when(proc, lambda: log.exists() and len(log.read_text().splitlines()) - 1 >= 5, 120)
    ck = load_checkpoint(killed / "checkpoint.pt")
    assert ck["algo"] == "huber_ddpg" and ck["episode"] < EPISODES
    run([*toy_cli(toy, killed), "--resume"], toy)
    for seed in range(3):
        a, b = full / f"seed_{seed}", killed / f"seed_{seed}"
        assert rows(a / "episodes.csv") == rows(b / "episodes.csv")
        pa, pb = load_policy(a), load_policy(b)
        assert pa.algo == "huber_ddpg" and pa.param_hash() == pb.param_hash()
        assert json.loads((b / "run.json").read_text())["status"] == "done"
    assert (toy / "huber_used").is_file()  # the toy's own loss is what trained
    # and the exported policy flies in `uavmj eval`, which knows nothing of the toy
    out = toy / "eval.json"
    run(
        [sys.executable, "-m", "uavmj", "eval", "--stage", "stage1", "--attacker",
         str(killed / "seed_1"), "--episodes", "20", "--json", str(out), "--quiet"],
        toy,
    )  # fmt: skip
    result = json.loads(out.read_text())
    assert sum(result["outcomes"].values()) == 20


def test_the_registry_names_its_algorithms_and_refuses_a_second_entry():
    assert {"ddpg", "maddpg", "td3", "sac"} <= set(ALGORITHMS)
    assert algorithm("maddpg").joint and not algorithm("td3").joint
    with pytest.raises(ValueError, match="registered already"):
        register(Algorithm("ddpg", False, "x:y", "ddpg", (), ""))
    with pytest.raises(ValueError, match="'ddpg', 'maddpg', 'td3', 'sac'"):
        algorithm("ppo")


def test_no_module_outside_the_registry_spells_out_an_algorithm_name():
    """The trainer, the CLI's --algo choices, RunSpec validation and the curriculum read the
    registry: outside it, no source line compares against or passes an algorithm literal."""
    root = Path(__file__).resolve().parents[1]
    allowed = {"algorithms.py", "presets.py"}  # the registry; presets are config overlays
    bad = []
    for folder in ("agents", "uavmj/cli"):
        for path in (root / folder).rglob("*.py"):
            if path.name in allowed or "stacked" in path.parts:
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                code = line.split("#")[0]
                for name in ("ddpg", "maddpg", "td3", "sac"):
                    for q in ('"', "'"):
                        lit = f"{q}{name}{q}"
                        if lit in code and ("==" in code or "!=" in code or "algo=" in code):
                            bad.append(f"{path.relative_to(root)}:{n}: {line.strip()}")
    assert not bad, "\n".join(bad)
