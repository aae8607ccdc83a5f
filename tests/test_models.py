"""The two UAV models: eq. 3 exactly (kinematic), the dynamic model's gap to it, and collisions.

The references here are written again from the paper (eq. 3, eq. 9) in plain Python math.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavmj.sim.config import Config
from uavmj.sim.models import kinematic_step
from uavmj.sim.physics import make_physics

CFG = Config()
TWO_PI = 2.0 * math.pi
UAVS = ("attacker", "defender")


def eq3(x, y, psi, v, u0, u1, *, dt, v_max, a_max, w_max):
    """Paper eq. 3 with the agent action (u0, u1) in [-1, 1] (clipped) scaled to (a, omega)."""
    a = max(-1.0, min(1.0, u0)) * a_max
    w = max(-1.0, min(1.0, u1)) * w_max
    psi_new = psi + w * dt  # heading first
    x_new = x + v * dt * math.cos(psi_new)  # new heading, old speed
    y_new = y + v * dt * math.sin(psi_new)
    v_new = max(0.0, min(v_max, v + a * dt))
    psi_new = psi_new % TWO_PI
    if psi_new >= TWO_PI:  # -1e-17 % 2pi rounds up to 2pi
        psi_new = 0.0
    return x_new, y_new, psi_new, v_new


def _limits(uav: str) -> dict:
    u = CFG.uav(uav)
    return {
        "dt": CFG.sim.ctrl_dt_s,
        "v_max": u.max_speed_kmps,
        "a_max": u.max_accel_kmps2,
        "w_max": u.max_turn_rate_radps,
    }


def _far_obstacles(physics) -> None:
    """Obstacles parked far below the arena: free flight."""
    radii = physics.radii_km
    physics.set_obstacles(
        np.column_stack([np.full(len(radii), 50.0), np.full(len(radii), -500.0), radii])
    )


def _random_actions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Bounded, out-of-bound and exactly-on-the-bound actions, mixed."""
    acts = rng.uniform(-3.0, 3.0, (n, 2))
    inside = rng.random(n) < 0.4
    acts[inside] = rng.uniform(-1.0, 1.0, (int(inside.sum()), 2))
    special = rng.random((n, 2)) < 0.1
    acts[special] = rng.choice([-1.0, 1.0, 0.0, -1e6, 1e6], int(special.sum()))
    return acts


def test_kinematic_physics_equals_eq3():
    physics = make_physics(CFG, model="kinematic")
    rng = np.random.default_rng(2024)
    n_checked = clipped = wrapped = 0
    for episode in range(6):
        with physics.reset_context():
            _far_obstacles(physics)
            physics.set_active(UAVS)
            state = {}
            for uav in UAVS:
                v = rng.uniform(0, CFG.uav(uav).max_speed_kmps)
                state[uav] = (rng.uniform(20, 80), rng.uniform(20, 60), rng.uniform(0, TWO_PI), v)
                physics.set_pose(uav, *state[uav])
        acts = {uav: _random_actions(rng, 100) for uav in UAVS}
        for t in range(100):
            for uav in UAVS:
                physics.set_action(uav, acts[uav][t])
            physics.step(CFG.sim.n_substeps)
            for uav in UAVS:
                u0, u1 = acts[uav][t]
                clipped += abs(u0) > 1 or abs(u1) > 1
                ref = eq3(*state[uav], u0, u1, **_limits(uav))
                wrapped += abs(ref[2] - state[uav][2]) > math.pi
                state[uav] = ref
                x, y = physics.position(uav)
                assert abs(x - ref[0]) < 1e-9 and abs(y - ref[1]) < 1e-9, (episode, t, uav)
                assert abs(physics.heading(uav) - ref[2]) < 1e-9, (episode, t, uav)
                assert 0.0 <= physics.heading(uav) < TWO_PI
                assert abs(physics.speed(uav) - ref[3]) < 1e-9, (episode, t, uav)
                n_checked += 1
    assert n_checked == 1200
    # The run exercised the clipping of actions and speed and the heading wrap.
    assert clipped > 300 and wrapped > 0


def test_kinematic_speed_limits_reached():
    # Full throttle reaches v_max and stays there; full brake reaches 0 and stays there.
    physics = make_physics(CFG, model="kinematic")
    with physics.reset_context():
        _far_obstacles(physics)
        physics.set_active(("attacker",))
        physics.set_pose("attacker", 50, 40, 0.0, 0.1)
    state = (50.0, 40.0, 0.0, 0.1)
    for t in range(40):
        u = (5.0, 0.0) if t < 20 else (-5.0, -2.0)
        physics.set_action("attacker", u)
        physics.step(CFG.sim.n_substeps)
        state = eq3(*state, *u, **_limits("attacker"))
        assert physics.speed("attacker") == pytest.approx(state[3], abs=1e-12)
        if t == 19:
            assert physics.speed("attacker") == pytest.approx(0.34, abs=1e-12)
    assert physics.speed("attacker") == 0.0
    assert physics.position("attacker") == pytest.approx(state[:2], abs=1e-9)


