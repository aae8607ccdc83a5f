"""The two UAV motion models behind one interface, chosen by ``sim.model``.

* :class:`KinematicModel`: paper eq. 3 exactly, written into ``qpos``/``qvel``; MuJoCo is used
  only for kinematics and ray casting.
* :class:`DynamicModel`: MuJoCo integrates the motion from the thrust, drag, side-slip and
  yaw-rate actuators built by :mod:`uavmj.sim.world`, over ``sim.n_substeps`` substeps per step.

Both read the commanded acceleration and turn rate from the actuator controls, which
:meth:`uavmj.sim.physics.UavPhysics.set_command` writes and clips.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import mujoco
import numpy as np

from uavmj.sim.geometry import wrap_heading

if TYPE_CHECKING:
    from uavmj.sim.physics import UavPhysics

_SENSOR_OFF = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)

__all__ = [
    "DynamicModel",
    "KinematicModel",
    "UavModel",
    "kinematic_step",
    "make_model",
    "scale_action",
]


def scale_action(
    action: np.ndarray, max_accel: float, max_turn_rate: float
) -> tuple[np.ndarray, np.ndarray]:
    """Normalised action ``(..., 2)`` -> commanded (acceleration km/s^2, turn rate rad/s).

    The action is clipped to [-1, 1]; then a = u0 a_max and omega = u1 omega_max, each clipped
    to its limit. Returns two ``(...)`` arrays.
    """
    u = np.clip(action, -1.0, 1.0)
    accel = np.clip(u[..., 0] * max_accel, -max_accel, max_accel)
    turn = np.clip(u[..., 1] * max_turn_rate, -max_turn_rate, max_turn_rate)
    return accel, turn


def kinematic_step(x, y, heading, speed, accel, turn_rate, dt, max_speed, max_accel, max_turn_rate):
    """Paper eq. 3 on arrays (any matching shapes; km, s, rad).

    The heading is updated first; the position moves with the new heading and the *old* speed;
    the speed is then changed by ``accel * dt`` and clipped to ``[0, max_speed]``. Commands are
    clipped to their limits and the heading is wrapped to ``[0, 2 pi)``.

    Returns:
      ``(x, y, heading, speed)`` after one step.
    """
    a = np.clip(accel, -max_accel, max_accel)
    w = np.clip(turn_rate, -max_turn_rate, max_turn_rate)
    new_heading = heading + w * dt
    new_x = x + speed * dt * np.cos(new_heading)
    new_y = y + speed * dt * np.sin(new_heading)
    new_speed = np.clip(speed + a * dt, 0.0, max_speed)
    return new_x, new_y, wrap_heading(new_heading), new_speed


class UavModel(Protocol):
    """Advances the active UAVs of a :class:`~uavmj.sim.physics.UavPhysics` by one control step."""

    name: str

    def advance(self, physics: UavPhysics, nstep: int) -> None:
        """Advance by ``nstep`` physics timesteps (one control step) and refresh the sensors."""


class KinematicModel:
    """Paper eq. 3, written into qpos (x, y, yaw) and qvel (v cos psi, v sin psi, omega)."""

    name = "kinematic"

    def advance(self, physics: UavPhysics, nstep: int) -> None:
        dt = nstep * physics.model.opt.timestep
        for uav in physics.active_uavs:
            cfg = physics.config.uav(uav)
            accel, turn_rate = physics.command(uav)
            x, y = physics.position(uav)
            x, y, heading, speed = kinematic_step(
                x,
                y,
                physics.heading(uav),
                physics.speed(uav),
                accel,
                turn_rate,
                dt,
                cfg.max_speed_kmps,
                cfg.max_accel_kmps2,
                cfg.max_turn_rate_radps,
            )
            physics.write_state(
                uav,
                float(x),
                float(y),
                float(heading),
                float(speed),
                turn_rate=float(
                    np.clip(turn_rate, -cfg.max_turn_rate_radps, cfg.max_turn_rate_radps)
                ),
            )
        physics.data.time += dt
        physics.update_sensors()


class DynamicModel:
    """MuJoCo actuators: thrust servo with force limit, drag, side-slip damper, yaw-rate servo."""

    name = "dynamic"

    def advance(self, physics: UavPhysics, nstep: int) -> None:
        parked = physics.parked_state()
        model = physics.model.ptr
        # Rays are read once, at the control instant: skip the sensors on every substep.
        model.opt.disableflags |= _SENSOR_OFF
        try:
            mujoco.mj_step(model, physics.data.ptr, nstep)
        finally:
            model.opt.disableflags &= ~_SENSOR_OFF
        physics.restore_parked(parked)
        physics.update_sensors()


def make_model(name: str) -> UavModel:
    """``"kinematic"`` or ``"dynamic"``."""
    if name == "kinematic":
        return KinematicModel()
    if name == "dynamic":
        return DynamicModel()
    raise ValueError(f"sim.model = {name!r} is not allowed: one of 'kinematic', 'dynamic'")
