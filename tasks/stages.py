"""The stage table: every task of the curriculum (paper Table 1) and the duel, defined once.

Each consumer (the dm_control task, the batch, the trainer, evaluation, rendering, reports)
reads who learns, who is frozen, who sees whom, the early end and who wins from here; nothing
else spells out a stage.

>>> STAGES["stage2"].learners, STAGES["stage2"].opponent
(('defender',), 'attacker')
>>> stage_spec("stage3").flying
('attacker', 'defender')
"""

from __future__ import annotations

from dataclasses import dataclass

from uavmj.sim import names
from uavmj.sim.outcomes import ATTACKER_WINS, DEFENDER_WINS


@dataclass(frozen=True)
class StageSpec:
    """One task of the curriculum.

    Attributes:
        name: the task's name (``stage1`` ... ``duel``).
        learners: the sides whose actions come from the agent being trained, in
            :data:`uavmj.sim.names.UAVS` order (every UAV of a side: :meth:`learner_uavs`).
        opponent: the frozen side (flown by a fixed policy; every defender in a world of
            several, :meth:`opponent_uavs`), or None.
        attacker_sees_defender: the attacker's lidar sees the defender's hull; None: the
            setting ``lidar.defender_visible_in_duel`` decides (docs/design.md §3.7).
        early_end: the episode ends when the attacker is closer to the target than the
            defender (docs/design.md §3.5).
        judged_side: whose win rate judges a run of this stage (the learner's; the
            attacker's in the duel).
        wins: the outcomes that count as a win for ``judged_side``.
        init_from_opponent: by default the learner's actor starts from the frozen opponent's
            policy (paper Table 1: the stage-2 defender transfers from the stage-1 attacker).
        description: one line for tables and ``--help``.
        attacker_radar: with ``observation.radar = "both"`` the attacker's observation
            carries the radar numbers about the nearest defender (from stage 3 on; the
            frozen stage-1 attacker of stage 2 flies on its 11, docs/design.md §3.10).
    """

    name: str
    learners: tuple[str, ...]
    opponent: str | None
    attacker_sees_defender: bool | None
    early_end: bool
    judged_side: str
    wins: frozenset[str]
    init_from_opponent: bool
    description: str
    attacker_radar: bool = False

    @property
    def flying(self) -> tuple[str, ...]:
        """Every UAV that flies in this stage (learners and the opponent), in UAVS order."""
        return tuple(u for u in names.UAVS if u in self.learners or u == self.opponent)

    @property
    def joint(self) -> bool:
        """Whether both sides learn (the duel): it needs a joint algorithm (MADDPG)."""
        return len(self.learners) > 1

    @property
    def learner(self) -> str | None:
        """The single learning side, or None when both learn (the duel)."""
        return self.learners[0] if len(self.learners) == 1 else None

    def flying_uavs(self, n_defenders: int = 1) -> tuple[str, ...]:
        """The UAV names that fly in a world of ``n_defenders`` defenders (docs/design.md §12):
        the attacker if it flies, then every defender if the defenders fly."""
        return tuple(u for u in names.world_uavs(n_defenders) if names.side(u) in self.flying)

    def learner_uavs(self, n_defenders: int = 1) -> tuple[str, ...]:
        """The UAVs flown by the learning agent(s): every UAV of the learning sides."""
        return tuple(u for u in self.flying_uavs(n_defenders) if names.side(u) in self.learners)

    def opponent_uavs(self, n_defenders: int = 1) -> tuple[str, ...]:
        """The UAVs flown by the frozen opponent policy (all N defenders in stage 3)."""
        return tuple(u for u in self.flying_uavs(n_defenders) if names.side(u) == self.opponent)

    def sees_defender(self, defender_visible_in_duel: bool) -> bool:
        """Whether the attacker's lidar sees the defender, given the duel's setting."""
        if self.attacker_sees_defender is None:
            return bool(defender_visible_in_duel) and "defender" in self.flying
        return self.attacker_sees_defender and "defender" in self.flying

    def is_win(self, outcome: str | None) -> bool:
        """Whether ``outcome`` is a win for :attr:`judged_side` (a timeout or None is not)."""
        return outcome is not None and outcome in self.wins


STAGES: dict[str, StageSpec] = {
    s.name: s
    for s in (
        StageSpec(
            name="stage1",
            learners=("attacker",),
            opponent=None,
            attacker_sees_defender=False,
            early_end=False,
            judged_side="attacker",
            wins=frozenset({"target_reached"}),
            init_from_opponent=False,
            description="the attacker alone reaches the target among obstacles",
        ),
        StageSpec(
            name="stage2",
            learners=("defender",),
            opponent="attacker",
            attacker_sees_defender=False,
            early_end=True,
            judged_side="defender",
            wins=DEFENDER_WINS,
            init_from_opponent=True,
            description="the defender learns against a frozen attacker",
        ),
        StageSpec(
            name="stage3",
            learners=("attacker",),
            opponent="defender",
            attacker_sees_defender=True,
            early_end=True,
            judged_side="attacker",
            wins=ATTACKER_WINS,
            init_from_opponent=False,
            description="the attacker learns against a frozen defender its lidar sees",
            attacker_radar=True,
        ),
        StageSpec(
            name="stage4",
            learners=("defender",),
            opponent="attacker",
            attacker_sees_defender=True,
            early_end=True,
            judged_side="defender",
            wins=DEFENDER_WINS,
            init_from_opponent=False,
            description="the defender learns against a frozen attacker whose lidar sees it "
            "(alternating rounds 4, 6, ...)",
            attacker_radar=True,
        ),
        StageSpec(
            name="duel",
            learners=("attacker", "defender"),
            opponent=None,
            attacker_sees_defender=None,
            early_end=True,
            judged_side="attacker",
            wins=ATTACKER_WINS,
            init_from_opponent=False,
            description="both UAVs act (MADDPG, cross-play)",
            attacker_radar=True,
        ),
    )
}
#: Task names in table order.
ALL_TASKS: tuple[str, ...] = tuple(STAGES)


class StageError(ValueError):
    """An unknown stage name; the message lists the allowed ones."""


def stage_spec(name: str) -> StageSpec:
    """The :class:`StageSpec` of ``name``; a :class:`StageError` names the allowed ones."""
    try:
        return STAGES[name]
    except (KeyError, TypeError):
        raise StageError(
            f"stage = {name!r} is not allowed: one of {', '.join(ALL_TASKS)}"
        ) from None
