"""The one game loop (`magnet.harness.play.GameLoop`): alone, and as tournaments and training rounds play it."""

from __future__ import annotations

import numpy as np
import pytest

from magnet.agents import Agent, Learner, make
from magnet.harness.play import GameLoop, GameSpec, play_games
from magnet.harness.rounds import TrainingRound, round_teams
from magnet.pommerman import BatchedPommerman


def games(first: int, n: int, seed: int = 100) -> list[GameSpec]:
    return [GameSpec(e, seed + e, "02" if e % 2 == 0 else "13") for e in range(first, first + n)]


class Spy(Agent):
    """Plays as `inner` does and logs each call: (name, the seats asked to act)."""

    def __init__(self, name: str, inner: Agent, log: list) -> None:
        self.name, self.inner, self.log = name, inner, log
        self.uses_game_stream = inner.uses_game_stream

    def reset(self, games):
        self.log.append((self.name, "reset"))
        self.inner.reset(games)

    def act(self, obs, seats, acting, streams):
        self.log.append((self.name, tuple(sorted({int(s) for s in seats[acting]}))))
        return self.inner.act(obs, seats, acting, streams)


class Hooked(GameLoop):
    def before_agents(self, obs, acted, actions):
        self.log.append(("before", ()))

    def after_step(self, res, running, acted, actions):
        self.log.append(("after", ()))


def test_a_step_calls_the_hook_then_own_generators_then_the_streams_seat_by_seat():
    log: list = []
    a, b = Spy("stream", make("random"), log), Spy("free", make("static"), log)
    loop = Hooked(BatchedPommerman(2, auto_reset=False), (a, b), games(0, 2))
    loop.log = log
    loop.run(max_steps=1)
    assert log[:2] == [("stream", "reset"), ("free", "reset")]
    # game 0: team A on 0 and 2; game 1: team A on 1 and 3
    assert log[2:] == [("before", ()), ("free", (0, 1, 2, 3)), ("stream", (0,)), ("stream", (1,)), ("stream", (2,)),
                       ("stream", (3,)), ("after", ())]  # fmt: skip


def test_the_loop_deals_games_as_slots_free_and_records_what_play_games_does():
    specs = games(0, 9)
    loop = GameLoop(BatchedPommerman(3, auto_reset=False), (make("heuristic"), make("mover")), specs)
    assert loop.run() == play_games(make("heuristic"), make("mover"), specs, batch_size=9)


class Boom(Agent):
    def act(self, obs, seats, acting, streams):
        raise KeyError("boom")


def test_faults_forfeit_or_raise_as_themselves():
    specs = games(0, 3)
    records = GameLoop(BatchedPommerman(2, auto_reset=False), (Boom(), make("random")), specs).run()
    assert [r["winner"] for r in records] == ["B"] * 3 and all("boom" in r["error"] for r in records)
    loop = GameLoop(BatchedPommerman(2, auto_reset=False), (Boom(), make("random")), specs, forfeit=False)
    with pytest.raises(KeyError, match="boom"):
        loop.run()


class Delegating(Learner):
    """Lets the heuristic play its seats (as MAGnet's stage 1 does) and keeps what each step shows it."""

    gamma = 1.0

    def __init__(self, fail: bool = False) -> None:
        self.fail, self.steps, self.asked = fail, [], 0

    def behaviour(self):
        return "heuristic"

    def act(self, obs, seats, acting, streams):
        self.asked += 1
        if self.fail:
            raise ZeroDivisionError("learner")
        return np.zeros(seats.shape, dtype=np.int64)

    def observe(self, step):
        self.steps.append((step.episode.copy(), step.seats.copy(), step.running.copy()))

    def update(self):
        return {}

    def greedy_agent(self):
        return make("heuristic")

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


@pytest.mark.parametrize("opponent", ["random", "static"])
def test_a_training_round_plays_the_games_a_tournament_plays(opponent):
    """A round of 5 episodes from episode 3 on a batch of 8: the same games as play_games on those seeds and
    seats; the learner is asked every step, and the unused slots stay finished with episode -1."""
    learner, first, n, B = Delegating(), 3, 5, 8
    seeds = [700 + e for e in range(n)]
    rnd = TrainingRound(BatchedPommerman(B, auto_reset=False), round_teams((learner, make(opponent)), first, n, {}))
    records, steps = rnd.play(first, n, seeds)
    specs = [GameSpec(first + i, seeds[i], "02" if (first + i) % 2 == 0 else "13") for i in range(n)]
    reference = play_games(make("heuristic"), make(opponent), specs, batch_size=2)
    outcome = {"A": "win", None: "tie", "B": "loss"}
    want = [{"episode": r["game"], "result": outcome[r["winner"]], "length": r["length"], "seats": r["seats_a"]}
            for r in reference]  # fmt: skip
    assert records == want
    assert steps == sum(r["length"] for r in reference)
    assert learner.asked == len(learner.steps) == max(r["length"] for r in reference)
    for episode, seats, running in learner.steps:
        assert list(episode) == [*range(first, first + n), *[-1] * (B - n)]
        assert (seats[n:] == [0, 2]).all() and not running[n:].any()
        assert (seats[:n, 0] == [1, 0, 1, 0, 1]).all()


def test_a_learners_exception_propagates_as_itself():
    learner = Delegating(fail=True)
    rnd = TrainingRound(BatchedPommerman(2, auto_reset=False), round_teams((learner, make("random")), 0, 2, {}))
    with pytest.raises(ZeroDivisionError, match="learner"):
        rnd.play(0, 2, [1, 2])


def test_batch_steps_stop_with_games_in_flight():
    learner = Delegating()
    env = BatchedPommerman(4, auto_reset=False)
    rnd = TrainingRound(env, round_teams((learner, make("random")), 0, 4, {}))
    records, steps = rnd.play(0, 4, [1, 2, 3, 4], batch_steps=3)
    assert records == [] and steps == 12 and not env.finished.any()
