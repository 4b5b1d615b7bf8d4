"""Board generation (docs/PROTOCOL.md#board-generation), compiled, drawing from the game's own stream.

The reference samples wall cells from a CPython `set` of (row, col) tuples; its
iteration order is fixed by CPython's hash table for the row-major build of the
110 off-diagonal cells, and removals never reorder the survivors. `_POOL_ORDER`
is that order (cell = 11 * row + col), taken once from CPython 3.11, so the
compiled generator reproduces the reference boards from their seeds on any
interpreter (the conformance tests check all 290 recorded games).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .constants import (
    AGENT0,
    BOARD_SIZE,
    EXTRA_BOMB,
    NUM_ITEMS,
    NUM_RIGID,
    NUM_WOOD,
    PASSAGE,
    RIGID,
    START_POSITIONS,
    WOOD,
)
from .rng import next_below

# fmt: off
_POOL_ORDER = np.array([
    44, 53, 56, 88, 65, 97, 116, 107, 5, 68, 78, 87, 46, 39, 58, 90, 100, 109, 7, 26, 19, 70,
    80, 41, 92, 102, 9, 21, 82, 34, 43, 62, 104, 2, 14, 55, 64, 106, 118, 16, 67, 77, 86, 38,
    57, 99, 111, 18, 28, 79, 40, 59, 50, 101, 94, 113, 11, 20, 30, 81, 74, 33, 42, 61, 52, 115,
    13, 4, 23, 32, 76, 35, 45, 54, 89, 98, 117, 15, 6, 25, 69, 37, 47, 91, 110, 119, 17, 8, 27,
    71, 49, 93, 112, 103, 1, 10, 29, 73, 83, 51, 63, 95, 114, 105, 3, 22, 31, 66, 75, 85,
], dtype=np.int16)
# fmt: on

# Cells never used for random walls: the off-diagonal agent cells, the breathing
# room beside every agent and the fixed wood corridors (docs/PROTOCOL.md#board-generation).
_BREATHING_ROOM = (
    (1, 2), (1, 3), (2, 1), (3, 1), (9, 2), (9, 3), (8, 1), (7, 1),
    (9, 8), (9, 7), (8, 9), (7, 9), (1, 8), (1, 7), (2, 9), (3, 9),
)  # fmt: skip
_CORRIDORS = (
    (1, 4), (1, 5), (1, 6), (4, 1), (5, 1), (6, 1),
    (9, 4), (9, 5), (9, 6), (4, 9), (5, 9), (6, 9),
)  # fmt: skip
BREATHING_ROOM = np.array(_BREATHING_ROOM, dtype=np.int8)
CORRIDORS = np.array(_CORRIDORS, dtype=np.int8)
_EXCLUDED = {11 * r + c for r, c in _BREATHING_ROOM + _CORRIDORS + ((9, 1), (1, 9))}
_START = np.array(START_POSITIONS, dtype=np.int8)
MAX_UNREACHABLE = 4

# The pool is kept as a Fenwick tree over the fixed order: drawing the j-th
# surviving cell and removing a cell are O(log n), and the survivors keep their
# order, exactly like the reference's set.
_TREE_SIZE = 128
BOARD_TREE_SIZE = _TREE_SIZE + 1  # scratch size of generate_board's tree
_ORDER_INDEX = np.full(11 * 11, -1, dtype=np.int16)
_ORDER_INDEX[_POOL_ORDER] = np.arange(_POOL_ORDER.size, dtype=np.int16)


def _start_tree() -> np.ndarray:
    tree = np.zeros(_TREE_SIZE + 1, dtype=np.int16)
    for i, cell in enumerate(_POOL_ORDER):
        if int(cell) not in _EXCLUDED:
            k = i + 1
            while k <= _TREE_SIZE:
                tree[k] += 1
                k += k & -k
    return tree


_START_TREE = _start_tree()
_START_POOL_SIZE = _POOL_ORDER.size - len(_EXCLUDED)


@njit(cache=True, inline="always")
def _tree_remove(tree, index):
    k = index + 1
    while k <= _TREE_SIZE:
        tree[k] -= 1
        k += k & -k


@njit(cache=True, inline="always")
def _tree_select(tree, j):
    """Index (in pool order) of the j-th (0-based) surviving cell."""
    at = 0
    rem = j + 1
    step = _TREE_SIZE
    while step:
        nxt = at + step
        if nxt <= _TREE_SIZE and tree[nxt] < rem:
            at = nxt
            rem -= tree[nxt]
        step >>= 1
    return at


@njit(cache=True)
def _unreachable_passages(board, g):
    """Passages a flood fill from (9, 9) through non-rigid cells does not reach.

    Rows are 11-bit masks: the fill spreads along a row by shifts and between
    rows by sweeps down and up until nothing changes, a few hundred register
    operations instead of a queue of cells.
    """
    open_rows = np.zeros(BOARD_SIZE, dtype=np.int64)
    passage_rows = np.zeros(BOARD_SIZE, dtype=np.int64)
    for r in range(BOARD_SIZE):
        o = 0
        q = 0
        for c in range(BOARD_SIZE):
            v = board[g, r, c]
            if v != RIGID:
                o |= 1 << c
            if v == PASSAGE:
                q |= 1 << c
        open_rows[r] = o
        passage_rows[r] = q
    reach = np.zeros(BOARD_SIZE, dtype=np.int64)
    reach[9] = 1 << 9
    changed = True
    while changed:
        changed = False
        for sweep in range(2 * BOARD_SIZE):
            r = sweep if sweep < BOARD_SIZE else 2 * BOARD_SIZE - 1 - sweep
            x = reach[r]
            if r > 0:
                x |= reach[r - 1]
            if r < BOARD_SIZE - 1:
                x |= reach[r + 1]
            x &= open_rows[r]
            while True:  # spread along the row
                y = (x | (x << 1) | (x >> 1)) & open_rows[r]
                if y == x:
                    break
                x = y
            if x != reach[r]:
                reach[r] = x
                changed = True
    missed = 0
    for r in range(BOARD_SIZE):
        m = passage_rows[r] & ~reach[r]
        while m:
            m &= m - 1
            missed += 1
    return missed


@njit(cache=True)
def generate_board(board, items, mt, pos, g, tree):
    """Deal game g's board and hidden items (docs/PROTOCOL.md#board-generation) from its stream.

    tree (int16[BOARD_TREE_SIZE]) is scratch.
    """
    p = pos[g]
    while True:
        for r in range(BOARD_SIZE):
            for c in range(BOARD_SIZE):
                board[g, r, c] = PASSAGE
        for a in range(4):
            board[g, _START[a, 0], _START[a, 1]] = AGENT0 + a
        for k in range(CORRIDORS.shape[0]):
            board[g, CORRIDORS[k, 0], CORRIDORS[k, 1]] = WOOD
        for i in range(BOARD_TREE_SIZE):
            tree[i] = _START_TREE[i]
        left = _START_POOL_SIZE
        for wall in range((NUM_RIGID + NUM_WOOD - CORRIDORS.shape[0]) // 2):
            j, p = next_below(mt, g, p, left)
            cell = _POOL_ORDER[_tree_select(tree, j)]
            r = cell // BOARD_SIZE
            c = cell % BOARD_SIZE
            _tree_remove(tree, _ORDER_INDEX[cell])
            _tree_remove(tree, _ORDER_INDEX[c * BOARD_SIZE + r])
            left -= 2
            value = RIGID if wall < NUM_RIGID // 2 else WOOD
            board[g, r, c] = value
            board[g, c, r] = value
        if _unreachable_passages(board, g) <= MAX_UNREACHABLE:
            break
    for r in range(BOARD_SIZE):
        for c in range(BOARD_SIZE):
            items[g, r, c] = 0
    placed = 0
    while placed < NUM_ITEMS:
        r, p = next_below(mt, g, p, BOARD_SIZE)
        c, p = next_below(mt, g, p, BOARD_SIZE)
        if board[g, r, c] != WOOD or items[g, r, c] != 0:
            continue
        kind, p = next_below(mt, g, p, 3)
        items[g, r, c] = EXTRA_BOMB + kind
        placed += 1
    pos[g] = p
