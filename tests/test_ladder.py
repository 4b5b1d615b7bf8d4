"""The ladder suite is gated: a learner that fails a rung trains for none of the later ones."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
from conftest import run_suite_file

from magnet.report.ladder import NOT_RUN, ladder_frame
from magnet.report.runs import load_runs
from magnet.suite import group_units

# the levels a ladder judges against: the random team on the escape task, always stop and the dodger
LEVEL_MATCHES = """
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
"""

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

# the level matches

[scale.smoke]
episodes = 4
seeds = 2
eval_games = 8
eval_every = 4
batch_games = 4
""".replace("# the level matches\n", LEVEL_MATCHES)


def test_a_learner_that_fails_the_first_rung_trains_for_no_later_one(tmp_path):
    suite, results = run_suite_file(tmp_path, "tinyladder", GATED, complete=False)
    first, second = (group_units(suite, g, "smoke", results) for g in suite.train)
    assert all((Path(u.out) / "curve.parquet").is_file() for u in first)  # runs and controls of rung (a)
    assert not any(Path(u.out).exists() for u in second)  # 4 episodes teach nothing: rung (b) never runs
    ladder = pd.read_csv(results / "smoke" / "ladder.csv")
    row = ladder.set_index("agent").loc["dqn"]
    assert row["a"] == False and pd.isna(row["b"]) and row["reached"] == "-"  # noqa: E712 - a stored bool
    assert (
        "| `dqn` | failed | - | not reached | not reached | not reached | - | - |"  # the suite has no fight group
        in (results / "smoke" / "ladder.md").read_text()
    )


GRADED = """
[suite]
name = "tinyladder2"
produces = ["ladder"]
gated = true

[[train]]
agents = ["ppo"]
opponent = "static"
task = "escape"
controls = true
budget.smoke = {episodes = 512, eval_every = 512, batch_games = 16}

[[train]]
agents = ["ppo"]
opponent = "heuristic"
controls = true
budget.smoke = {episodes = 32, eval_every = 32, batch_games = 16}

# the level matches

[scale.smoke]
episodes = 32
seeds = 2
eval_games = 100
eval_every = 32
batch_games = 16
""".replace("# the level matches\n", LEVEL_MATCHES)


def test_a_learner_that_passes_the_first_rung_is_graded_on_the_next_with_its_controls(tmp_path):
    """PPO escapes (rung (a), with controls that fail); rung (b), which has negative controls of its own, is
    graded against the levels, not taken for a second learning check; a rung whose runs are gone reads 'not run'."""
    suite, results = run_suite_file(tmp_path, "tinyladder2", GRADED, complete=False)
    second = group_units(suite, suite.train[1], "smoke", results)
    assert len(second) == 4 and all((Path(u.out) / "curve.parquet").is_file() for u in second)
    row = pd.read_csv(results / "smoke" / "ladder.csv").set_index("agent").loc["ppo"]
    assert row["a"] == True and row["b"] in (True, False)  # noqa: E712 - stored bools
    assert not pd.isna(row["heuristic_win"])  # rung (b)'s pooled win rate against the heuristic team
    shutil.rmtree(second[0].out)  # as if the ladder had been stopped before this run
    frame = ladder_frame(suite, load_runs(suite, "smoke", results)).set_index("agent")
    assert frame.loc["ppo", "a"] == True and frame.loc["ppo", "b"] == NOT_RUN  # noqa: E712


FIGHT_LEVELS = """
[[tournament]]
label = "random team, fight"
team_a = "random"
team_b = "static"
task = "fight"

[[tournament]]
label = "filtered random team, fight"
team_a = "filtered:agent=random"
team_b = "static"
task = "fight"

[[tournament]]
label = "always stop"
team_a = "static"
team_b = "heuristic"

[[tournament]]
label = "filtered always stop"
team_a = "filtered:agent=static"
team_b = "heuristic"

[[tournament]]
label = "filtered dodger"
team_a = "filtered:agent=dodger"
team_b = "heuristic"
"""

FILTERED = """
[suite]
name = "tinyladder3"
produces = ["ladder"]
gated = true

[[train]]
label = "fight"
agents = ["ppo"]
opponent = "static"
task = "fight"
controls = true
budget.smoke = {episodes = 16, eval_every = 16, batch_games = 16}

[[train]]
label = "fight + filter"
agents = ["ppo"]
opponent = "static"
task = "fight"
controls = true
config = {action_filter = true}
budget.smoke = {episodes = 1024, eval_every = 1024, batch_games = 16}

[[train]]
label = "heuristic"
agents = ["ppo"]
opponent = "heuristic"
budget.smoke = {episodes = 16, eval_every = 16, batch_games = 16}

[[train]]
label = "heuristic + filter"
agents = ["ppo"]
opponent = "heuristic"
config = {action_filter = true}
budget.smoke = {episodes = 16, eval_every = 16, batch_games = 16}

# the level matches

[scale.smoke]
episodes = 16
seeds = 2
eval_games = 100
eval_every = 16
batch_games = 16
""".replace("# the level matches\n", FIGHT_LEVELS)


def test_the_fight_rung_and_the_filter_are_graded_apart_each_against_its_own_levels(tmp_path):
    """PPO fails the fight in 16 episodes and never trains against the heuristic team; PPO through the filter
    passes it in 1,024 (the filtered random team wins about half of the near fights: the bar it must clear) and is
    graded on rung (b) against the filtered always-stop level, not the unfiltered one."""
    from magnet.rungs import group_results, learning_check_frame, level, levels_frame

    suite, results = run_suite_file(tmp_path, "tinyladder3", FILTERED, complete=False)
    fight, fight_filtered, plain_b, filtered_b = (group_units(suite, g, "smoke", results) for g in suite.train)
    assert not any(Path(u.out).exists() for u in plain_b)  # the unfiltered learner failed (f)
    assert all((Path(u.out) / "curve.parquet").is_file() for u in filtered_b)  # the filtered one passed it
    runs = load_runs(suite, "smoke", results)
    checked = learning_check_frame(suite, runs).set_index(["learner", "seed"])
    levels = levels_frame(suite, runs)
    plain_random = runs.matches["random team, fight"]["win_ci"][1]
    filtered_random = runs.matches["filtered random team, fight"]["win_ci"][1]
    assert (checked.loc["ppo", "random_hi"] == 100 * plain_random).all()
    assert (checked.loc["ppo + filter", "random_hi"] == 100 * filtered_random).all()
    assert checked.loc["ppo + filter", "passes"].all() and not checked.loc["ppo", "passes"].any()
    graded = group_results(suite, runs, suite.train[3])["ppo"]
    assert set(graded["rungs"]) == {"b", "c", "d"}
    assert graded["rungs"]["b"] == (graded["win_lo"] > level(levels, "filtered:agent=static")["win_hi"])
    frame = pd.read_csv(results / "smoke" / "ladder.csv").set_index("agent")
    assert frame.loc["ppo", "f"] == False and frame.loc["ppo + filter", "f"] == True  # noqa: E712 - stored bools
    assert frame.loc["ppo", "reached"] == "-" and pd.isna(frame.loc["ppo", "b"])
    assert "| `ppo + filter` | - | passed |" in (results / "smoke" / "ladder.md").read_text()
    assert frame.loc["ppo + filter", "fight_kills"] > 1.5  # the passing runs kill both opponents in most games
