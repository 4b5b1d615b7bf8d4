"""The fight tasks: the start (an opponent d cells along a cleared row), the short cap, the curriculum that moves
the start to the standard board, and fixed teams named as tournaments name them (the filtered levels)."""

from __future__ import annotations

import numpy as np
import pytest

from magnet import agents as registry
from magnet.harness.evaluation import evaluate_agent, evaluation_games
from magnet.harness.play import play_games
from magnet.harness.tasks import FIGHT_DISTANCES, FIGHT_STEPS, MEASURES, stage_parts, start_games
from magnet.harness.training import TrainSettings, train
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import AGENT0, LAY_BOMB, PASSAGE, RESULT_TIE


@pytest.mark.parametrize("task", list(FIGHT_DISTANCES))
def test_each_agent_faces_an_opponent_d_cells_along_a_cleared_row(task):
    d = FIGHT_DISTANCES[task]
    env = BatchedPommerman(3, auto_reset=False)
    start_games(env, [0, 2], [5, 6], task)
    for g in (0, 2):
        state = env.get_state(g)
        where = {a["agent_id"]: tuple(a["position"]) for a in state["agents"]}
        assert where == {0: (1, 1), 1: (1, 1 + d), 2: (9, 9), 3: (9, 9 - d)}
        board = env.board[g]
        for row, cols in ((1, range(1, d + 2)), (2, range(1, d + 2)), (9, range(9 - d, 10)), (8, range(9 - d, 10))):
            for c in cols:
                assert board[row, c] in (PASSAGE, AGENT0, AGENT0 + 1, AGENT0 + 2, AGENT0 + 3), (row, c)
                assert env.items[g, row, c] == 0
        assert (board == AGENT0 + 1).sum() == 1 and (board == AGENT0 + 3).sum() == 1  # moved, not copied
        assert state["step_count"] == 0 and env.observations.position[g, 0].tolist() == [1, 1]
    assert env.finished[1]  # never dealt
    assert MEASURES[task] == "win"


def test_a_bomb_laid_where_the_agent_stands_kills_the_adjacent_opponent_and_a_diagonal_step_survives_it():
    env = BatchedPommerman(1, auto_reset=False)
    start_games(env, [0], [3], "fight")
    plan = [LAY_BOMB, 2, 4] + [0] * 9  # bomb at (1, 1), down to (2, 1), right to (2, 2): out of the cross
    for a in plan:
        res = env.step(np.array([[a, 0, 0, 0]]))
        if res.done[0]:
            break
    alive = env.agents[0, :, 2]
    assert alive[1] == 0 and alive[0] == 1  # the opponent beside the bomb died, the bomber lives


def test_a_fight_game_is_a_tie_at_its_cap_with_the_references_time_out_rewards():
    records = play_games(registry.make("static"), registry.make("static"), evaluation_games(0, 6), task="fight")
    assert {r["length"] for r in records} == {FIGHT_STEPS} and all(r["winner"] is None for r in records)
    env = BatchedPommerman(2, auto_reset=False)
    from magnet.harness.tasks import end_at_limit

    start_games(env, [0, 1], [1, 2], "fight")
    for _ in range(FIGHT_STEPS):
        running = ~env.finished
        res = env.step(np.zeros((2, 4), dtype=np.int64))
        end_at_limit("fight", env, res, running)
    assert res.done.all() and (res.result == RESULT_TIE).all() and (res.rewards == -1).all()
    assert env.finished.all() and list(res.length) == [FIGHT_STEPS] * 2


def test_fight_games_do_not_depend_on_the_batch_size():
    games = evaluation_games(0, 10)
    one = play_games(registry.make("random"), registry.make("static"), games, batch_size=1, task="fight-3")
    many = play_games(registry.make("random"), registry.make("static"), games, batch_size=4, task="fight-3")
    assert one == many


def test_only_killing_wins_the_heuristic_kills_and_the_filter_saves_the_random_team_from_its_own_bombs():
    """400 games each (Wilson 95% half-widths under 5 points): the fight is winnable, the static team never wins,
    and the filtered random team dies of its own bombs far less often than the random team."""
    static = registry.make("static")
    heuristic = evaluate_agent(registry.make("heuristic"), static, 400, task="fight")
    rand = evaluate_agent(registry.make("random"), static, 400, task="fight")
    safe = evaluate_agent(registry.build("filtered:agent=random"), static, 400, task="fight")
    stand = evaluate_agent(static, registry.make("static"), 100, task="fight")
    assert stand["wins"] == 0 and stand["ties"] == 100
    assert heuristic["win_ci"][0] > 0.8 and heuristic["opponent_kills"] > 1.5
    assert safe["win_ci"][0] > rand["win_ci"][1]  # the filter gives the random team wins for free
    assert safe["own_bomb_deaths"] < rand["own_bomb_deaths"] / 2


def test_curriculum_stages_may_name_their_task():
    assert stage_parts("static@fight-3", "standard") == ("static", "fight-3")
    assert stage_parts("filtered:agent=dodger", "fight") == ("filtered:agent=dodger", "fight")
    with pytest.raises(ValueError, match="unknown task 'far'"):
        stage_parts("static@far", "standard")
    with pytest.raises(ValueError, match="escape task cannot share a curriculum"):
        TrainSettings("ppo", episodes=4, curriculum=("static@escape", "static")).check()
    with pytest.raises(ValueError, match=r"unknown agent\(s\) in the curriculum: 'ghost'"):
        TrainSettings("ppo", episodes=4, curriculum=("static@fight", "ghost@fight-3")).check()


def test_a_curriculum_over_starts_trains_on_the_current_stages_task_and_promotes_on_its_games():
    """Stage 0 is the near fight against the random team, which kills itself often enough that the untrained
    greedy team passes a 20% bar at the first evaluation (episode 32); the rounds after it play stage 1's task."""
    run = train(TrainSettings("ppo", episodes=96, batch_games=16, eval_start=32, eval_every=32, eval_games=32, seed=1,
                              opponent="static", curriculum=("random@fight", "static@fight-5"), promote_at=0.2,
                              task="fight"))  # fmt: skip
    curve, played = run.curve, run.episodes
    assert list(curve["stage_task"]) == ["fight", "fight-5", "fight-5"]
    assert list(curve["promoted"]) == [True, False, False] and curve["stage_win_rate"].iloc[0] > 0.2
    assert list(played["opponent"]) == ["random"] * 32 + ["static"] * 64
    assert played["length"].max() <= FIGHT_STEPS  # both stages are fight tasks, capped


def test_fixed_teams_are_named_as_tournaments_name_them():
    agent = registry.build("filtered:agent=dodger")
    assert type(agent).__name__ == "FilteredAgent"
    s = TrainSettings("ppo", episodes=16, batch_games=16, eval_games=8, opponent="filtered:agent=static",
                      eval_opponent="filtered:agent=static", task="fight")  # fmt: skip
    run = train(s)
    assert list(run.curve["episodes"]) == [0, 16] and run.curve["games"].eq(8).all()
