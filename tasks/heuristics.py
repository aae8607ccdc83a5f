"""Scripted pilots: frozen opponents and baselines.

Both read only the UAV's own 11-number observation: the lidar entry marked 2 is the optimal ray
(paper Fig. 4), i.e. the freest direction closest to the goal's line of sight. The attacker's goal
is the target, the defender's the attacker (ground radar), so the same rule gives the lidar
optimal-heading attacker and a pure-pursuit defender that avoids obstacles through its rays.
The scripted defenders that fly on the radar numbers are :mod:`uavmj.tasks.guidance`.
"""

from __future__ import annotations

import numpy as np

from uavmj.sim.config import Config
from uavmj.sim.lidar import OPTIMAL_MARK
from uavmj.sim.world import lidar_offsets_rad


class OptimalRayPilot:
    """Full throttle, turn toward the optimal ray as fast as allowed.

    Args:
      uav: ``"attacker"`` or ``"defender"`` (for its turn-rate limit).
      config: the world's settings (ray angles, limits, control step).
      throttle: action u0 in [-1, 1] (1 = full acceleration).
    """

    #: no state is written by a call: several threads may fly it at once
    thread_safe = True

    def __init__(
        self, uav: str = "attacker", config: Config | None = None, throttle: float = 1.0
    ) -> None:
        config = config or Config()
        self.uav = uav
        self.throttle = float(throttle)
        self._offsets = np.array(lidar_offsets_rad(config.lidar.n_rays, config.lidar.fov_deg))
        #: the observation length it flies with: 4 + lidar.n_rays of its config
        self.obs_dim = 4 + config.lidar.n_rays
        self._max_turn = config.uav(uav).max_turn_rate_radps * config.sim.ctrl_dt_s

    def __call__(self, state: np.ndarray) -> np.ndarray:
        """``state`` ``(..., 4 + n_rays)`` -> action ``(..., 2)`` in [-1, 1]."""
        state = np.asarray(state, dtype=float)
        if state.shape[-1] != self.obs_dim:
            raise ValueError(
                f"the scripted {self.uav} pilot was built for observations of length "
                f"{self.obs_dim} (lidar.n_rays = {self.obs_dim - 4}), got shape {state.shape}: "
                "build it from the run's config"
            )
        rays = state[..., 4:]
        c = np.argmax(rays >= OPTIMAL_MARK - 1e-9, axis=-1)
        turn = np.clip(self._offsets[c] / self._max_turn, -1.0, 1.0)
        return np.stack([np.full(turn.shape, self.throttle), turn], axis=-1)


def optimal_heading_attacker(config: Config | None = None) -> OptimalRayPilot:
    """The lidar optimal-heading attacker (docs/design.md §7: about 99.7% in stage 1)."""
    return OptimalRayPilot("attacker", config)


def pure_pursuit_defender(config: Config | None = None) -> OptimalRayPilot:
    """Turns toward the attacker, avoiding obstacles via the optimal ray."""
    return OptimalRayPilot("defender", config)


HEURISTICS = {"attacker": optimal_heading_attacker, "defender": pure_pursuit_defender}
