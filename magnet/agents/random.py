"""The uniformly random agent, drawing from each game's own stream."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..pommerman import GameStreams, Observations
from ..pommerman.constants import NUM_ACTIONS
from ..pommerman.rng import next_below
from .base import Agent


@njit(cache=True)
def _random_actions(acting, mt, pos, num_actions, out):
    """One draw below num_actions per acting seat, in game order then seat order."""
    for g in range(acting.shape[0]):
        p = pos[g]
        for j in range(acting.shape[1]):
            if acting[g, j]:
                out[g, j], p = next_below(mt, g, p, num_actions)
        pos[g] = p


class RandomAgent(Agent):
    """Uniformly random actions (0..5) for every seat that acts."""

    description = "uniformly random actions, drawn from each game's own stream"
    uses_game_stream = True
    num_actions = NUM_ACTIONS  # actions 0 .. num_actions - 1; a subclass may leave out the last ones

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        out = np.zeros(acting.shape, dtype=np.int64)
        _random_actions(np.ascontiguousarray(acting, dtype=np.bool_), streams.mt, streams.pos, self.num_actions, out)
        return out
