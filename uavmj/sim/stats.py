"""Win rates with Wilson score intervals, and the summary of a Monte Carlo evaluation."""

from __future__ import annotations

import math
from collections.abc import Mapping

from uavmj.sim.outcomes import ATTACKER_WINS, DEFENDER_WINS, OUTCOMES

Z95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``successes / n``.

    Returns ``(0.0, 1.0)`` for ``n == 0``.
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def summarize(
    outcomes: Mapping[str, int],
    *,
    mean_episode_length: float,
    wall_seconds: float,
    env_steps: int,
    **extra,
) -> dict:
    """The evaluation JSON: counts of every label, win rates with Wilson 95% intervals.

    ``attacker_win_rate`` counts :data:`~uavmj.sim.outcomes.ATTACKER_WINS`, ``defender_win_rate``
    :data:`~uavmj.sim.outcomes.DEFENDER_WINS`; in stage 1 (no defender) the attacker's win is
    ``target_reached`` and the defender's rate is that of the attacker's crashes.
    """
    unknown = set(outcomes) - set(OUTCOMES)
    if unknown:
        raise ValueError(f"unknown outcome labels {sorted(unknown)}")
    counts = {label: int(outcomes.get(label, 0)) for label in OUTCOMES}
    n = sum(counts.values())
    a = sum(counts[k] for k in ATTACKER_WINS)
    d = sum(counts[k] for k in DEFENDER_WINS)
    return {
        "episodes": n,
        "outcomes": counts,
        "attacker_win_rate": a / n if n else 0.0,
        "attacker_win_ci95": list(wilson_interval(a, n)),
        "defender_win_rate": d / n if n else 0.0,
        "defender_win_ci95": list(wilson_interval(d, n)),
        "timeout_rate": counts["timeout"] / n if n else 0.0,
        "mean_episode_length": float(mean_episode_length),
        "wall_seconds": float(wall_seconds),
        "env_steps": int(env_steps),
        "env_steps_per_s": env_steps / wall_seconds if wall_seconds > 0 else 0.0,
        **extra,
    }


def format_summary(result: Mapping) -> str:
    """A readable terminal table of a :func:`summarize` result."""
    n = result["episodes"]
    lines = [f"{'outcome':28s} {'count':>8s} {'share':>8s}"]
    for label in OUTCOMES:
        c = result["outcomes"][label]
        lines.append(f"{label:28s} {c:8d} {100 * c / max(n, 1):7.2f}%")
    lo, hi = result["attacker_win_ci95"]
    lines.append(
        f"{'attacker win rate':28s} {100 * result['attacker_win_rate']:7.2f}%  "
        f"(95% CI {100 * lo:.2f}-{100 * hi:.2f}%)"
    )
    lo, hi = result["defender_win_ci95"]
    lines.append(
        f"{'defender win rate':28s} {100 * result['defender_win_rate']:7.2f}%  "
        f"(95% CI {100 * lo:.2f}-{100 * hi:.2f}%)"
    )
    lines.append(
        f"{n} episodes, mean length {result['mean_episode_length']:.1f} steps, "
        f"{result['env_steps']} env-steps in {result['wall_seconds']:.2f} s "
        f"({result['env_steps_per_s']:.0f} steps/s)"
    )
    return "\n".join(lines)
