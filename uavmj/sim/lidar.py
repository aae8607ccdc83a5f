"""Lidar post-processing: measurement noise, range fractions and the optimal-heading rule of
paper Fig. 4.

The rays themselves come from MuJoCo rangefinder sensors (see :mod:`uavmj.sim.world`); these
functions turn distances into the observation entries. All accept leading batch dimensions:
``distances`` of shape ``(..., n_rays)``.

:func:`measured_fractions` is the one path from true distances to what a UAV's lidar reports:
with ``lidar.range_noise_std_m`` or ``lidar.dropout_prob`` set it perturbs the readings
(:func:`measured_distances`, docs/design.md §3.9) from a counter-based stream keyed by
:func:`stream_key`, so that the single task and the batch draw noise without any random state
that a snapshot would have to carry.
"""

from __future__ import annotations

import numpy as np

from uavmj.sim.config import LidarConfig

TWO_PI = 2.0 * np.pi
#: Fractions within this of the largest count as tied for "largest free fraction".
TIE_TOLERANCE = 1e-9
#: Value written into the optimal ray's entry of the observation (paper 3.1).
OPTIMAL_MARK = 2.0


def mod_two_pi(angle: np.ndarray | float) -> np.ndarray:
    """``np.mod(angle, TWO_PI)``, bit for bit, and faster on arrays.

    Float ``np.mod`` costs a division per element. For ``a`` in ``[-2 pi, 6 pi)`` (every
    angle the rules wrap) it equals ``a - k * TWO_PI`` with ``k`` the number of periods below
    ``a`` (-1, 0, 1 or 2): ``fmod`` is exact, and so is each of these subtractions (Sterbenz's
    lemma), while for ``k = -1`` ``np.mod`` rounds ``a + TWO_PI`` just as this does. Arrays with
    any element outside that range (or not finite) take ``np.mod`` itself.
    """
    a = np.asarray(angle, dtype=float)
    if a.size < 64 or not (a.min() >= -TWO_PI and a.max() < 3.0 * TWO_PI):
        return np.mod(a, TWO_PI)
    k = (a >= TWO_PI).astype(float)
    k += a >= 2.0 * TWO_PI
    k -= a < 0.0
    out = a - k * TWO_PI
    out += 0.0  # -0 to +0, as np.mod gives for every exact multiple of the period
    return out


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians into [-pi, pi)."""
    return mod_two_pi(np.asarray(angle) + np.pi) - np.pi


def reduce_last(op: np.ufunc, a: np.ndarray) -> np.ndarray:
    """``op.reduce(a, axis=-1)`` for a short last axis, column by column: ``np.maximum`` for the
    maximum, ``np.logical_or`` for ``any`` (exact either way: neither rounds; numpy's
    reduction over a short contiguous axis is an order of magnitude slower)."""
    if a.shape[-1] == 0:
        return op.reduce(a, axis=-1)  # numpy's own identity, or its error
    out = a[..., 0].copy()
    for i in range(1, a.shape[-1]):
        op(out, a[..., i], out=out)
    return out


def ray_fractions(distances_km: np.ndarray, range_km: float | np.ndarray) -> np.ndarray:
    """Distance / range in [0, 1]; a miss (-1) or a reading at or beyond the range is 1 (free).

    Args:
      distances_km: rangefinder readings, shape ``(..., n_rays)``; -1 means no hit.
      range_km: lidar range, scalar or broadcastable to ``distances_km``.
    """
    d = np.asarray(distances_km, dtype=float)
    r = np.asarray(range_km, dtype=float)
    frac = np.where(d < 0, 1.0, d / r)
    return np.clip(frac, 0.0, 1.0)


def optimal_ray(
    fractions: np.ndarray,
    heading_rad: np.ndarray | float,
    position_km: np.ndarray,
    goal_km: np.ndarray,
    offsets_rad: np.ndarray,
) -> np.ndarray:
    """Index of the optimal-heading ray (paper Fig. 4, docs/design.md §3.2).

    Among the rays with the largest free fraction, the one whose direction makes the smallest
    angle with the line of sight from ``position_km`` to ``goal_km``; remaining ties go to the
    lowest index.

    Args:
      fractions: ``(..., n_rays)`` free fractions.
      heading_rad: ``(...)`` headings.
      position_km, goal_km: ``(..., 2)`` positions.
      offsets_rad: ``(n_rays,)`` ray angles relative to the heading.
    Returns:
      integer array of shape ``(...)``.
    """
    fractions = np.asarray(fractions, dtype=float)
    rel = np.asarray(goal_km, dtype=float) - np.asarray(position_km, dtype=float)
    los = np.arctan2(rel[..., 1], rel[..., 0])
    ray_dir = np.asarray(heading_rad, dtype=float)[..., None] + np.asarray(offsets_rad)
    off_los = np.abs(wrap_angle(ray_dir - los[..., None]))
    best = reduce_last(np.maximum, fractions)[..., None]
    tied = fractions >= best - TIE_TOLERANCE
    return np.argmin(np.where(tied, off_los, np.inf), axis=-1)


def mark_optimal(fractions: np.ndarray, index: np.ndarray) -> np.ndarray:
    """A copy of ``fractions`` with the entry at ``index`` set to :data:`OPTIMAL_MARK`."""
    out = np.array(fractions, dtype=float, copy=True)
    np.put_along_axis(out, np.asarray(index)[..., None], OPTIMAL_MARK, axis=-1)
    return out


#: first word of every lidar noise key (docs/design.md §3.9)
NOISE_STREAM = 0x6C696461
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_DRAWS = 3  # uniforms per ray: two for the Gaussian (Box-Muller), one for the dropout


def _mix64(z: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser on uint64 arrays (wrapping arithmetic)."""
    z = z ^ (z >> np.uint64(30))
    z = z * np.uint64(0xBF58476D1CE4E5B9)
    z = z ^ (z >> np.uint64(27))
    z = z * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def stream_key(*words: np.ndarray | int) -> np.ndarray:
    """A 64-bit noise key from integer words (scalars or arrays, broadcast; negatives wrap).

    The single task keys a step's noise by (its episode's key, step), the batch by (noise seed,
    episode label, step): a pure function of counters, like the rest of uavmj's streams.
    """
    with np.errstate(over="ignore"):
        k = np.asarray(np.uint64(NOISE_STREAM))
        for w in words:
            word = np.asarray(w).astype(np.int64).astype(np.uint64)
            k = _mix64(k + _GOLDEN) ^ word
        return np.asarray(_mix64(k), dtype=np.uint64)


