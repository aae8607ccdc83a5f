"""uavmj: MuJoCo-physics 1-vs-1 UAV attack/defence duels among lidar-sensed obstacles.

Importing sets ``MUJOCO_GL=egl`` unless the user chose a backend, so that rendering works headless
(a backend's name in capitals or with blanks around it, ``EGL``, is written as mujoco reads it).
A ``MUJOCO_GL`` that names no backend makes mujoco's own import fail; :func:`gl_backend_error`
says so in one line, listing the backends, before anything imports mujoco (``uavmj`` checks it
first).
"""

from __future__ import annotations

import ctypes.util
import importlib.util
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

#: the off-screen GL backends uavmj renders with (``MUJOCO_GL``; docs/design.md §1)
GL_BACKENDS = ("egl", "osmesa", "glfw")
#: what mujoco and dm_control accept besides the backends: aliases and the on / off switches
_GL_ALIASES = ("", "enable", "enabled", "on", "true", "1")
_GL_OFF = ("disable", "disabled", "off", "false", "0")
# " egl" or "EGL" names egl, but dm_control compares the exact text and fails at its import
_gl = os.environ["MUJOCO_GL"].strip().lower()
if _gl != os.environ["MUJOCO_GL"] and _gl in GL_BACKENDS + _GL_ALIASES + _GL_OFF:
    os.environ["MUJOCO_GL"] = _gl


def available_gl_backends() -> tuple[str, ...]:
    """The backends of :data:`GL_BACKENDS` whose libraries are found here (``egl``: libEGL,
    ``osmesa``: libOSMesa, ``glfw``: the glfw package and a display); found, not started."""
    found = {
        "egl": ctypes.util.find_library("EGL") is not None,
        "osmesa": ctypes.util.find_library("OSMesa") is not None,
        "glfw": importlib.util.find_spec("glfw") is not None and bool(os.environ.get("DISPLAY")),
    }
    return tuple(name for name in GL_BACKENDS if found[name])


def gl_backend_error() -> str | None:
    """One line if ``MUJOCO_GL`` names no backend mujoco knows (its import would fail), with the
    backends and those available here; None if it is usable."""
    value = os.environ.get("MUJOCO_GL", "").strip().lower()
    if value in GL_BACKENDS + _GL_ALIASES + _GL_OFF or sys.platform not in ("linux",):
        return None
    here = ", ".join(available_gl_backends()) or "none: install libegl1 or libosmesa6"
    return (
        f"MUJOCO_GL={os.environ['MUJOCO_GL']!r} is not a GL backend: set it to one of "
        f"{', '.join(GL_BACKENDS)} (available here: {here}), or unset it for egl"
    )
