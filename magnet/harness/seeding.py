"""Game seeds by purpose: one root seed, then `SeedSequence(root, spawn_key=(purpose, unit, index))`.

A purpose keeps the games of different uses of one root apart (a tournament's
games never coincide with a training run's evaluation games); `unit` is what
the purpose runs in (a tournament's pairing, a training run's stage). Nothing
here reads Python's global `random`, numpy's global state, a worker id or the
clock, so a game is the same game wherever and with whatever it runs.
"""

from __future__ import annotations

from collections.abc import Iterable

from ..pommerman import game_seed

# Purposes: part of every game's spawn key. Never renumber one; add new ones at the end.
TOURNAMENT = 1
TRAINING = 2
EVALUATION = 3
PURPOSES = {"tournament": TOURNAMENT, "training": TRAINING, "evaluation": EVALUATION}


def game_seeds(root: int, purpose: int, unit: int, indices: Iterable[int]) -> list[int]:
    """The 64-bit seeds of games `indices` of (root, purpose, unit); each depends on nothing else."""
    if int(purpose) not in PURPOSES.values():
        raise ValueError(f"unknown seed purpose {purpose!r}; known: {PURPOSES}")
    return [game_seed(root, purpose, unit, i) for i in indices]
