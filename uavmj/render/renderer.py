"""Off-screen frames of a :class:`~uavmj.sim.physics.UavPhysics`: arena, UAVs, trails, rays, HUD.

:func:`render_frame` is the one entry point (the CLI, the Gymnasium adapters' ``render()`` and
the tests all use it); it keeps one :class:`SceneRenderer` per physics and frame size, so repeated
frames only update the scene. Everything drawn on top of the model (trail markers, lidar rays, the
defender's kill circle) is a *user geom* appended to the ``mjvScene`` after ``mjv_updateScene``:
it lives only in the picture, never in the model, so no ray can hit it.

Cameras:
  ``top``: orthographic, straight down, framing the whole arena and its walls at any aspect ratio
  with a HUD band above it (the paper's Figs. 9-11).
  ``chase:attacker`` / ``chase:defender`` (``chase:defender_<i>`` with several defenders):
  perspective, behind and above one UAV, along its heading.
  Any other name: that fixed camera of the model.

Every UAV on the map (:meth:`~uavmj.sim.physics.UavPhysics.present_uavs`) is drawn with its
trail, rays and, for a defender, its kill circle; each defender has its own colour
(:func:`uavmj.sim.world.uav_rgba`). A defender that crashed and left the episode keeps its
trail up to the crash (docs/design.md §12).

What to draw: :class:`uavmj.render.options.RenderOptions`; the HUD's text: :mod:`uavmj.render.hud`.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import mujoco
import numpy as np

from uavmj.render.backend import gl_context
from uavmj.render.hud import hud_fields, outcome_label, shown_uavs
from uavmj.render.options import RenderOptions, parse_camera
from uavmj.render.trails import TrailRecorder
from uavmj.sim import names
from uavmj.sim.world import uav_rgba

__all__ = ["COLORS", "SceneRenderer", "TopView", "get_renderer", "render_frame"]

#: RGBA colours of the decorations; the sides match the model's attacker/defender materials.
#: Lit from above they come out about 1.5 times brighter (headlight plus sun), so the ray and
#: ring colours are given darker than they look.
COLORS = {
    "attacker": (0.10, 0.35, 0.95, 1.0),
    "defender": (0.90, 0.12, 0.10, 1.0),
    "ray_free": (0.07, 0.42, 0.14, 1.0),
    "ray_hit": (0.70, 0.28, 0.0, 1.0),
    "kill_circle": (0.60, 0.05, 0.40, 1.0),
    "target_ring": (0.55, 0.22, 0.36, 1.0),
    "hud_band": (0.12, 0.12, 0.14, 1.0),
    "hud_text": (0.95, 0.95, 0.95),
    "hud_outcome": (1.0, 0.85, 0.2),
}


@dataclass(frozen=True)
class TrailStyle:
    """How trail steps are drawn in one camera's frame (sizes in km of the scene).

    Frozen and hashable: it is part of the key that decides whether the persistent trail geoms
    can be extended or must be drawn again.
    """

    width_km: float  # width of the bar from one step's position to the next (and of the ring)
    tick_km: float  # size of the larger mark drawn every ``every`` steps
    dot_km: float  # size of the dot at every other step; 0: no dots
    every: int  # steps between larger marks; 0: none
    z_km: float  # height of the trail above the ground


_FONT_SCALES = {
    50: mujoco.mjtFontScale.mjFONTSCALE_50,
    100: mujoco.mjtFontScale.mjFONTSCALE_100,
    150: mujoco.mjtFontScale.mjFONTSCALE_150,
    200: mujoco.mjtFontScale.mjFONTSCALE_200,
}


@dataclass(frozen=True)
class TopView:
    """The top camera's pixel mapping: ``col = (x - left) * scale``, ``row = (top - y) * scale``."""

    scale_px_per_km: float
    left_km: float
    top_km: float
    hud_px: int

    def to_pixel(self, xy_km: np.ndarray) -> np.ndarray:
        """``(..., 2)`` km -> ``(..., 2)`` integer (row, col) pixel indices."""
        xy = np.asarray(xy_km, dtype=float)
        col = (xy[..., 0] - self.left_km) * self.scale_px_per_km
        row = (self.top_km - xy[..., 1]) * self.scale_px_per_km
        return np.stack([np.floor(row), np.floor(col)], axis=-1).astype(int)


_EYE = np.eye(3).ravel()
_BOX = mujoco.mjtGeom.mjGEOM_BOX
_FLAT = 0.01  # half-thickness of the flat decoration boxes, km
_DECOR = mujoco.mjtCatBit.mjCAT_DECOR


