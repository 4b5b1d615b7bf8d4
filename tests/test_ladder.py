"""The ladder suite is gated: a learner that fails a rung trains for none of the later ones."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from magnet.suite import group_units, load_suite, run_suite

GATED = """
[suite]
name = "tinyladder"
produces = ["ladder"]
gated = true

[[train]]
agents = ["dqn"]
opponent = "static"
task = "escape"
controls = true
config = {learning_starts = 64, batch_size = 8}

[[train]]
agents = ["dqn"]
opponent = "heuristic"
config = {learning_starts = 64, batch_size = 8}

[[tournament]]
label = "random team, escape"
team_a = "random"
team_b = "static"
task = "escape"

[[tournament]]
label = "always stop"
team_a = "static"
team_b = "heuristic"

[[tournament]]
label = "dodger"
team_a = "dodger"
team_b = "heuristic"

[scale.smoke]
episodes = 4
seeds = 2
eval_games = 8
eval_every = 4
batch_games = 4
"""


def test_a_learner_that_fails_the_first_rung_trains_for_no_later_one(tmp_path):
    (tmp_path / "tinyladder.toml").write_text(GATED)
    suite = load_suite(tmp_path / "tinyladder.toml")
    results = tmp_path / "results"
    run_suite(suite, "smoke", results=results, workers=1, progress=False)
    first, second = (group_units(suite, g, "smoke", results) for g in suite.train)
    assert all((Path(u["out"]) / "curve.parquet").is_file() for u in first)  # runs and controls of rung (a)
    assert not any(Path(u["out"]).exists() for u in second)  # 4 episodes teach nothing: rung (b) never runs
    ladder = pd.read_csv(results / "smoke" / "ladder.csv")
    row = ladder.set_index("agent").loc["dqn"]
    assert row["a"] == False and pd.isna(row["b"]) and row["reached"] == "-"  # noqa: E712 - a stored bool
    assert (
        "| `dqn` | failed | not reached | not reached | not reached | - |"
        in (results / "smoke" / "ladder.md").read_text()
    )
