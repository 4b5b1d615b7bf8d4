"""The graph loss on fixed games (magnet.model.probe): the same games for every point and seed, independent of
the batch, scored at stage 1's blocks, kept through checkpoints, and never changing training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from magnet.agents import make
from magnet.harness.play import play_games
from magnet.harness.training import TrainSettings, evaluation_games, train
from magnet.model.probe import fixed_games_graph_loss

torch.set_num_threads(1)
STAGE1 = {"graph_curve_block": 4, "graph_batch": 4, "graph_update_every": 8, "probe_games": 4}


def score(seed: int, batch: int, games: int = 6, **overrides) -> dict:
    learner = make("magnet", profile="cpu", seed=seed, **overrides)
    return fixed_games_graph_loss(learner.greedy_agent(), make("random"), evaluation_games(0, games), batch,
                                  make("heuristic"), play_games)  # fmt: skip


def test_the_same_games_score_every_network_whatever_the_batch():
    a, b = score(0, 2), score(0, 6)
    assert a == pytest.approx(b, rel=1e-6)  # slots and batch size do not enter (but for float summation order)
    other = score(1, 3)
    assert (other["fixed_graph_rows"], other["fixed_graph_events"]) == (a["fixed_graph_rows"], a["fixed_graph_events"])
    assert other["fixed_graph_loss_per_row"] != a["fixed_graph_loss_per_row"]  # another network, same steps
    assert a["fixed_graph_rows"] > 6 * 10 and a["fixed_graph_events"] > 0
    total = a["fixed_graph_smooth_per_row"] + a["fixed_graph_event_per_row"]
    assert a["fixed_graph_loss_per_row"] == pytest.approx(total)


def test_event_targets_set_the_event_part():
    """Each event entry adds (w - target)^2: with outputs near 0, a kill target of 0 and power-ups of 0 leave
    almost nothing of the event part, targets of 100 and 10 a lot."""
    base = score(0, 3)
    none = score(0, 3, kill_target=0.0, powerup_target=0.0)
    assert none["fixed_graph_smooth_per_row"] == base["fixed_graph_smooth_per_row"]
    per_event = none["fixed_graph_event_per_row"] * none["fixed_graph_rows"] / none["fixed_graph_events"]
    assert per_event < 1.0
    assert base["fixed_graph_event_per_row"] > 50 * none["fixed_graph_event_per_row"]


def test_stage_one_probes_at_block_ends_survive_resume_and_leave_training_alone(tmp_path):
    kwargs = dict(episodes=0, graph_episodes=8, eval_start=0, batch_games=4, eval_every=4, eval_games=4,
                  opponent="random", seed=3)  # fmt: skip
    full = train(TrainSettings("magnet", overrides=STAGE1, **kwargs), out=tmp_path / "full")
    probes = full.learner.curves()["graph_probe"]
    assert [p["episodes"] for p in probes] == [0, 4, 8]
    assert len({p["fixed_graph_rows"] for p in probes}) == 1  # the same steps at every point
    assert probes[-1]["fixed_graph_loss_per_row"] != probes[0]["fixed_graph_loss_per_row"]  # the network moved

    cut = train(TrainSettings("magnet", overrides=STAGE1, **kwargs), out=tmp_path / "cut", stop_after=4)
    resumed = train(TrainSettings("magnet", overrides=STAGE1, **kwargs), out=tmp_path / "cut", resume=True)
    assert cut.learner.curves()["graph_probe"] == probes[:2]
    assert resumed.learner.curves()["graph_probe"] == probes

    quiet = train(TrainSettings("magnet", overrides={**STAGE1, "probe_games": 0}, **kwargs))
    assert "graph_probe" not in quiet.learner.curves()
    for k, v in full.learner.nets.state_dict().items():
        assert torch.equal(v, quiet.learner.nets.state_dict()[k]), k
    stored = np.asarray(full.learner.store.data["w"][: len(full.learner.store)])
    assert np.array_equal(stored, quiet.learner.store.data["w"][: len(quiet.learner.store)])


def test_probes_and_evaluations_against_the_heuristic_team_keep_apart():
    """The probe plays the evaluation's opponent on another batch size: it needs its own heuristic agent (whose
    memory is sized to one batch), or every evaluation game would end at step 0 on the opponent's error."""
    settings = TrainSettings("magnet", episodes=0, graph_episodes=4, eval_start=0, batch_games=2, eval_every=4,
                             eval_games=6, opponent="heuristic", seed=0, overrides=STAGE1)  # fmt: skip
    result = train(settings)
    assert result.curve["games"].tolist() == [6, 6] and (result.curve["mean_length"] > 0).all()
    assert [p["episodes"] for p in result.learner.curves()["graph_probe"]] == [0, 4]
