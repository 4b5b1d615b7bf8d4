"""Tasks: how a game starts and what it measures, for tournaments, training and evaluation alike.

`standard` is the reference game. `escape` is a learning check: every game
starts with all four agents on a freshly laid bomb (one forced Bomb step of all
four before the first observation), so an agent lives only if it walks out of
its own blast. From opposite corners the safe directions differ, so no
constant action saves both teammates. Its measure is "both of team A's agents
alive at the end" (`both_alive` of a game summary); the reference game's
measure is the win.

The game's reward does not ask for that measure: the opponents die in the same
blast, so one survivor wins the game, and a learner that dies in that final
blast still gets its team's +1 (the dead-agent rule discounts by
gamma^(T - t_death), which is 1 at the last step). A greedy learner whose
teammate escapes is then indifferent to escaping. So the escape task gives each
learner its own outcome: a seat alive at the end gets the game's reward, a seat
that died gets -1 (a loss), discounted as the dead-agent rule says; the team's
return is highest exactly when both escape. The game itself is unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..pommerman import BatchedPommerman
from ..pommerman.constants import LAY_BOMB

TASKS = ("standard", "escape")
MEASURES = {"standard": "win", "escape": "both_alive"}  # the summary key each task is judged by
OWN_OUTCOME = frozenset({"escape"})  # tasks whose learners are rewarded by their own survival, not the team's


def seat_rewards(task: str, team_reward: np.ndarray, died: np.ndarray) -> np.ndarray:
    """The final reward of each learner seat before discounting: the team's, or -1 for a seat that died
    where the task rewards each seat's own outcome (`team_reward` [B, 1], `died` bool [B, 2])."""
    if task in OWN_OUTCOME:
        return np.where(died, -1.0, team_reward)
    return np.broadcast_to(team_reward, died.shape)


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
