"""Board generation (docs/PROTOCOL.md#board-generation) over many boards: structure and distributions.

That a reference seed deals exactly the reference board and hidden items is
tested once, in test_conformance.py::test_games_replay_from_seeds (all 290
recorded games). Here: 10,000 boards dealt from SeedSequence-derived seeds,
checked vectorised against every structural rule, an independent flood fill
for the reachability rule, and the power-up type frequencies.
"""

from __future__ import annotations

import random

import numpy as np
import pytest
from scipy.stats import binomtest

from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import (
    A_ALIVE,
    A_AMMO,
    A_BLAST,
    A_COL,
    A_KICK,
    A_ROW,
    AGENT0,
    EXTRA_BOMB,
    INCR_RANGE,
    KICK,
    PASSAGE,
    RIGID,
    WOOD,
)

N_BOARDS = 10_000
ROOT_SEED = 20_240_601
N = 11
STARTS = ((1, 1), (9, 1), (9, 9), (1, 9))
BREATHING_ROOM = (
    (1, 2), (1, 3), (2, 1), (3, 1), (9, 2), (9, 3), (8, 1), (7, 1),
    (9, 8), (9, 7), (8, 9), (7, 9), (1, 8), (1, 7), (2, 9), (3, 9),
)  # fmt: skip
CORRIDORS = (
    (1, 4), (1, 5), (1, 6), (4, 1), (5, 1), (6, 1),
    (9, 4), (9, 5), (9, 6), (4, 9), (5, 9), (6, 9),
)  # fmt: skip


@pytest.fixture(scope="module")
def dealt():
    """10,000 freshly dealt games: (env, board int[B,11,11], items int[B,11,11])."""
    env = BatchedPommerman(N_BOARDS, seed=ROOT_SEED)
    env.reset()
    board = np.asarray(env.board).reshape(N_BOARDS, N, N).astype(np.int64)
    items = np.asarray(env.items).reshape(N_BOARDS, N, N).astype(np.int64)
    return env, board, items


def count(board: np.ndarray, code: int) -> np.ndarray:
    return (board == code).sum(axis=(1, 2))


def test_cell_counts(dealt):
    _, board, _ = dealt
    assert (count(board, RIGID) == 36).all()
    assert (count(board, WOOD) == 36).all()
    assert (count(board, PASSAGE) == 45).all()
    for a in range(4):
        assert (count(board, AGENT0 + a) == 1).all()
    # Nothing else: no bombs, flames or visible power-ups at reset.
    assert np.isin(board, [PASSAGE, RIGID, WOOD, AGENT0, AGENT0 + 1, AGENT0 + 2, AGENT0 + 3]).all()


def test_agents_at_start(dealt):
    env, board, _ = dealt
    agents = np.asarray(env.agents)
    for a, (r, c) in enumerate(STARTS):
        assert (board[:, r, c] == AGENT0 + a).all()
        assert (agents[:, a, A_ROW] == r).all() and (agents[:, a, A_COL] == c).all()
    assert (agents[:, :, A_ALIVE] == 1).all()
    assert (agents[:, :, A_AMMO] == 1).all()
    assert (agents[:, :, A_BLAST] == 2).all()
    assert (agents[:, :, A_KICK] == 0).all()
    assert (np.asarray(env.step_count) == 0).all()
    assert (np.asarray(env.num_bombs) == 0).all()
    assert not np.asarray(env.finished).any()


def test_walls_symmetric_and_diagonal_empty(dealt):
    _, board, _ = dealt
    for code in (RIGID, WOOD):
        walls = board == code
        assert (walls == walls.transpose(0, 2, 1)).all()
    diagonal = board[:, np.arange(N), np.arange(N)]
    assert not np.isin(diagonal, [RIGID, WOOD]).any()
    # Apart from agents 0 and 2 the diagonal is passage.
    off_agents = np.delete(diagonal, [1, 9], axis=1)
    assert (off_agents == PASSAGE).all()
    # Agents 1 and 3 are mirror images of each other.
    assert (board[:, 9, 1] == AGENT0 + 1).all() and (board[:, 1, 9] == AGENT0 + 3).all()


def test_fixed_corridors_and_breathing_room(dealt):
    _, board, _ = dealt
    rows, cols = zip(*CORRIDORS, strict=True)
    assert (board[:, rows, cols] == WOOD).all()
    rows, cols = zip(*BREATHING_ROOM, strict=True)
    assert (board[:, rows, cols] == PASSAGE).all()


