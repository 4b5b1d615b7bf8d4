"""Harness: seeds, the batched game loop, tournaments and the results store.

Imports point downward: the harness uses agents only through the registry
(`magnet.agents.make`) and the game through `magnet.pommerman`. The agents
that need the harness, a saved learner's greedy player (`checkpoint`) and the
kept best PPO run (`ppo-best`), are registered here, so importing any part of
the harness makes them known.
"""

from ..agents import register
from .play import GameSpec, play_games
from .seeding import EVALUATION, TOURNAMENT, TRAINING, game_seeds
from .tournament import TeamSpec, parse_team, tournament

register("checkpoint", "magnet.harness.training:checkpoint_agent")  # loaded on first use, like the built-in agents
register("ppo-best", "magnet.harness.training:ppo_best")  # a kept checkpoint (checkpoint.KEPT_AGENTS)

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
