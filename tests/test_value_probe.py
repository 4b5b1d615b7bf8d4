"""The value probe (magnet.model.valueprobe): the critic's Q against the Monte-Carlo return on fixed games, in the
curve, with the dead-agent rule's returns, the same at any batch size, and never changing training."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from magnet.agents import make
from magnet.agents.learning import generator_state
from magnet.harness.play import play_games
from magnet.harness.training import TrainSettings, evaluation_games, train
from magnet.model.valueprobe import VALUE_COLUMNS, ValueProbe, action_spread, value_probe

torch.set_num_threads(1)
STAGE2 = {"graph_batch": 4, "graph_update_every": 8, "warmup_steps": 30, "batch_size": 8, "probe_games": 2}
RUN = dict(episodes=4, graph_episodes=2, batch_games=2, eval_start=6, eval_games=2, opponent="random", seed=1)


def test_the_columns_are_in_the_curve_on_disk(tmp_path):
    result = train(TrainSettings("magnet", overrides=STAGE2, **RUN), out=tmp_path / "run")
    assert result.learner.counters["ddpg_updates"] > 0  # the critic has trained when it is probed
    curve = pd.read_csv(tmp_path / "run" / "curve.csv")
    assert set(VALUE_COLUMNS) <= set(curve.columns) and "graph_gate" in curve.columns  # the gate's columns stay
    last = curve.iloc[-1]
    assert last["value_decisions"] > 2 * 10  # the learners' decisions, every step they lived, of two games
    assert 0.0 <= last["greedy_action_entropy"] <= math.log(6) + 1e-9
    assert 1 / 6 <= last["greedy_modal_share"] <= 1.0
    assert -1 <= last["value_return_mean"] <= 1 and np.isfinite(last["value_q_mean"])


def test_returns_follow_the_dead_agent_rule_on_a_lost_game():
    """An untrained team loses game 0 to the heuristic team; each learner's return is the sum of the rewards the
    training harness would hand it, discounted from each decision: nothing until its last transition, then the
    team's -1, discounted by gamma^(T - t_death) where the learner died before the end."""
    player = make("magnet", profile="cpu", seed=0).greedy_agent()
    probe = ValueProbe(player)
    [record] = play_games(player, make("heuristic"), evaluation_games(0, 1), 1, recorder=probe)
    gamma = 0.9
    d = probe.decisions(gamma)
    T = record["length"] - 1  # the step of the game's last actions
    assert record["winner"] == "B" and probe.ends[0][0] == T
    seats = (0, 2) if record["seats_a"] == "02" else (1, 3)
    deaths = [record[f"death_step_{s}"] for s in seats]  # the step count after the step each learner died in
    assert any(0 <= k < record["length"] for k in deaths), "a learner should die before the end of this game"
    for j, died in enumerate(deaths):
        steps, returns = d["step"][d["learner"] == j], d["return"][d["learner"] == j]
        last = T if died < 0 else died - 1  # the learner's last action
        assert steps.tolist() == list(range(last + 1))  # one decision per step it was alive
        reward = -1.0 * gamma ** (T - last)  # its last transition's reward: the dead-agent rule
        expected = [reward * gamma ** (last - t) for t in range(last + 1)]
        assert returns == pytest.approx(expected, rel=1e-12)


def test_final_rewards_by_the_tasks_rule():
    """The team's +1 / -1 (a tie is -1 to all), or -1 for a learner that died where each seat's own outcome counts."""
    won = {"winner": "A", "death_step_0": 40, "death_step_2": -1}
    tied = {"winner": None, "death_step_0": -1, "death_step_2": -1}
    for own, record, final in ((False, won, [1, 1]), (True, won, [-1, 1]), (False, tied, [-1, -1])):
        probe = ValueProbe(None, own_outcome=own)
        probe.seats, probe.game, probe.step = np.array([[0, 2]]), np.array([7]), np.array([60])
        probe.finished(0, record)
        assert probe.ends[7][0] == 59 and probe.ends[7][1].tolist() == final


def test_the_same_figures_at_any_batch_size():
    learner = make("magnet", profile="cpu", seed=2)
    games = evaluation_games(0, 4)
    a, b = (value_probe(learner.greedy_agent(), learner.critic, make("random"), games, n, play_games)
            for n in (1, 4))  # fmt: skip
    assert a["value_decisions"] > 0
    for key in ("value_decisions", "greedy_action_entropy", "greedy_modal_share"):
        assert a[key] == b[key], key
    assert a == pytest.approx(b, rel=1e-6)  # W_t as made on another batch differs only in float rounding
    probes = []
    for n in (1, 4):
        probe = ValueProbe(learner.greedy_agent())
        play_games(probe.player, make("random"), games, n, recorder=probe)
        probes.append(probe.decisions(0.99))
    for key in ("game", "step", "learner", "action", "return"):
        assert np.array_equal(probes[0][key], probes[1][key]), key


def test_action_spread():
    assert action_spread(np.array([3, 3, 3])) == (0.0, 1.0)
    entropy, modal = action_spread(np.arange(6).repeat(2))
    assert entropy == pytest.approx(math.log(6)) and modal == pytest.approx(1 / 6)
    assert action_spread(np.zeros(0, np.int64)) == (None, None)


def _generators(learner) -> list:
    return [generator_state(learner.rng), learner.gumbel.get_state(), learner._dropout_state["cpu"],
            torch.get_rng_state()]  # fmt: skip


def test_probing_never_changes_training():
    """Evaluation columns draw nothing from the learner's generators and leave its networks as they were; and a run
    probed at every evaluation trains to the same weights as one never probed."""
    probed = train(TrainSettings("magnet", overrides=STAGE2, **RUN))
    quiet = train(TrainSettings("magnet", overrides={**STAGE2, "probe_games": 0}, **RUN))
    assert "value_corr" in probed.curve.columns and "value_corr" not in quiet.curve.columns
    for k, v in probed.learner.nets.state_dict().items():
        assert torch.equal(v, quiet.learner.nets.state_dict()[k]), k
    learner = probed.learner
    before = _generators(learner)
    weights = {k: v.clone() for k, v in learner.nets.state_dict().items()}
    columns = learner.evaluation_columns(make("random"), evaluation_games(0, 2), 2, play_games, "standard")
    assert columns["value_decisions"] > 0
    after = _generators(learner)
    assert before[0] == after[0]
    assert all(torch.equal(x, y) for x, y in zip(before[1:], after[1:], strict=True))
    assert all(torch.equal(v, learner.nets.state_dict()[k]) for k, v in weights.items())
