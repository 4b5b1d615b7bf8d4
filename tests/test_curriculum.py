"""The curriculum over fixed teams: promotion at evaluation points, records, the threshold, resume, bad names.

Real PPO runs through the harness on the escape task (games of about ten steps). Against `static` the greedy
untrained team wins 14 of 16 evaluation games and after one round 16 of 16, so a threshold of 90% promotes at
the second evaluation point, not the first.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest
import torch

from magnet.harness.checkpoint import list_checkpoints, load_checkpoint
from magnet.harness.training import TIMING_COLUMNS, TrainSettings, train

RUN = dict(episodes=48, batch_games=16, eval_every=16, eval_games=16, task="escape", seed=3, eval_opponent="static",
           curriculum=("static", "mover"), promote_at=0.9)  # fmt: skip


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The run straight through, the same run stopped at its checkpoint at 16 and resumed, and one that never
    promotes."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    full = train(TrainSettings("ppo", **RUN))
    path = tmp_path_factory.mktemp("curriculum") / "run"
    train(TrainSettings("ppo", **RUN), out=path, stop_after=16)
    resumed = train(TrainSettings("ppo", **RUN), out=path, resume=True)
    never = train(TrainSettings("ppo", **{**RUN, "episodes": 32, "promote_at": 1.01}))
    torch.set_num_threads(threads)
    return full, resumed, never, path


def test_promotion_follows_the_evaluation_that_passed(runs):
    full, _, _, _ = runs
    curve, episodes = full.curve, full.episodes
    assert list(dict.fromkeys(episodes["opponent"])) == ["static", "mover"]  # both stages, in order
    for row in curve.itertuples():  # the stage each round trained against is the one the evaluation before left
        played = episodes[(episodes["episode"] >= row.episodes) & (episodes["episode"] < row.episodes + 16)]
        want = "mover" if row.stage + row.promoted == 1 else "static"
        assert (played["opponent"] == want).all()
        assert row.promoted == (row.stage == 0 and row.stage_win_rate > 0.9)
    assert list(curve["stage"]) == [0, 0, 1, 1] and list(curve["promoted"]) == [False, True, False, False]
    assert list(curve["stage_opponent"]) == ["static", "static", "mover", "mover"]
    # while the stage is the evaluation opponent the two win rates are the same games; against mover they differ
    assert (curve["stage_win_rate"][:2] == curve["win_rate"][:2]).all()
    assert (curve["stage_win_rate"][2:] < curve["win_rate"][2:]).all()
    assert (
        (curve["stage_win_lo"] <= curve["stage_win_rate"]) & (curve["stage_win_rate"] <= curve["stage_win_hi"])
    ).all()


def test_a_threshold_above_one_never_promotes(runs):
    full, _, never, _ = runs
    assert (never.episodes["opponent"] == "static").all()
    assert (never.curve["stage"] == 0).all() and not never.curve["promoted"].any()
    assert never.curve["stage_win_rate"].max() == 1.0  # won every game, still not promoted
    assert never.episodes.head(16).equals(full.episodes.head(16))  # the same run until the promotion


def test_resume_across_a_promotion_is_the_uninterrupted_run(runs):
    full, resumed, _, path = runs
    assert load_checkpoint(list_checkpoints(path / "checkpoints")[0])["curriculum_stage"] == 1  # taken at 16
    for net in ("policy", "critic"):
        for a, b in zip(getattr(full.learner, net).parameters(), getattr(resumed.learner, net).parameters(),
                        strict=True):  # fmt: skip
            assert torch.equal(a, b)
    assert resumed.learner.history == full.learner.history
    assert resumed.episodes.equals(full.episodes)
    assert pd.read_parquet(path / "episodes.parquet").equals(full.episodes)
    assert resumed.curve.drop(columns=TIMING_COLUMNS).equals(full.curve.drop(columns=TIMING_COLUMNS))
    settings = json.loads((path / "manifest.json").read_text())["settings"]
    assert settings["curriculum"] == ["static", "mover"] and settings["promote_at"] == 0.9


def test_unknown_agents_in_the_curriculum_are_refused_by_name():
    with pytest.raises(ValueError, match=r"unknown agent\(s\) in the curriculum: 'nobody', 'ghost'"):
        train(TrainSettings("ppo", episodes=4, curriculum=("static", "nobody", "mover", "ghost")))
    out = subprocess.run(
        [sys.executable, "-m", "magnet.cli", "train", "ppo", "--episodes", "2", "--curriculum", "static,nobody"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 2 and "unknown agent(s) in the curriculum: 'nobody'" in out.stderr
