"""The training harness: transitions and the dead-agent rule, seats, delegation, evaluation, checkpoints, resume.

The harness is exercised with a small auditing learner that acts randomly
from its own seeded generator and checks, step by step, what the harness
hands it; the learning baselines' own tests train through the same loop.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from magnet.agents import Agent, Learner, make, register
from magnet.agents.random import RandomAgent
from magnet.harness import TRAINING, game_seeds
from magnet.harness.checkpoint import CheckpointError, list_checkpoints
from magnet.harness.play import GameSpec, play_games
from magnet.harness.training import TrainSettings, evaluate_agent, evaluation_games, train


class AuditLearner(Learner):
    """Acts from its own generator; asserts every action completes exactly once and logs the terminals."""

    description = "test learner that audits the harness"
    gamma = 1.0  # undiscounted: every terminal reward is the team's +1 / -1 (the discount: test_dead_agent_rule.py)

    def __init__(self, profile="cpu", seed=0, device="cpu", delegate=None, milestone=None, **_):
        self.milestone = milestone
        self.rounds: list[tuple[int, int]] = []
        self.rng = np.random.default_rng(seed)
        self.delegate = delegate
        self.open = np.zeros((0, 2), dtype=bool)
        self.terminals: list[tuple[int, int, float]] = []  # (episode, seat, reward)
        self.seats_seen: dict[int, tuple[int, int]] = {}
        self.executed: list[np.ndarray] = []

    def start_round(self, first, n):
        self.rounds.append((first, n))

    def milestones(self):
        return [] if self.milestone is None else [self.milestone]

    def behaviour(self):
        return self.delegate

    def act(self, obs, seats, acting, streams):
        if self.open.shape[0] != seats.shape[0]:
            self.open = np.zeros(seats.shape, dtype=bool)
        assert not (self.open & acting).any(), "a seat acted while its previous transition was still open"
        self.open |= acting
        return self.rng.integers(0, 6, size=seats.shape)

    def observe(self, step):
        assert (self.open[step.complete]).all(), "a transition completed that was never opened"
        assert not (step.terminal & ~step.complete).any()
        assert (step.reward[~step.terminal] == 0).all()
        self.open &= ~step.complete
        for g, j in zip(*np.nonzero(step.terminal), strict=True):
            self.terminals.append((int(step.episode[g]), int(step.seats[g, j]), float(step.reward[g, j])))
        for g in np.flatnonzero(step.running):
            self.seats_seen[int(step.episode[g])] = tuple(int(s) for s in step.seats[g])
        self.executed.append(step.actions[step.running].copy())

    def update(self):
        return {}

    def greedy_agent(self):
        return RandomAgent()

    def state_dict(self):
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state):
        self.rng.bit_generator.state = state["rng"]


register("test-audit", AuditLearner)


def test_every_seat_gets_one_terminal_transition_with_the_team_reward():
    result = train(TrainSettings("test-audit", episodes=24, batch_games=8, eval_games=4))
    learner = result.learner
    assert not learner.open.any(), "transitions left open after the run"
    by_episode: dict[int, list[tuple[int, float]]] = {}
    for episode, seat, reward in learner.terminals:
        by_episode.setdefault(episode, []).append((seat, reward))
    assert sorted(by_episode) == list(range(24))
    outcome = {r.episode: r.result for r in result.episodes.itertuples()}
    for episode, entries in by_episode.items():
        assert sorted(s for s, _ in entries) == ([0, 2] if episode % 2 == 0 else [1, 3])
        expected = 1.0 if outcome[episode] == "win" else -1.0
        assert [r for _, r in entries] == [expected, expected]
    assert all(learner.seats_seen[e] == ((0, 2) if e % 2 == 0 else (1, 3)) for e in range(24))


def test_delegated_rounds_play_the_behaviour_agent_game_for_game():
    """With `behaviour() = "heuristic"` the training games are heuristic-vs-heuristic games on the training seeds."""
    result = train(
        TrainSettings("test-audit", episodes=16, batch_games=8, eval_games=2, overrides={"delegate": "heuristic"})
    )
    seeds = game_seeds(0, TRAINING, 0, range(16))
    specs = [GameSpec(i, s, "02" if i % 2 == 0 else "13") for i, s in enumerate(seeds)]
    from baselines.heuristic import HeuristicAgent

    reference = play_games(HeuristicAgent(), HeuristicAgent(), specs, batch_size=5)
    got = result.episodes.sort_values("episode")
    assert list(got["length"]) == [r["length"] for r in reference]
    want = ["win" if r["winner"] == "A" else ("tie" if r["winner"] is None else "loss") for r in reference]
    assert list(got["result"]) == want


def test_rounds_end_at_milestones_and_evaluation_starts_at_eval_start():
    result = train(
        TrainSettings(
            "test-audit",
            episodes=20,
            batch_games=8,
            eval_games=2,
            eval_start=5,
            eval_every=10,
            overrides={"milestone": 13},
        )
    )
    assert result.learner.rounds == [(0, 5), (5, 8), (13, 2), (15, 5)]
    assert list(result.curve["episodes"]) == [5, 15, 20]


def test_head_to_head_both_teams_learn_with_opposite_rewards():
    result = train(
        TrainSettings(
            "test-audit", episodes=16, batch_games=8, eval_games=2, opponent="test-audit", opponent_learns=True
        )
    )
    outcome = {r.episode: r.result for r in result.episodes.itertuples()}
    for learner, win in ((result.learner, "win"), (result.rival, "loss")):
        assert len(learner.terminals) == 32 and not learner.open.any()
        for episode, _seat, reward in learner.terminals:
            assert reward == (1.0 if outcome[episode] == win else -1.0)
    a_seats = {e: s for e, s in result.learner.seats_seen.items()}
    assert all(set(a_seats[e]).isdisjoint(result.rival.seats_seen[e]) for e in range(16))
    assert result.learner.rng.bit_generator.state != result.rival.rng.bit_generator.state


class StillLearner(AuditLearner):
    """An audit learner whose greedy policy always stops: the other team's evaluation must be its own."""

    def greedy_agent(self):
        return make("static")


