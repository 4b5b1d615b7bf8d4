"""Harness: seeds, the batched game loop, tournaments and the results store.

Imports point downward: the harness uses agents only through the registry
(`magnet.agents.make`) and the game through `magnet.pommerman`. The agents
that need the harness, a saved learner's greedy player (`checkpoint`) and the
kept best PPO run (`ppo-best`), are registered here by import path, so importing
any part of the harness makes them known. The names below load on first use, so
importing one light module of the harness (its tasks) loads nothing else.
"""

import importlib

from ..agents import register

register("checkpoint", "magnet.harness.training:checkpoint_agent")  # loaded on first use, like the built-in agents
register("ppo-best", "magnet.harness.training:ppo_best")  # a kept checkpoint (checkpoint.KEPT_AGENTS)

_LAZY = {
    "EVALUATION": "seeding",
    "TOURNAMENT": "seeding",
    "TRAINING": "seeding",
    "game_seeds": "seeding",
    "GameSpec": "play",
    "play_games": "play",
    "TeamSpec": "tournament",
    "parse_team": "tournament",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_LAZY)
