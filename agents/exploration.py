"""Exploration shared by DDPG and MADDPG: paper eq. 10-11 and Table 2 step 7.

An action is ``clip(mu(s) + N(0, sigma^2))``; with probability ``epsilon`` it is replaced by a
uniform random action. Both ``epsilon`` and ``sigma`` fall linearly from their start to their end
value over the training episodes (Table 5: 0.1 -> 0 and 3 -> 0). Sigma is in m/s^2 of
acceleration and is applied in normalised units, ``sigma / a_max`` (docs/design.md §3.6: 3 -> 0.15),
to both action components, so that the turn rate gets the same fraction of ``omega_max``.
"""

from __future__ import annotations

import numpy as np

from uavmj.sim.config import DDPGConfig, UavConfig

__all__ = ["linear_decay", "noise_scale", "noisy_action", "schedule", "schedule_summary"]


def linear_decay(start: float, end: float, episode: int, episodes: int) -> float:
    """``start`` at episode 0, ``end`` at episode ``episodes - 1``, linear between."""
    if episodes <= 1:
        return float(end)
    frac = min(max(episode / (episodes - 1), 0.0), 1.0)
    return float(start + (end - start) * frac)


def noise_scale(uav: UavConfig) -> float:
    """Normalised action units per m/s^2 of acceleration noise: ``1 / a_max`` (1/20 for Table 3)."""
    return 1.0 / (uav.max_accel_kmps2 * 1000.0)


def schedule(cfg: DDPGConfig, episode: int, uav: UavConfig) -> tuple[float, float]:
    """``(epsilon, sigma_normalised)`` for 0-based ``episode`` of ``cfg.episodes``."""
    eps = linear_decay(cfg.epsilon_start, cfg.epsilon_end, episode, cfg.episodes)
    sigma_mps2 = linear_decay(cfg.noise_sigma_start, cfg.noise_sigma_end, episode, cfg.episodes)
    return eps, sigma_mps2 * noise_scale(uav)


def schedule_summary(cfg: DDPGConfig, at: int | None = None) -> str:
    """One line on the schedule of ``cfg``: start and end of epsilon and of sigma (m/s^2), the
    episode where they reach their end values (0 in the paper), and their values at ``at``."""
    last = max(cfg.episodes - 1, 0)
    text = (
        f"epsilon {cfg.epsilon_start:g} -> {cfg.epsilon_end:g} and sigma "
        f"{cfg.noise_sigma_start:g} -> {cfg.noise_sigma_end:g} m/s^2 over {cfg.episodes} "
        f"episodes, reaching {_end_words(cfg)} at episode {last}"
    )
    if at is not None:
        eps = linear_decay(cfg.epsilon_start, cfg.epsilon_end, at, cfg.episodes)
        sigma = linear_decay(cfg.noise_sigma_start, cfg.noise_sigma_end, at, cfg.episodes)
        text += f"; at episode {at}: epsilon {eps:.4g}, sigma {sigma:.4g} m/s^2"
    return text


def _end_words(cfg: DDPGConfig) -> str:
    if cfg.epsilon_end == 0 and cfg.noise_sigma_end == 0:
        return "0"
    return "their end values"


def noisy_action(
    mu: np.ndarray, epsilon: float, sigma: float, rng: np.random.Generator
) -> np.ndarray:
    """Eq. 10 then epsilon-random: ``(act_dim,)`` in [-1, 1] from the actor's ``mu``.

    The generator is drawn the same number of times whatever the outcome, so that a run's random
    stream does not depend on which branch was taken.
    """
    noise = rng.normal(0.0, 1.0, size=mu.shape) * sigma
    uniform = rng.uniform(-1.0, 1.0, size=mu.shape)
    take_random = rng.random() < epsilon
    action = uniform if take_random else np.clip(mu + noise, -1.0, 1.0)
    return action.astype(np.float32)
