"""Harness: seeds, the batched game loop, tournaments, training and the results store.

Imports point downward: the harness uses agents only through the registry
(`magnet.agents.make`) and the game through `magnet.pommerman`. Importing it
registers nothing. The names below load on first use, so importing one light
module of the harness (its tasks) loads nothing else.
"""

import importlib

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
