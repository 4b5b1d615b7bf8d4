"""The update-ratio sweep (docs/PROTOCOL.md#update-ratio): settings told apart by the config they vary, each
point's measure on the fixed games beside its run's training clock, and the settings compared at equal compute."""

from __future__ import annotations

import pandas as pd
import pytest
from conftest import run_suite_file

from magnet.report import write_products
from magnet.report.runs import load_runs
from magnet.report.sweep import summary, sweep_frame, varied

SWEEP = """
[suite]
name = "tiny-sweep"
title = "tiny sweep"
produces = ["update-ratio"]
seed = 0

[[train]]
label = "every 2"
agents = ["dqn"]
opponent = "static"
task = "escape"
config = {learning_starts = 16, train_every = 2}

[[train]]
label = "every 8"
agents = ["dqn"]
opponent = "static"
task = "escape"
config = {learning_starts = 16, train_every = 8}

[scale.smoke]
episodes = 8
seeds = 2
eval_games = 6
eval_every = 4
batch_games = 4
"""


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    return run_suite_file(tmp_path_factory.mktemp("sweep"), "tiny-sweep", SWEEP)


def test_each_run_has_its_points_and_a_clock_that_only_grows(sweep):
    suite, results = sweep
    assert varied(suite) == {"every 2": "train_every = 2", "every 8": "train_every = 8"}
    frame = sweep_frame(suite, load_runs(suite, "smoke", results))
    assert len(frame) == 2 * 2 * 3  # settings x seeds x points (0, 4, 8 episodes)
    for _, run in frame.groupby(["group", "seed"]):
        assert list(run["episodes"]) == [0, 4, 8]
        assert run["core_seconds"].is_monotonic_increasing and (run["core_seconds"] >= 0).all()
        assert (run["games"] == 6).all() and ((run["lo"] <= run["rate"]) & (run["rate"] <= run["hi"])).all()
    # the same fixed games at the first point: before any update both settings play the same untrained policy
    first = frame[frame["episodes"] == 0].sort_values(["seed", "group"])
    assert first.groupby("seed")["count"].nunique().eq(1).all()


def test_settings_are_compared_within_the_cheapest_settings_compute(sweep):
    suite, results = sweep
    frame = sweep_frame(suite, load_runs(suite, "smoke", results))
    table, budget = summary(frame)
    finals = frame.loc[frame.groupby(["group", "seed"])["episodes"].idxmax()]
    assert budget == pytest.approx(finals.groupby("group")["core_seconds"].mean().min())
    assert list(table["setting"]) == ["train_every = 2", "train_every = 8"]
    assert (table["within_episodes"] <= table["episodes"]).all()
    written = write_products(suite, "smoke", results)["written"]["update-ratio"]
    md = next(p for p in written if p.endswith(".md"))
    text = open(md).read()
    assert "| train_every = 2 | 2 | 8 |" in text and "| train_every = 8 | 2 | 8 |" in text
    assert pd.read_csv(next(p for p in written if p.endswith(".csv"))).shape[0] == len(frame)
