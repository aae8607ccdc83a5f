"""Headless trajectory rendering: top-down and chase frames, mp4 / gif videos, png stills.

>>> from uavmj.render import TrailRecorder, render_frame
>>> trails = TrailRecorder(physics)                 # records the initial state
>>> trails.record(physics)                          # after every control step
>>> frame = render_frame(physics, trails, width=640, height=480, camera="top")

Rendering is off-screen (``MUJOCO_GL=egl``, OSMesa as the fallback; see
:mod:`uavmj.render.backend`). Names are imported lazily so that importing this package (for
:class:`TrailRecorder`, say) starts no OpenGL.
"""

from __future__ import annotations

import importlib

__all__ = [
    "RenderBackendError",
    "RenderOptions",
    "SceneRenderer",
    "TopView",
    "TrailRecorder",
    "VideoWriter",
    "backend_name",
    "get_renderer",
    "hud_text",
    "render_frame",
    "write_still",
]

_WHERE = {
    "RenderBackendError": "backend",
    "backend_name": "backend",
    "RenderOptions": "options",
    "SceneRenderer": "renderer",
    "TopView": "renderer",
    "get_renderer": "renderer",
    "hud_text": "hud",
    "render_frame": "renderer",
    "TrailRecorder": "trails",
    "VideoWriter": "video",
    "write_still": "video",
}


def __getattr__(name: str):
    if name in _WHERE:
        module = importlib.import_module(f"uavmj.render.{_WHERE[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'uavmj.render' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
