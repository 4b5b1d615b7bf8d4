"""The stage-1 graph-loss check reads each run on its own: two groups of one agent share seeds (the ladder trains
MAGnet on the escape task with no stage 1, then against the heuristic team after one), and a start probe of one
group's games must never be compared with another group's end."""

from __future__ import annotations

import pandas as pd
from conftest import TINY_GRAPH_SCALE, run_suite_file

from magnet.report.runs import load_runs
from magnet.report.tables import graph_loss_check_frame
from magnet.suite import group_units

TWO_GROUPS = (
    """
[suite]
name = "tinygraphcheck"
produces = ["learning-check"]

[[train]]
label = "escape, no stage 1"
agents = ["magnet"]
opponent = "static"
task = "escape"
budget.smoke = {graph_episodes = 0, episodes = 1, eval_every = 1}
config = {graph_batch = 4, graph_update_every = 8, graph_curve_block = 2, probe_games = 2, batch_size = 4}

[[train]]
label = "stage 1 against the random team"
agents = ["magnet"]
opponent = "random"
config = {graph_batch = 4, graph_update_every = 8, graph_curve_block = 2, probe_games = 2, batch_size = 4}
"""
    + TINY_GRAPH_SCALE
)


def test_the_graph_loss_check_compares_a_runs_own_start_and_end(tmp_path):
    suite, results = run_suite_file(tmp_path, "tinygraphcheck", TWO_GROUPS)
    escape, staged = (group_units(suite, g, "smoke", results) for g in suite.train)
    probes = {}
    for unit in escape + staged:
        probe = pd.read_parquet(f"{unit.out}/curve_graph_probe.parquet").sort_values("episodes")
        probes[unit.key] = probe["fixed_graph_loss_per_row"].to_numpy(float)
    for unit in escape:  # no stage 1: its start probe only, on the escape task's own fixed games
        assert len(probes[unit.key]) == 1
    twin = {u.settings.seed: u.key for u in escape}
    for unit in staged:  # the same seed's escape run scores other games: mixing the two would change the start
        assert probes[twin[unit.settings.seed]][0] != probes[unit.key][0]

    frame = graph_loss_check_frame(load_runs(suite, "smoke", results))
    fixed = frame[frame["measure"] == "fixed games"]
    assert list(fixed["group"]) == ["stage 1 against the random team"]  # the escape runs have no end to compare
    row = fixed.iloc[0]
    starts = [probes[u.key][0] for u in staged]
    ends = [probes[u.key][-1] for u in staged]
    assert row["seeds"] == 2
    assert (row["first_min"], row["first_max"]) == (min(starts), max(starts))
    assert (row["last_min"], row["last_max"]) == (min(ends), max(ends))
    assert row["falls"] == (max(ends) < min(starts))
    table = (results / "smoke" / "learning-check.md").read_text()
    assert "| `magnet` | stage 1 against the random team | fixed games | 2 |" in table
