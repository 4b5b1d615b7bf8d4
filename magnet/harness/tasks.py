"""Tasks: how a game starts and what it measures, for tournaments, training and evaluation alike.

`standard` is the reference game. `escape` is a learning check: every game
starts with all four agents on a freshly laid bomb (one forced Bomb step of all
four before the first observation), so an agent lives only if it walks out of
its own blast; the game, its reward and the dead-agent rule are unchanged. From
opposite corners the safe directions differ, so no constant action saves both
teammates. Its measure is "both of team A's agents alive at the end"
(`both_alive` of a game summary); the reference game's measure is the win.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..pommerman import BatchedPommerman
from ..pommerman.constants import LAY_BOMB

TASKS = ("standard", "escape")
MEASURES = {"standard": "win", "escape": "both_alive"}  # the summary key each task is judged by


def check_task(task: str) -> str:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")
    return task


def start_games(env: BatchedPommerman, slots: Sequence[int] | np.ndarray, seeds: Sequence[int], task: str) -> None:
    """Deal the games of `seeds` into `slots` and play the task's opening there (the other slots are untouched)."""
    env.reset_games(slots, seeds)
    if task == "escape" and len(slots):
        actions = np.zeros((env.num_games, 4), dtype=np.int64)
        actions[np.asarray(slots)] = LAY_BOMB
        env.step(actions, games=slots)
