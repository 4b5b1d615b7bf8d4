"""The dead-agent rule, on the real engine: a learner that dies before its game ends gets the team's final
reward discounted by its own gamma^(T - t_death) (T, t_death: the steps of the game's last actions and of the
dead agent's last action); a survivor gets it undiscounted. Undiscounted, dying early would pay in a won game."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magnet.agents import Learner, register
from magnet.agents.learning import numpy_generator
from magnet.agents.random import RandomAgent
from magnet.harness.training import TrainSettings, train
from magnet.pommerman.constants import LAY_BOMB, STOP


@dataclass(frozen=True)
class BomberConfig:
    profile: str = "cpu"
    gamma: float = 0.95  # not 0.99: the harness must use the learner's own discount


class BomberLearner(Learner):
    """Column 0 lays a bomb at its first step and then stands on it (it dies in its own blast, about 10 steps
    in); column 1 stops in its corner. Records, per (episode, seat), the step of its last action (read from the
    observation it acted on) and every terminal reward it is handed."""

    description = "test learner: the lower seat bombs itself, the higher one waits"

    def __init__(self, profile="cpu", seed=0, device="cpu", **overrides):
        self.config = BomberConfig(profile=profile, **overrides)
        self.episode = np.zeros(0, dtype=np.int64)
        self.last_act: dict[tuple[int, int], int] = {}
        self.terminals: dict[tuple[int, int], float] = {}

    def start_round(self, first, n):
        self.episode = first + np.arange(n)

    def act(self, obs, seats, acting, streams):
        out = np.full(seats.shape, STOP, dtype=np.int64)
        for g, j in zip(*np.nonzero(acting), strict=True):
            t = int(obs.step_count[g])
            out[g, j] = LAY_BOMB if (j == 0 and t == 0) else STOP
            self.last_act[int(self.episode[g]), int(seats[g, j])] = t
        return out

    def observe(self, step):
        for g, j in zip(*np.nonzero(step.terminal), strict=True):
            key = (int(step.episode[g]), int(step.seats[g, j]))
            assert key not in self.terminals, "two terminal transitions for one seat"
            self.terminals[key] = float(step.reward[g, j])

    def update(self):
        return {}

    def greedy_agent(self):
        return RandomAgent()

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


register("test-bomber", BomberLearner)


def test_a_dead_learner_gets_the_final_reward_discounted_from_its_last_action():
    episodes = 32
    result = train(TrainSettings("test-bomber", episodes=episodes, batch_games=16, eval_games=2, opponent="random"))
    learner = result.learner
    games = {r.episode: r for r in result.episodes.itertuples()}
    assert len(learner.terminals) == 2 * episodes, "every learner seat ends with exactly one terminal transition"
    gamma = learner.config.gamma
    early_in_won_game = survived = 0
    for (episode, seat), reward in learner.terminals.items():
        game = games[episode]
        final = 1.0 if game.result == "win" else -1.0
        last_step = game.length - 1  # T: the step of the game's last actions
        lag = last_step - learner.last_act[episode, seat]
        assert lag >= 0
        assert reward == np.float32(final * gamma**lag), (episode, seat, lag, reward)
        early_in_won_game += lag > 0 and final > 0
        survived += lag == 0
    # the bomber dies in its own blast long before most games end, most of them won (the random team kills
    # itself): the case the rule is about; its waiting teammate usually survives to the end
    assert early_in_won_game >= episodes // 2 and survived >= episodes // 2, (early_in_won_game, survived)


class WandererLearner(BomberLearner):
    """Both columns move uniformly at random (its own seeded generator); records, per (episode, seat), whether
    the seat was alive when its terminal transition came."""

    description = "test learner: random moves, records who lived"

    def __init__(self, profile="cpu", seed=0, device="cpu", **overrides):
        super().__init__(profile, seed, device, **overrides)
        self.rng = numpy_generator(seed, 0)
        self.alive_at_end: dict[tuple[int, int], bool] = {}

    def act(self, obs, seats, acting, streams):
        for g, j in zip(*np.nonzero(acting), strict=True):
            self.last_act[int(self.episode[g]), int(seats[g, j])] = int(obs.step_count[g])
        return self.rng.integers(0, 5, size=seats.shape)

    def observe(self, step):
        super().observe(step)
        for g, j in zip(*np.nonzero(step.terminal), strict=True):
            self.alive_at_end[int(step.episode[g]), int(step.seats[g, j])] = bool(step.obs.alive[g, step.seats[g, j]])


register("test-wanderer", WandererLearner)


def test_in_the_escape_task_each_learner_is_rewarded_by_its_own_survival():
    """The escape task's opponents die in the same blast as a learner who stays: the game is won by one
    survivor, but the seat that died gets -1, so the team's return is highest only when both escape."""
    episodes = 64
    result = train(
        TrainSettings(
            "test-wanderer", episodes=episodes, batch_games=16, eval_games=2, opponent="static", task="escape"
        )
    )
    learner = result.learner
    assert learner.own_outcome  # the harness told the learner the task's rule
    games = {r.episode: r for r in result.episodes.itertuples()}
    assert len(learner.terminals) == 2 * episodes
    gamma = learner.config.gamma
    split_wins = 0
    for (episode, seat), reward in learner.terminals.items():
        game = games[episode]
        lag = game.length - 1 - learner.last_act[episode, seat]
        if learner.alive_at_end[episode, seat]:
            assert reward == (1.0 if game.result == "win" else -1.0), (episode, seat, reward)
        else:
            assert reward == np.float32(-(gamma**lag)), (episode, seat, lag, reward)
        teammate_alive = learner.alive_at_end[episode, seat ^ 2]
        split_wins += game.result == "win" and not learner.alive_at_end[episode, seat] and teammate_alive
    assert split_wins >= 8, split_wins  # won games in which this seat died: the case the task's reward is about
