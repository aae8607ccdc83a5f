"""What a frame draws and how: :class:`RenderOptions`, the camera and frame-size arguments.

Plain data and parsing: importable without MuJoCo or any GL backend.
"""

from __future__ import annotations

from dataclasses import dataclass

from uavmj.sim import names

__all__ = ["RenderOptions", "parse_camera", "parse_frame_size"]


@dataclass(frozen=True)
class RenderOptions:
    """What to draw and how expensively. The defaults are the tuned, fast settings.

    ``antialias`` is the number of MSAA samples of the off-screen buffer; ``slices``, ``stacks``
    and ``quads`` are MuJoCo's tessellation of round and box primitives (``visual/quality``).
    :meth:`mujoco_defaults` gives MuJoCo's own defaults (the slow baseline of the benchmark).
    """

    antialias: int = 0
    shadows: bool = False
    reflections: bool = False
    skybox: bool = False
    slices: int = 16
    stacks: int = 6
    quads: int = 1
    shadow_size: int = 0
    trails: bool = True
    tick_every: int = 5  # a larger trail marker every this many steps (the paper's 5 s); 0: none
    target_ring: bool = True
    rays: bool = True
    kill_circle: bool = True
    font_scale: int | None = None  # 50, 100, 150 or 200; None picks one from the frame height

    @classmethod
    def mujoco_defaults(cls) -> RenderOptions:
        """MuJoCo's default visuals: shadows, reflections, skybox, 4x MSAA, fine tessellation."""
        return cls(
            antialias=4,
            shadows=True,
            reflections=True,
            skybox=True,
            slices=28,
            stacks=16,
            quads=4,
            shadow_size=4096,
        )


def parse_camera(camera: str) -> tuple[str, str | None]:
    """``"top"`` -> ("top", None); ``"chase:attacker"`` -> ("chase", "attacker"); other names
    -> ("fixed", name)."""
    if camera == names.TOP_CAMERA:
        return "top", None
    if camera.startswith("chase"):
        _, _, uav = camera.partition(":")
        uav = uav or "attacker"
        if not names.is_uav(uav):
            raise ValueError(
                f"camera {camera!r}: chase needs one of {', '.join(names.UAVS)} or defender_<i>"
            )
        return "chase", uav
    return "fixed", camera


def parse_frame_size(text: str, label: str = "size") -> tuple[int, int]:
    """``"640x480"`` -> (640, 480); a ValueError (naming ``label``) unless ``WxH`` with both
    in [16, 4096]."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"{label} {text!r} must look like 640x480") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ValueError(f"{label} {text!r}: width and height must be in [16, 4096]")
    return w, h
