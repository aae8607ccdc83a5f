"""The defender teams of ``uavmj team`` (:mod:`uavmj.experiments.team`), defined once: light
(no torch), so that the command's ``--help`` and argument checks read them too."""

from __future__ import annotations

#: every kind of defender team, in table order
KINDS: tuple[str, ...] = ("pursuit", "guard", "pn", "flown", "shared", "maddpg")
#: the kinds a plain ``uavmj team`` runs (the team experiment of issue 17)
DEFAULT_KINDS: tuple[str, ...] = ("pursuit", "flown", "shared", "maddpg")
#: the kinds flown by a scripted pilot on every defender: their SPEC (``heuristic``: pursuit)
SCRIPTED: dict[str, str] = {
    "pursuit": "heuristic",
    "guard": "scripted:guard",
    "pn": "scripted:pn",
}
#: the attackers every team meets
ATTACKERS: tuple[str, ...] = ("stage3", "retrained")
#: each attacker, for tables and figures
ATTACKER_TEXT = {"stage3": "stage-3", "retrained": "retrained"}
#: the kinds trained as a team by the one-side algorithm (``--algo``) or by MADDPG
TRAINED: tuple[str, ...] = ("shared", "maddpg")


def kind_text(kind: str, algo: str = "ddpg") -> str:
    """What the ``kind`` defenders are, for tables; ``algo`` trained the one-side runs."""
    name = algo.upper()
    return {
        "pursuit": "pure-pursuit pilots",
        "guard": "scripted intercept-point guards (radar; scripted:guard)",
        "pn": "scripted proportional navigation, N = 3 (radar; scripted:pn)",
        "flown": f"1v1 stage-2 {name} defender flown as a team (no retraining)",
        "shared": f"team-trained, shared-parameter {name}",
        "maddpg": "team-trained, MADDPG (an actor per defender, centralised critics)",
    }[kind]


def row_id(kind: str, n: int, attacker: str) -> str:
    """The id of the team table's row of ``n`` ``kind`` defenders against ``attacker``."""
    return f"{kind}{n}_vs_{attacker}_attacker"
