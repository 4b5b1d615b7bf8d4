"""Harness: seeds, the batched game loop, tournaments and the results store.

Imports point downward: the harness uses agents only through the registry
(`magnet.agents.make`) and the game through `magnet.pommerman`.
"""

from .play import GameSpec, play_games
from .seeding import EVALUATION, TOURNAMENT, TRAINING, game_seeds
from .tournament import TeamSpec, parse_team, tournament

__all__ = [
    "EVALUATION",
    "TOURNAMENT",
    "TRAINING",
    "GameSpec",
    "TeamSpec",
    "game_seeds",
    "parse_team",
    "play_games",
    "tournament",
]
