"""The HUD line of a frame: time, each UAV's speed and distances, the outcome; text only, no GL."""

from __future__ import annotations

from uavmj.render.trails import TrailRecorder
from uavmj.sim import names

__all__ = ["hud_fields", "hud_text", "outcome_label", "shown_uavs"]


def hud_fields(physics, trails: TrailRecorder | None, level: int) -> list[str]:
    """HUD fields at a level of detail: 0 full, 1 compact, 2 no speeds, 3 time only."""
    t = trails.time_s if trails is not None and len(trails) else float(physics.data.time)
    parts = [f"t {t:3.0f} s"]
    if level >= 3:
        return parts
    active = shown_uavs(physics)
    if "attacker" in active:
        v, d = physics.speed("attacker") * 1000, physics.distance_to_target("attacker")
        parts.append(
            (
                f"attacker {v:3.0f} m/s, {d:4.1f} km to target",
                f"A {v:3.0f} m/s {d:4.1f} km",
                f"A {d:4.1f} km",
            )[level]
        )
    for uav in active:
        if names.side(uav) != "defender":
            continue
        v = physics.speed(uav) * 1000
        tag = "" if uav == "defender" else str(names.defender_index(uav))
        full = "defender" if not tag else f"defender {tag}"
        text = (f"{full} {v:3.0f} m/s", f"D{tag} {v:3.0f} m/s", f"D{tag}")[level]
        if "attacker" in active:
            d = physics.distance_between_uavs("attacker", uav)
            text += (f", {d:4.1f} km to attacker", f" {d:4.1f} km", f" {d:4.1f} km")[level]
        if level < 2 or "attacker" in active:
            parts.append(text)
    return parts


def shown_uavs(physics) -> tuple[str, ...]:
    """The UAVs drawn: those on the map (a parked UAV is absent or has left, §12)."""
    if hasattr(physics, "present_uavs"):
        return physics.present_uavs()
    return tuple(physics.active_uavs)


def outcome_label(outcome: str | None) -> str:
    """``target_reached`` -> ``TARGET REACHED``; nothing for no outcome."""
    return outcome.replace("_", " ").upper() if outcome else ""


def hud_text(physics, trails: TrailRecorder | None = None, outcome: str | None = None) -> str:
    """The default HUD line: time, each active UAV's speed and distance (the attacker's to the
    target centre, a defender's to the attacker), the outcome if known."""
    outcome = outcome if outcome is not None else (trails.outcome if trails else None)
    parts = hud_fields(physics, trails, level=0)
    if outcome:
        parts.append(outcome_label(outcome))
    return "  |  ".join(parts)
