"""Episode outcomes (docs/design.md §4): exactly one label per finished episode.

Events are checked after every control step in the priority order of :data:`OUTCOMES` (a crash
is decided before an interception, an interception before reaching the target); ``timeout`` is
the label of an episode truncated at ``sim.max_steps``.
"""

from __future__ import annotations

import numpy as np

#: Every label, in decision priority order (timeout last). Index = outcome code.
OUTCOMES = (
    "attacker_out_of_bounds",
    "attacker_hit_obstacle",
    "defender_out_of_bounds",
    "defender_hit_obstacle",
    "intercepted",
    "target_reached",
    "attacker_passed_defender",
    "timeout",
)
CODE = {name: i for i, name in enumerate(OUTCOMES)}
#: Code of an episode that has not ended.
RUNNING = -1

#: The attack got through or the defender left the fight.
ATTACKER_WINS = frozenset(
    {
        "target_reached",
        "attacker_passed_defender",
        "defender_out_of_bounds",
        "defender_hit_obstacle",
    }
)
#: The target stayed safe: the attacker was destroyed or crashed.
DEFENDER_WINS = frozenset({"intercepted", "attacker_out_of_bounds", "attacker_hit_obstacle"})


def classify(
    attacker_out: np.ndarray,
    attacker_hit: np.ndarray,
    defender_out: np.ndarray,
    defender_hit: np.ndarray,
    intercepted: np.ndarray,
    reached: np.ndarray,
    passed: np.ndarray,
) -> np.ndarray:
    """Outcome code per world (``RUNNING`` where no event fired); arrays of equal shape (bool).

    The first event in :data:`OUTCOMES` order wins.
    """
    conds = [
        np.asarray(c, dtype=bool)
        for c in (
            attacker_out,
            attacker_hit,
            defender_out,
            defender_hit,
            intercepted,
            reached,
            passed,
        )
    ]
    return np.select(conds, list(range(len(conds))), default=RUNNING)
