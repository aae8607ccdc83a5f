"""World: every MJCF element named, arena geometry, model reuse, and 1,000 episodes of
re-positioned obstacles without leaking memory or slowing down."""

from __future__ import annotations

import gc
import os
import statistics
import time
import tracemalloc
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from uavmj.sim import physics as physics_module
from uavmj.sim import world
from uavmj.sim.config import Config, apply_overrides
from uavmj.sim.physics import make_physics
from uavmj.sim.scenarios import sample_scenario

CFG = Config()

NAMED_TYPES = {
    "body": (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
    "joint": (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
    "geom": (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
    "site": (mujoco.mjtObj.mjOBJ_SITE, "nsite"),
    "sensor": (mujoco.mjtObj.mjOBJ_SENSOR, "nsensor"),
    "actuator": (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"),
    "camera": (mujoco.mjtObj.mjOBJ_CAMERA, "ncam"),
    "light": (mujoco.mjtObj.mjOBJ_LIGHT, "nlight"),
    "material": (mujoco.mjtObj.mjOBJ_MATERIAL, "nmat"),
    "texture": (mujoco.mjtObj.mjOBJ_TEXTURE, "ntex"),
    "mesh": (mujoco.mjtObj.mjOBJ_MESH, "nmesh"),
}


@pytest.mark.parametrize(
    "config",
    [CFG, apply_overrides(CFG, ["lidar.n_rays=5", "obstacles.radii_km=[3, 8]"])],
    ids=["default", "custom"],
)
def test_every_element_is_named(config):
    model = make_physics(config).model.ptr
    counts = {}
    for kind, (obj, count_attr) in NAMED_TYPES.items():
        n = getattr(model, count_attr)
        counts[kind] = n
        seen = set()
        for i in range(n):
            name = mujoco.mj_id2name(model, obj, i)
            assert name, f"{kind} {i} has no name"
            assert name not in seen
            seen.add(name)
    n_obs, n_rays = len(config.obstacles.radii_km), config.lidar.n_rays
    # world + obstacles + 2 UAVs; 3 joints a UAV; 2 x (thrust, drag, side slip, yaw); rays.
    assert counts["body"] == 1 + n_obs + 2
    assert counts["joint"] == 6 and counts["actuator"] == 8
    assert counts["sensor"] == 2 * n_rays
    assert counts["camera"] >= 1 and counts["light"] >= 1
    assert counts["material"] >= 1 and counts["texture"] >= 1
    # The MJCF text itself: every element of these kinds carries a non-empty name attribute.
    root = ET.fromstring(world.world_xml(config))
    tags = {"body", "joint", "geom", "site", "camera", "light", "material", "texture", "mesh"}
    tags |= {"rangefinder", "general", "velocity", "motor", "position"}
    checked = 0
    for el in root.iter():
        if el.tag in tags:
            assert el.get("name"), ET.tostring(el)[:120]
            checked += 1
    assert checked >= sum(counts.values()) - 1  # all but the implicit world body


def test_named_parts_exist():
    m = make_physics(CFG).model.ptr
    for name in ("ground", "wall_west", "wall_east", "wall_south", "wall_north"):
        assert m.geom(name).id >= 0
    for k in range(9):
        assert m.body_mocapid[m.body(f"obstacle_{k}").id] == k
    for uav in ("attacker", "defender"):
        assert m.body(uav).id > 0 and m.geom(f"{uav}_hull").id >= 0
        for j, jtype in (("x", mujoco.mjtJoint.mjJNT_SLIDE), ("y", mujoco.mjtJoint.mjJNT_SLIDE)):
            assert m.jnt_type[m.joint(f"{uav}_{j}").id] == jtype
        assert m.jnt_type[m.joint(f"{uav}_yaw").id] == mujoco.mjtJoint.mjJNT_HINGE
        for i in range(7):
            assert m.site(f"{uav}_lidar_{i}").id >= 0
            assert (
                m.sensor_type[m.sensor(f"{uav}_ray_{i}").id] == mujoco.mjtSensor.mjSENS_RANGEFINDER
            )
    # The target zone is a site (never hit by rays), not a geom.
    assert m.site("target_zone").id >= 0
    with pytest.raises(KeyError):
        m.geom("target_zone")
    assert m.cam("top").id >= 0


def test_walls_bound_the_arena():
    m = make_physics(CFG).model.ptr
    a = CFG.arena
    inner = {
        "wall_west": m.geom_pos[m.geom("wall_west").id][0] + m.geom_size[m.geom("wall_west").id][0],
        "wall_east": m.geom_pos[m.geom("wall_east").id][0] - m.geom_size[m.geom("wall_east").id][0],
        "wall_south": m.geom_pos[m.geom("wall_south").id][1]
        + m.geom_size[m.geom("wall_south").id][1],
        "wall_north": m.geom_pos[m.geom("wall_north").id][1]
        - m.geom_size[m.geom("wall_north").id][1],
    }
    assert inner["wall_west"] == pytest.approx(a.x_min_km, abs=1e-12)
    assert inner["wall_east"] == pytest.approx(a.x_max_km, abs=1e-12)
    assert inner["wall_south"] == pytest.approx(a.y_min_km, abs=1e-12)
    assert inner["wall_north"] == pytest.approx(a.y_max_km, abs=1e-12)
    # Walls and obstacles reach above the ray plane; hulls straddle it.
    h = CFG.lidar.height_km
    for name in ("wall_west", "wall_north"):
        g = m.geom(name).id
        assert m.geom_pos[g][2] - m.geom_size[g][2] < h < m.geom_pos[g][2] + m.geom_size[g][2]


def test_set_obstacles_round_trip_and_radius_check():
    p = make_physics(CFG)
    rng = np.random.default_rng(0)
    obs = sample_scenario(CFG, rng).obstacles
    p.set_obstacles(obs)
    assert np.array_equal(p.obstacles(), obs)
    bad = obs.copy()
    bad[0, 2] = 4.5
    with pytest.raises(ValueError, match="radii"):
        p.set_obstacles(bad)
    with pytest.raises(ValueError, match="radii"):
        p.set_obstacles(obs[:5])


def test_make_physics_reuses_compiled_model():
    make_physics(CFG)  # may compile
    before = physics_module._compiled.cache_info()
    xml_before = world.world_xml.cache_info()
    t0 = time.perf_counter()
    physics = [make_physics(Config()) for _ in range(5)]  # an equal, not identical, config
    cached_s = (time.perf_counter() - t0) / 5
    after = physics_module._compiled.cache_info()
    assert after.misses == before.misses and after.hits == before.hits + 5
    assert world.world_xml.cache_info().misses == xml_before.misses
    # The compiled model is shared as a source, but each physics owns a copy (per-task rgba).
    ptrs = {id(p.model.ptr) for p in physics}
    assert len(ptrs) == 5
    assert all(np.array_equal(p.model.geom_size, physics[0].model.geom_size) for p in physics)
    # Other radii: a model of its own, compiled once.
    t0 = time.perf_counter()
    other = make_physics(CFG, radii_km=(3.0, 7.0))
    compile_s = time.perf_counter() - t0
    assert physics_module._compiled.cache_info().misses == after.misses + 1
    assert other.radii_km.tolist() == [3.0, 7.0]
    make_physics(CFG, radii_km=(3.0, 7.0))
    assert physics_module._compiled.cache_info().misses == after.misses + 1
    print(f"make_physics: cached {cached_s * 1e3:.2f} ms, compiling {compile_s * 1e3:.2f} ms")


def _rss_kb() -> int:
    with open(f"/proc/{os.getpid()}/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def _episode(physics, rng, steps: int = 5) -> None:
    with physics.reset_context():
        physics.set_obstacles(sample_scenario(CFG, rng).obstacles)
        physics.set_pose("attacker", 2.5, 2.5, 0.785, 0.17)
        physics.set_pose("defender", 97.5, 77.5, 3.93, 0.15)
    for _ in range(steps):
        physics.set_action("attacker", (0.5, 0.3))
        physics.set_action("defender", (0.5, -0.3))
        physics.step(CFG.sim.n_substeps)
        physics.rays("attacker")


def _no_slowdown(times: list[float]) -> None:
    first, last = statistics.median(times[:100]), statistics.median(times[-100:])
    print(f"median episode: first 100 {first * 1e3:.2f} ms, last 100 {last * 1e3:.2f} ms")
    assert last < 2.0 * first + 1e-3


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_1000_episodes_of_new_obstacles_no_leak_no_slowdown(model):
    physics = make_physics(CFG, model=model)
    rng = np.random.default_rng(0)
    for _ in range(50):  # warm up allocator pools and caches
        _episode(physics, rng)
    gc.collect()
    rss0 = _rss_kb()
    times = []
    for _ in range(1000):
        t0 = time.process_time()  # CPU time of this process: other load does not count
        _episode(physics, rng)
        times.append(time.process_time() - t0)
    gc.collect()
    growth = _rss_kb() - rss0
    print(f"{model}: RSS growth over 1000 episodes {growth} kB")
    assert growth < 4096
    _no_slowdown(times)


def test_episodes_python_allocations_bounded():
    physics = make_physics(CFG)
    rng = np.random.default_rng(1)
    for _ in range(30):
        _episode(physics, rng, steps=2)
    tracemalloc.start()
    try:
        for _ in range(50):
            _episode(physics, rng, steps=2)
        gc.collect()
        mid, _ = tracemalloc.get_traced_memory()
        for _ in range(250):
            _episode(physics, rng, steps=2)
        gc.collect()
        end, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    print(f"traced Python memory: {mid} -> {end} bytes over 250 episodes")
    assert end - mid < 64 * 1024


def _rebuild_episodes(n: int) -> tuple[int, list[float]]:
    rng = np.random.default_rng(2)
    for _ in range(20):
        _episode(make_physics(CFG), rng, steps=1)
    gc.collect()
    rss0 = _rss_kb()
    times = []
    for _ in range(n):
        t0 = time.process_time()
        _episode(make_physics(CFG), rng, steps=1)
        times.append(time.process_time() - t0)
    gc.collect()
    return _rss_kb() - rss0, times


def test_rebuilding_physics_does_not_leak():
    growth, times = _rebuild_episodes(200)
    print(f"RSS growth over 200 rebuilt episodes {growth} kB")
    assert growth < 4096
    _no_slowdown(times)


@pytest.mark.slow
def test_rebuilding_physics_1000_episodes():
    growth, times = _rebuild_episodes(1000)
    print(f"RSS growth over 1000 rebuilt episodes {growth} kB")
    assert growth < 4096
    _no_slowdown(times)


def test_scenario_with_other_radii_gets_its_own_model(tmp_path):
    from uavmj.sim.scenarios import load_scenarios

    path = tmp_path / "s.jsonl"
    path.write_text('{"obstacles": [[60, 30, 7.5], [30, 40, 3], [50, 50, 3]]}\n')
    (sc,) = load_scenarios(path)
    p = make_physics(CFG, radii_km=sc.radii_km)
    assert p.radii_km.tolist() == [3.0, 3.0, 7.5]
    p.set_obstacles(sc.sorted_obstacles())
    assert p.obstacles().tolist() == [[30, 40, 3], [50, 50, 3], [60, 30, 7.5]]
    p.set_pose("attacker", 60.0, 37.5, 0.0, 0.1)  # on the big circle's rim
    assert p.hit_obstacle("attacker")
    p.set_pose("attacker", 60.0, 37.5 + 1e-9, 0.0, 0.1)
    assert not p.hit_obstacle("attacker")
    with pytest.raises(ValueError, match="radii"):
        p.set_obstacles(sc.obstacles)  # unsorted rows do not match the slots
