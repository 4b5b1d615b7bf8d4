"""What a search node stores of its state and the E_4 planes the networks read from it.

The search stores compact int8 node inputs; the replay of stored trees rebuilds the same network inputs from them.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit

from magnet.agents.encodings import NUM_E4_CHANNELS, RELATIVE_CODES
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import A_COL, A_ROW, NUM_ACTIONS

BOARD = 11
MAPS_KEPT = 3  # relative board, bomb blast strength, bomb life: what E_4 reads besides the position
_F = np.float32
_ONE_HOT = np.vstack([np.zeros((1, NUM_ACTIONS), _F), np.eye(NUM_ACTIONS, dtype=_F)])  # row a + 1; -1 -> zeros


def node_inputs(env: BatchedPommerman, games: np.ndarray, seats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a node stores of its state: the seat's int8 maps (relative board, blast strength, life) and position."""
    maps = np.empty((len(games), MAPS_KEPT, BOARD, BOARD), dtype=np.int8)
    position = np.empty((len(games), 2), dtype=np.int8)
    _node_inputs(env.observations.maps, env.agents, games, seats, RELATIVE_CODES, maps, position)
    return maps, position


@njit(cache=True)
def _node_inputs(obs_maps, agents, games, seats, relative, maps, position):
    for i in range(games.shape[0]):
        g = games[i]
        s = seats[i]
        for r in range(BOARD):
            for c in range(BOARD):
                maps[i, 0, r, c] = relative[s, obs_maps[g, s, 0, r, c]]
                maps[i, 1, r, c] = obs_maps[g, s, 1, r, c]
                maps[i, 2, r, c] = obs_maps[g, s, 2, r, c]
        position[i, 0] = agents[g, s, A_ROW]
        position[i, 1] = agents[g, s, A_COL]


def planes_e4(maps: np.ndarray, position: np.ndarray) -> np.ndarray:
    """E_4 (float32[n, 4, 11, 11]) from stored node inputs, with the arithmetic of `encode_e4`."""
    n = len(maps)
    out = np.zeros((n, NUM_E4_CHANNELS, BOARD, BOARD), _F)
    out[:, 0] = maps[:, 0].astype(_F) / _F(12)
    out[:, 1] = np.minimum(maps[:, 1].astype(_F) / _F(10), _F(1))
    out[:, 2] = maps[:, 2].astype(_F) / _F(10)
    pos = position.astype(np.intp)
    out[np.arange(n), 3, pos[:, 0], pos[:, 1]] = 1
    return out


def node_tensors(
    maps: np.ndarray, position: np.ndarray, action: np.ndarray, device
) -> tuple[torch.Tensor, torch.Tensor]:
    """The networks' inputs of nodes: their E_4 planes and the one-hot of the edge action into them (-1: zeros)."""
    planes = torch.from_numpy(planes_e4(maps, position)).to(device)
    one_hot = torch.from_numpy(_ONE_HOT[action.astype(np.intp) + 1]).to(device)
    return planes, one_hot
