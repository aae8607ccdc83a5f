"""Counter-based random streams (SplitMix64): numbers that depend only on a key and a counter.

Every random number of training is drawn this way, keyed per seed, so that a seed's run does not
depend on which seeds share its batch, nor on where a session stopped and resumed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["normals", "seed_key", "splitmix64", "uniforms"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1, _MIX2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_TO_UNIT = 2.0**-53


def splitmix64(key: np.ndarray, counter: np.ndarray) -> np.ndarray:
    """Output ``counter + 1`` of SplitMix64 started at state ``key`` (uint64, broadcast)."""
    z = key + (counter + np.uint64(1)) * _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def seed_key(seed: int, stream: int) -> np.uint64:
    """The key of stream ``stream`` of run seed ``seed``: ``SeedSequence([seed, stream])``."""
    return np.random.SeedSequence([int(seed), int(stream)]).generate_state(1, np.uint64)[0]


def uniforms(key: np.ndarray, counter: np.ndarray) -> np.ndarray:
    """Uniforms in [0, 1) (53-bit), one per ``(key, counter)`` pair (broadcast), float64."""
    return (splitmix64(key, counter) >> np.uint64(11)).astype(np.float64) * _TO_UNIT


def normals(keys: np.ndarray, base: np.ndarray, n: int) -> np.ndarray:
    """``(K, n)`` standard normals (Box-Muller, float64): row ``k`` from key ``keys[k]`` at
    counters ``base[k] + 0 .. base[k] + 2 ceil(n / 2) - 1``."""
    pairs = (n + 1) // 2
    counter = np.asarray(base, np.uint64)[:, None] + np.arange(2 * pairs, dtype=np.uint64)
    u = uniforms(np.asarray(keys, np.uint64)[:, None], counter).reshape(len(keys), pairs, 2)
    radius = np.sqrt(-2.0 * np.log1p(-u[..., 0]))
    angle = 2.0 * np.pi * u[..., 1]
    z = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    return z.reshape(len(keys), 2 * pairs)[:, :n]
