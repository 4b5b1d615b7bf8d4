"""Observations (docs/PROTOCOL.md#observations) for a batch of games, in compiled code.

Array form: one int8[B, 4 * 5 * 121] block holding, per game and agent (dead
agents included, centred on their last position), the five maps of the
reference dict in `MAP_NAMES` order, cells row-major; `BatchedPommerman`
exposes it as int8[B, 4, 5, 11, 11]. The scalar fields (position, ammo, blast
strength, kick, alive, step count) are views of the state arrays.

Fog is a precomputed visibility mask per agent cell, so filling a map is a
straight select over 121 bytes.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .constants import (
    A_COL,
    A_ROW,
    B_BLAST,
    B_COL,
    B_DIR,
    B_LIFE,
    B_ROW,
    BOARD_SIZE,
    F_COL,
    F_LIFE,
    F_ROW,
    FOG,
    NUM_CELLS,
    VIEW_RADIUS,
)

MAP_NAMES = ("board", "bomb_blast_strength", "bomb_life", "bomb_moving_direction", "flame_life")
M_BOARD, M_BOMB_BLAST, M_BOMB_LIFE, M_BOMB_DIR, M_FLAME_LIFE = range(5)
NUM_MAPS = 5


def _visibility() -> np.ndarray:
    """int8[122, 121]: row p = cells seen from cell p (|dr|, |dc| <= 4); row 121 = all."""
    rr, cc = np.divmod(np.arange(NUM_CELLS), BOARD_SIZE)
    vis = (np.abs(rr[:, None] - rr[None, :]) <= VIEW_RADIUS) & (np.abs(cc[:, None] - cc[None, :]) <= VIEW_RADIUS)
    return np.vstack([vis, np.ones((1, NUM_CELLS), dtype=bool)]).astype(np.int8)


_VIS = _visibility()
FULL_VIEW = NUM_CELLS  # the row of _VIS that sees everything


@njit(cache=True)
def clear_bombs_and_flames(g, flames, nflames, bombs, nbombs, obs):
    """Zero game g's bomb and flame map entries at its current bombs and flames.

    The stepping kernel calls this before a step, while the observations still
    show that state, so after the step only the new entries need writing: the
    maps are mostly zeros, and rewriting 2 KB of zeros per game would cost
    more than the step itself.
    """
    n = BOARD_SIZE
    for a in range(4):
        base = a * NUM_MAPS * NUM_CELLS
        for j in range(nbombs[g]):
            cell = bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]
            obs[g, base + M_BOMB_BLAST * NUM_CELLS + cell] = 0
            obs[g, base + M_BOMB_LIFE * NUM_CELLS + cell] = 0
            obs[g, base + M_BOMB_DIR * NUM_CELLS + cell] = 0
        for f in range(nflames[g]):
            obs[g, base + M_FLAME_LIFE * NUM_CELLS + flames[g, f, F_ROW] * n + flames[g, f, F_COL]] = 0


@njit(cache=True)
def observe_game(g, board, flames, nflames, agents, bombs, nbombs, full, obs, maps_clear):
    """Fill the four agents' maps of game g.

    board is int8[B, 121] and obs int8[B, 4 * 5 * 121] (flat views). With
    maps_clear the bomb and flame maps are known to be zero already (see
    `clear_bombs_and_flames`); otherwise they are zeroed first. The batch
    arrays are indexed directly: per-game views would cost reference counting
    on the hot path.
    """
    n = BOARD_SIZE
    for a in range(4):
        view = FULL_VIEW if full else agents[g, a, A_ROW] * n + agents[g, a, A_COL]
        base = a * NUM_MAPS * NUM_CELLS
        for i in range(NUM_CELLS):
            obs[g, base + i] = board[g, i] if _VIS[view, i] else FOG
        if not maps_clear:
            for i in range(base + NUM_CELLS, base + NUM_MAPS * NUM_CELLS):
                obs[g, i] = 0
        for j in range(nbombs[g]):
            cell = bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]
            if _VIS[view, cell]:
                obs[g, base + M_BOMB_BLAST * NUM_CELLS + cell] = bombs[g, j, B_BLAST]
                obs[g, base + M_BOMB_LIFE * NUM_CELLS + cell] = bombs[g, j, B_LIFE]
                obs[g, base + M_BOMB_DIR * NUM_CELLS + cell] = bombs[g, j, B_DIR]
        for f in range(nflames[g]):  # later flames win on a shared cell (quirk Q9)
            cell = flames[g, f, F_ROW] * n + flames[g, f, F_COL]
            if _VIS[view, cell]:
                obs[g, base + M_FLAME_LIFE * NUM_CELLS + cell] = flames[g, f, F_LIFE] + 1


@njit(cache=True)
def observe_batch(mask, board, flames, nflames, agents, bombs, nbombs, full, obs):
    """Fill the maps of every game with mask[g] set."""
    for g in range(board.shape[0]):
        if mask[g]:
            observe_game(g, board, flames, nflames, agents, bombs, nbombs, full, obs, False)
