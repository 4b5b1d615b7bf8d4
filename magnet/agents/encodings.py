"""The three observation encodings of the agents (docs/PROTOCOL.md#encodings).

One encoding per consumer: E_M (25 aligned planes) feeds MAGnet, E_4 (four
channels plus a previous-action vector) the DQN and MCTSNet baselines, E_flat
(the playground's 372-vector) the MADDPG MLP. Each is computed from the
observing seat's own observation, for every game and seat of a batch at once
with array operations, because encoding runs on every step of every game (the
hot path); a per-agent Python loop would dominate the step time.
"""

from __future__ import annotations

import numpy as np

from ..pommerman import Observations
from ..pommerman.constants import AGENT0, AGENT_DUMMY, NUM_ACTIONS

NUM_MAGNET_PLANES = 25
NUM_E4_CHANNELS = 4
FLAT_SIZE = 372

_F = np.float32


def _relative_tables() -> np.ndarray:
    """int8[4, 14]: board code -> code relative to seat s (self 10, teammate 11, enemies 12)."""
    table = np.tile(np.arange(AGENT0 + 4, dtype=np.int8), (4, 1))
    for s in range(4):
        for a in range(4):
            table[s, AGENT0 + a] = AGENT0 + (0 if a == s else 1 if a == (s + 2) % 4 else 2)
    return table


RELATIVE_CODES = _relative_tables()
_ACTION_ONE_HOT = np.vstack([np.zeros((1, NUM_ACTIONS), _F), np.eye(NUM_ACTIONS, dtype=_F)])  # row a + 1
_PLANE_CODES = np.arange(9, dtype=np.int8)[:, None, None]


def _gather(field: np.ndarray, seats: np.ndarray, games: np.ndarray | None = None) -> np.ndarray:
    """field[g, seats[i, j]] for every row i, game g = games[i] (every game when None), and column j: [n, k, ...]."""
    return field[(np.arange(field.shape[0]) if games is None else games)[:, None], seats]


def _relative_board(board: np.ndarray, seats: np.ndarray) -> np.ndarray:
    """int8[B, k, 11, 11]: the observers' boards with agent codes made relative to them."""
    return RELATIVE_CODES[seats[:, :, None, None], board]


def _own_position_plane(obs: Observations, seats: np.ndarray) -> np.ndarray:
    """float32[B, k, 11, 11]: 1 at each observer's own position."""
    pos = _gather(obs.position, seats).astype(np.intp)
    B, k = seats.shape
    plane = np.zeros((B, k, 11, 11), _F)
    plane[np.arange(B)[:, None], np.arange(k)[None, :], pos[..., 0], pos[..., 1]] = 1
    return plane


def _action_one_hot(prev_actions: np.ndarray) -> np.ndarray:
    """float32[B, k, 6]: one-hot of the previous action; all zero for -1 (none yet)."""
    return _ACTION_ONE_HOT[np.asarray(prev_actions, dtype=np.intp) + 1]


def _check(seats: np.ndarray, prev_actions: np.ndarray | None = None) -> np.ndarray:
    seats = np.asarray(seats, dtype=np.intp)
    if seats.ndim != 2:
        raise ValueError(f"seats must be int[B, k], got shape {seats.shape}")
    if prev_actions is not None and np.shape(prev_actions) != seats.shape:
        raise ValueError(f"prev_actions must have the shape of seats {seats.shape}, got {np.shape(prev_actions)}")
    return seats


def encode_magnet(obs: Observations, seats: np.ndarray, prev_actions: np.ndarray) -> np.ndarray:
    """E_M: float32[B, k, 25, 11, 11], the MAGnet state planes X(t) ⊕ a(t-1) of each seat."""
    seats = _check(seats, prev_actions)
    B, k = seats.shape
    board = _gather(obs.board, seats)
    rel = _relative_board(board, seats)
    out = np.empty((B, k, NUM_MAGNET_PLANES, 11, 11), _F)
    out[:, :, 0:9] = board[:, :, None] == _PLANE_CODES
    out[:, :, 9] = _own_position_plane(obs, seats)
    out[:, :, 10] = rel == AGENT0 + 1
    out[:, :, 11] = rel == AGENT0 + 2
    out[:, :, 12] = np.minimum(_gather(obs.bomb_blast_strength, seats).astype(_F) / _F(10), _F(1))
    out[:, :, 13] = _gather(obs.bomb_life, seats).astype(_F) / _F(10)
    out[:, :, 14] = _gather(obs.bomb_moving_direction, seats).astype(_F) / _F(4)
    out[:, :, 15] = _gather(obs.flame_life, seats).astype(_F) / _F(3)
    out[:, :, 16] = np.minimum(_gather(obs.ammo, seats).astype(_F) / _F(10), _F(1))[:, :, None, None]
    out[:, :, 17] = np.minimum(_gather(obs.blast_strength, seats).astype(_F) / _F(10), _F(1))[:, :, None, None]
    out[:, :, 18] = _gather(obs.can_kick, seats).astype(_F)[:, :, None, None]
    out[:, :, 19:25] = _action_one_hot(prev_actions)[:, :, :, None, None]
    return out


