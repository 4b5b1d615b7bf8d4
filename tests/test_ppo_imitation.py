"""PPO's imitation warm start (`imitate`, `imitate_episodes`): the teacher plays the learner's seats for the run's
first episodes, and the policy learns its actions before PPO's own rounds.

Real runs through the harness against the heuristic team, with the filtered heuristic as the teacher.
"""

from __future__ import annotations

import math

import pytest
from conftest import assert_same_ppo_run, trained_and_resumed

from baselines.heuristic import HeuristicAgent
from magnet.agents import make
from magnet.agents.action_filter import FilteredAgent
from magnet.harness import TRAINING, game_seeds
from magnet.harness.play import GameSpec, play_games
from magnet.harness.training import TrainSettings

TEACHER = "filtered:agent=heuristic"
RUN = dict(episodes=24, batch_games=8, eval_every=8, eval_games=4, opponent="heuristic", seed=3,
           overrides={"hidden": [32, 32], "action_filter": True, "imitate": TEACHER, "imitate_episodes": 16,
                      "imitate_minibatches": 8, "learning_rate": 3e-3})  # fmt: skip

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    path = tmp_path_factory.mktemp("imitation") / "run"
    return trained_and_resumed(TrainSettings("ppo", **RUN), path, stop_after=8)  # stopped inside the imitation


def test_imitation_rounds_are_the_teachers_games_game_for_game(runs):
    """The first 16 training games are the filtered heuristic's games against the heuristic on the training seeds."""
    full, _ = runs
    seeds = game_seeds(RUN["seed"], TRAINING, 0, range(16))
    specs = [GameSpec(i, s, "02" if i % 2 == 0 else "13") for i, s in enumerate(seeds)]
    reference = play_games(FilteredAgent(HeuristicAgent()), HeuristicAgent(), specs, batch_size=5)
    got = full.episodes.sort_values("episode").head(16)
    assert list(got["length"]) == [r["length"] for r in reference]
    want = ["win" if r["winner"] == "A" else ("tie" if r["winner"] is None else "loss") for r in reference]
    assert list(got["result"]) == want


def test_imitation_updates_learn_the_teachers_actions_then_ppo_takes_over(runs):
    full, _ = runs
    rows = full.learner.history
    assert [("imitation_loss" in r, "policy_loss" in r) for r in rows] == [(True, False)] * 2 + [(False, True)]
    assert [r["gradient_steps"] for r in rows[:2]] == [4 * 8, 2 * 4 * 8]  # imitate_epochs x imitate_minibatches
    # from the uniform policy's cross-entropy (ln 6 = 1.79) the second round's is lower by a clear margin
    assert rows[0]["imitation_loss"] < math.log(6)
    assert rows[1]["imitation_loss"] < math.log(6) - 0.15
    assert rows[1]["imitation_accuracy"] > 0.3  # a uniform guess agrees 1 time in 6
    assert "imitating filtered:agent=heuristic for its first 16 episodes" in full.learner.description


def test_the_run_resumed_inside_the_imitation_is_the_uninterrupted_one(runs):
    assert_same_ppo_run(*runs)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"imitate": TEACHER}, "imitate and imitate_episodes go together"),
        ({"imitate_episodes": 64}, "imitate and imitate_episodes go together"),
        ({"imitate": "no-such-agent", "imitate_episodes": 64}, "unknown agent 'no-such-agent'"),
        ({"imitate": TEACHER, "imitate_episodes": -1}, "imitate_episodes must be a whole number of episodes"),
        ({"imitate": TEACHER, "imitate_episodes": True}, "imitate_episodes must be a whole number of episodes"),
        ({"imitate": TEACHER, "imitate_episodes": 64, "imitate_minibatches": 0}, "imitate_minibatches must be"),
        ({"lr_anneal_episodes": 1.5}, "lr_anneal_episodes must be a whole number of episodes"),
    ],
)
def test_bad_imitation_settings_are_refused_by_name(overrides, message):
    with pytest.raises(ValueError, match=message):
        make("ppo", **overrides)
