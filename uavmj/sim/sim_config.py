"""The simulation sections of the config: ``[dynamics]`` (the MuJoCo actuator model) and
``[sim]`` (time steps, episode length, the model switch). Re-exported by
:mod:`uavmj.sim.config`, where the rest of the config lives."""

from __future__ import annotations

from dataclasses import dataclass

from uavmj.sim.fields import ConfigError
from uavmj.sim.fields import Validated as _Validated
from uavmj.sim.fields import ranged as _f

__all__ = ["MODEL_NAMES", "DynamicsConfig", "SimConfig"]

#: the two UAV models of ``sim.model``
MODEL_NAMES = ("kinematic", "dynamic")


@dataclass(frozen=True)
class DynamicsConfig(_Validated):
    """The dynamic (MuJoCo actuator) UAV model; docs/design.md §6. Unit mass, km and s."""

    mass: float = _f(1.0, 1e-3, 1e3, doc="UAV mass (normalised units)")
    yaw_inertia: float = _f(0.05, 1e-5, 1e3, doc="moment of inertia about the vertical axis")
    speed_gain_per_s: float = _f(
        8.0, 0.1, 1e3, doc="thrust servo gain: force = mass * gain * (v_set - v_fwd)"
    )
    max_thrust_per_mass_kmps2: float = _f(
        0.2, 1e-4, 10.0, doc="thrust limit / mass (10 x a_max by default)"
    )
    drag_per_s: float = _f(
        0.0, 0.0, 100.0, doc="linear aerodynamic drag / mass along the body axis (1/s)"
    )
    side_slip_damping_per_s: float = _f(50.0, 0.0, 1e4, doc="lateral (body-y) damping / mass (1/s)")
    yaw_gain_per_s: float = _f(
        40.0, 0.1, 1e4, doc="yaw-rate servo gain: torque = inertia * gain * (w_cmd - w)"
    )
    max_yaw_torque: float = _f(1.0, 1e-5, 1e4, doc="yaw torque limit")
    min_speed_fraction: float = _f(
        0.0, 0.0, 1.0, doc="stall speed: the speed set-point stays above this x v_max"
    )

    _prefix = "dynamics."


@dataclass(frozen=True)
class SimConfig(_Validated):
    """Time steps, episode length and the UAV model switch."""

    model: str = _f(
        "kinematic",
        choices=MODEL_NAMES,
        doc="kinematic (paper eq. 3 written into qpos) or dynamic (MuJoCo actuators)",
    )
    ctrl_dt_s: float = _f(1.0, 0.001, 100.0, doc="control step dT (paper: 1 s)")
    sim_dt_s: float = _f(
        0.2, 1e-5, 10.0, doc="physics substep of the dynamic model (results/substeps.md)"
    )
    max_steps: int = _f(500, 1, 10**6, doc="steps before truncation (paper: 500)")

    _prefix = "sim."

    @property
    def n_substeps(self) -> int:
        """Physics substeps per control step (``ctrl_dt_s / sim_dt_s``)."""
        return int(round(self.ctrl_dt_s / self.sim_dt_s))

    def _check_relations(self) -> None:
        n = self.ctrl_dt_s / self.sim_dt_s
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ConfigError(
                f"sim.ctrl_dt_s = {self.ctrl_dt_s} must be a whole multiple of "
                f"sim.sim_dt_s = {self.sim_dt_s}"
            )
