"""Replays and pictures: record games compactly, read the reference's replays, check, draw, watch and play.

`load(path)` reads this project's replay files and the reference playground's
`game_state.json`; `check_replay(replay)` steps a replay through the engine;
`save_gif` and `save_html` draw it; `Recorder` records the games of
`play_games`; `magnet-bench replay` and `magnet-bench play` are the command
line (`magnet.replay.cli`). Names load on first use, so the command line stays
quick to start.
"""

from __future__ import annotations

import importlib

_NAMES = {
    "check_replay": "check", "CheckReport": "check",
    "FORMAT": "record", "GameLog": "record", "Recorder": "record", "Replay": "record", "ReplayError": "record",
    "load": "reader", "make_header": "record", "save": "record",
    "reference_from_transitions": "reference", "save_reference": "reference", "to_reference": "reference",
    "save_gif": "gif", "save_html": "html", "play": "play",
}  # fmt: skip
__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name in _NAMES:
        return getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
