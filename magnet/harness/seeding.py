"""The seed tree: every purpose a seed is drawn for, its spawn keys, and the seed text manifests store.

One root seed per tournament, training run or suite; everything random below
it is a child `SeedSequence(root, spawn_key=(purpose, unit, index...))`, and
this module is the one place the purposes and their keys are named:

- tournament game i of pairing p: `(TOURNAMENT, p, i)`; the pairing is 0 unless a suite wants unrelated boards
  per match-up, so by default every match-up with one root plays the same boards;
- training episode e of a run: `(TRAINING, GAMES, e)`;
- the run seed of a head-to-head run's learning rival: `(TRAINING, RIVAL)`;
- evaluation game i: `(EVALUATION, GAMES, i)` under the evaluation root, `EVALUATION_ROOT` unless a run names
  another, so every agent, checkpoint and match-up plays the same list;
- a learner's own generators (initialisation, exploration, replay, dropout, ...): `(LEARNER, key...)` under the
  run seed, each learner choosing its keys (`magnet.agents.learning`);
- a suite's k-th run of an agent: run seed = the suite's seed + k, a root of its own.

A purpose keeps the uses of one root apart (a tournament's games never
coincide with a training run's evaluation games). A game seed is the 64-bit
state word of its SeedSequence; the game turns it into its own stream
(`magnet.pommerman`), which never needs this module. Nothing here reads
Python's global `random`, numpy's global state, a worker id or the clock, so a
game is the same game wherever and with whatever it runs.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..agents.learning import LEARNER_STREAM
from ..pommerman import game_seed

# Purposes: the first word of every spawn key. Never renumber one; add new ones at the end.
TOURNAMENT = 1
TRAINING = 2
EVALUATION = 3
# The learners' own streams: the agents sit below the harness and draw from it themselves, so the number is
# theirs (magnet.agents.learning) and named here.
LEARNER = LEARNER_STREAM
PURPOSES = {"tournament": TOURNAMENT, "training": TRAINING, "evaluation": EVALUATION, "learner": LEARNER}
GAME_PURPOSES = (TOURNAMENT, TRAINING, EVALUATION)  # purposes whose children are game seeds

# Units: the second word.
GAMES = 0  # a run's training games, its evaluation games, and a tournament's default pairing
RIVAL = 1  # under TRAINING: the run seed of a head-to-head run's learning rival
POOL = 2  # under TRAINING: each round's draw from an opponent pool (magnet.harness.pool)

EVALUATION_ROOT = 0  # the root of the fixed evaluation games (common random numbers across agents)


def game_seeds(root: int, purpose: int, unit: int, indices: Iterable[int]) -> list[int]:
    """The 64-bit seeds of games `indices` of (root, purpose, unit); each depends on nothing else."""
    if int(purpose) not in GAME_PURPOSES:
        known = {name: p for name, p in PURPOSES.items() if p in GAME_PURPOSES}
        raise ValueError(f"unknown game seed purpose {purpose!r}; known: {known}")
    return [game_seed(root, purpose, unit, i) for i in indices]


def training_seeds(run_seed: int, episodes: Iterable[int]) -> list[int]:
    """The seeds of a run's training episodes `episodes`."""
    return game_seeds(run_seed, TRAINING, GAMES, episodes)


def evaluation_seeds(eval_seed: int, games: int) -> list[int]:
    """The seeds of the first `games` fixed evaluation games under `eval_seed` (normally EVALUATION_ROOT)."""
    return game_seeds(eval_seed, EVALUATION, GAMES, range(games))


def tournament_seeds(root: int, pairing: int, games: int) -> list[int]:
    """The seeds of a tournament's `games` games: every match-up with the same root and pairing plays them."""
    return game_seeds(root, TOURNAMENT, pairing, range(games))


def rival_seed(run_seed: int) -> int:
    """The run seed of a head-to-head run's learning rival: its own, drawn from the run's (63 bits)."""
    seq = np.random.SeedSequence(int(run_seed), spawn_key=(TRAINING, RIVAL))
    return int(seq.generate_state(1, np.uint64)[0] >> 1)


def run_seeds(suite_seed: int, runs: int) -> list[int]:
    """The run seeds of a suite's `runs` runs of one agent: consecutive from the suite's seed."""
    return [int(suite_seed) + k for k in range(runs)]


def training_seed_text(run_seed: int, eval_seed: int) -> dict:
    """What a training run's manifest says about its seeds."""
    return {
        "root": run_seed,
        "training_games": f"SeedSequence(root, spawn_key=({TRAINING}, {GAMES}, episode))",
        "evaluation_games": f"SeedSequence({eval_seed}, spawn_key=({EVALUATION}, {GAMES}, game))",
    }


def tournament_seed_text(root: int, pairing: int) -> dict:
    """What a tournament's manifest says about its seeds."""
    return {
        "root": root,
        "rule": "game i: numpy SeedSequence(root, spawn_key=(seed_purpose, pairing, i)), 64-bit state word",
        "seed_purpose": TOURNAMENT,
        "pairing": pairing,
    }
