"""What a defender's losses are made of (issue 30, part 5).

Each defender flies the same results layouts against one frozen attacker in the single task;
per episode the end is recorded: the outcome, where the attacker was (its distance from the
target's centre) and how close the defender came to it over the episode. Per defender:

* how the attacker's wins end: ``attacker_passed_defender`` (the early end of docs/design.md
  §3.5: the attacker got closer to the target than the defender and the episode stops there),
  ``target_reached``, or a defender's crash;
* where interceptions happen: the attacker's distance from the target's centre at the kill,
  as quantiles;
* near misses: the attacker's wins in which the defender came within ``NEAR_MISS_KM`` of it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uavmj.experiments.episodes import make_env, play_episode
from uavmj.experiments.reproduce import RESULTS_SEED
from uavmj.sim.atomic import atomic_write_json
from uavmj.sim.config import Config
from uavmj.sim.layouts import layout
from uavmj.sim.outcomes import ATTACKER_WINS, DEFENDER_WINS, OUTCOMES

__all__ = ["NEAR_MISS_KM", "anatomy", "episode_end", "loss_anatomy"]

#: a defender that came this close (km) to the attacker it did not stop missed narrowly
NEAR_MISS_KM = 3.0


def episode_end(env, stage: str, policies: dict[str, Callable], index: int) -> dict:
    """Play one episode; its outcome, the attacker's final distance from the target's centre
    (km) and the closest the nearest defender came to the attacker over the episode (km),
    measured at every state as the episode is played."""
    closest = [np.inf]

    def nearest(physics) -> None:
        defenders = [u for u in physics.present_uavs() if u != "attacker"]
        gap = min(physics.distance_between_uavs("attacker", d) for d in defenders)
        closest[0] = min(closest[0], gap)

    rec = play_episode(env, stage, policies, index, on_step=nearest)
    return {
        "outcome": rec.outcome,
        "steps": rec.steps,
        "to_target_km": float(env.physics.distance_to_target("attacker")),
        "closest_km": float(closest[0]),
    }


def anatomy(ends: list[dict]) -> dict:
    """The summary of one defender's episode ends (module docstring)."""
    n = len(ends)
    counts = {o: sum(e["outcome"] == o for e in ends) for o in OUTCOMES}
    wins = [e for e in ends if e["outcome"] in ATTACKER_WINS]
    kills = [e["to_target_km"] for e in ends if e["outcome"] == "intercepted"]
    q = [0.1, 0.25, 0.5, 0.75, 0.9]
    return {
        "episodes": n,
        "defender_win_rate": sum(counts[o] for o in DEFENDER_WINS) / n,
        "outcomes": counts,
        "attacker_wins": {o: counts[o] for o in OUTCOMES if o in ATTACKER_WINS},
        "early_end_share": counts["attacker_passed_defender"] / max(len(wins), 1),
        "intercept_to_target_km": {str(k): float(np.quantile(kills, k)) for k in q}
        if kills
        else None,
        "near_misses": sum(e["closest_km"] <= NEAR_MISS_KM for e in wins),
        "near_miss_km": NEAR_MISS_KM,
    }


def loss_anatomy(
    stage: str,
    attacker: str,
    defenders: dict[str, str],
    out: Path,
    *,
    episodes: int = 300,
    config: Config | None = None,
    progress: bool = True,
) -> dict:
    """Fly every defender SPEC against ``attacker`` on the first ``episodes`` results layouts
    of ``stage`` and write ``out/defence.json`` (``{"rows": [...]}``, a row a defender)."""
    from uavmj.agents.policy import resolve_policy  # torch: keep the CLI fast

    config = config or Config()
    att = resolve_policy(attacker, side="attacker", config=config, flag="--attacker")
    scenarios = [layout(config, "results", RESULTS_SEED, e) for e in range(episodes)]
    rows = []
    bar = tqdm(total=episodes * len(defenders), desc="defence", unit="ep", disable=not progress)
    for name, spec in defenders.items():
        pol = resolve_policy(spec, side="defender", config=config, flag="--defender")
        policies = {"attacker": att, "defender": pol}
        env = make_env(stage, policies=policies, scenario=scenarios, config=config)
        ends = []
        for e in range(episodes):  # each reset takes the next layout of the list
            ends.append(episode_end(env, stage, policies, e))
            bar.update()
        rows.append({"id": name, "defender": spec, "attacker": attacker, **anatomy(ends)})
    bar.close()
    result = {"stage": stage, "results_seed": RESULTS_SEED, "rows": rows}
    atomic_write_json(Path(out) / "defence.json", result)
    return result
