"""The learners' config sections: DDPG's (the numbers every algorithm shares, Table 5), TD3's
and SAC's own keys."""

from __future__ import annotations

from dataclasses import dataclass

from uavmj.sim.fields import ConfigError, Validated
from uavmj.sim.fields import ranged as _f

__all__ = ["DDPGConfig", "SACConfig", "TD3Config"]


@dataclass(frozen=True)
class DDPGConfig(Validated):
    """DDPG / MADDPG hyperparameters; the defaults are Table 5 of the paper (``paper`` preset)."""

    gamma: float = _f(0.95, 0.0, 1.0, doc="discount factor")
    tau: float = _f(0.01, 0.0, 1.0, doc="soft-update rate of the target networks")
    target_update_every: int = _f(10, 1, 10**6, doc="env steps between soft updates (c)")
    buffer_size: int = _f(100_000, 1, 10**8, doc="replay capacity M")
    batch_size: int = _f(64, 1, 65536, doc="minibatch size")
    actor_lr: float = _f(1e-5, 0.0, 1.0, lo_open=True, doc="actor Adam learning rate")
    critic_lr: float = _f(1e-4, 0.0, 1.0, lo_open=True, doc="critic Adam learning rate")
    epsilon_start: float = _f(0.1, 0.0, 1.0, doc="probability of a uniform random action, start")
    epsilon_end: float = _f(0.0, 0.0, 1.0, doc="... at the last episode (linear decay)")
    noise_sigma_start: float = _f(
        3.0, 0.0, 100.0, doc="Gaussian noise sigma in m/s^2 of acceleration (docs/design.md §3.6)"
    )
    noise_sigma_end: float = _f(0.0, 0.0, 100.0, doc="... at the last episode (linear decay)")
    learning_starts: int = _f(
        100_000, 0, 10**8, doc="transitions stored before updates begin (paper: buffer full)"
    )
    updates_per_step: int = _f(1, 0, 100, doc="gradient updates per env step")
    prior_weight: float = _f(
        0.0,
        0.0,
        1e3,
        doc="DDPG only: weight of a squared-error pull of the actor toward the scripted "
        "optimal-ray pilot's action (0: the paper's DDPG)",
    )
    episodes: int = _f(1500, 1, 10**7, doc="training episodes")
    actor_hidden: tuple[int, ...] = _f((128, 64), 1, 4096, doc="actor hidden layer widths")
    critic_hidden: tuple[int, ...] = _f((128, 64), 1, 4096, doc="critic hidden layer widths")
    checkpoint_every: int = _f(50, 1, 10**6, doc="episodes between checkpoints")

    _prefix = "ddpg."


def _early_start():
    """The ``learning_starts`` of TD3 and SAC: 5,000 transitions, not a full buffer."""
    return _f(
        5_000,
        0,
        10**8,
        doc="transitions stored before updates begin (a full buffer leaves "
        "seeds dead, docs/design.md §7)",
    )


@dataclass(frozen=True)
class TD3Config(Validated):
    """TD3's own keys (Fujimoto et al. 2018); the numbers it shares are in [ddpg] (Table 5)."""

    learning_starts: int = _early_start()
    policy_delay: int = _f(2, 1, 1000, doc="critic steps per actor step and target update (d)")
    target_noise: float = _f(
        0.2, 0.0, 10.0, doc="std of the target-policy smoothing noise, normalised action units"
    )
    target_noise_clip: float = _f(
        0.5, 0.0, 10.0, doc="the smoothing noise is clipped to +-this, normalised action units"
    )
    exploration_noise: float = _f(
        0.1, 0.0, 10.0, doc="std of the Gaussian exploration noise, normalised action units"
    )

    _prefix = "td3."


@dataclass(frozen=True)
class SACConfig(Validated):
    """SAC's own keys (Haarnoja et al. 2018); the numbers it shares are in [ddpg] (Table 5)."""

    learning_starts: int = _early_start()
    init_temperature: float = _f(
        1.0, 0.0, 1e3, lo_open=True, doc="the entropy temperature alpha at the start"
    )
    temperature_lr: float = _f(
        1e-4, 0.0, 1.0, doc="Adam learning rate of log(alpha) (0: alpha stays fixed)"
    )
    target_entropy_per_dim: float = _f(
        -1.0, -100.0, 100.0, doc="target entropy per action component (-1: -dim(A))"
    )
    target_update_every: int = _f(1, 1, 10**6, doc="env steps between soft target updates")
    log_std_min: float = _f(-5.0, -20.0, 0.0, doc="lower bound of the actor's log std")
    log_std_max: float = _f(2.0, -5.0, 5.0, doc="upper bound of the actor's log std")

    def _check_relations(self) -> None:
        if self.log_std_min >= self.log_std_max:
            raise ConfigError(
                f"sac.log_std_min = {self.log_std_min} must be below sac.log_std_max = "
                f"{self.log_std_max}"
            )

    _prefix = "sac."
