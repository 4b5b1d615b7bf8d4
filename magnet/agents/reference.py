"""Reference levels: fixed agents that show what a learner's win % must beat.

`static` stands still, so it wins only when the opponents blow themselves up;
`mover` wanders at random but never lays a bomb. Next to `random` (which also
bombs, and so mostly kills itself) and `dodger` (the heuristic without its
bombs, in `baselines.dodger`) they mark the levels a policy reaches without
learning to attack.
"""

from __future__ import annotations

import numpy as np

from ..pommerman import GameStreams, Observations
from ..pommerman.constants import LAY_BOMB
from .base import Agent
from .random import RandomAgent


class StaticAgent(Agent):
    """Always Stop; draws nothing."""

    description = "always Stop (action 0): wins only when the opponents kill themselves"

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        return np.zeros(acting.shape, dtype=np.int64)


class MoverAgent(RandomAgent):
    """Uniformly random among Stop, Up, Down, Left and Right (never Bomb), drawn from each game's own stream."""

    description = "uniformly random moves (Stop/Up/Down/Left/Right, never Bomb), from each game's own stream"
    num_actions = LAY_BOMB  # actions 0..4: Bomb is the last action
