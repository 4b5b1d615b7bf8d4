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

`fight`, `fight-3` and `fight-5` are the fight tasks: only killing wins.
The standard board is dealt, then each of team 0's agents gets an opponent
d cells along its row (d = 1, 3, 5): agent 1 moves to (1, 1 + d), beside
agent 0 in the top-left corner, and agent 3 to (9, 9 - d), beside agent 2 in
the bottom-right corner. The row between them and the row next to it (rows
1-2 and 8-9 over those columns) are cleared of walls, wood and hidden items:
a clear line to the opponent and a diagonal cell to step to out of a bomb's
cross. The layout is the same for both teams (each agent faces an opponent
along a clear row), so it does not matter which seats the learners hold.
A fight game ends at step `FIGHT_STEPS` as a tie (all rewards -1, as at the
reference's time-out), so against the always-stop team a game is won only by
killing both opponents within that many steps; its measure is the win. A
curriculum stage may name its task (`TEAM@TASK`); the stated fight
curriculum (`FIGHT_CURRICULUM`) moves the start from d = 1 to the standard
board, a stage on once the greedy team wins more than the curriculum's bar on
the current stage's evaluation games (docs/PROTOCOL.md#tasks).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..pommerman import BatchedPommerman
from ..pommerman.constants import A_COL, A_ROW, AGENT0, LAY_BOMB, NO_WINNER, PASSAGE, RESULT_TIE

FIGHT_DISTANCES = {"fight": 1, "fight-3": 3, "fight-5": 5}  # fight task -> cells from each agent to its opponent
FIGHT_STEPS = 60  # a fight game's length: a tie after it
# curriculum stages are "TEAM" or "TEAM@TASK" (the run's own task when none is named): the fight curriculum
# moves the start from the near fight to the standard board, against the always-stop team
FIGHT_CURRICULUM = ("static@fight", "static@fight-3", "static@fight-5", "static")
TASKS = ("standard", "escape", *FIGHT_DISTANCES)
MEASURES = {"standard": "win", "escape": "both_alive"} | dict.fromkeys(FIGHT_DISTANCES, "win")  # judged by
STEP_LIMITS = dict.fromkeys(FIGHT_DISTANCES, FIGHT_STEPS)  # tasks whose games end earlier than the game's 800
OWN_OUTCOME = frozenset({"escape"})  # tasks whose learners are rewarded by their own survival, not the team's


def seat_rewards(task: str, team_reward: np.ndarray, died: np.ndarray) -> np.ndarray:
    """The final reward of each learner seat before discounting: the team's, or -1 for a seat that died
    where the task rewards each seat's own outcome (`team_reward` [B, 1], `died` bool [B, 2])."""
    if task in OWN_OUTCOME:
        return np.where(died, -1.0, team_reward)
    return np.broadcast_to(team_reward, died.shape)


def stage_parts(stage: str, task: str) -> tuple[str, str]:
    """A curriculum stage "TEAM" or "TEAM@TASK" as (team, task); `task` where the stage names none."""
    team, at, named = stage.rpartition("@")
    return (team, check_task(named)) if at else (stage, task)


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
    elif task in FIGHT_DISTANCES and len(slots):
        _fight_start(env, np.asarray(slots, dtype=np.int64), FIGHT_DISTANCES[task])


def _fight_start(env: BatchedPommerman, slots: np.ndarray, d: int) -> None:
    """Move agents 1 and 3 to d cells along the rows of agents 0 and 2 and clear those rows and the next."""
    cols = np.arange(1, d + 2)
    for row, beside, cleared in ((1, 2, cols), (9, 8, 10 - cols)):
        for r in (row, beside):
            env.board[np.ix_(slots, [r], cleared)] = PASSAGE
            env.items[np.ix_(slots, [r], cleared)] = 0
    for agent, (row, col) in ((1, (1, 1 + d)), (3, (9, 9 - d))):
        old_r, old_c = env.agents[slots, agent, A_ROW], env.agents[slots, agent, A_COL]
        env.board[slots, old_r, old_c] = PASSAGE
        env.agents[slots, agent, A_ROW], env.agents[slots, agent, A_COL] = row, col
        env.board[slots, row, col] = AGENT0 + agent
    env.observe(slots)


def end_at_limit(task: str, env: BatchedPommerman, res, running: np.ndarray) -> None:
    """End the task's games that reached its step limit as ties, in `res` (the step's result) and in `env`:
    the same result and rewards as the reference's time-out, earlier."""
    limit = STEP_LIMITS.get(task)
    if limit is None:
        return
    cut = running & ~res.done & (env.step_count >= limit)
    if cut.any():
        res.done[cut], res.result[cut], res.winner[cut], res.rewards[cut] = True, RESULT_TIE, NO_WINNER, -1
        res.length[cut] = env.step_count[cut]
        env.end_games(np.flatnonzero(cut))