def test_heading_wraps_both_ways():
    physics = make_physics(CFG, model="kinematic")
    with physics.reset_context():
        _far_obstacles(physics)
        physics.set_active(("attacker",))
        physics.set_pose("attacker", 50, 40, 0.05, 0.1)
    physics.set_action("attacker", (0, -1))
    physics.step(CFG.sim.n_substeps)
    assert physics.heading("attacker") == pytest.approx(0.05 - math.pi / 15.7 + TWO_PI, abs=1e-12)
    physics.set_action("attacker", (0, 1))
    physics.step(CFG.sim.n_substeps)
    physics.step(CFG.sim.n_substeps)
    assert physics.heading("attacker") == pytest.approx(0.05 + math.pi / 15.7, abs=1e-12)


def test_set_command_clips_to_limits():
    physics = make_physics(CFG, model="kinematic")
    for uav in UAVS:
        u = CFG.uav(uav)
        physics.set_command(uav, 1.0, -9.0)
        assert physics.command(uav) == (u.max_accel_kmps2, -u.max_turn_rate_radps)
        physics.set_action(uav, (0.5, 0.25))
        a, w = physics.command(uav)
        assert a == pytest.approx(0.5 * u.max_accel_kmps2, abs=1e-15)
        assert w == pytest.approx(0.25 * u.max_turn_rate_radps, abs=1e-15)


def test_raw_kinematic_step_equals_eq3_vectorised():
    rng = np.random.default_rng(5)
    n = 2000
    x, y = rng.uniform(0, 100, n), rng.uniform(0, 80, n)
    psi, v = rng.uniform(0, TWO_PI, n), rng.uniform(0, 0.34, n)
    u = rng.uniform(-3, 3, (n, 2))
    lim = _limits("attacker")
    a, w = u[:, 0] * lim["a_max"], u[:, 1] * lim["w_max"]  # unclipped: kinematic_step clips
    out = kinematic_step(x, y, psi, v, a, w, lim["dt"], lim["v_max"], lim["a_max"], lim["w_max"])
    for i in range(n):
        ref = eq3(x[i], y[i], psi[i], v[i], u[i, 0], u[i, 1], **lim)
        for k in range(4):
            assert abs(out[k][i] - ref[k]) < 1e-12


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_parked_uav_stays_put(model):
    physics = make_physics(CFG, model=model)
    with physics.reset_context():
        _far_obstacles(physics)
        physics.set_active(("defender",))
        physics.set_pose("defender", 50, 40, 1.0, 0.2)
    parked = physics.position("attacker")
    assert physics.out_of_bounds("attacker")  # parked outside the arena
    for _ in range(5):
        physics.set_action("attacker", (1, 1))
        physics.set_action("defender", (1, 1))
        physics.step(CFG.sim.n_substeps)
    assert np.array_equal(physics.position("attacker"), parked)
    assert physics.speed("attacker") == 0.0
    assert not np.allclose(physics.position("defender"), (50, 40))


# --------------------------------------------------------------- dynamic vs kinematic


def _fly(model: str, uav: str, actions: np.ndarray, per_substep: bool = False):
    physics = make_physics(CFG, model=model)
    v0 = 0.5 * CFG.uav(uav).max_speed_kmps
    with physics.reset_context():
        _far_obstacles(physics)
        physics.set_active((uav,))
        physics.set_pose(uav, 50.0, 40.0, 0.7, v0)
    pos, speed, rate, heading = [physics.position(uav)], [v0], [], [0.7]
    for act in actions:
        physics.set_action(uav, act)
        if per_substep:
            for _ in range(CFG.sim.n_substeps):
                physics.step(1)
                speed.append(physics.speed(uav))
                rate.append(physics.turn_rate(uav))
        else:
            physics.step(CFG.sim.n_substeps)
            speed.append(physics.speed(uav))
            rate.append(physics.turn_rate(uav))
        pos.append(physics.position(uav))
        heading.append(physics.heading(uav))
    return np.array(pos), np.array(speed), np.array(rate), np.array(heading)