def stream_uniforms(key: np.ndarray, uav_index: int | np.ndarray, n_rays: int) -> np.ndarray:
    """``(..., n_rays, 3)`` uniforms in [0, 1) for the rays of UAV ``uav_index`` under ``key``
    ``(...)``; different UAVs and rays of one key draw different numbers. With ``uav_index``
    an ``(U,)`` array (UAVs stacked on an axis), ``(..., U, n_rays, 3)``."""
    key = np.asarray(key, dtype=np.uint64)
    idx = np.asarray(uav_index, dtype=np.uint64)
    rays = np.arange(n_rays, dtype=np.uint64)
    base = (rays + idx[..., None] * np.uint64(n_rays)) * np.uint64(_DRAWS)
    ctr = base[..., None] + np.arange(1, _DRAWS + 1, dtype=np.uint64)
    with np.errstate(over="ignore"):
        bits = _mix64(key.reshape(key.shape + (1,) * ctr.ndim) + ctr * _GOLDEN)
    return (bits >> np.uint64(11)).astype(float) * 2.0**-53


def measured_distances(
    distances_km: np.ndarray,
    range_km: float | np.ndarray,
    noise_std_km: float,
    dropout_prob: float,
    key: np.ndarray,
    uav_index: int | np.ndarray,
) -> np.ndarray:
    """What a noisy lidar reads for true distances ``(..., n_rays)`` (docs/design.md §3.9).

    A hit (``0 <= d < range``) gets Gaussian noise of ``noise_std_km``, clipped to
    ``[0, range]``; a miss has no echo to perturb and stays as it is. Then each ray, hit or not,
    reads "nothing hit" (the range) with probability ``dropout_prob``. The draws come from
    :func:`stream_uniforms` of ``key`` ``(...)`` (one key per world and step); with UAVs
    stacked (``(..., U, n_rays)``), ``uav_index`` and ``range_km`` are ``(U,)`` and ``(U, 1)``.
    """
    d = np.asarray(distances_km, dtype=float)
    u = stream_uniforms(key, uav_index, d.shape[-1])
    out = d
    if noise_std_km > 0.0:
        z = np.sqrt(-2.0 * np.log1p(-u[..., 0])) * np.cos(TWO_PI * u[..., 1])
        hit = (d >= 0.0) & (d < range_km)
        out = np.where(hit, np.clip(d + noise_std_km * z, 0.0, range_km), d)
    if dropout_prob > 0.0:
        out = np.where(u[..., 2] < dropout_prob, range_km, out)
    return out


def measured_fractions(
    distances_km: np.ndarray,
    range_km: float | np.ndarray,
    lidar: LidarConfig,
    key: np.ndarray | None = None,
    uav_index: int | np.ndarray = 0,
) -> np.ndarray:
    """Free fractions ``(..., n_rays)`` as the UAV's lidar reports them: the true distances
    through :func:`measured_distances` when ``lidar`` is noisy (then ``key`` is required), then
    :func:`ray_fractions`. With noise off this is exactly :func:`ray_fractions`."""
    if lidar.noisy:
        if key is None:
            raise ValueError("a noisy lidar needs a noise key (uavmj.sim.lidar.stream_key)")
        distances_km = measured_distances(
            distances_km,
            range_km,
            lidar.range_noise_std_m / 1000.0,
            lidar.dropout_prob,
            key,
            uav_index,
        )
    return ray_fractions(distances_km, range_km)
