"""PPO kickstarted by a teacher (`kickstart`, `kickstart_coef`, `kickstart_episodes`): the learner plays, the teacher
is asked what it would play at the same states, and PPO's loss pulls the policy towards it with a falling weight.

Real runs through the harness against the heuristic team.
"""

from __future__ import annotations

import pytest
import torch
from conftest import assert_same_ppo_run, trained_and_resumed

from baselines.ppo import decisive, toward
from magnet.agents import make
from magnet.harness.training import TrainSettings, train
from magnet.pommerman.constants import LAY_BOMB

TEACHER = "filtered:agent=heuristic"
BASE = dict(episodes=24, batch_games=8, eval_every=8, eval_games=4, opponent="heuristic", seed=5)
NETWORK = {"hidden": [32, 32], "action_filter": True, "learning_rate": 3e-3}
KICK = {"kickstart": TEACHER, "kickstart_episodes": 16, "kickstart_coef": 2.0}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    path = tmp_path_factory.mktemp("kickstart") / "run"
    return trained_and_resumed(TrainSettings("ppo", **BASE, overrides=NETWORK | KICK), path, stop_after=8)


def test_asking_the_teacher_changes_no_game(runs):
    """Before the first update the kickstarted learner is the plain one (same seed, same weights), so its first
    round's games are the plain run's game for game: the teacher draws from a copy of the games' streams, never
    from the heuristic opponents' own."""
    kicked, _ = runs
    plain = train(TrainSettings("ppo", **BASE | {"episodes": 8}, overrides=NETWORK))
    first = [run.episodes.sort_values("episode").head(8)[["length", "result"]] for run in (kicked, plain)]
    assert first[0].equals(first[1])


def test_the_teachers_weight_falls_to_zero_and_then_ppo_is_alone(runs):
    rows = runs[0].learner.history
    assert [r.get("kickstart_weight") for r in rows] == [2.0, 1.0, None]  # rounds at episodes 0, 8, 16 of 16
    assert ["kickstart_loss" in r for r in rows] == [True, True, False]
    assert all("policy_loss" in r for r in rows)
    assert "kickstarted by filtered:agent=heuristic" in runs[0].learner.description


def test_the_run_resumed_while_kickstarted_is_the_uninterrupted_one(runs):
    assert_same_ppo_run(*runs)


def test_the_loss_pulls_the_policy_towards_the_teachers_actions():
    """A teacher that always stops: its label is Stop at every state, so a heavily weighted kickstart drives the
    greedy player to it, from the untrained network's choice at episode 0 (the same fixed games, before any
    update)."""
    kick = KICK | {"kickstart": "static", "kickstart_coef": 20.0, "kickstart_episodes": 24}
    run = train(TrainSettings("ppo", **BASE, overrides=NETWORK | kick))
    stop = run.curve.set_index("episodes")["act_stop"]
    assert stop[0] < 0.5
    assert stop[24] > 0.9
    rows = run.learner.history
    assert rows[-1]["teacher_agreement"] > 0.9
    assert rows[-1]["kickstart_loss"] < rows[0]["kickstart_loss"] - 0.5


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"kickstart": TEACHER}, "kickstart and kickstart_episodes go together"),
        ({"kickstart_episodes": 64}, "kickstart and kickstart_episodes go together"),
        ({"kickstart": "no-such-agent", "kickstart_episodes": 64}, "unknown agent 'no-such-agent'"),
        ({"kickstart": TEACHER, "kickstart_episodes": 2.5}, "kickstart_episodes must be a whole number of episodes"),
        ({"kickstart": TEACHER, "kickstart_episodes": 64, "kickstart_coef": -1}, "kickstart_coef must be a finite"),
        ({"kickstart": TEACHER, "kickstart_episodes": 64, "kickstart_coef": "1"}, "kickstart_coef must be a finite"),
        ({"kickstart": TEACHER, "kickstart_episodes": 64, "kickstart_states": "bombs"}, "kickstart_states must be one"),
        ({"kickstart": TEACHER, "kickstart_episodes": 64, "kickstart_states": "decisive"}, "reads the action filter"),
    ],
)
def test_bad_kickstart_settings_are_refused_by_name(overrides, message):
    with pytest.raises(ValueError, match=message):
        make("ppo", **overrides)


def test_a_decisive_kickstart_learns_only_where_the_teacher_bombs_or_the_filter_removes_an_action():
    """The same first round as the plain kickstart (the same weights and games), but its cross-entropy is taken
    over the decisive states only: a share of the transitions strictly between 0 and 1, and another loss."""
    first = BASE | {"episodes": 8}
    every = train(TrainSettings("ppo", **first, overrides=NETWORK | KICK))
    decisive_only = train(TrainSettings("ppo", **first, overrides=NETWORK | KICK | {"kickstart_states": "decisive"}))
    plays = [run.episodes.sort_values("episode")[["length", "result"]] for run in (every, decisive_only)]
    assert plays[0].equals(plays[1])
    rows = every.learner.history[0], decisive_only.learner.history[0]
    assert "kickstart_share" not in rows[0]
    assert 0 < rows[1]["kickstart_share"] < 1
    assert rows[1]["kickstart_loss"] != rows[0]["kickstart_loss"]
    assert "on its decisive states only" in decisive_only.learner.description


def test_the_kickstart_loss_over_some_states_is_the_loss_of_those_states_alone():
    gen = torch.Generator().manual_seed(0)
    log_probs = torch.log_softmax(torch.randn(40, 6, generator=gen), -1)
    teacher = torch.randint(0, 6, (40,), generator=gen)
    safe = torch.rand(40, 6, generator=gen) > 0.2
    rows = decisive(teacher, safe)
    assert torch.equal(rows, (teacher == LAY_BOMB) | ~safe.all(-1)) and 0 < int(rows.sum()) < 40
    some, _ = toward(log_probs, teacher, safe, rows)
    alone, _ = toward(log_probs[rows], teacher[rows], safe[rows])
    assert torch.equal(some, alone)
    assert not torch.equal(some, toward(log_probs, teacher, safe)[0])
