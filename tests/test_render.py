"""Off-screen rendering: frames, trails, videos, stills and the ``uavmj render`` command.

References are independent of the renderer's code: pixel positions come from the arena geometry
(the top camera's mapping is checked against the rendered walls), colours from hue tests.
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np
import pytest

import uavmj  # noqa: F401  (sets MUJOCO_GL=egl)
from uavmj.sim.config import Config, load_config, replace
from uavmj.sim.physics import make_physics
from uavmj.sim.scenarios import load_scenarios

render = pytest.importorskip("uavmj.render.renderer")
from uavmj.cli import render as commands  # noqa: E402
from uavmj.render.hud import hud_text  # noqa: E402
from uavmj.render.trails import TrailRecorder  # noqa: E402
from uavmj.render.video import VideoWriter, video_format, write_still  # noqa: E402

iio = pytest.importorskip("imageio.v3")


def _gl_works() -> bool:
    try:
        from uavmj.render.backend import backend_name

        backend_name()
        return True
    except Exception:
        return False


pytestmark = pytest.mark.skipif(not _gl_works(), reason="no off-screen OpenGL (EGL/OSMesa)")

OBSTACLES = np.array(
    [
        [30.0, 30.0, 4.0],
        [50.0, 60.0, 4.0],
        [70.0, 20.0, 4.0],
        [20.0, 60.0, 5.0],
        [45.0, 40.0, 5.0],
        [80.0, 45.0, 5.0],
        [60.0, 35.0, 6.0],
        [35.0, 15.0, 6.0],
        [75.0, 65.0, 6.0],
    ]
)


def _physics(active=("attacker", "defender")):
    p = make_physics(Config())
    p.set_obstacles(OBSTACLES)
    p.set_active(active)
    p.set_pose("attacker", 10.0, 10.0, math.pi / 4, 0.2)
    if "defender" in active:
        p.set_pose("defender", 90.0, 70.0, 5 * math.pi / 4, 0.2)
    p.update_sensors()
    return p


def _fly(p, trails, steps=30):
    """Both UAVs fly straight toward the arena centre (no policy, no collisions)."""
    frames = []
    for _ in range(steps):
        for uav in p.active_uavs:
            p.set_action(uav, np.array([0.0, 0.0]))
        p.step(p.config.sim.n_substeps)
        trails.record(p)
        frames.append(render.render_frame(p, trails, width=320, height=240))
    return frames


def _blue(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (b > 150) & (b > r + 80) & (b > g + 30)


def _red(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r > 150) & (r > g + 80) & (g < 110) & (b < 110)  # not the pink target ring


def test_frame_shape_not_blank_and_mapping_matches_walls():
    p = _physics()
    img = render.render_frame(p, None, width=320, height=240, hud=False)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert img.std() > 10  # not a blank frame
    view = render.get_renderer(p, 320, 240).top_view
    # The arena's interior corners map inside the picture and the centre is ground (light).
    centre = view.to_pixel(np.array([50.0, 5.0]))
    assert img[centre[0], centre[1]].mean() > 150
    # An obstacle centre is dark.
    row, col = view.to_pixel(OBSTACLES[6, :2])
    assert img[row, col].mean() < 110
    # Just outside the east wall is background (black), just inside is ground.
    r_in, c_in = view.to_pixel(np.array([98.0, 40.0]))
    r_out, c_out = view.to_pixel(np.array([103.0, 40.0]))
    assert img[r_in, c_in].mean() > 150
    assert img[r_out, c_out].mean() < 60


def test_trails_of_both_colours_in_last_frame_and_frames_change():
    p = _physics()
    trails = TrailRecorder(p)
    frames = _fly(p, trails, steps=25)
    assert len(trails) == 26 and trails.positions("attacker").shape == (26, 2)
    assert not np.array_equal(frames[0], frames[-1])
    last = frames[-1]
    view = render.get_renderer(p, 320, 240).top_view
    # Halfway along each trail there is a pixel of that side's colour.
    for uav, is_colour in (("attacker", _blue), ("defender", _red)):
        xy = trails.positions(uav)[10]
        row, col = view.to_pixel(xy)
        patch = last[max(row - 2, 0) : row + 3, max(col - 2, 0) : col + 3]
        assert is_colour(patch).any(), f"no {uav} trail pixel near {xy}"
    assert _blue(last).sum() > 20 and _red(last).sum() > 20


def test_chase_camera_and_hud_string():
    p = _physics()
    trails = TrailRecorder(p)
    _fly(p, trails, steps=3)
    img = render.render_frame(
        p, trails, width=160, height=120, camera="chase:defender", hud="custom hud"
    )
    assert img.shape == (120, 160, 3) and img.std() > 5
    with pytest.raises(ValueError):
        render.render_frame(p, trails, width=160, height=120, camera="chase:nobody")


def test_hud_text_names_outcome():
    p = _physics()
    trails = TrailRecorder(p)
    trails.finish("intercepted")
    text = hud_text(p, trails)
    assert "INTERCEPTED" in text and "km to target" in text and "t " in text


def test_renderer_is_cached_per_physics_and_size():
    p = _physics()
    a = render.get_renderer(p, 320, 240)
    assert render.get_renderer(p, 320, 240) is a
    assert render.get_renderer(p, 160, 120) is not a


def test_inactive_uav_not_drawn_and_stage1_frame():
    p = _physics(active=("attacker",))
    trails = TrailRecorder(p)
    frames = _fly(p, trails, steps=5)
    assert trails.uavs == ("attacker",)
    assert not _red(frames[-1][40:]).any()  # no defender (below the HUD band)


def test_video_mp4_decodes_with_one_frame_per_step(tmp_path):
    p = _physics()
    trails = TrailRecorder(p)
    path = tmp_path / "clip.mp4"
    with VideoWriter(path, fps=10) as video:
        video.append(render.render_frame(p, trails, width=320, height=240))
        for frame in _fly(p, trails, steps=12):
            video.append(frame)
    frames = iio.imread(path, index=None)
    assert frames.shape == (13, 240, 320, 3)
    assert frames[-1].std() > 10
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.1


def test_gif_and_still(tmp_path):
    frames = [np.full((40, 48, 3), k * 20, np.uint8) for k in range(5)]
    gif = tmp_path / "a.gif"
    with VideoWriter(gif, fps=5) as video:
        for f in frames:
            video.append(f)
    assert iio.imread(gif, index=None).shape[:3] == (5, 40, 48)
    png = write_still(tmp_path / "s.png", frames[-1])
    assert iio.imread(png).shape[:2] == (40, 48)
    with pytest.raises(ValueError):
        video_format("x.avi")


def test_long_trail_is_thinned_not_dropped():
    cfg = replace(Config(), sim={"max_steps": 10})
    p = make_physics(cfg)
    p.set_obstacles(OBSTACLES)
    p.set_active(("attacker",))
    trails = TrailRecorder()
    for k in range(40):  # more points than the renderer's trail capacity (11)
        trails.append_point("attacker", 10.0 + 2 * k, 20.0)
    trails.steps = 39
    img = render.render_frame(p, trails, width=320, height=240)
    view = render.get_renderer(p, 320, 240).top_view
    row, col = view.to_pixel(np.array([88.0, 20.0]))  # the newest point is kept
    assert _blue(img[row - 2 : row + 3, col - 2 : col + 3]).any()


def _cli_args(**kw):
    parser = argparse.ArgumentParser()
    commands.add_arguments(parser)
    argv = []
    for k, v in kw.items():
        flag = "--" + k.replace("_", "-")
        if v is True:
            argv.append(flag)
        else:
            argv += [flag, str(v)]
    return parser.parse_args(argv)


def test_cli_renders_20_step_episode_end_to_end(tmp_path, capsys):
    out = tmp_path / "duel.mp4"
    still = tmp_path / "final.png"
    args = _cli_args(
        stage="stage3",
        seed=0,
        set="sim.max_steps=20",
        out=out,
        still=still,
        size="160x120",
        fps=10,
        quiet=True,
    )
    assert commands.run(args) == 0
    frames = iio.imread(out, index=None)
    assert frames.shape == (21, 120, 160, 3)  # 20 steps + the initial state
    assert iio.imread(still).shape[:2] == (120, 160)
    assert "timeout" in capsys.readouterr().out


def test_cli_only_outcome_and_split(tmp_path):
    out = tmp_path / "s1.gif"
    args = _cli_args(
        stage="stage1",
        seed=0,
        set="sim.max_steps=15",
        episodes=2,
        split=True,
        only_outcome="timeout",
        out=out,
        size="64x48",
        quiet=True,
    )
    assert commands.run(args) == 0
    assert (tmp_path / "s1_00.gif").exists() and (tmp_path / "s1_01.gif").exists()
    args = _cli_args(
        stage="stage1",
        seed=0,
        set="sim.max_steps=15",
        only_outcome="intercepted",
        max_tries=2,
        still=tmp_path / "none.png",
        size="64x48",
        quiet=True,
    )
    assert commands.run(args) == 1  # stage 1 has no defender: never intercepted
    assert not (tmp_path / "none.png").exists()
    args.out, args.still = str(tmp_path / "none.mp4"), None
    assert commands.run(args) == 1
    assert not (tmp_path / "none.mp4").exists()  # no empty video left behind


def test_cli_rejects_bad_values(tmp_path, capsys):
    from uavmj.cli import main

    (tmp_path / "dir.mp4").mkdir()
    for argv, fragment in (
        (["--size", "640by480"], "--size"),
        (["--out", str(tmp_path / "x.avi")], "--out"),
        (["--stage", "stage1", "--camera", "chase:defender"], "--camera"),
        (["--attacker", "shipped:does_not_exist"], "does_not_exist"),
        (["--stage", "stage1", "--defender", "heuristic"], "--defender"),
        (["--out", str(tmp_path / "dir.mp4")], "is a directory"),
    ):
        assert main(["render", "--quiet", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("uavmj render: error: ") and fragment in err, err
        assert err.count("\n") == 1 and "Traceback" not in err
    with pytest.raises(commands.RenderCommandError, match="--size"):
        commands.run(_cli_args(size="640by480", quiet=True))


def test_render_uses_the_run_config_for_scripted_pilots_and_scenarios(tmp_path, capsys):
    from uavmj.cli import main

    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"obstacles": [[150, 40, 4]]}\n')
    argv = ["render", "--quiet", "--stage", "stage1", "--scenarios", str(bad)]
    assert main(argv) == 2
    assert "bad.jsonl:1: field 'obstacles[0]'" in capsys.readouterr().err
    # a wider arena makes the same line valid: the check reads the run's config
    sets = ["--set", "arena.x_max_km=200", "--set", "obstacles.region_x_km=[15, 185]"]
    cfg = load_config(None, [s for s in sets if s != "--set"])
    assert load_scenarios(bad, cfg)[0].obstacles[0, 0] == 150.0
    # nine rays and another top speed: the scripted pilots are built from the run's config
    pol = commands.resolve_policy("heuristic", "attacker", load_config(None, ["lidar.n_rays=9"]))
    assert pol(np.zeros(13)).shape == (2,)
    out = tmp_path / "n9.png"
    argv = ["render", "--quiet", "--stage", "stage3", "--still", str(out), "--size", "64x48"]
    argv += ["--set", "lidar.n_rays=9", "--set", "attacker.max_speed_kmps=0.4"]
    argv += ["--set", "sim.max_steps=5"]
    assert main(argv) == 0, capsys.readouterr().err
    assert out.is_file()


def test_resolve_policy_heuristic():
    pol = commands.resolve_policy("heuristic", "defender", Config())
    obs = np.zeros(11)
    obs[4 + 3] = 2.0
    a = np.asarray(pol(obs))
    assert a.shape == (2,) and np.all(np.abs(a) <= 1)


def test_backend_falls_back_to_osmesa_then_explains(monkeypatch):
    from uavmj.render import backend

    monkeypatch.setattr(backend, "_CHOSEN", None)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setenv("PYOPENGL_PLATFORM", os.environ.get("PYOPENGL_PLATFORM", "egl"))
    monkeypatch.setattr(backend, "_forget_opengl", lambda: None)  # keep this process's PyOpenGL
    tried = []

    def fake_try(name):
        tried.append(name)
        if name == "egl":
            raise RuntimeError("no EGL display")
        return object

    monkeypatch.setattr(backend, "_try", fake_try)
    assert backend.backend_name() == "osmesa" and tried == ["egl", "osmesa"]

    def never(name):
        raise ImportError(f"no {name}")

    monkeypatch.setattr(backend, "_CHOSEN", None)
    monkeypatch.setattr(backend, "_try", never)
    with pytest.raises(backend.RenderBackendError, match="egl: ImportError.*osmesa: ImportError"):
        backend.backend_name()
    monkeypatch.setenv("MUJOCO_GL", "wgl")
    with pytest.raises(backend.RenderBackendError, match="MUJOCO_GL"):
        backend.backend_name()


def test_every_defender_in_its_own_colour_and_a_crashed_one_keeps_its_trail():
    """Three defenders (docs/design.md §12): each trail in its colour; defender_1 leaves the
    arena at step 7, is parked off the map, and its trail up to the crash stays drawn."""
    from uavmj import tasks
    from uavmj.sim.config import Config, replace

    cfg = replace(Config(), defender={"count": 3}, sim={"max_steps": 60})

    def pose(x, y, heading):
        return {"x": x, "y": y, "heading": heading, "speed": 0.3}

    sc = {
        "obstacles": [[50.0, 40.0, 4.0]],
        "attacker": pose(10.0, 10.0, 0.0),
        "defenders": [pose(70, 60, math.pi), pose(85, 78, math.pi / 2), pose(70, 20, math.pi)],
    }
    env = tasks.load("duel", config=cfg, scenario=sc)
    env.reset()
    trails = TrailRecorder(env.physics)
    for _ in range(20):
        env.step({u: np.zeros(2) for u in env.task.learners if env.task.alive.get(u, True)})
        trails.record(env.physics)
    assert not env.task.alive["defender_1"] and env.task.outcome is None
    assert "defender_1" not in env.physics.present_uavs()
    assert [len(trails.positions(u)) for u in trails.uavs] == [21, 21, 8, 21]
    img = render.render_frame(env.physics, trails, width=640, height=480)
    view = render.get_renderer(env.physics, 640, 480).top_view

    def colour_near(uav, k):
        row, col = view.to_pixel(trails.positions(uav)[k])
        return img[row - 2 : row + 3, col - 2 : col + 3].reshape(-1, 3).astype(int)

    red = colour_near("defender_0", 5)
    assert ((red[:, 0] > 200) & (red[:, 1] < 110) & (red[:, 2] < 110)).any()
    yellow = colour_near("defender_1", 5)  # orange, lit from above
    assert ((yellow[:, 0] > 200) & (yellow[:, 1] > 150) & (yellow[:, 2] < 90)).any()
    purple = colour_near("defender_2", 5)
    assert ((purple[:, 2] > 200) & (purple[:, 0] > 150) & (purple[:, 1] < 130)).any()
    hud = hud_text(env.physics, trails)
    assert "defender 0" in hud and "defender 2" in hud and "defender 1" not in hud


def test_render_options_import_without_mujoco_or_gl():
    """RenderOptions and the camera / size parsing load neither MuJoCo nor a GL backend."""
    import subprocess
    import sys

    code = (
        "import sys; import uavmj.render.options as o; "
        "assert not {'mujoco', 'OpenGL'} & {m.split('.')[0] for m in sys.modules}; "
        "assert o.parse_camera('chase:defender') == ('chase', 'defender'); "
        "assert o.parse_frame_size('320x240') == (320, 240) and o.RenderOptions().rays"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
