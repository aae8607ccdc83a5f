"""``--tensorboard``: every numeric column of a seed's episode log, SAC's temperature and each
loss included, as TensorBoard scalars that tensorboard's own reader gets back."""

from __future__ import annotations

import csv
import math

import pytest
from helpers import SMALL

pytest.importorskip("tensorboard")

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from uavmj.agents.training import RunSpec, train  # noqa: E402
from uavmj.sim.config import Config, apply_overrides  # noqa: E402


def test_sac_scalars_per_seed_read_back_with_tensorboards_reader(tmp_path):
    cfg = apply_overrides(Config(), [*SMALL, "ddpg.episodes=4", "sac.learning_starts=30"])
    spec = RunSpec(
        stage="stage1", out=tmp_path, config=cfg, algo="sac", seeds=(0, 1), progress=False,
        tensorboard=True,
    )  # fmt: skip
    train(spec)
    for seed in (0, 1):
        run = tmp_path / f"seed_{seed}"
        with open(run / "episodes.csv") as f:
            rows = list(csv.DictReader(f))
        events = EventAccumulator(str(run / "tb"))
        events.Reload()
        tags = set(events.Tags()["scalars"])
        assert {"critic_loss", "actor_loss", "temperature_loss", "temperature", "return"} <= tags
        for tag in ("temperature", "critic_loss", "return"):
            got = {e.step: e.value for e in events.Scalars(tag)}
            want = {int(r["episode"]): float(r[tag]) for r in rows}
            assert set(got) == set(want)
            for step, v in want.items():
                assert (math.isnan(v) and math.isnan(got[step])) or got[step] == pytest.approx(
                    v, rel=1e-5, abs=1e-6
                )
        # a learned temperature, per seed: it moves away from its start once updates begin
        temps = [float(r["temperature"]) for r in rows if int(r["updates"]) > 0]
        assert temps and all(0 < t <= 1.0 for t in temps) and min(temps) < 1.0
