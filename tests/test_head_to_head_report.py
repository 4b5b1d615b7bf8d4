"""Fig. 3a on real head-to-head runs: both teams' own evaluations against the heuristic team are stored, drawn and
gated (docs/PROTOCOL.md#learning-gate), so a head to head between teams that did not learn is not read."""

from __future__ import annotations

import pandas as pd
import pytest
from conftest import run_suite_file

from magnet.report.figures import team_levels
from magnet.report.gate import heuristic_curves, learning_gate
from magnet.report.paper import write_report
from magnet.report.runs import load_runs

SUITE = """
[suite]
name = "figure-graph-evaluation"
produces = ["figure-graph-evaluation"]

[[train]]
agents = ["magnet-gs"]
opponent = "magnet"
opponent_learns = true
config.graph_batch = 4
config.batch_size = 4
config.warmup_steps = 0
config.graph_update_every = 16
config.ddpg_update_every = 16
config.probe_games = 0

[scale.smoke]
graph_episodes = 2
episodes = 2
seeds = 2
eval_games = 2
eval_every = 2
batch_games = 2
block_episodes = 2
"""


pytestmark = pytest.mark.xdist_group("head-to-head")  # its module-scoped runs made once, on one worker


@pytest.fixture(scope="module")
def head_to_head(tmp_path_factory):
    return run_suite_file(tmp_path_factory.mktemp("h2h"), "figure-graph-evaluation", SUITE)


def test_both_teams_are_evaluated_stored_and_drawn(head_to_head):
    suite, results = head_to_head
    pdf = results / "smoke" / "figure-graph-evaluation.pdf"
    assert open(pdf, "rb").read(5) == b"%PDF-"
    for run in (results / "smoke" / "runs").iterdir():
        curve = pd.read_parquet(run / "curve.parquet")
        assert (curve["rival_games"] == 2).all() and curve["rival_wins"].between(0, 2).all()
    teams = team_levels(load_runs(suite, "smoke", results).curves)
    assert set(zip(teams["agent"], teams["point"], strict=True)) == {
        (a, p) for a in ("magnet-gs", "magnet") for p in ("start", "end")
    }
    assert (teams["games"] == 4).all()  # two runs of 2 games pooled at each point
    assert ((teams["lo"] <= teams["win"]) & (teams["win"] <= teams["hi"])).all()


def test_the_individual_graph_team_is_gated_on_its_own_head_to_head_evaluations(head_to_head):
    suite, results = head_to_head
    runs = load_runs(suite, "smoke", results)
    gate = learning_gate(heuristic_curves(suite, runs), None)
    pairs = set(zip(gate["agent"], gate["opponent"], strict=True))
    assert pairs == {("magnet-gs", "magnet"), ("magnet", "magnet-gs")}
    theirs = gate[gate["agent"] == "magnet"].iloc[0]
    final = runs.curves.loc[runs.curves.groupby("seed")["episodes"].idxmax()]
    assert theirs["wins"] == final["rival_wins"].sum() and theirs["games"] == final["rival_games"].sum()
    text = write_report("smoke", results, [suite]).read_text()
    assert "| figure-graph-evaluation | `magnet` | magnet-gs |" in text
    (claim,) = [line for line in text.splitlines() if line.startswith("| the shared graph beats individual graphs")]
    assert "`magnet (vs magnet-gs)`" in claim and "not testable" in claim  # no levels measured here
