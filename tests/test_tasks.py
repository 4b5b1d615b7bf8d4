"""Tasks and the negative control: the escape opening, stepping some games of a batch, training with no update."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from magnet import agents as registry
from magnet.harness.play import play_games
from magnet.harness.tasks import check_task, start_games
from magnet.harness.training import TrainSettings, evaluation_games, train
from magnet.pommerman import BatchedPommerman
from magnet.suite import SuiteError, load_suite, train_units


def test_stepping_some_games_leaves_the_others_as_they_were():
    env = BatchedPommerman(4, auto_reset=False, seeds=[1, 2, 3, 4])
    env.reset()
    twin = BatchedPommerman(4, auto_reset=False, seeds=[1, 2, 3, 4])
    twin.reset()
    before = [env.get_state(g) for g in range(4)]
    actions = np.array([[1, 2, 3, 4]] * 4, dtype=np.int64)
    res = env.step(actions, games=[1, 3])
    assert [env.get_state(g) for g in (0, 2)] == [before[0], before[2]]
    assert not res.events[[0, 2]].any() and list(env.step_count) == [0, 1, 0, 1]
    twin.step(actions)  # the stepped games are what a full step makes of them
    assert [env.get_state(g) for g in (1, 3)] == [twin.get_state(g) for g in (1, 3)]
    assert (env.observations.board[[1, 3]] == twin.observations.board[[1, 3]]).all()


def test_the_escape_opening_puts_every_agent_on_a_fresh_bomb_and_static_agents_die_at_step_ten():
    env = BatchedPommerman(3, auto_reset=False)
    start_games(env, [0, 2], [11, 12], "escape")
    for g in (0, 2):
        state = env.get_state(g)
        assert state["step_count"] == 1
        bombs = {(tuple(b["position"]), b["bomber_id"]) for b in state["bombs"]}
        agents = {(tuple(a["position"]), a["agent_id"]) for a in state["agents"]}
        assert bombs == agents and len(bombs) == 4
    assert env.finished[1]  # never dealt
    while not env.finished[[0, 2]].all():
        res = env.step(np.zeros((3, 4), dtype=np.int64), games=[0, 2])
    assert list(res.length[[0, 2]]) == [10, 10] and (env.agents[[0, 2], :, 5] == 0).all()


def test_escape_games_do_not_depend_on_the_batch_size():
    games = evaluation_games(0, 12)
    one = play_games(registry.make("random"), registry.make("static"), games, batch_size=1, task="escape")
    many = play_games(registry.make("random"), registry.make("static"), games, batch_size=5, task="escape")
    assert one == many
    assert {r["length"] for r in one} <= set(range(2, 11))  # the static team is dead by step 10


def test_unknown_tasks_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match="unknown task 'flee'"):
        check_task("flee")
    text = (
        '[suite]\nname = "t"\n[[train]]\nagents = ["dqn"]\ntask = "flee"\n'
        "[scale.smoke]\nepisodes = 4\nseeds = 1\neval_games = 2\neval_every = 4\nbatch_games = 2\n"
    )
    (tmp_path / "t.toml").write_text(text)
    with pytest.raises(SuiteError, match=r"t\.toml:5: unknown task 'flee'"):
        load_suite(tmp_path / "t.toml")


def test_a_group_with_controls_adds_one_control_run_per_seed_with_its_own_folder(tmp_path):
    text = (
        '[suite]\nname = "t"\n[[train]]\nagents = ["dqn"]\nopponent = "static"\ntask = "escape"\ncontrols = true\n'
        "[scale.smoke]\nepisodes = 4\nseeds = 2\neval_games = 2\neval_every = 4\nbatch_games = 2\n"
    )
    (tmp_path / "t.toml").write_text(text)
    units = train_units(load_suite(tmp_path / "t.toml"), "smoke", tmp_path)
    assert [u.key for u in units] == ["dqn-vs-static-seed0", "dqn-vs-static-seed0-control",
                                      "dqn-vs-static-seed1", "dqn-vs-static-seed1-control"]  # fmt: skip
    assert [u.settings.learn for u in units] == [True, False, True, False]
    assert all(u.settings.task == "escape" for u in units) and len({u.out for u in units}) == 4


def test_the_negative_control_plays_the_same_games_and_never_changes_the_weights():
    kwargs = dict(episodes=16, opponent="static", task="escape", batch_games=8, eval_games=8, eval_every=8,
                  overrides={"warmup": 20, "update_every": 1, "minibatch": 16})  # fmt: skip
    learned = train(TrainSettings("maddpg", **kwargs))
    control = train(TrainSettings("maddpg", **kwargs, learn=False))
    untouched = registry.make("maddpg", profile="cpu", seed=0, device="cpu", warmup=20, update_every=1, minibatch=16)
    for name, weights in untouched.actor.state_dict().items():
        assert torch.equal(control.learner.actor.state_dict()[name], weights)
    assert any(not torch.equal(learned.learner.actor.state_dict()[k], v)
               for k, v in untouched.actor.state_dict().items())  # fmt: skip
    # the first round is played before any update, so both runs start on the same games with the same actions
    first = learned.episodes.head(8)[["episode", "seats"]].to_dict("records")
    assert first == control.episodes.head(8)[["episode", "seats"]].to_dict("records")
    assert len(set(control.curve["wins"])) == 1  # the greedy policy never changed
