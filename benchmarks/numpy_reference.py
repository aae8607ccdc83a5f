"""A vectorised pure-NumPy kinematic stage 1: the baseline a user would otherwise write.

Self-contained on purpose (numpy only, no MuJoCo, no uavmj rules): paper eq. 3 for every world
at once, an analytic lidar (ray against circle, ray against the four boundary lines), the same
lidar optimal-heading attacker (full throttle, turn toward the freest ray closest to the line of
sight to the target), the same state, reward terms and termination (boundary, obstacle, target,
timeout). Finished worlds are dropped from the arrays, as a careful user would do.

It is written from docs/design.md, not from uavmj's code, so its outcome counts on the same layouts
are also an independent check of the MuJoCo batch (they agree but for grazing rays and ties).
"""

from __future__ import annotations

import time

import numpy as np

TWO_PI = 2.0 * np.pi
#: labels, in uavmj.sim.outcomes order (the reference only produces the stage-1 ones)
LABELS = (
    "attacker_out_of_bounds",
    "attacker_hit_obstacle",
    "defender_out_of_bounds",
    "defender_hit_obstacle",
    "intercepted",
    "target_reached",
    "attacker_passed_defender",
    "timeout",
)
OUT, HIT, REACHED, TIMEOUT = 0, 1, 5, 7


