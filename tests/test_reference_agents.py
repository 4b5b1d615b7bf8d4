"""Reference agents (static, mover, dodger) and the levels suite that measures them against the heuristic team."""

from __future__ import annotations

import numpy as np
import pandas as pd

from baselines.dodger import DodgerAgent
from baselines.heuristic import HeuristicAgent
from magnet.agents import describe, make, names
from magnet.agents.reference import MoverAgent, StaticAgent
from magnet.harness.play import play_games
from magnet.harness.tournament import tournament_games
from magnet.pommerman import BatchedPommerman, GameStreams
from magnet.pommerman.constants import LAY_BOMB, STOP
from magnet.report.levels import COLUMNS, level, read_levels
from magnet.runner import run_suite
from magnet.suite import load_suite


def copy_streams(streams: GameStreams) -> GameStreams:
    return GameStreams(streams.mt.copy(), streams.pos.copy())


def team_a_bombs(records: list[dict]) -> int:
    """Bombs laid by team A's seats over the games."""
    return sum(r[f"bombs_{s}"] for r in records for s in map(int, r["seats_a"]))


class Spy:
    """Keeps every action an agent returns (for the seats that acted)."""

    def __init__(self, agent):
        self.agent, self.actions = agent, []
        self.act_inner = agent.act
        agent.act = self.act

    def act(self, obs, seats, acting, streams):
        out = self.act_inner(obs, seats, acting, streams)
        self.actions.append(out[acting])
        return out

    def all(self) -> np.ndarray:
        return np.concatenate(self.actions)


def test_the_reference_agents_are_registered_and_described():
    assert {"static", "mover", "dodger"} <= set(names())
    assert isinstance(make("static"), StaticAgent) and isinstance(make("mover"), MoverAgent)
    assert isinstance(make("dodger"), DodgerAgent)
    for name in ("static", "mover", "dodger"):
        assert describe(name) and "\n" not in describe(name)


def test_static_stops_and_draws_nothing():
    env = BatchedPommerman(4, seed=1, auto_reset=False)
    env.reset()
    before = copy_streams(env.streams)
    out = StaticAgent().act(env.observations, np.tile([0, 2], (4, 1)), np.ones((4, 2), bool), env.streams)
    assert out.shape == (4, 2) and out.dtype == np.int64 and not out.any()
    np.testing.assert_array_equal(env.streams.pos, before.pos)
    records = play_games(StaticAgent(), HeuristicAgent(), tournament_games(0, 20), 8)
    assert team_a_bombs(records) == 0 and max(r["length"] for r in records) > 1


def test_mover_moves_uniformly_never_bombs_and_draws_from_the_games_stream():
    env = BatchedPommerman(64, seed=2, auto_reset=False)
    env.reset()
    acting = np.ones((64, 2), bool)
    acting[3] = False  # a seat that does not act gets Stop and draws nothing
    before = copy_streams(env.streams)
    draws = np.concatenate([MoverAgent().act(env.observations, np.tile([0, 2], (64, 1)), acting, env.streams)
                            for _ in range(100)])  # fmt: skip
    assert draws.max() < LAY_BOMB
    counts = np.bincount(draws[np.tile(acting, (100, 1))], minlength=5)
    assert counts.min() > 0.9 * counts.mean()  # 12,600 draws over 5 actions: about 2,520 each
    assert env.streams.pos[3] == before.pos[3] and (env.streams.pos[:3] != before.pos[:3]).all()


def test_a_movers_game_does_not_depend_on_the_batch():
    games = tournament_games(4, 12)
    one = play_games(MoverAgent(), HeuristicAgent(), games, 1)
    eight = play_games(MoverAgent(), HeuristicAgent(), games, 8)
    assert pd.DataFrame(one).equals(pd.DataFrame(eight))
    assert team_a_bombs(one) == 0


def test_dodger_acts_as_the_heuristic_does_except_that_it_stops_instead_of_bombing():
    """Both on the same states and copies of the same streams, from fresh memory: the same draws, the same
    actions, Stop where the heuristic bombs."""
    B = 16
    env = BatchedPommerman(B, seeds=[100 + i for i in range(B)], auto_reset=False)
    env.reset()
    heuristic, dodger = HeuristicAgent(B), DodgerAgent(B)
    bombs = steps = 0
    while not env.finished.all() and steps < 300:
        obs, running = env.observations, ~env.finished
        actions = np.zeros((B, 4), dtype=np.int64)
        for s in range(4):
            acting = (running & (obs.alive[:, s] != 0))[:, None]
            seats = np.full((B, 1), s)
            mine = copy_streams(env.streams)
            dodged = dodger.act(obs, seats, acting, mine)[:, 0]
            actions[:, s] = heuristic.act(obs, seats, acting, env.streams)[:, 0]
            np.testing.assert_array_equal(mine.pos, env.streams.pos)
            np.testing.assert_array_equal(mine.mt, env.streams.mt)
            np.testing.assert_array_equal(dodged, np.where(actions[:, s] == LAY_BOMB, STOP, actions[:, s]))
            bombs += int((actions[:, s] == LAY_BOMB).sum())
        env.step(actions)
        steps += 1
    assert bombs > 50  # the heuristic did bomb, so the replacement was exercised


def test_dodger_never_bombs_against_the_heuristic():
    spy = Spy(DodgerAgent())
    records = play_games(spy.agent, HeuristicAgent(), tournament_games(0, 200), 64)
    assert len(records) == 200 and all(r["error"] is None for r in records)
    actions = spy.all()
    assert actions.size > 10_000 and actions.max() < LAY_BOMB and set(np.unique(actions)) == {0, 1, 2, 3, 4}
    assert team_a_bombs(records) == 0


LEVELS = """
[suite]
name = "tinylevels"
produces = ["levels"]

[[tournament]]
label = "static"
team_a = "static"
team_b = "heuristic"

[[tournament]]
label = "Default"
team_a = "heuristic"
team_b = "heuristic"

[scale.smoke]
eval_games = 60
eval_batch = 30
"""


def test_levels_suite_writes_a_table_that_reads_back(tmp_path):
    path = tmp_path / "tinylevels.toml"
    path.write_text(LEVELS)
    results = tmp_path / "results"
    out = run_suite(load_suite(path), "smoke", results=results, workers=1, progress=False)
    assert out["missing"] == [] and len(out["written"]["levels"]) == 2
    frame = read_levels(results, "smoke")
    assert list(frame.columns) == COLUMNS and list(frame["agent"]) == ["static", "heuristic"]
    assert (frame["games"] == 60).all() and (frame["wins"] + frame["ties"] + frame["losses"] == 60).all()
    assert (frame["win_lo"] <= frame["win"]).all() and (frame["win"] <= frame["win_hi"]).all()
    same = level(frame, "heuristic")
    assert 20 <= same["win"] + same["tie"] / 2 <= 80  # the same team on both sides wins about half its decided games
    assert same["mean_length"] > 50 and level(frame, "mover") is None and read_levels(results, "cpu") is None
    text = (results / "smoke" / "levels.md").read_text()
    assert "`heuristic` team" in text and "60 games" in text and "Wilson" in text and "| `static` | 60 |" in text
