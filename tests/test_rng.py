"""The per-game streams against CPython's own `random` module, draw for draw."""

from __future__ import annotations

import random

import numpy as np
import pytest

from magnet.pommerman.constants import MT_N
from magnet.pommerman.rng import mt_seed, next_below, next_float, next_uint32, seed_words, skip_outputs

SEEDS = [0, 1, 10_000, 2**32 - 1, 2**32, 2**40 + 5, 12_345_678_901_234_567_890, -7]


def stream(seed: int) -> tuple[np.ndarray, int]:
    mt = np.zeros((1, MT_N), dtype=np.uint32)
    mt_seed(mt[0], seed_words(seed))
    return mt, MT_N


@pytest.mark.parametrize("seed", SEEDS)
def test_streams_equal_cpython_random(seed):
    """Words, _randbelow and random() interleaved across several twists, as random.Random(seed) gives them."""
    mt, p = stream(seed)
    ref = random.Random(seed)
    for i in range(3000):
        kind = i % 3
        if kind == 0:
            y, p = next_uint32(mt, 0, p)
            assert y == ref.getrandbits(32)
        elif kind == 1:
            n = (1, 2, 3, 6, 11, 80, 121, 1000)[i % 8]
            r, p = next_below(mt, 0, p, n)
            assert r == ref._randbelow(n)
        else:
            x, p = next_float(mt, 0, p)
            assert x == ref.random()


def test_skipping_outputs_equals_drawing_them():
    mt, p = stream(99)
    ref = random.Random(99)
    p = skip_outputs(mt, 0, p, 1500)
    for _ in range(1500):
        ref.getrandbits(32)
    assert next_uint32(mt, 0, p)[0] == ref.getrandbits(32)


def test_bad_seeds_are_refused():
    for bad in (1.5, "3", True, None, 2**300):
        with pytest.raises(ValueError, match="seed"):
            seed_words(bad)
