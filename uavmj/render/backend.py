"""Headless OpenGL contexts for off-screen MuJoCo rendering: EGL first, OSMesa as the fallback.

``MUJOCO_GL`` picks the backend (importing :mod:`uavmj` sets it to ``egl`` unless the user chose
one). With ``egl`` (Mesa llvmpipe on a CPU, the NVIDIA driver on a GPU machine) a failure to load
or initialise EGL falls back to OSMesa; ``osmesa`` uses OSMesa only; ``glfw`` needs a display.
When no backend works, :class:`RenderBackendError` says what was tried and how to fix it.
"""

from __future__ import annotations

import os
import sys

# Importing mujoco loads the MUJOCO_GL backend (and sets PYOPENGL_PLATFORM) as a side effect:
# it happens here, before _choose, so that a fallback there can undo it.
import mujoco  # noqa: F401

from uavmj import GL_BACKENDS, available_gl_backends

__all__ = ["RenderBackendError", "backend_name", "gl_context"]


class RenderBackendError(RuntimeError):
    """No off-screen OpenGL backend could be started."""


_CHOSEN: tuple[str, type] | None = None

_HELP = (
    "uavmj renders off-screen and needs EGL or OSMesa: install Mesa's EGL "
    "(Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri) or OSMesa "
    "(apt-get install libosmesa6), or on a GPU machine the NVIDIA driver's EGL; "
    "then run with MUJOCO_GL=egl (or MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa)."
)


def _forget_opengl() -> None:
    """Drop PyOpenGL modules so that another PYOPENGL_PLATFORM can be loaded."""
    for name in list(sys.modules):
        if name == "OpenGL" or name.startswith("OpenGL."):
            del sys.modules[name]
    for name in ("mujoco.egl", "mujoco.egl.egl_ext", "mujoco.osmesa"):
        sys.modules.pop(name, None)


def _try(name: str) -> type:
    """Import backend ``name`` and prove it by creating and freeing a tiny context."""
    if name == "egl":
        from mujoco.egl import GLContext  # GL backend: chosen at run time
    elif name == "osmesa":
        from mujoco.osmesa import GLContext  # GL backend: chosen at run time
    else:
        from mujoco.glfw import GLContext  # GL backend: chosen at run time
    ctx = GLContext(16, 16)
    try:
        ctx.make_current()
    finally:
        ctx.free()
    return GLContext


def _choose() -> tuple[str, type]:
    global _CHOSEN
    if _CHOSEN is not None:
        return _CHOSEN
    requested = os.environ.get("MUJOCO_GL", "egl").strip().lower() or "egl"
    if requested in ("osmesa",):
        order = ["osmesa"]
    elif requested in ("glfw", "glx"):
        order = ["glfw"]
    elif requested in ("egl", "enable", "enabled", "on", "true", "1"):
        order = ["egl", "osmesa"]
    else:
        here = ", ".join(available_gl_backends()) or "none"
        raise RenderBackendError(
            f"MUJOCO_GL={requested!r} does not render off-screen here; use one of "
            f"{', '.join(GL_BACKENDS)} (available here: {here}). {_HELP}"
        )
    errors = []
    for name in order:
        platform = os.environ.get("PYOPENGL_PLATFORM", "").lower()
        if platform and platform != name and name != "glfw":
            if "OpenGL" in sys.modules:
                _forget_opengl()  # PyOpenGL was loaded for another platform
            os.environ["PYOPENGL_PLATFORM"] = name
        try:
            cls = _try(name)
        except Exception as e:  # ImportError, RuntimeError, GLError, OSError ...
            errors.append(f"{name}: {type(e).__name__}: {e}")
            continue
        if errors:
            print(
                f"uavmj.render: {errors[-1]}; falling back to {name} rendering",
                file=sys.stderr,
            )
        _CHOSEN = (name, cls)
        return _CHOSEN
    raise RenderBackendError(
        "could not create an off-screen OpenGL context (" + "; ".join(errors) + "). " + _HELP
    )


def backend_name() -> str:
    """The backend in use (``"egl"``, ``"osmesa"`` or ``"glfw"``); starts it if needed."""
    return _choose()[0]


def gl_context(width: int, height: int):
    """A new GL context (the ``mujoco.<backend>.GLContext`` class) of at least this size."""
    return _choose()[1](width, height)
