"""Per-game random streams: CPython's Mersenne Twister, compiled.

Every game owns one MT19937 state (624 words and a position). Board generation
and, later, the heuristic agent draw from it exactly as the reference draws from
Python's `random` module: `next_below` is `random._randbelow` (getrandbits with
rejection), `next_float` is `random.random()`, and `seed_words` reproduces
`random.seed(int)`. So a game seeded with a reference seed deals the reference's
board, and a game's draws never depend on the other games of its batch.

Seeds for new games come from `numpy.random.SeedSequence` (`game_seed`); the
stream itself is MT19937 because that is what makes reference games replayable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .constants import MT_N


@dataclass(frozen=True)
class GameStreams:
    """The games' own random streams: MT19937 words uint32[B, 624] and positions int32[B].

    Agents whose policy is random draw from these (with `next_float`,
    `next_below`), so a game's draws belong to the game.
    """

    mt: np.ndarray
    pos: np.ndarray


_M = 397
_MASK32 = np.uint64(0xFFFFFFFF)
_UPPER = np.uint64(0x80000000)
_LOWER = np.uint64(0x7FFFFFFF)
_MATRIX_A = np.uint64(0x9908B0DF)
_MAX_KEY_WORDS = 8


def game_seed(root: int, *spawn_key: int) -> int:
    """A 64-bit game seed from a root seed and a spawn key (purpose, unit, index...)."""
    seq = np.random.SeedSequence(int(root), spawn_key=tuple(int(k) for k in spawn_key))
    return int(seq.generate_state(1, np.uint64)[0])


def seed_words(seed: int) -> np.ndarray:
    """The init_by_array key that `random.seed(seed)` uses for an int seed.

    CPython takes abs(seed) as little-endian 32-bit words, at least one word.
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise ValueError(f"a game seed must be an integer, got {seed!r}")
    n = abs(int(seed))
    words = []
    while n:
        words.append(n & 0xFFFFFFFF)
        n >>= 32
    if not words:
        words = [0]
    if len(words) > _MAX_KEY_WORDS:
        raise ValueError(f"game seed {seed} has more than {32 * _MAX_KEY_WORDS} bits")
    return np.array(words, dtype=np.uint32)


@njit(cache=True)
def mt_seed(mt, key):
    """init_by_array(key) into mt (uint32[624]); the caller sets the position to 624."""
    mt[0] = np.uint32(19650218)
    for i in range(1, MT_N):
        prev = np.uint64(mt[i - 1])
        mt[i] = np.uint32((np.uint64(1812433253) * (prev ^ (prev >> np.uint64(30))) + np.uint64(i)) & _MASK32)
    n_key = key.shape[0]
    i = 1
    j = 0
    k = MT_N if MT_N > n_key else n_key
    while k > 0:
        prev = np.uint64(mt[i - 1])
        v = (
            (np.uint64(mt[i]) ^ ((prev ^ (prev >> np.uint64(30))) * np.uint64(1664525)))
            + np.uint64(key[j])
            + np.uint64(j)
        )
        mt[i] = np.uint32(v & _MASK32)
        i += 1
        j += 1
        if i >= MT_N:
            mt[0] = mt[MT_N - 1]
            i = 1
        if j >= n_key:
            j = 0
        k -= 1
    k = MT_N - 1
    while k > 0:
        prev = np.uint64(mt[i - 1])
        v = (np.uint64(mt[i]) ^ ((prev ^ (prev >> np.uint64(30))) * np.uint64(1566083941))) - np.uint64(i)
        mt[i] = np.uint32(v & _MASK32)
        i += 1
        if i >= MT_N:
            mt[0] = mt[MT_N - 1]
            i = 1
        k -= 1
    mt[0] = np.uint32(0x80000000)


@njit(cache=True)
def _mt_twist(mt, g):
    """Regenerate game g's 624 words (the reference's split loops, no modulo)."""
    for kk in range(MT_N - _M):
        y = (np.uint64(mt[g, kk]) & _UPPER) | (np.uint64(mt[g, kk + 1]) & _LOWER)
        mt[g, kk] = np.uint32(np.uint64(mt[g, kk + _M]) ^ (y >> np.uint64(1)) ^ (_MATRIX_A * (y & np.uint64(1))))
    for kk in range(MT_N - _M, MT_N - 1):
        y = (np.uint64(mt[g, kk]) & _UPPER) | (np.uint64(mt[g, kk + 1]) & _LOWER)
        mt[g, kk] = np.uint32(np.uint64(mt[g, kk + _M - MT_N]) ^ (y >> np.uint64(1)) ^ (_MATRIX_A * (y & np.uint64(1))))
    y = (np.uint64(mt[g, MT_N - 1]) & _UPPER) | (np.uint64(mt[g, 0]) & _LOWER)
    mt[g, MT_N - 1] = np.uint32(np.uint64(mt[g, _M - 1]) ^ (y >> np.uint64(1)) ^ (_MATRIX_A * (y & np.uint64(1))))


@njit(cache=True, inline="always")
def next_uint32(mt, g, p):
    """(next 32-bit output of game g's stream, new position) from position p.

    Hot loops keep the position in a local variable and store it back once.
    """
    if p >= MT_N:
        _mt_twist(mt, g)
        p = 0
    y = np.uint64(mt[g, p])
    y ^= y >> np.uint64(11)
    y ^= (y << np.uint64(7)) & np.uint64(0x9D2C5680)
    y ^= (y << np.uint64(15)) & np.uint64(0xEFC60000)
    y ^= y >> np.uint64(18)
    return y & _MASK32, p + 1


@njit(cache=True, inline="always")
def next_below(mt, g, p, n):
    """(random._randbelow(n), new position) for 1 <= n < 2**32."""
    k = 0
    m = n
    while m:
        k += 1
        m >>= 1
    shift = np.uint64(32 - k)
    while True:
        y, p = next_uint32(mt, g, p)
        r = np.int64(y >> shift)
        if r < n:
            return r, p


@njit(cache=True, inline="always")
def next_float(mt, g, p):
    """(random.random(), new position): 53 random bits from two outputs."""
    a, p = next_uint32(mt, g, p)
    b, p = next_uint32(mt, g, p)
    return (np.float64(a >> np.uint64(5)) * 67108864.0 + np.float64(b >> np.uint64(6))) * (1.0 / 9007199254740992.0), p


@njit(cache=True)
def skip_outputs(mt, g, p, k):
    """The position after k more 32-bit outputs of game g, without tempering them.

    For draws whose values are never read but must still be consumed, as in
    the reference's code paths; twists lazily, as next_uint32 does.
    """
    while k > 0:
        if p >= MT_N:
            _mt_twist(mt, g)
            p = 0
        take = min(k, MT_N - p)
        p += take
        k -= take
    return p