class SceneRenderer:
    """One off-screen GL context, MuJoCo render context and scene for one model and frame size.

    Trail geoms persist in the scene between frames of the same :class:`TrailRecorder` episode,
    so a frame only adds the newest step's markers. Not thread-safe; create one per thread.
    :func:`render_frame` caches these per physics.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = 640,
        height: int = 480,
        options: RenderOptions | None = None,
        *,
        max_trail: int = 1000,
    ) -> None:
        self.model = model
        self.width, self.height = int(width), int(height)
        if self.width < 16 or self.height < 16:
            raise ValueError(f"frame size {width}x{height} must be at least 16x16")
        self.options = options or RenderOptions()
        self._closed = True
        self._ctx = gl_context(self.width, self.height)
        self._ctx.make_current()
        self._closed = False
        vis = model.vis
        o = self.options
        # the render context reads these once; the model itself is left as it was
        settings = {
            ("global_", "offwidth"): max(self.width, vis.global_.offwidth),
            ("global_", "offheight"): max(self.height, vis.global_.offheight),
            ("quality", "offsamples"): o.antialias,
            ("quality", "numslices"): o.slices,
            ("quality", "numstacks"): o.stacks,
            ("quality", "numquads"): o.quads,
            ("quality", "shadowsize"): o.shadow_size,
        }
        saved = {(g, name): getattr(getattr(vis, g), name) for g, name in settings}
        try:
            for (g, name), value in settings.items():
                setattr(getattr(vis, g), name, value)
            font = o.font_scale or (150 if self.height >= 900 else 100)
            self._con = mujoco.MjrContext(model, _FONT_SCALES[font].value)
        finally:
            for (g, name), value in saved.items():
                setattr(getattr(vis, g), name, value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self.max_trail = int(max_trail)
        # Model geoms + per trail point and side a marker and a line segment + rings and rays.
        self._scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 4 * self.max_trail + 400)
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = o.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = o.reflections
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = o.skybox
        self._option = mujoco.MjvOption()
        # MuJoCo's own rangefinder lines (yellow): the rays are drawn here, coloured by hit/free.
        self._option.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 0
        self._camera = mujoco.MjvCamera()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._buffer = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._rgba = {k: np.array(v, dtype=np.float32) for k, v in COLORS.items() if len(v) == 4}
        self._row_h = int(self._con.charHeight * 1.3)
        self._persist_key: tuple | None = None  # what the persistent geoms in the scene show
        self._persist_steps = 0  # trail steps already in the scene
        self._persist_end = 0  # scene index after the persistent geoms
        self.top_view: TopView | None = None

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Free the GL resources (also done on garbage collection)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._ctx.make_current()
            self._con.free()
        finally:
            self._ctx.free()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ layout
    def _top_view(self, physics, hud_px: int) -> TopView:
        a = physics.config.arena
        t = a.wall_thickness_km + 0.5
        x0, x1 = a.x_min_km - t, a.x_max_km + t
        y0, y1 = a.y_min_km - t, a.y_max_km + t
        avail_h = max(self.height - hud_px, 1)
        scale = min(self.width / (x1 - x0), avail_h / (y1 - y0))
        left = (x0 + x1) / 2 - self.width / (2 * scale)
        bottom = (y0 + y1) / 2 - avail_h / (2 * scale)  # centred below the HUD band
        top = bottom + self.height / scale
        return TopView(scale, left, top, hud_px)

    def _set_top_camera(self, view: TopView) -> None:
        half_w = self.width / (2 * view.scale_px_per_km)
        half_h = self.height / (2 * view.scale_px_per_km)
        cx, cy = view.left_km + half_w, view.top_km - half_h
        for cam in self._scene.camera:
            cam.pos[:] = (cx, cy, 100.0)
            cam.forward[:] = (0.0, 0.0, -1.0)
            cam.up[:] = (0.0, 1.0, 0.0)
            cam.orthographic = 1
            cam.frustum_center = 0.0
            cam.frustum_width = 0.0  # 0: left and right follow the aspect ratio
            cam.frustum_bottom = -half_h
            cam.frustum_top = half_h
            cam.frustum_near = 1.0
            cam.frustum_far = 200.0

    def _text_width(self, text: str) -> int:
        widths = self._con.charWidth
        return int(sum(widths[ord(c)] if ord(c) < len(widths) else widths[63] for c in text))

    def _hud_rows(self, physics, trails, hud: bool | str, outcome: str | None) -> list:
        """Rows of (left text, right text) that fit the frame width."""
        if not hud:
            return []
        if isinstance(hud, str):
            return [(hud, "")]
        outcome = outcome if outcome is not None else (trails.outcome if trails else None)
        right = outcome_label(outcome)
        pad = 6
        room = self.width - 2 * pad - (self._text_width(right) + 3 * pad if right else 0)
        for level, sep in ((0, "   "), (1, "  "), (2, "  "), (3, "")):
            left = sep.join(hud_fields(physics, trails, level))
            if self._text_width(left) <= room:
                return [(left, right)]
        return [(left, ""), ("", right)] if right else [(left, "")]

    def _draw_hud(self, rows: list, band: bool) -> None:
        con = self._con
        w, rh = self.width, self._row_h
        h = len(rows) * rh + 4
        rect = mujoco.MjrRect(0, self.height - h, w, h)
        if band:
            r, g, b, a = COLORS["hud_band"]
            mujoco.mjr_rectangle(rect, r, g, b, a)
        else:
            mujoco.mjr_rectangle(rect, 0.0, 0.0, 0.0, 0.55)
        # mjr_rectangle leaves the viewport on the band: mjr_text positions are relative to it.
        pad = 6
        for k, (left, right) in enumerate(rows):
            y = (h - 2 - (k + 1) * rh + (rh - con.charHeight) / 2 + 3) / h
            if left:
                r, g, b = COLORS["hud_text"]
                mujoco.mjr_text(mujoco.mjtFont.mjFONT_NORMAL, left, con, pad / w, y, r, g, b)
            if right:
                x = (w - pad - self._text_width(right)) / w
                r, g, b = COLORS["hud_outcome"]
                mujoco.mjr_text(mujoco.mjtFont.mjFONT_NORMAL, right, con, x, y, r, g, b)

    # ------------------------------------------------------------------ user geoms
    # Every decoration is a flat box: MuJoCo's line geoms and round primitives cost 2-5 times
    # more per geom in Mesa's software rasteriser (measured: spheres about 55 us, lines 22 us,
    # boxes 12 us per geom under load), and trails need a geom per step and side.
    def _add(self, gtype, size, pos, rgba, mat=_EYE) -> bool:
        scene = self._scene
        if scene.ngeom >= scene.maxgeom:
            return False
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, gtype, size, pos, mat, rgba)
        g.category = _DECOR
        scene.ngeom += 1
        return True

    def _segment(self, x0, y0, x1, y1, z: float, width_km: float, rgba, extend: float = 0.0):
        """A flat bar from (x0, y0) to (x1, y1), ``width_km`` wide, ends pushed out by
        ``extend`` (so that the bars of a polyline overlap at the joints)."""
        dx, dy = x1 - x0, y1 - y0
        length = math.hypot(dx, dy)
        c, s = (dx / length, dy / length) if length > 1e-9 else (1.0, 0.0)
        return self._add(
            _BOX,
            (length / 2 + extend, width_km / 2, _FLAT),
            ((x0 + x1) / 2, (y0 + y1) / 2, z),
            rgba,
            (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
        )

    def _marker(self, x, y, z: float, half_km: float, heading: float, rgba) -> bool:
        """An octagon (two squares, one turned 45 degrees): the trail's round mark."""
        ok = True
        for a in (heading, heading + math.pi / 4):
            c, s = math.cos(a), math.sin(a)
            ok = ok and self._add(
                _BOX,
                (half_km * 0.92, half_km * 0.92, _FLAT),
                (x, y, z),
                rgba,
                (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
            )
        return ok

    def _ring(self, centre, radius: float, z: float, width_km: float, rgba, n: int) -> None:
        ang = np.linspace(0.0, 2 * math.pi, n + 1)
        xs, ys = centre[0] + radius * np.cos(ang), centre[1] + radius * np.sin(ang)
        for k in range(n):
            self._segment(xs[k], ys[k], xs[k + 1], ys[k + 1], z, width_km, rgba, width_km / 2)

    def _trail_steps(self, trails: TrailRecorder, start: int, style: TrailStyle) -> int:
        """Add the geoms of trail steps ``start..`` (each step's bar from the previous
        position, its dot and every ``style.every`` steps a larger mark); returns the next step."""
        width, tick, dot = style.width_km, style.tick_km, style.dot_km
        every, z = style.every, style.z_km
        tracks = [(self._uav_rgba(u), trails.positions(u)) for u in trails.uavs]
        n = max((len(xy) for _, xy in tracks), default=0)
        for i in range(start, n):
            for rgba, xy in tracks:
                if i >= len(xy):
                    continue
                x, y = xy[i]
                if i > 0:
                    x0, y0 = xy[i - 1]
                    if not self._segment(x0, y0, x, y, z, width, rgba, width / 2):
                        return i
                    heading = math.atan2(y - y0, x - x0)
                else:
                    heading = 0.0
                if every and i % every == 0:
                    if not self._marker(x, y, z + _FLAT, tick, heading, rgba):
                        return i
                elif dot and not self._marker(x, y, z + _FLAT, dot, heading, rgba):
                    return i
        return n

    def _thinned(self, trails: TrailRecorder) -> TrailRecorder:
        """A copy of ``trails`` with at most ``max_trail`` evenly spaced points a side."""
        out = TrailRecorder()
        n = len(trails)
        stride = math.ceil(n / self.max_trail)
        idx = np.unique(np.append(np.arange(0, n, stride), n - 1))
        for uav in trails.uavs:
            xy = trails.positions(uav)
            for x, y in xy[idx[idx < len(xy)]]:
                out.append_point(uav, x, y)
        out.steps, out.ctrl_dt_s, out.outcome = len(idx) - 1, trails.ctrl_dt_s, trails.outcome
        return out

    def _draw_persistent(self, physics, trails, kind: str, style: TrailStyle, n_model: int) -> None:
        """Target ring and trails: kept in the scene, extended by the new steps only."""
        o = self.options
        thin = trails is not None and o.trails and len(trails) > self.max_trail
        key = (
            id(physics.data),
            kind,
            n_model,
            style,
            trails.token if trails is not None and o.trails and not thin else None,
        )
        scene = self._scene
        if key != self._persist_key or thin or self._persist_steps > len(trails or ()):
            scene.ngeom = n_model
            if o.target_ring:
                tg = physics.config.target
                self._ring(
                    (tg.x_km, tg.y_km),
                    tg.radius_km,
                    0.05,
                    style.width_km,
                    self._rgba["target_ring"],
                    48,
                )
            self._persist_key, self._persist_steps = key, 0
        else:
            scene.ngeom = self._persist_end
        if trails is not None and o.trails:
            drawn = self._thinned(trails) if thin else trails
            self._persist_steps = self._trail_steps(drawn, self._persist_steps, style)
        self._persist_end = scene.ngeom

    def _uav_rgba(self, uav: str) -> np.ndarray:
        """A UAV's trail colour (its side's for the attacker and a lone defender)."""
        if uav in self._rgba:
            return self._rgba[uav]
        rgba = np.array(uav_rgba(uav), dtype=np.float32)
        self._rgba[uav] = rgba
        return rgba

    def _draw_rays(self, physics, z: float, width_km: float) -> None:
        offsets = physics.ray_offsets()
        for uav in shown_uavs(physics):
            x, y = physics.position(uav)
            psi = physics.heading(uav)
            rng = physics.config.uav(uav).lidar_range_km
            for phi, d in zip(offsets, physics.ray_distances(uav), strict=True):
                hit = 0.0 <= d < rng
                length = d if hit else rng
                x1, y1 = x + length * math.cos(psi + phi), y + length * math.sin(psi + phi)
                self._segment(
                    x, y, x1, y1, z, width_km, self._rgba["ray_hit" if hit else "ray_free"]
                )

    # ------------------------------------------------------------------ the frame
    def render(
        self,
        physics,
        trails: TrailRecorder | None = None,
        *,
        camera: str = "top",
        hud: bool | str = True,
        outcome: str | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Render ``physics`` (and ``trails``) to an ``(H, W, 3)`` uint8 RGB image.

        Args:
          physics: a UavPhysics built on this renderer's model.
          trails: past positions to draw (None: no trails).
          camera: ``"top"``, ``"chase:<uav>"`` or a model camera's name.
          hud: True for the default HUD (:func:`uavmj.render.hud.hud_text`), a string for a
            custom line, False for none.
          outcome: shown in the HUD (default ``trails.outcome``).
          out: optional ``(H, W, 3)`` uint8 array to write into.
        """
        if self._closed:
            raise RuntimeError("render called after close")
        if physics.model.ptr is not self.model:
            raise ValueError("this SceneRenderer was made for another model")
        m, d = physics.model.ptr, physics.data.ptr
        self._ctx.make_current()
        mujoco.mj_kinematics(m, d)  # mocap obstacles and poses in world frame; no sensors
        kind, arg = parse_camera(camera)
        cfg = physics.config
        h_ray = cfg.lidar.height_km
        cam = self._camera
        if kind == "chase":
            if arg not in shown_uavs(physics):
                raise ValueError(f"camera {camera!r}: the {arg} is not active in this episode")
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            x, y = physics.position(arg)
            cam.lookat[:] = (x, y, h_ray)
            cam.distance = 30.0
            cam.azimuth = math.degrees(physics.heading(arg))
            cam.elevation = -30.0
            cam.orthographic = 0
        else:
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam_name = names.TOP_CAMERA if kind == "top" else arg
            cam.fixedcamid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, cam_name)
            if cam.fixedcamid < 0:
                raise ValueError(f"camera {camera!r} is not in the model (top, chase:<uav>)")
        rows = self._hud_rows(physics, trails, hud, outcome)
        mujoco.mjv_updateScene(
            m, d, self._option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, self._scene
        )
        n_model = self._scene.ngeom
        for light in self._scene.lights[: self._scene.nlight]:
            if self.options.shadows:
                light.castshadow = 1
            if kind == "top":
                light.specular[:] = 0.0  # no glare spot in the middle of the map
        o = self.options
        if kind == "top":
            view = self._top_view(physics, len(rows) * self._row_h + 4 if rows else 0)
            self._set_top_camera(view)
            self.top_view = view
            px = 1.0 / view.scale_px_per_km  # km per pixel
            # Ticks every tick_every steps, or a multiple of it, at least ~9 px apart; a dot at
            # every step only where steps are >= 4 px apart (closer, the bars show every step).
            step_px = cfg.attacker.max_speed_kmps * cfg.sim.ctrl_dt_s * view.scale_px_per_km
            every = o.tick_every * max(1, math.ceil(9.0 / max(step_px * o.tick_every, 1e-9)))
            style = TrailStyle(
                width_km=(1.5 if view.scale_px_per_km < 4 else 2.0) * px,
                tick_km=max(0.3, 2.2 * px),
                dot_km=1.2 * px if step_px >= 4 else 0.0,
                every=every if o.tick_every else 0,
                z_km=h_ray,
            )
            z_ray, z_ring, ray_w, ring_w = (
                h_ray + 0.03,
                cfg.obstacles.height_km + 2.0,
                1.5 * px,
                2 * px,
            )
        else:
            self.top_view = None
            style = TrailStyle(
                width_km=0.15, tick_km=0.3, dot_km=0.12, every=o.tick_every, z_km=h_ray
            )
            z_ray, z_ring, ray_w, ring_w = h_ray, h_ray, 0.1, 0.12
        self._draw_persistent(physics, trails, kind, style, n_model)
        if o.rays:
            self._draw_rays(physics, z_ray, ray_w)
        if o.kill_circle:
            r = cfg.target.kill_radius_km
            for uav in shown_uavs(physics):
                if names.side(uav) == "defender":
                    self._ring(
                        physics.position(uav), r, z_ring, ring_w, self._rgba["kill_circle"], 24
                    )
        mujoco.mjr_render(self._rect, self._scene, self._con)
        if rows:
            self._draw_hud(rows, band=kind == "top")
        mujoco.mjr_readPixels(self._buffer, None, self._rect, self._con)
        if out is None:
            return np.flipud(self._buffer).copy()
        np.copyto(out, np.flipud(self._buffer))
        return out


# ---------------------------------------------------------------------- cached entry point
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_MAX_PER_PHYSICS = 4


def get_renderer(
    physics, width: int = 640, height: int = 480, options: RenderOptions | None = None
) -> SceneRenderer:
    """The cached :class:`SceneRenderer` of ``physics`` at this size and options."""
    options = options or RenderOptions()
    per = _CACHE.get(physics)
    if per is None:
        per = {}
        _CACHE[physics] = per
    key = (int(width), int(height), options)
    r = per.get(key)
    if r is not None and r.model is not physics.model.ptr:
        r.close()
        r = None
    if r is None:
        if len(per) >= _MAX_PER_PHYSICS:
            oldest = next(iter(per))
            per.pop(oldest).close()
        max_trail = int(physics.config.sim.max_steps) + 1
        r = SceneRenderer(physics.model.ptr, width, height, options, max_trail=max_trail)
        per[key] = r
    return r


def render_frame(
    physics,
    trails: TrailRecorder | None = None,
    *,
    width: int = 640,
    height: int = 480,
    camera: str = "top",
    hud: bool | str = True,
    outcome: str | None = None,
    options: RenderOptions | None = None,
) -> np.ndarray:
    """An ``(height, width, 3)`` uint8 RGB frame of ``physics`` with ``trails`` drawn.

    Renderer objects are cached per physics, size and options, so calling this every step is
    cheap (about 20-40 ms at 640x480 on a 2-core CPU with Mesa). See :class:`SceneRenderer`.
    """
    return get_renderer(physics, width, height, options).render(
        physics, trails, camera=camera, hud=hud, outcome=outcome
    )
