"""The actor check (docs/PROTOCOL.md#actor-check): fresh actors of both kinds trained against a real run's frozen
critic on its own replay, scored on held-out states and on the run's fixed games; bad input refused by name."""

from __future__ import annotations

import json

import pytest
import torch

from magnet.harness.actorcheck import ACTOR_KINDS, ActorCheckSettings, actor_check, load_run, main
from magnet.harness.checkpoint import checkpoint_path, load_checkpoint
from magnet.harness.training import TrainSettings, train

torch.set_num_threads(1)
SMALL = {"graph_batch": 4, "graph_update_every": 16, "warmup_steps": 20, "batch_size": 16, "probe_games": 0,
         "actor_lr": 1e-3}  # fmt: skip
CHECK = ActorCheckSettings(steps=60, held_out=64, games=4, seed=1)  # fresh actors that start off both targets


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A magnet-mg run on the near fight: 1 graph episode, then 4 decision episodes of DDPG updates."""
    out = tmp_path_factory.mktemp("actorcheck") / "run"
    settings = TrainSettings("magnet-mg", episodes=4, graph_episodes=1, batch_games=2, eval_games=2, eval_every=4,
                             opponent="static", task="fight", overrides=SMALL, seed=3)  # fmt: skip
    train(settings, out=out)
    return out


def test_fresh_actors_of_both_kinds_follow_the_frozen_critic_and_imitate_the_run_and_leave_it_as_it_was(run):
    path = checkpoint_path(run / "checkpoints", 5)
    stored = load_checkpoint(path)["learner"]["nets"]
    figures = actor_check(path, CHECK)
    assert figures["agent"] == "magnet-mg"
    for kind in ACTOR_KINDS:
        follow, imitate = figures[f"{kind}/follow"], figures[f"{kind}/imitate"]
        # following the critic: the regret on states it never trained on falls, the critic's choice is met more often
        assert follow["after"]["regret"] < 0.5 * follow["before"]["regret"], (kind, follow)
        assert follow["after"]["critic_agreement"] > follow["before"]["critic_agreement"], (kind, follow)
        # imitating the run's greedy actor: its choice is met more often on those states
        assert imitate["after"]["run_agreement"] > imitate["before"]["run_agreement"] + 0.2, (kind, imitate)
        for row in (follow, imitate):
            assert row["wins"] + row["ties"] + row["losses"] == CHECK.games
    assert sum(figures["critic_best_action_share"]) == pytest.approx(1.0)
    learner, _ = load_run(path)  # the check trained copies: the checkpoint's critic and actor are untouched
    for name, value in learner.nets.state_dict().items():
        assert torch.equal(value, stored[name]), name
    assert actor_check(path, CHECK) == figures  # one seed, the same figures


def test_the_command_prints_the_figures_and_refuses_what_it_cannot_check(run, tmp_path, capsys):
    main([str(checkpoint_path(run / "checkpoints", 5)), "--steps", "2", "--held-out", "16", "--games", "2"])
    printed = json.loads(capsys.readouterr().out)
    assert printed["steps"] == 2 and 0 <= printed["message-passing/imitate"]["after"]["run_agreement"] <= 1
    stage1 = checkpoint_path(run / "checkpoints", 1)  # the end of graph pre-training: no critic trained yet
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    for path, reason in ((stage1, "no DDPG update yet"), (corrupt, "refused")):
        with pytest.raises(SystemExit) as stop:
            main([str(path)])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and str(path) in err and reason in err, err
