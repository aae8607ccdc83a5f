"""Lidar: every MuJoCo ray against analytic ray-circle / ray-wall / ray-hull distances, fractions,
and the optimal-heading rule against a brute-force reimplementation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavmj.sim.config import Config, replace
from uavmj.sim.geometry import wrap_heading
from uavmj.sim.lidar import (
    TWO_PI,
    mark_optimal,
    measured_distances,
    measured_fractions,
    mod_two_pi,
    optimal_ray,
    ray_fractions,
    reduce_last,
    stream_key,
    wrap_angle,
)
from uavmj.sim.physics import make_physics
from uavmj.sim.scenarios import sample_obstacles

CFG = Config()
UAVS = ("attacker", "defender")
OTHER = {"attacker": "defender", "defender": "attacker"}
# Ray i at heading + (-60 deg + 20 deg * i), written again from the paper (not from uavmj).
OFFSETS = [math.radians(-60.0 + 20.0 * i) for i in range(7)]
GRAZE = 1e-6  # rays passing this close to tangent are ambiguous (hit or miss) and skipped


def ray_circle(ox, oy, dx, dy, cx, cy, r):
    """Distance along the unit ray to the circle, ``inf`` on a miss (origin outside the circle).

    Returns ``nan`` for a ray that only grazes the circle (ambiguous)."""
    fx, fy = ox - cx, oy - cy
    b = fx * dx + fy * dy
    c = fx * fx + fy * fy - r * r
    disc = b * b - c
    closest = math.sqrt(max(0.0, fx * fx + fy * fy - b * b))  # distance of the line to the centre
    if -b > 0 and abs(closest - r) < GRAZE:
        return math.nan
    if disc < 0:
        return math.inf
    t = -b - math.sqrt(disc)
    return t if t > 0 else math.inf


def ray_walls(ox, oy, dx, dy):
    """Distance along the unit ray to the arena boundary (the walls' inner faces)."""
    a = CFG.arena
    ts = []
    if dx > 0:
        ts.append((a.x_max_km - ox) / dx)
    if dx < 0:
        ts.append((a.x_min_km - ox) / dx)
    if dy > 0:
        ts.append((a.y_max_km - oy) / dy)
    if dy < 0:
        ts.append((a.y_min_km - oy) / dy)
    return min(ts)


def expected_distances(uav, pos, heading, obstacles, hull=None):
    """Analytic distance of each of the 7 rays (nan: ambiguous, skip)."""
    out = []
    for off in OFFSETS:
        dx, dy = math.cos(heading + off), math.sin(heading + off)
        d = ray_walls(*pos, dx, dy)
        circles = [tuple(o) for o in obstacles]
        if hull is not None:
            circles.append(hull)
        for cx, cy, r in circles:
            d = min(d, ray_circle(*pos, dx, dy, cx, cy, r))
        if any(math.isnan(ray_circle(*pos, dx, dy, *c)) for c in circles):
            d = math.nan
        out.append(d)
    return out


def _check_rays(physics, uav, pos, heading, obstacles, hull, stats):
    rng_km = CFG.uav(uav).lidar_range_km
    raw = physics.ray_distances(uav)
    frac = physics.rays(uav)
    for i, d in enumerate(expected_distances(uav, pos, heading, obstacles, hull)):
        if math.isnan(d):
            stats["skipped"] += 1
            continue
        stats["rays"] += 1
        if d < rng_km:
            stats["hits"] += 1
            assert abs(raw[i] - d) < 1e-6, (uav, i, raw[i], d)
        else:
            # Nothing within range: a miss (-1) or the cutoff.
            assert raw[i] == -1 or raw[i] >= rng_km - 1e-9, (uav, i, raw[i], d)
        assert abs(frac[i] - min(d / rng_km, 1.0)) < 1e-6 / rng_km + 1e-12, (uav, i)


def _random_pose(rng, obstacles, avoid=None):
    while True:
        x, y = rng.uniform(0.2, 99.8), rng.uniform(0.2, 79.8)
        if any(math.hypot(x - ox, y - oy) < r + 0.05 for ox, oy, r in obstacles):
            continue
        if avoid is not None and math.hypot(x - avoid[0], y - avoid[1]) < 0.6:
            continue
        return x, y, rng.uniform(0, 2 * math.pi)


def _random_layout(rng, k):
    if k % 2 == 0:
        return sample_obstacles(CFG, rng)
    # Anywhere, overlapping each other and the walls.
    radii = np.array(CFG.obstacles.radii_km)
    return np.column_stack([rng.uniform(-2, 102, 9), rng.uniform(-2, 82, 9), radii])


@pytest.mark.parametrize("visibility", ["both", "defender_hidden", "none"])
def test_rays_match_analytic_distances(visibility):
    physics = make_physics(CFG, model="kinematic")
    rng = np.random.default_rng({"both": 1, "defender_hidden": 2, "none": 3}[visibility])
    stats = {"rays": 0, "hits": 0, "skipped": 0, "hull_hits": 0, "hidden_hull_crossings": 0}
    visible = {
        "both": {"attacker": True, "defender": True},
        "defender_hidden": {"attacker": True, "defender": False},
        "none": {"attacker": False, "defender": False},
    }[visibility]
    for k in range(150):
        obstacles = _random_layout(rng, k)
        with physics.reset_context():
            physics.set_obstacles(obstacles)
            physics.set_active(UAVS)
            for uav in UAVS:
                physics.set_lidar_visible(uav, visible[uav])
        ax, ay, ah = _random_pose(rng, obstacles)
        if k % 3:
            # Often put the defender just ahead of the attacker, so that hulls are hit.
            while True:
                ang, dist = ah + rng.uniform(-1.2, 1.2), rng.uniform(0.8, 11)
                dx, dy = ax + dist * math.cos(ang), ay + dist * math.sin(ang)
                free = all(math.hypot(dx - ox, dy - oy) > r + 0.05 for ox, oy, r in obstacles)
                if 0.2 < dx < 99.8 and 0.2 < dy < 79.8 and free:
                    break
            # ... and often looking back at it.
            dh = ang + math.pi + rng.uniform(-1.0, 1.0) if k % 3 == 1 else rng.uniform(0, 6.3)
        else:
            dx, dy, dh = _random_pose(rng, obstacles, avoid=(ax, ay))
        poses = {"attacker": (ax, ay, ah), "defender": (dx, dy, dh)}
        for uav in UAVS:
            physics.set_pose(uav, *poses[uav], 0.1)
        physics.update_sensors()
        for uav in UAVS:
            other = OTHER[uav]
            hull_r = CFG.uav(other).hull_radius_km
            hull = (*poses[other][:2], hull_r) if visible[other] else None
            before = stats["hits"]
            _check_rays(physics, uav, poses[uav][:2], poses[uav][2], obstacles, hull, stats)
            # Count the rays whose reading the other hull changes (or would, were it visible).
            full_hull = (*poses[other][:2], hull_r)
            no_hull = expected_distances(uav, poses[uav][:2], poses[uav][2], obstacles)
            with_hull = expected_distances(uav, poses[uav][:2], poses[uav][2], obstacles, full_hull)
            rng_km = CFG.uav(uav).lidar_range_km
            changed = sum(b != a and b < rng_km for a, b in zip(no_hull, with_hull, strict=True))
            stats["hull_hits" if hull is not None else "hidden_hull_crossings"] += int(changed)
            assert stats["hits"] >= before
    assert stats["rays"] >= 0.99 * 150 * 14
    assert stats["hits"] > 300
    if visibility != "none":
        assert stats["hull_hits"] > 50
    if visibility != "both":
        assert stats["hidden_hull_crossings"] > 50
    print(visibility, stats)


def test_hidden_hull_is_not_seen_then_visible_again():
    physics = make_physics(CFG, model="kinematic")
    with physics.reset_context():
        physics.set_obstacles(
            np.column_stack([np.full(9, 50.0), np.full(9, -500.0), CFG.obstacles.radii_km])
        )
        physics.set_active(UAVS)
        physics.set_pose("attacker", 50.0, 40.0, 0.0, 0.1)
        physics.set_pose("defender", 55.0, 40.0, math.pi, 0.1)
    # Middle ray of each hits the other's hull: 5 - 0.5 = 4.5 km.
    assert physics.ray_distances("attacker")[3] == pytest.approx(4.5, abs=1e-9)
    assert physics.ray_distances("defender")[3] == pytest.approx(4.5, abs=1e-9)
    physics.set_lidar_visible("defender", False)
    physics.update_sensors()
    assert not physics.lidar_visible("defender")
    assert physics.rays("attacker")[3] == 1.0  # the east wall is 50 km away
    assert physics.ray_distances("defender")[3] == pytest.approx(4.5, abs=1e-9)
    physics.set_lidar_visible("defender", True)
    physics.update_sensors()
    assert physics.ray_distances("attacker")[3] == pytest.approx(4.5, abs=1e-9)


def test_hull_visibility_is_per_physics():
    # Each physics owns its model: hiding a hull in one must not hide it in another.
    a, b = make_physics(CFG), make_physics(CFG)
    a.set_lidar_visible("defender", False)
    assert not a.lidar_visible("defender") and b.lidar_visible("defender")


@pytest.mark.parametrize(
    "uav,pos,heading,wall_km",
    [
        ("attacker", (89.0, 75.0), 0.0, 11.0),  # through the target centre to the east wall
        ("attacker", (95.0, 71.0), math.pi / 2, 9.0),  # from inside the target zone, north
        ("attacker", (93.0, 75.0), 0.3, 7.0 / math.cos(0.3)),
        ("defender", (93.0, 75.0), 0.0, 7.0),
        ("defender", (95.0, 73.0), math.pi / 2, 7.0),
    ],
)
def test_target_zone_is_never_hit(uav, pos, heading, wall_km):
    physics = make_physics(CFG, model="kinematic")
    with physics.reset_context():
        physics.set_obstacles(
            np.column_stack([np.full(9, 50.0), np.full(9, -500.0), CFG.obstacles.radii_km])
        )
        physics.set_active((uav,))
        physics.set_pose(uav, *pos, heading, 0.1)
    # The middle ray crosses the target circle (centre 95, 75, radius 5) ...
    tx, ty, tr = CFG.target.x_km, CFG.target.y_km, CFG.target.radius_km
    t = ray_circle(*pos, math.cos(heading), math.sin(heading), tx, ty, tr)
    inside = math.hypot(pos[0] - tx, pos[1] - ty) < tr
    assert inside or t < wall_km
    # ... and sees the wall behind it.
    assert physics.ray_distances(uav)[3] == pytest.approx(wall_km, abs=1e-6)
    assert physics.rays(uav)[3] == pytest.approx(wall_km / CFG.uav(uav).lidar_range_km, abs=1e-7)


def _neighbours(x: float, n: int = 40) -> list[float]:
    """``x`` and the ``n`` floats on each side of it."""
    out, up, down = [x], x, x
    for _ in range(n):
        up, down = np.nextafter(up, np.inf), np.nextafter(down, -np.inf)
        out += [up, down]
    return out


def test_fast_modulo_is_numpy_mod_bit_for_bit():
    """The fast path of mod_two_pi (and so wrap_angle and wrap_heading) against np.mod itself,
    on random angles over and beyond its range and on the floats next to every period."""
    rng = np.random.default_rng(7)
    edges = [k * TWO_PI for k in range(-2, 5)] + [0.0, -0.0, np.pi, -np.pi, 3 * np.pi]
    cases = [
        rng.uniform(-TWO_PI, 3 * TWO_PI, 100_000),  # the fast path
        np.array([v for e in edges for v in _neighbours(e)]),  # at the edges of its pieces
        rng.uniform(-60.0, 60.0, 10_000),  # beyond it: np.mod
        np.array([np.nan, np.inf, 1.0] * 30),
        np.array([-0.0] * 100),
    ]
    for a in cases:
        with np.errstate(invalid="ignore"):  # np.mod of inf
            want = np.mod(a, TWO_PI)
            got = mod_two_pi(a)
            wrapped = (a + np.pi) % TWO_PI - np.pi  # the rule as written before
            got_wrapped = wrap_angle(a)
            heading = wrap_heading(a)
        assert np.array_equal(got.view(np.int64), want.view(np.int64))
        assert np.array_equal(got_wrapped.view(np.int64), wrapped.view(np.int64))
        assert np.array_equal(heading, np.where(want >= TWO_PI, 0.0, want), equal_nan=True)
    assert mod_two_pi(-0.1) == np.mod(-0.1, TWO_PI)  # scalars too
    f = rng.random((50, 4, 7))
    f[3, 2, 5] = np.nan
    assert np.array_equal(reduce_last(np.maximum, f), f.max(axis=-1), equal_nan=True)
    b = f > 0.8
    assert np.array_equal(reduce_last(np.logical_or, b), b.any(axis=-1))
    assert reduce_last(np.logical_or, b[..., :0]).shape == (50, 4)  # no obstacles: all False
    assert not reduce_last(np.logical_or, b[..., :0]).any()


def test_ray_fractions():
    d = np.array([-1.0, 0.0, 3.0, 6.0, 11.999, 12.0, 12.5, 100.0])
    ref = [1.0, 0.0, 0.25, 0.5, 11.999 / 12, 1.0, 1.0, 1.0]
    np.testing.assert_allclose(ray_fractions(d, 12.0), ref, rtol=0, atol=1e-15)
    # Batches with a per-row range.
    batch = ray_fractions(np.array([[4.0, -1.0], [4.0, 9.0]]), np.array([[8.0], [12.0]]))
    np.testing.assert_allclose(batch, [[0.5, 1.0], [1 / 3, 0.75]], rtol=0, atol=1e-15)


# ------------------------------------------------------------------ optimal heading


def brute_optimal(fractions, heading, pos, goal, offsets, tie=1e-9):
    """Paper Fig. 4 / docs/design.md §3.2, by loops: among the rays with the largest free fraction,
    the one with the smallest angle to the line of sight; remaining ties to the lowest index."""
    best = max(fractions)
    los = math.atan2(goal[1] - pos[1], goal[0] - pos[0])
    choice, choice_angle = None, math.inf
    for i, f in enumerate(fractions):
        if f < best - tie:
            continue
        diff = (heading + offsets[i] - los) % (2 * math.pi)
        angle = min(diff, 2 * math.pi - diff)  # in [0, pi]
        if angle < choice_angle - 1e-12:
            choice, choice_angle = i, angle
    return choice


def test_optimal_ray_against_brute_force():
    rng = np.random.default_rng(11)
    offsets = np.array(OFFSETS)
    n = 4000
    # Quantised fractions make ties among the largest common.
    fractions = rng.choice([0.25, 0.5, 0.75, 1.0], size=(n, 7))
    fractions[: n // 4] = rng.uniform(0, 1, (n // 4, 7))
    heading = rng.uniform(0, 2 * math.pi, n)
    pos = rng.uniform(0, 100, (n, 2))
    goal = rng.uniform(0, 100, (n, 2))
    got = optimal_ray(fractions, heading, pos, goal, offsets)
    assert got.shape == (n,)
    ties = 0
    for k in range(n):
        ref = brute_optimal(list(fractions[k]), heading[k], pos[k], goal[k], OFFSETS)
        ties += int(np.sum(fractions[k] == fractions[k].max()) > 1)
        assert got[k] == ref, k
        # Scalar calls agree with the batch.
        assert optimal_ray(fractions[k], heading[k], pos[k], goal[k], offsets) == ref
    assert ties > n // 3


@pytest.mark.parametrize(
    "fractions,heading,goal,expected",
    [
        # All free, goal straight ahead: the middle ray.
        ([1, 1, 1, 1, 1, 1, 1], 0.0, (10, 0), 3),
        # All free, goal behind: the ray closest to it (last one, +60 deg, for goal at +170 deg).
        ([1, 1, 1, 1, 1, 1, 1], 0.0, (-10, 1.76), 6),
        ([1, 1, 1, 1, 1, 1, 1], 0.0, (-10, -1.76), 0),
        # Goal straight ahead but the middle ray is blocked: rays 2 and 4 tie at 20 deg,
        # the lower index wins.
        ([1, 1, 1, 0.5, 1, 1, 1], 0.0, (10, 0), 2),
        # A larger free fraction wins over a better angle.
        ([0.2, 0.2, 0.2, 0.9, 0.2, 0.95, 0.2], 0.0, (10, 0), 5),
        # Within the tie tolerance counts as tied.
        ([0.2, 0.2, 0.2, 1 - 1e-12, 0.2, 1.0, 0.2], 0.0, (10, 0), 3),
        # Heading wrap: heading near 2 pi, goal at +0.1 rad.
        ([1, 1, 1, 1, 1, 1, 1], 2 * math.pi - 0.3, (10 * math.cos(0.1), 10 * math.sin(0.1)), 4),
    ],
)
def test_optimal_ray_hand_cases(fractions, heading, goal, expected):
    got = optimal_ray(
        np.array(fractions, float), heading, np.zeros(2), np.array(goal), np.array(OFFSETS)
    )
    assert int(got) == expected
    assert brute_optimal(fractions, heading, (0, 0), goal, OFFSETS) == expected


def test_mark_optimal():
    f = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    out = mark_optimal(f, np.array([2, 0]))
    assert out.tolist() == [[0.1, 0.2, 2.0], [2.0, 0.5, 0.6]]
    assert f[0, 2] == 0.3  # a copy


# ------------------------------------------------------------------ noise (docs/design.md §3.9)


def _noisy(std_m: float = 0.0, p: float = 0.0) -> Config:
    return replace(CFG, lidar={"range_noise_std_m": std_m, "dropout_prob": p})


def test_noise_off_is_exactly_ray_fractions():
    rng = np.random.default_rng(0)
    d = np.where(rng.random((50, 7)) < 0.3, -1.0, rng.uniform(0, 14, (50, 7)))
    assert not CFG.lidar.noisy
    out = measured_fractions(d, 12.0, CFG.lidar)  # no key needed
    np.testing.assert_array_equal(out, ray_fractions(d, 12.0))
    with pytest.raises(ValueError, match="noise key"):
        measured_fractions(d, 12.0, _noisy(10.0).lidar)


def test_range_noise_has_the_configured_mean_and_std_and_is_clipped():
    n = 40_000
    keys = stream_key(7, np.arange(n))  # 40,000 worlds of one step
    d = np.full((n, 7), 4.0)
    out = measured_distances(d, 8.0, 0.05, 0.0, keys, uav_index=1)
    err = out - d
    assert abs(err.mean()) < 3 * 0.05 / math.sqrt(err.size)
    assert err.std() == pytest.approx(0.05, rel=0.01)
    # rays of one reading are independent, and so are the UAVs of one key
    assert abs(np.corrcoef(err[:, 0], err[:, 1])[0, 1]) < 0.02
    other = measured_distances(d, 8.0, 0.05, 0.0, keys, uav_index=0)
    assert abs(np.corrcoef(err[:, 0], (other - d)[:, 0])[0, 1]) < 0.02
    # a large noise is clipped to [0, range]; misses have no echo and stay misses
    big = measured_distances(np.full((n, 7), 7.5), 8.0, 3.0, 0.0, keys, uav_index=1)
    assert big.min() == 0.0 and big.max() == 8.0
    assert ((big > 0) & (big < 8)).mean() > 0.5
    miss = measured_distances(np.full((n, 7), -1.0), 8.0, 3.0, 0.0, keys, uav_index=1)
    np.testing.assert_array_equal(miss, -1.0)


def test_dropout_reads_max_range_with_the_configured_probability():
    n = 20_000
    keys = stream_key(3, np.arange(n), 11)
    d = np.full((n, 7), 2.0)
    frac = measured_fractions(d, 8.0, _noisy(0.0, 0.2).lidar, keys, uav_index=2)
    dropped = frac == 1.0
    assert dropped.mean() == pytest.approx(0.2, abs=4 * math.sqrt(0.2 * 0.8 / dropped.size))
    np.testing.assert_array_equal(frac[~dropped], 0.25)  # the others read the true distance
    assert measured_fractions(d, 8.0, _noisy(0.0, 1.0).lidar, keys).min() == 1.0


def test_the_stream_is_a_function_of_its_key():
    lidar = _noisy(200.0, 0.1).lidar
    d = np.full((4, 7), 5.0)
    keys = stream_key(1, np.arange(4), 9)
    a = measured_fractions(d, 12.0, lidar, keys, 0)
    np.testing.assert_array_equal(a, measured_fractions(d, 12.0, lidar, keys, 0))
    # one world alone reads what it reads among others (no shared random state)
    np.testing.assert_array_equal(a[2], measured_fractions(d[2], 12.0, lidar, keys[2], 0))
    assert not np.array_equal(a, measured_fractions(d, 12.0, lidar, stream_key(2, np.arange(4), 9)))


def test_noise_enters_the_task_and_batch_observations_reproducibly():
    from uavmj.batch import BatchEnv, run_episodes
    from uavmj.tasks import load
    from uavmj.tasks.heuristics import optimal_heading_attacker

    cfg = replace(_noisy(300.0, 0.2), sim={"max_steps": 40})
    plain = replace(CFG, sim={"max_steps": 40})

    def states(config, seed):
        env = load("stage3", config=config, seed=seed)
        pilot = optimal_heading_attacker(config)
        ts = env.reset()
        out = [ts.observation["attacker_state"], ts.observation["defender_state"]]
        while not ts.last():
            ts = env.step(pilot(ts.observation["state"]))
            out += [ts.observation["attacker_state"], ts.observation["defender_state"]]
        return np.array(out)

    noisy, clean = states(cfg, 5), states(plain, 5)
    np.testing.assert_array_equal(noisy, states(cfg, 5))  # the task's seed decides the noise
    assert not np.array_equal(noisy, states(cfg, 6)[: len(noisy)])
    np.testing.assert_array_equal(noisy[0, :4], clean[0, :4])  # the same start, other readings
    assert not np.array_equal(noisy[:, 4:], clean[: len(noisy), 4:])
    # the batch: readings differ from the clean ones, do not depend on the batch size
    env = BatchEnv("stage3", 3, config=cfg, seed=2)
    obs, ref = env.reset(), BatchEnv("stage3", 3, config=plain, seed=2).reset()
    np.testing.assert_array_equal(obs["attacker"][:, :4], ref["attacker"][:, :4])
    assert not np.array_equal(obs["attacker"][:, 4:], ref["attacker"][:, 4:])
    pilot = optimal_heading_attacker(cfg)
    a = run_episodes("stage3", pilot, 12, config=cfg, seed=2, batch_size=12, progress=False)
    b = run_episodes("stage3", pilot, 12, config=cfg, seed=2, batch_size=5, progress=False)
    np.testing.assert_array_equal(a["outcome_codes"], b["outcome_codes"])
    np.testing.assert_array_equal(a["returns"]["attacker"], b["returns"]["attacker"])
