"""The three layout streams of the protocol: training, selection and results, disjoint by
construction.

Every sampled layout is ``sample_scenario(config, default_rng(entropy))`` for an entropy of
32-bit words. NumPy's ``SeedSequence`` pads an entropy with zero words to its pool size of 4,
so ``[seed, episode]`` is the same stream as ``[seed, episode, 0, 0]``. Each purpose ends its
entropy with its own last word (:data:`STREAM_WORD`), hence no layout of one purpose can be
drawn from the stream of another, whatever the seeds and episode indices:

============  ==============================================  ==============================
purpose       entropy                                         used by
============  ==============================================  ==============================
results       ``[seed, episode]`` (= ``[.., .., 0, 0]``)      ``uavmj eval --seed``,
                                                              ``uavmj reproduce``, sweeps
training      ``[TRAINING_STREAM, seed, episode, 1]``         the trainer's episodes
selection     ``[SELECTION_STREAM, seed, episode, 2]``        evaluations during training
                                                              (``evals.csv``, best actor)
============  ==============================================  ==============================

>>> [layout_entropy(p, 3, 7)[-1] for p in PURPOSES]
[7, 1, 2]
>>> padded_entropy("results", 3, 7)
(3, 7, 0, 0)
"""

from __future__ import annotations

import functools

import numpy as np

from uavmj.sim.config import Config
from uavmj.sim.scenarios import (
    TRAINING_STREAM,
    Scenario,
    episode_scenario,
    sample_scenario,
    training_scenario,
)

__all__ = [
    "PURPOSES",
    "SEED_LIMIT",
    "SELECTION_STREAM",
    "STREAM_WORD",
    "assert_disjoint",
    "layout",
    "layout_entropy",
    "padded_entropy",
    "selection_scenario",
]

#: first word of the selection layouts' stream (ASCII "sele")
SELECTION_STREAM = 0x73656C65
#: purpose -> the last word of its padded 4-word entropy
STREAM_WORD: dict[str, int] = {"results": 0, "training": 1, "selection": 2}
PURPOSES: tuple[str, ...] = tuple(STREAM_WORD)
#: seeds and episode indices are below this: each is one 32-bit word of a layout's entropy (a
#: larger integer would become two words and shift the stream's last word); every ``--seed``
#: and episode count of the command line is checked against it (:mod:`uavmj.cli.errors`)
SEED_LIMIT = 2**32


def _check(name: str, value: int) -> int:
    value = int(value)
    if not 0 <= value < SEED_LIMIT:
        raise ValueError(f"{name} = {value} is not allowed: an integer in [0, 2**32)")
    return value


def layout_entropy(purpose: str, seed: int, episode: int) -> list[int]:
    """The entropy of layout ``episode`` of ``seed`` for ``purpose`` (see the module table)."""
    seed, episode = _check("seed", seed), _check("episode", episode)
    if purpose == "results":
        return [seed, episode]
    if purpose == "training":
        return [TRAINING_STREAM, seed, episode, STREAM_WORD["training"]]
    if purpose == "selection":
        return [SELECTION_STREAM, seed, episode, STREAM_WORD["selection"]]
    raise ValueError(f"purpose = {purpose!r} is not allowed: one of {', '.join(PURPOSES)}")


def padded_entropy(purpose: str, seed: int, episode: int) -> tuple[int, ...]:
    """The 4-word pool NumPy fills from :func:`layout_entropy` (zero-padded)."""
    words = layout_entropy(purpose, seed, episode)
    return tuple(words + [0] * (4 - len(words)))


def assert_disjoint() -> None:
    """Raise AssertionError unless every purpose's padded entropy ends with its own word, so
    that no two purposes can share a stream (checked by ``uavmj reproduce`` before it runs)."""
    words = list(STREAM_WORD.values())
    assert len(set(words)) == len(words), f"two purposes share a last word: {STREAM_WORD}"
    for purpose, word in STREAM_WORD.items():
        for seed, episode in ((0, 0), (1, 2), (SEED_LIMIT - 1, SEED_LIMIT - 1)):
            got = padded_entropy(purpose, seed, episode)[-1]
            if purpose == "results":
                assert padded_entropy(purpose, seed, episode)[2:] == (0, 0), purpose
            else:
                assert got == word, f"{purpose} stream ends with {got}, not {word}"


def selection_scenario(config: Config, seed: int, episode: int) -> Scenario:
    """Layout ``episode`` of the selection stream of ``seed`` (cached like the results')."""
    return _selection_scenario(config, _check("seed", seed), _check("episode", episode))


@functools.lru_cache(maxsize=20_000)
def _selection_scenario(config: Config, seed: int, episode: int) -> Scenario:
    entropy = layout_entropy("selection", seed, episode)
    return sample_scenario(config, np.random.default_rng(entropy))


def layout(config: Config, purpose: str, seed: int, episode: int) -> Scenario:
    """Layout ``episode`` of ``seed`` for ``purpose``: one entry point to the three streams."""
    if purpose == "results":
        return episode_scenario(config, seed, episode)
    if purpose == "training":
        return training_scenario(config, seed, episode)
    return selection_scenario(config, seed, episode)