@pytest.mark.parametrize("uav", UAVS)
def test_dynamic_follows_kinematic(uav):
    u = CFG.uav(uav)
    worst = 0.0
    for seed in range(5):
        actions = np.random.default_rng(seed).uniform(-1, 1, (100, 2))
        pk, _, _, _ = _fly("kinematic", uav, actions)
        pd, sd, wd, hd = _fly("dynamic", uav, actions, per_substep=True)
        gap = np.hypot(*(pk - pd).T)
        path = float(np.sum(np.hypot(*np.diff(pk, axis=0).T)))
        assert path > 5.0
        pct_max, pct_final = 100 * gap.max() / path, 100 * gap[-1] / path
        worst = max(worst, pct_max)
        print(
            f"{uav} seed {seed}: path {path:.2f} km, gap max {gap.max() * 1e3:.0f} m "
            f"({pct_max:.2f}%), final {gap[-1] * 1e3:.0f} m ({pct_final:.2f}%); "
            f"speed [{sd.min():.4f}, {sd.max():.4f}] of v_max {u.max_speed_kmps}; "
            f"|turn rate| max {np.abs(wd).max():.4f} of {u.max_turn_rate_radps:.4f}"
        )
        assert pct_max < 3.0
        # Limits hold at every physics substep (small tolerance for the servo transients).
        assert sd.min() >= 0.0 and sd.max() <= u.max_speed_kmps * (1 + 1e-3)
        assert np.abs(wd).max() <= u.max_turn_rate_radps * (1 + 1e-3)
        dpsi = np.abs((np.diff(hd) + math.pi) % TWO_PI - math.pi)
        assert dpsi.max() <= u.max_turn_rate_radps * CFG.sim.ctrl_dt_s * (1 + 1e-3)
    print(f"{uav}: worst gap {worst:.2f}% of path length over 5 runs of 100 random steps")


def test_dynamic_straight_flight_is_exact():
    # Zero command: both models fly a straight line at constant speed.
    actions = np.zeros((30, 2))
    pk, sk, _, _ = _fly("kinematic", "attacker", actions)
    pd, sd, _, _ = _fly("dynamic", "attacker", actions)
    assert np.abs(pk - pd).max() < 1e-6
    assert np.abs(sd - 0.17).max() < 1e-9


# ------------------------------------------------------------------------- collision

OBSTACLES = np.array(
    [
        [50.0, 40.0, 4.0],
        [20.0, 20.0, 4.0],
        [20.0, 60.0, 4.0],
        [30.0, 30.0, 5.0],
        [70.0, 20.0, 5.0],
        [70.0, 60.0, 5.0],
        [80.0, 40.0, 6.0],
        [40.0, 65.0, 6.0],
        [60.0, 10.0, 6.0],
    ]
)

# (x, y, hit_obstacle, out_of_bounds), by eq. 9 with plain math
PLACED = [
    (54.0, 40.0, True, False),  # distance == radius counts as a hit
    (50.0, 36.0, True, False),
    (50.0, 40.0, True, False),
    (54.0 + 1e-9, 40.0, False, False),
    (33.0, 34.0, True, False),  # 3-4-5: distance 5 == radius
    (33.0, 34.0 + 1e-9, False, False),
    (86.0, 40.0, True, False),
    (86.0 + 1e-9, 40.0, False, False),
    (45.0, 45.0, False, False),
    (0.0, 40.0, False, True),  # on the boundary counts as out
    (100.0, 40.0, False, True),
    (50.0, 0.0, False, True),
    (50.0, 80.0, False, True),
    (1e-9, 1e-9, False, False),
    (100.0 - 1e-9, 80.0 - 1e-9, False, False),
    (-3.0, 40.0, False, True),
    (50.0, 81.0, False, True),
    (110.0, -5.0, False, True),
    (60.0, 4.0, True, False),  # obstacle [60, 10, 6]: distance 6
]


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_collision_at_placed_positions(model):
    physics = make_physics(CFG, model=model)
    with physics.reset_context():
        physics.set_obstacles(OBSTACLES)
    for x, y, hit, out in PLACED:
        for uav in UAVS:
            physics.set_pose(uav, x, y, 0.3, 0.1)
            # Reference eq. 9 in plain math.
            ref_hit = any(math.hypot(x - ox, y - oy) <= r for ox, oy, r in OBSTACLES)
            ref_out = not (0.0 < x < 100.0 and 0.0 < y < 80.0)
            assert (ref_hit, ref_out) == (hit, out)
            assert physics.hit_obstacle(uav) is hit, (model, x, y)
            assert physics.out_of_bounds(uav) is out, (model, x, y)


def _first_event(model: str, start, heading, event: str) -> int:
    physics = make_physics(CFG, model=model)
    with physics.reset_context():
        physics.set_obstacles(OBSTACLES)
        physics.set_active(("attacker",))
        physics.set_pose("attacker", *start, heading, 0.3)
    for t in range(1, 200):
        physics.set_action("attacker", (0.0, 0.0))
        physics.step(CFG.sim.n_substeps)
        if getattr(physics, event)("attacker"):
            return t
    return -1


@pytest.mark.parametrize(
    "start,heading,event,expected",
    [
        # Towards obstacle 0 (centre 50, 40, r 4) from x = 40.15 along +x at 0.3 km/s:
        # x_t = 40.15 + 0.3 t reaches 46 at t = 19.5: first inside at t = 20.
        ((40.15, 40.0), 0.0, "hit_obstacle", 20),
        # Towards the west wall from x = 5.15: x_t = 5.15 - 0.3 t <= 0 first at t = 18.
        ((5.15, 45.0), math.pi, "out_of_bounds", 18),
    ],
)
def test_collision_same_step_for_both_models(start, heading, event, expected):
    assert _first_event("kinematic", start, heading, event) == expected
    assert _first_event("dynamic", start, heading, event) == expected
