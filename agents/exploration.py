"""Exploration shared by DDPG and MADDPG: paper eq. 10-11 and Table 2 step 7.

An action is ``clip(mu(s) + N(0, sigma^2))``; with probability ``epsilon`` it is replaced by a
uniform random action. Both ``epsilon`` and ``sigma`` fall linearly from their start to their end
value over the training episodes (Table 5: 0.1 -> 0 and 3 -> 0). Sigma is in m/s^2 of
acceleration and is applied in normalised units, ``sigma / a_max`` (docs/design.md §3.6: 3 -> 0.15),
to both action components, so that the turn rate gets the same fraction of ``omega_max``.
"""

from __future__ import annotations

import numpy as np

from uavmj.agents.streams import splitmix64
from uavmj.sim.config import DDPGConfig, UavConfig

_TO_UNIT = 2.0**-53

__all__ = [
    "StackedNoise",
    "linear_decay",
    "noise_scale",
    "schedule",
    "schedule_arrays",
    "schedule_summary",
]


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


def schedule_arrays(
    cfg: DDPGConfig, episodes: np.ndarray, uav: UavConfig
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`schedule` for an array of 0-based episodes ``(B,)``: ``(epsilon, sigma)`` ``(B,)``
    each (sigma normalised), with each seed's own episode index."""
    n = cfg.episodes
    frac = np.clip(np.asarray(episodes, np.float64) / max(n - 1, 1), 0.0, 1.0)
    if n <= 1:
        frac = np.ones_like(frac)
    eps = cfg.epsilon_start + (cfg.epsilon_end - cfg.epsilon_start) * frac
    sig = cfg.noise_sigma_start + (cfg.noise_sigma_end - cfg.noise_sigma_start) * frac
    return eps, sig * noise_scale(uav)


class StackedNoise:
    """Exploration of K seeds at once from counter-based random streams (no generator state).

    Seed ``k``'s numbers at (episode ``e``, step ``t``) are SplitMix64 outputs keyed by
    ``SeedSequence([seed, 1])`` at counters ``(e * 2^24 + t) * 16 + j``, so they depend only on
    (seed, episode, step): not on the other seeds, the batch or earlier sessions. Per learner
    and step 5 numbers: 2 uniforms for a Box-Muller pair (the Gaussian noise on both action
    components), 2 for the uniform random action, 1 for the epsilon test.

    Args:
        seeds: ``(K,)`` run seeds.
        learners: learners per seed (1 for DDPG, 2 for MADDPG).
    """

    def __init__(self, seeds: np.ndarray | list[int], learners: int = 1) -> None:
        self.keys = np.array(
            [np.random.SeedSequence([int(s), 1]).generate_state(1, np.uint64)[0] for s in seeds],
            dtype=np.uint64,
        )
        self.learners = int(learners)
        self._j = np.arange(5 * self.learners, dtype=np.uint64)

    def __call__(
        self,
        rows: np.ndarray,
        mu: np.ndarray,
        episode: np.ndarray,
        step: np.ndarray,
        epsilon: np.ndarray,
        sigma: np.ndarray,
    ) -> np.ndarray:
        """Noisy actions of the seeds ``rows (B,)`` (indices into the seeds).

        ``mu``: ``(B, L, 2)`` actor actions, ``episode``/``step``: ``(B,)`` each seed's 0-based
        episode and step, ``epsilon``/``sigma``: ``(B, L)`` schedules (sigma normalised).
        Returns ``(B, L, 2)`` float32 in [-1, 1]: eq. 10, then with probability epsilon a
        uniform action.
        """
        base = (episode.astype(np.uint64) << np.uint64(24)) + step.astype(np.uint64)
        counter = base[:, None] * np.uint64(16) + self._j  # (B, 5 L)
        z = splitmix64(self.keys[rows][:, None], counter)
        u = ((z >> np.uint64(11)).astype(np.float64) * _TO_UNIT).reshape(len(rows), -1, 5)
        radius = np.sqrt(-2.0 * np.log1p(-u[..., 0]))  # 1 - u in (0, 1]
        angle = 2.0 * np.pi * u[..., 1]
        noise = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
        uniform = 2.0 * u[..., 2:4] - 1.0
        take = (u[..., 4] < epsilon)[..., None]
        action = np.where(take, uniform, np.clip(mu + noise * sigma[..., None], -1.0, 1.0))
        return action.astype(np.float32)