register("test-still", StillLearner)


def test_head_to_head_evaluates_the_other_team_too_on_the_same_games():
    result = train(
        TrainSettings(
            "test-audit", episodes=8, batch_games=4, eval_games=40, opponent="test-still", opponent_learns=True
        )
    )
    heuristic = make("heuristic")
    mine = evaluate_agent(RandomAgent(), heuristic, 40)
    theirs = evaluate_agent(make("static"), heuristic, 40)
    assert mine["wins"] != theirs["wins"], "pick games that tell the two policies apart"
    for row in result.curve.to_dict("records"):
        assert (row["wins"], row["games"]) == (mine["wins"], 40)
        assert (row["rival_wins"], row["rival_games"]) == (theirs["wins"], 40)
        assert (row["rival_win_lo"], row["rival_win_hi"]) == pytest.approx(theirs["win_ci"])
    alone = train(TrainSettings("test-audit", episodes=8, batch_games=4, eval_games=6))
    assert "rival_wins" not in alone.curve  # a fixed opponent has nothing to evaluate


def test_evaluation_seeds_are_fixed_and_alternate_seats():
    games = evaluation_games(7, 6)
    assert [g.seats_a for g in games] == ["02", "13"] * 3
    assert [g.seed for g in games] == [g.seed for g in evaluation_games(7, 6)]
    assert len({g.seed for g in games}) == 6


def test_curve_has_wilson_intervals_and_is_stored(tmp_path):
    result = train(TrainSettings("test-audit", episodes=16, batch_games=8, eval_games=30), out=tmp_path / "run")
    curve = result.curve
    assert list(curve["episodes"]) == [0, 8, 16]
    assert ((curve["win_lo"] <= curve["win_rate"]) & (curve["win_rate"] <= curve["win_hi"])).all()
    assert (curve["wins"] + curve["ties"] + curve["losses"] == 30).all()
    for name in ("manifest.json", "curve.csv", "curve.parquet", "episodes.parquet"):
        assert (tmp_path / "run" / name).is_file()
    assert [p.name for p in list_checkpoints(tmp_path / "run" / "checkpoints")] == [
        "episode-000000008.pt",
        "episode-000000016.pt",
    ]


def test_resumed_run_equals_the_uninterrupted_run(tmp_path):
    full = train(TrainSettings("test-audit", episodes=24, batch_games=8, eval_games=8), out=tmp_path / "full")
    train(TrainSettings("test-audit", episodes=24, batch_games=8, eval_games=8), out=tmp_path / "cut", stop_after=8)
    resumed = train(
        TrainSettings("test-audit", episodes=24, batch_games=8, eval_games=8), out=tmp_path / "cut", resume=True
    )
    assert resumed.learner.rng.bit_generator.state == full.learner.rng.bit_generator.state
    cols = ["episodes", "wins", "ties", "losses"]
    assert resumed.curve[cols].equals(full.curve[cols])
    assert resumed.episodes.equals(full.episodes)


def test_checkpoint_errors_name_the_file_and_the_mismatch(tmp_path):
    run = tmp_path / "run"
    train(TrainSettings("test-audit", episodes=16, batch_games=8, eval_games=2), out=run)
    with pytest.raises(CheckpointError, match="already has checkpoints"):
        train(TrainSettings("test-audit", episodes=16, batch_games=8, eval_games=2), out=run)
    with pytest.raises(CheckpointError, match=r"episode-000000016\.pt.*seed: checkpoint has 0, this run has 1"):
        train(TrainSettings("test-audit", episodes=32, seed=1, batch_games=8, eval_games=2), out=run, resume=True)
    newest = list_checkpoints(run / "checkpoints")[-1]
    newest.write_bytes(newest.read_bytes()[:100])  # a truncated file
    with pytest.raises(CheckpointError, match=r"episode-000000016\.pt: not a readable checkpoint"):
        train(TrainSettings("test-audit", episodes=32, batch_games=8, eval_games=2), out=run, resume=True)
    assert list_checkpoints(run / "checkpoints")[0].stat().st_size > 1000  # the previous one is intact


def test_train_refuses_a_non_learner_and_bad_settings():
    with pytest.raises(ValueError, match="does not learn"):
        train(TrainSettings("heuristic", episodes=4))
    with pytest.raises(ValueError, match="unknown profile"):
        train(TrainSettings("test-audit", episodes=4, profile="gpu"))
    with pytest.raises(ValueError, match="unknown agent"):
        train(TrainSettings("no-such-agent", episodes=4))


def test_cli_train_reports_unknown_agent():
    out = subprocess.run(
        [sys.executable, "-m", "magnet.cli", "train", "no-such-agent", "--episodes", "2"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 2
    assert "unknown agent 'no-such-agent'" in out.stderr


class _Broken(Agent):
    """A team that cannot act: an evaluation must stop, not score the other team's wins."""

    def act(self, obs, seats, acting, streams):
        raise RuntimeError("no policy")


def test_an_agent_error_in_evaluation_is_raised_not_scored():
    with pytest.raises(RuntimeError, match=r"evaluation game \d+ \(seed \d+\): team B failed: .*no policy"):
        evaluate_agent(make("random"), _Broken(), games=4, batch=4)
