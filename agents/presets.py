"""Hyperparameter presets: overlays on :class:`uavmj.sim.config.Config`, then file, overrides,
flags.

- ``paper``: Table 5 exactly (the :class:`~uavmj.sim.config.DDPGConfig` defaults): updates begin
  when the 1e5-transition replay buffer is full.
- ``tuned``: the paper's recipe with updates from 5e3 stored transitions. docs/design.md §7: on the
  kinematic stage 1 this reached 90% last-100 success by about episode 150-190 instead of 300,
  and the final deterministic actor evaluated at 97.8-98.5% (paper preset 99.0%) on 1,000
  layouts. The other changes tried there (a higher actor learning rate, noise kept above zero)
  made the final policy worse, so nothing else changes.
"""

from __future__ import annotations

from pathlib import Path

from uavmj.sim.config import Config, ConfigError, config_from_dict, load_config, replace

__all__ = ["PRESETS", "build_config"]

PRESETS: dict[str, dict[str, dict]] = {
    "paper": {},
    "tuned": {"ddpg": {"learning_starts": 5_000}},
}


def build_config(
    preset: str = "paper",
    config_file: str | Path | None = None,
    overrides: list[str] | None = None,
    *,
    model: str | None = None,
    episodes: int | None = None,
) -> Config:
    """Defaults, then ``preset``, then ``config_file`` (TOML), then ``overrides``
    (``section.key=value``), then the explicit ``model`` and ``episodes``: later wins."""
    if preset not in PRESETS:
        raise ConfigError(f"preset = {preset!r} is not allowed: one of {', '.join(PRESETS)}")
    config = load_config(config_file, overrides, base=config_from_dict(PRESETS[preset], Config()))
    if model is not None:
        config = replace(config, sim={"model": model})
    if episodes is not None:
        config = replace(config, ddpg={"episodes": episodes})
    return config
