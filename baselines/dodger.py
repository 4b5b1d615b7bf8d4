"""The heuristic that never attacks: the reference SimpleAgent with its Bomb action replaced by Stop.

It decides exactly as the heuristic does, drawing the same numbers from the
game's own stream, and stands still where the heuristic would lay a bomb. Its
win % against the heuristic team is the level a policy reaches by dodging
alone.
"""

from __future__ import annotations

import numpy as np

from magnet.pommerman import GameStreams, Observations
from magnet.pommerman.constants import LAY_BOMB, STOP

from .heuristic import HeuristicAgent


class DodgerAgent(HeuristicAgent):
    """The heuristic's decisions (same draws, same memory), Stop where it would bomb."""

    description = "the heuristic with Bomb replaced by Stop: dodges like it, never attacks"

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        out = super().act(obs, seats, acting, streams)
        out[out == LAY_BOMB] = STOP
        return out