def flood_from_bottom_right(board: np.ndarray) -> np.ndarray:
    """Cells reached from (9, 9) stepping through non-rigid cells, for every board at once."""
    open_cells = board != RIGID
    reached = np.zeros_like(open_cells)
    reached[:, 9, 9] = True
    while True:
        grown = reached.copy()
        grown[:, 1:, :] |= reached[:, :-1, :]
        grown[:, :-1, :] |= reached[:, 1:, :]
        grown[:, :, 1:] |= reached[:, :, :-1]
        grown[:, :, :-1] |= reached[:, :, 1:]
        grown &= open_cells
        if (grown == reached).all():
            return reached
        reached = grown


def test_flood_fill_helper_on_a_hand_made_board():
    """The test's own flood fill: a rigid ring around (1, 1) cuts it off, a wood ring does not."""
    board = np.zeros((2, N, N), dtype=np.int64)
    for code, b in ((RIGID, board[0]), (WOOD, board[1])):
        b[0, 2] = b[1, 2] = b[2, 2] = b[2, 1] = b[2, 0] = code
    reached = flood_from_bottom_right(board)
    assert not reached[0, 1, 1] and not reached[0, 0, 0] and reached[0, 3, 3]
    assert reached[1, 1, 1] and reached[1, 0, 0] and reached[1, 2, 2]
    assert ((board[0] == PASSAGE) & ~reached[0]).sum() == 4


def test_reachability_rule(dealt):
    """At most 4 passages are cut off from (9, 9) by rigid walls (flood fill through wood and agents)."""
    _, board, _ = dealt
    reached = flood_from_bottom_right(board)
    unreachable = ((board == PASSAGE) & ~reached).sum(axis=(1, 2))
    assert unreachable.max() <= 4
    # The rule is not vacuous on these boards: some boards do have cut-off passages.
    assert (unreachable > 0).any()
    # All four agents can reach each other through wood (the starts are never walled in).
    for r, c in STARTS:
        assert reached[:, r, c].all()


def test_hidden_items_on_wood(dealt):
    _, board, items = dealt
    assert np.isin(items, [0, EXTRA_BOMB, INCR_RANGE, KICK]).all()
    hidden = items != 0
    assert (hidden.sum(axis=(1, 2)) == 20).all()
    assert (board[hidden] == WOOD).all()
    # Every wood cell, corridors included, can hide an item.
    rows, cols = zip(*CORRIDORS, strict=True)
    assert hidden[:, rows, cols].any(axis=0).all()


@pytest.mark.parametrize("code", [EXTRA_BOMB, INCR_RANGE, KICK], ids=["ExtraBomb", "IncrRange", "Kick"])
def test_item_type_frequency(dealt, code):
    """Each item type has probability 1/3 (docs/PROTOCOL.md#board-generation).

    200,000 items (20 on each of 10,000 boards); the exact binomial 99% interval
    of the observed share, scipy.stats.binomtest(k, n).proportion_ci(0.99),
    must contain 1/3. Its half-width is about 2.576 * sqrt((1/3)(2/3)/200000)
    ~= 0.0027, i.e. the share must lie in roughly [0.3306, 0.3361].
    """
    _, _, items = dealt
    n = int((items != 0).sum())
    assert n == 20 * N_BOARDS
    k = int((items == code).sum())
    ci = binomtest(k, n, p=1 / 3).proportion_ci(confidence_level=0.99)
    assert ci.low <= 1 / 3 <= ci.high, f"{k}/{n} = {k / n:.4f}, 99% CI [{ci.low:.4f}, {ci.high:.4f}]"


def test_boards_differ_between_games(dealt):
    _, board, items = dealt
    layouts = {b.tobytes() for b in board[:1000]}
    assert len(layouts) == 1000
    assert len({i.tobytes() for i in items[:1000]}) == 1000


def test_generation_leaves_global_generators_alone():
    """Dealing (at construction, reset, reset_games and auto-reset) never draws from
    numpy's global RandomState or Python's `random`."""
    np.random.seed(12345)
    random.seed(12345)
    np_before = np.random.get_state()
    py_before = random.getstate()

    env = BatchedPommerman(64, seed=3)
    env.reset()
    env.reset_games([1, 5])
    env.reset([11] * 64)
    actions = np.random.default_rng(0).integers(0, 6, size=(200, 64, 4))
    ended = 0
    for a in actions:
        ended += int(env.step(a).done.sum())
    assert ended > 0  # auto-reset dealt new boards along the way

    np_after = np.random.get_state()
    assert np_after[0] == np_before[0]
    assert (np_after[1] == np_before[1]).all() and np_after[2:] == np_before[2:]
    assert random.getstate() == py_before
    assert np.random.random() == np.random.RandomState(12345).random()