def run_stage1(
    obstacles: np.ndarray,
    start: np.ndarray,
    *,
    arena=(0.0, 100.0, 0.0, 80.0),
    target=(95.0, 75.0, 5.0),
    max_speed=0.34,
    max_accel=0.02,
    max_turn=np.pi / 15.7,
    lidar_range=12.0,
    n_rays=7,
    fov_deg=120.0,
    dt=1.0,
    max_steps=500,
    weights=(0.3, 0.2, 0.2, 0.3),
    collision_reward=-10.0,
    success_reward=10.0,
) -> dict:
    """Run one stage-1 episode per row of ``obstacles`` ``(N, n, 3)`` (x, y, r km), all at once.

    ``start`` is ``(N, 4)`` rows (x, y, heading, speed) or one row for all. Returns outcome codes
    ``(N,)``, lengths, returns, env_steps and wall_seconds.
    """
    t0 = time.perf_counter()
    obstacles = np.asarray(obstacles, dtype=float)
    n = obstacles.shape[0]
    start = np.broadcast_to(np.asarray(start, dtype=float), (n, 4))
    x_min, x_max, y_min, y_max = arena
    tx, ty, tr = target
    w_d, w_h, w_v, w_c = weights
    offsets = np.linspace(-np.radians(fov_deg) / 2, np.radians(fov_deg) / 2, n_rays)

    ids = np.arange(n)
    x, y, psi, v = (start[:, i].copy() for i in range(4))
    cx = obstacles[:, :, 0].copy()
    cy = obstacles[:, :, 1].copy()
    r2 = obstacles[:, :, 2] ** 2
    code = np.full(n, -1)
    length = np.zeros(n, dtype=np.int64)
    ret = np.zeros(n)

    def lidar(x, y, psi, cx, cy, r2):
        """Free fractions (B, n_rays): nearest of the circles and the boundary lines."""
        ang = psi[:, None] + offsets  # (B, R)
        dx, dy = np.cos(ang), np.sin(ang)
        # walls: the boundary lines, hit from inside
        with np.errstate(divide="ignore"):
            tx_ = np.where(dx > 0, (x_max - x[:, None]) / dx, (x_min - x[:, None]) / dx)
            ty_ = np.where(dy > 0, (y_max - y[:, None]) / dy, (y_min - y[:, None]) / dy)
        dist = np.minimum(np.where(dx == 0, np.inf, tx_), np.where(dy == 0, np.inf, ty_))
        # circles: |p + t d - c|^2 = r^2, smallest t >= 0
        fx = (x[:, None] - cx)[:, None, :]  # (B, 1, K)
        fy = (y[:, None] - cy)[:, None, :]
        b = fx * dx[:, :, None] + fy * dy[:, :, None]  # (B, R, K)
        c = fx * fx + fy * fy - r2[:, None, :]
        disc = b * b - c
        root = np.sqrt(np.maximum(disc, 0.0))
        t = np.where(c > 0, -b - root, -b + root)
        t = np.where((disc >= 0) & (t >= 0), t, np.inf)
        dist = np.minimum(dist, t.min(axis=-1))
        return np.minimum(dist / lidar_range, 1.0)

    def optimal(frac, x, y, psi):
        los = np.arctan2(ty - y, tx - x)
        off = np.abs((psi[:, None] + offsets - los[:, None] + np.pi) % TWO_PI - np.pi)
        tied = frac >= frac.max(axis=1, keepdims=True) - 1e-9
        return np.argmin(np.where(tied, off, np.inf), axis=1)

    def observe(x, y, psi, v, frac, k):
        obs = np.empty((len(x), 4 + n_rays))
        obs[:, 0], obs[:, 1] = x / x_max, y / y_max
        obs[:, 2], obs[:, 3] = psi / TWO_PI, v / max_speed
        obs[:, 4:] = frac
        obs[np.arange(len(x)), 4 + k] = 2.0
        return obs

    frac = lidar(x, y, psi, cx, cy, r2)
    k = optimal(frac, x, y, psi)
    obs = observe(x, y, psi, v, frac, k)
    d_prev = np.hypot(x - tx, y - ty)
    steps = 0
    while len(ids):
        steps += 1
        # the scripted attacker, from the observation: full throttle, turn to the marked ray
        ray = np.argmax(obs[:, 4:] >= 2.0 - 1e-9, axis=1)
        turn = np.clip(offsets[ray] / (max_turn * dt), -1.0, 1.0) * max_turn
        accel = max_accel
        # eq. 3
        psi = (psi + turn * dt) % TWO_PI
        x = x + v * dt * np.cos(psi)
        y = y + v * dt * np.sin(psi)
        v = np.clip(v + accel * dt, 0.0, max_speed)
        frac = lidar(x, y, psi, cx, cy, r2)
        k = optimal(frac, x, y, psi)
        obs = observe(x, y, psi, v, frac, k)
        # events, in uavmj's priority order
        d = np.hypot(x - tx, y - ty)
        out = (x <= x_min) | (x >= x_max) | (y <= y_min) | (y >= y_max)
        hit = ((x[:, None] - cx) ** 2 + (y[:, None] - cy) ** 2 <= r2).any(axis=1)
        reached = d <= tr
        c = np.select([out, hit, reached], [OUT, HIT, REACHED], -1)
        c = np.where((c < 0) & (steps >= max_steps), TIMEOUT, c)
        sparse = np.where((c == OUT) | (c == HIT), collision_reward, 0.0)
        sparse = np.where(c == REACHED, success_reward, sparse)
        heading_term = -np.abs((offsets[k] + np.pi) % TWO_PI - np.pi) / np.pi
        reward = (
            w_d * (d_prev - d)
            + w_h * (frac - 1.0).sum(axis=1)
            + w_v * v / max_speed
            + w_c * heading_term
            + sparse
        )
        d_prev = d
        ret[ids] += reward
        finished = c >= 0
        if finished.any():
            code[ids[finished]] = c[finished]
            length[ids[finished]] = steps
            keep = ~finished
            ids, x, y, psi, v, d_prev, obs = (a[keep] for a in (ids, x, y, psi, v, d_prev, obs))
            cx, cy, r2 = cx[keep], cy[keep], r2[keep]
    wall = time.perf_counter() - t0
    return {
        "outcome_codes": code,
        "outcomes": {name: int(np.sum(code == i)) for i, name in enumerate(LABELS)},
        "lengths": length,
        "returns": ret,
        "env_steps": int(length.sum()),
        "wall_seconds": wall,
        "env_steps_per_s": length.sum() / wall,
    }
