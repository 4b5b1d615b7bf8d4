"""PPO with one torso for policy and value (`shared_torso`): one set of hidden layers learned by both losses.

Real PPO runs through the harness on the escape task against the static team (games of about ten steps).
"""

from __future__ import annotations

import pytest
import torch
from conftest import trained_and_resumed

from baselines.ppo import PPOLearner
from magnet.agents import make
from magnet.agents.encodings import FLAT_SIZE
from magnet.harness.checkpoint import list_checkpoints
from magnet.harness.learners import load_learner
from magnet.harness.training import TrainSettings

RUN = dict(episodes=32, batch_games=8, eval_every=16, eval_games=8, opponent="static", task="escape", seed=4,
           overrides={"shared_torso": True, "hidden": [32, 32]})  # fmt: skip

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    path = tmp_path_factory.mktemp("torso") / "run"
    return *trained_and_resumed(TrainSettings("ppo", **RUN), path, stop_after=16), path


def test_one_torso_is_held_by_both_networks_and_learned_once(runs):
    full, _, _ = runs
    learner = full.learner
    assert learner.policy[0] is learner.critic[0]
    torso = list(learner.policy[0].parameters())
    assert len(learner.params) == len(torso) + 4  # the torso once, then each output layer's weight and bias
    assert [id(p) for p in learner.optimizer.param_groups[0]["params"]] == [id(p) for p in learner.params]
    fresh = make("ppo", seed=RUN["seed"], **RUN["overrides"])
    assert not all(torch.equal(a, b) for a, b in zip(torso, fresh.policy[0].parameters(), strict=True))
    assert "one torso" in learner.description


@pytest.mark.parametrize("shared", [False, True])
def test_heads_are_the_two_networks(shared):
    learner = make("ppo", seed=1, hidden=[32, 16], shared_torso=shared)
    x = torch.randn(10, FLAT_SIZE)
    logits, value = learner.heads(x)
    assert torch.equal(logits, learner.policy(x)) and torch.equal(value, learner.critic(x))
    assert logits.shape == (10, 6) and value.shape == (10, 1)


def test_the_resumed_run_is_the_uninterrupted_one_and_the_checkpoint_keeps_one_torso(runs):
    full, resumed, path = runs
    for a, b in zip(full.learner.params, resumed.learner.params, strict=True):
        assert torch.equal(a, b)
    assert full.curve.drop(columns=["train_seconds", "eval_seconds"]).equals(
        resumed.curve.drop(columns=["train_seconds", "eval_seconds"])
    )
    loaded, _ = load_learner(list_checkpoints(path / "checkpoints")[-1])
    assert loaded.policy[0] is loaded.critic[0]
    for a, b in zip(loaded.params, full.learner.params, strict=True):
        assert torch.equal(a, b)


def test_a_switch_that_is_not_a_bool_is_refused():
    with pytest.raises(ValueError, match="shared_torso"):
        PPOLearner(shared_torso="yes")
