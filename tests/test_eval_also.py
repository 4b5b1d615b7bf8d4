"""Evaluation against more teams (`eval_also`) and PPO's annealed learning rate.

Real PPO runs through the harness on the escape task (games of about ten steps). Every evaluation point of a run
with `eval_also` plays the same fixed games against each further team; its `vs_<team>_` columns must be what a
separate evaluation of that point's checkpoint against that team gives.
"""

from __future__ import annotations

import pytest
import torch
from conftest import one_group_suite

from magnet import agents as registry
from magnet.harness.checkpoint import list_checkpoints
from magnet.harness.learners import load_learner
from magnet.harness.settings import column_slug
from magnet.harness.training import TrainSettings, evaluate_agent, train
from magnet.suite import SuiteError, load_suite, run_dir, train_units

RUN = dict(episodes=32, batch_games=8, eval_every=16, eval_games=16, opponent="static", task="escape", seed=5)
ALSO = ("mover", "filtered:agent=random")

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("also") / "run"
    return train(TrainSettings("ppo", **RUN, eval_also=ALSO), out=path), path


def test_each_point_plays_the_same_games_against_each_further_team(run):
    result, path = run
    curve = result.curve
    assert list(curve["episodes"]) == [0, 16, 32]  # the first point is before any update
    found = {int(p.stem.split("-")[-1]): p for p in list_checkpoints(path / "checkpoints")}
    for row in curve.itertuples(index=False):
        point = row._asdict()
        if row.episodes == 0:
            continue  # no checkpoint before the first round; the rows at 16 and 32 are checked against theirs
        learner, _ = load_learner(found[row.episodes])
        for team in ALSO:
            want = evaluate_agent(learner.greedy_agent(), registry.build(team), RUN["eval_games"], task="escape")
            prefix = column_slug(team)
            assert point[f"{prefix}_games"] == RUN["eval_games"]
            assert point[f"{prefix}_wins"] == want["wins"]
            assert point[f"{prefix}_win_rate"] == want["win_rate"]
            assert (point[f"{prefix}_win_lo"], point[f"{prefix}_win_hi"]) == tuple(want["win_ci"])
            assert point[f"{prefix}_bombs_per_agent"] == want["bombs_per_agent"]


def test_the_further_teams_do_not_change_the_run(run):
    result, _ = run
    plain = train(TrainSettings("ppo", **RUN))
    also = [c for c in result.curve.columns if c.startswith("vs_")]
    assert also and not [c for c in plain.curve.columns if c.startswith("vs_")]
    assert result.curve.drop(columns=[*also, "train_seconds", "eval_seconds"]).equals(
        plain.curve.drop(columns=["train_seconds", "eval_seconds"])
    )
    for a, b in zip(result.learner.policy.parameters(), plain.learner.policy.parameters(), strict=True):
        assert torch.equal(a, b)


def test_slugs_name_the_team():
    assert column_slug("filtered:agent=heuristic") == "vs_filtered_agent_heuristic"
    assert column_slug("heuristic") == "vs_heuristic"


@pytest.mark.parametrize(
    ("also", "message"),
    [
        (("heuristc",), r"unknown agent\(s\) in eval_also: 'heuristc'"),
        (("mover", "mover"), "eval_also names a team twice"),
    ],
)
def test_bad_further_teams_are_named(also, message):
    with pytest.raises(ValueError, match=message):
        TrainSettings("ppo", **RUN, eval_also=also).check()


def test_settings_keep_the_further_teams_through_json():
    settings = TrainSettings("ppo", **RUN, eval_also=ALSO)
    again = TrainSettings.from_json(settings.to_json() | {"eval_also": list(ALSO)})
    assert again == settings and again.eval_also == ALSO


SUITE = one_group_suite('agents = ["ppo"]\nopponent = "static"\neval_also = ["filtered:agent=heuristic"]')


def test_a_suite_group_names_its_further_teams(tmp_path):
    path = tmp_path / "also.toml"
    path.write_text(SUITE)
    (unit,) = train_units(load_suite(path), "smoke", tmp_path)
    assert unit.settings.eval_also == ("filtered:agent=heuristic",)
    plain = TrainSettings(**{**unit.settings.to_json(), "eval_also": ()})
    assert run_dir("k", plain, "smoke", tmp_path) != run_dir("k", unit.settings, "smoke", tmp_path)
    path.write_text(SUITE.replace('"filtered:agent=heuristic"', '"heuristc"'))
    with pytest.raises(SuiteError, match="eval_also must be a list of known agents"):
        load_suite(path)


def test_the_annealed_rate_falls_to_zero_and_then_nothing_moves():
    settings = TrainSettings("ppo", **{**RUN, "episodes": 24, "eval_every": 8}, overrides={"lr_anneal_episodes": 16})
    weights = []
    result = train(settings)
    rates = [row["learning_rate"] for row in result.learner.history]
    lr = result.learner.config.learning_rate
    assert rates == pytest.approx([lr, lr / 2, 0.0])  # rounds start at episodes 0, 8 and 16
    for stop in (16, 24):
        weights.append([p.detach().clone() for p in train(settings, stop_after=stop).learner.policy.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*weights, strict=True))  # the update at rate 0 moved nothing
    with pytest.raises(ValueError, match="lr_anneal_episodes must be a whole number"):
        registry.make("ppo", lr_anneal_episodes=-1)