def encode_e4(obs: Observations, seats: np.ndarray, prev_actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """E_4: (float32[B, k, 4, 11, 11] environment tensor, float32[B, k, 6] previous-action one-hot)."""
    seats = _check(seats, prev_actions)
    B, k = seats.shape
    out = np.empty((B, k, NUM_E4_CHANNELS, 11, 11), _F)
    out[:, :, 0] = _relative_board(_gather(obs.board, seats), seats).astype(_F) / _F(12)
    out[:, :, 1] = np.minimum(_gather(obs.bomb_blast_strength, seats).astype(_F) / _F(10), _F(1))
    out[:, :, 2] = _gather(obs.bomb_life, seats).astype(_F) / _F(10)
    out[:, :, 3] = _own_position_plane(obs, seats)
    return out, _action_one_hot(prev_actions)


# E_flat = numerator / divisor with every numerator a small integer: board codes / 12, the blast strength and bomb
# life maps / 10, position, ammo and blast strength / 10, can_kick / 1, teammate and enemy codes / 13.
FLAT_DIVISOR = np.concatenate([np.full(121, 12), np.full(242, 10), [10, 10, 10, 10, 1, 13, 13, 13, 13]]).astype(_F)


def flat_numerators(obs: Observations, seats: np.ndarray, games: np.ndarray | None = None) -> np.ndarray:
    """int8[B, k, 372]: E_flat's numerators, so that E_flat = numerators / FLAT_DIVISOR in float32 exactly
    (int8[n, k, 372] of the rows `games` of the batch, when given: a learner encodes only its acting seats).

    A learner that stores observations (MADDPG's replay) keeps these bytes and divides when it reads them."""
    seats = _check(seats)
    B, k = seats.shape
    if games is not None and np.shape(games) != (B,):
        raise ValueError(f"games must be int[{B}], one row of the batch per row of seats, got {np.shape(games)}")
    out = np.empty((B, k, FLAT_SIZE), np.int8)
    n = 121
    out[:, :, 0:n] = _relative_board(_gather(obs.board, seats, games), seats).reshape(B, k, n)
    out[:, :, n : 2 * n] = _gather(obs.bomb_blast_strength, seats, games).reshape(B, k, n)
    out[:, :, 2 * n : 3 * n] = _gather(obs.bomb_life, seats, games).reshape(B, k, n)
    i = 3 * n
    out[:, :, i : i + 2] = _gather(obs.position, seats, games)
    out[:, :, i + 2] = _gather(obs.ammo, seats, games)
    out[:, :, i + 3] = _gather(obs.blast_strength, seats, games)
    out[:, :, i + 4] = _gather(obs.can_kick, seats, games)
    out[:, :, i + 5] = AGENT0 + (seats + 2) % 4
    odd = seats % 2  # even seats face agents 1, 3 (codes 11, 13); odd seats agents 0, 2
    out[:, :, i + 6] = AGENT0 + 1 - odd
    out[:, :, i + 7] = AGENT0 + 3 - odd
    out[:, :, i + 8] = AGENT_DUMMY
    return out


def encode_flat(obs: Observations, seats: np.ndarray, games: np.ndarray | None = None) -> np.ndarray:
    """E_flat: float32[B, k, 372], the playground's featurisation with relative agent codes (float32[n, k, 372]
    of the rows `games` int[n] of the batch, with seats int[n, k], when given).

    Layout: board (121, relative codes / 12), bomb_blast_strength (121, / 10),
    bomb_life (121, / 10), position (2, / 10), ammo / 10, blast_strength / 10,
    can_kick, teammate code / 13, enemies (two real codes ascending, then 9) / 13.
    """
    return flat_numerators(obs, seats, games).astype(_F) / FLAT_DIVISOR
