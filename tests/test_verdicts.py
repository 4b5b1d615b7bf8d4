"""The reports judge only what learned: bootstrap intervals inside [0, 100], the learning gate, gated claims.

Everything is read from real runs: a tiny levels suite (fixed agents against the heuristic team) and a tiny
suite of untrained learners against the heuristic team, both run with the real engine and torch.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import pytest
from conftest import run_suite_file

from magnet.aggregates import INTERVAL_METHOD as AGGREGATE_METHOD
from magnet.report.figures import curve_bands, level_lines
from magnet.report.gate import NO_LEARNING, heuristic_curves, learning_gate, levels_not_measured
from magnet.report.levels import level, read_levels
from magnet.report.paper import write_report
from magnet.report.runs import load_runs
from magnet.stats import RATE_INTERVAL_METHOD, wilson
from magnet.suite import train_units

pytestmark = pytest.mark.xdist_group("verdicts")  # one worker runs the module-scoped runs once, not one per worker

LEVELS = """
[suite]
name = "levels"
produces = ["levels"]

[[tournament]]
label = "static"
team_a = "static"
team_b = "heuristic"

[[tournament]]
label = "dodger"
team_a = "dodger"
team_b = "heuristic"

[[tournament]]
label = "heuristic"
team_a = "heuristic"
team_b = "heuristic"

[scale.smoke]
eval_games = 16
"""

# named as the shipped suite, so REPORT.md reads its claims (Fig. 2a: MAGnet-SA-GS-MG against the baselines)
LEARNERS = """
[suite]
name = "figure-baselines"
produces = ["table1", "figure-baselines", "figure-modules"]

[[train]]
agents = ["magnet-sa-gs-mg"]
opponent = "heuristic"
config = {graph_batch = 4, batch_size = 4, warmup_steps = 0, graph_update_every = 16, ddpg_update_every = 16}

[[train]]
agents = ["dqn"]
opponent = "heuristic"
config = {learning_starts = 64, batch_size = 8}
budget.smoke = {seeds = 2}

[scale.smoke]
graph_episodes = 0
episodes = 2
seeds = 1
eval_games = 4
eval_every = 2
batch_games = 2
"""


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> dict:
    """A results tree holding the levels and the untrained learners' runs at the smoke scale."""
    root = tmp_path_factory.mktemp("verdicts")
    levels, results = run_suite_file(root, "levels", LEVELS)
    learners, _ = run_suite_file(root, "figure-baselines", LEARNERS)
    return {"root": root, "results": results, "levels": levels, "learners": learners}


def _claim_rows(report: Path) -> dict[str, str]:
    rows = {}
    for line in report.read_text().split("## The paper's claims")[1].splitlines():
        if line.startswith("| ") and not line.startswith("| claim"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = line
    return rows


def test_table1_and_curves_list_runs_and_levels_with_intervals_inside_0_100(stored):
    out = stored["results"] / "smoke"
    table = pd.read_csv(out / "table1.csv")
    learners = table[table["kind"] == "learner"].set_index("agent")
    assert set(learners.index) == {"magnet-sa-gs-mg", "dqn"}
    assert ((0 <= learners["lo"]) & (learners["lo"] <= learners["win"]) & (learners["win"] <= learners["hi"])
            & (learners["hi"] <= 100)).all()  # fmt: skip
    runs = load_runs(stored["learners"], "smoke", stored["results"])
    dqn = runs.curves[runs.curves["agent"] == "dqn"]
    last = dqn[dqn["episodes"] == dqn["episodes"].max()].sort_values("seed")
    each = (100 * last["wins"] / last["games"]).to_list()
    assert learners.loc["dqn", "runs"] == ", ".join(f"{v:.1f}" for v in each)
    levels = table[table["kind"] == "level"]
    assert list(levels["agent"]) == ["static", "dodger", "heuristic"] and (levels["paper"].isna()).all()
    md = (out / "table1.md").read_text()
    # the win % interval is the logit t; the bootstrap is only the IQM's, in its own column
    assert RATE_INTERVAL_METHOD in md and "IQM win % [95% bootstrap CI]" in md
    assert "bootstrap" not in md.replace(AGGREGATE_METHOD, "").replace("IQM win % [95% bootstrap CI]", "")
    assert "| level: always stop (static) |" in md and "results/smoke/levels.csv" in md
    for agent in ("magnet-sa-gs-mg", "dqn"):
        bands = curve_bands(runs.curves, agent)
        assert len(bands) == 2 and ((0 <= bands["lo"]) & (bands["hi"] <= 100)).all()


def test_the_figures_draw_the_levels_as_labelled_lines(stored):
    levels = read_levels(stored["results"], "smoke")
    fig, ax = plt.subplots()
    level_lines(ax, levels)
    labels = {line.get_label(): line.get_ydata()[0] for line in ax.get_lines()}
    plt.close(fig)
    assert labels == {
        f"level: always stop (static), {level(levels, 'static')['win']:.1f}%": level(levels, "static")["win"],
        f"level: dodger, heuristic that never bombs (dodger), {level(levels, 'dodger')['win']:.1f}%":
            level(levels, "dodger")["win"],
    }  # fmt: skip


def test_a_filtered_figure_draws_the_filtered_levels_and_the_filtered_heuristic():
    """The stored cpu levels (results/cpu/levels.csv, filtered teams included), drawn for a filtered learner."""
    levels = read_levels(Path(__file__).resolve().parents[1] / "results", "cpu")
    fig, ax = plt.subplots()
    level_lines(ax, levels, filtered=True)
    labels = [line.get_label() for line in ax.get_lines()]
    plt.close(fig)
    names = ["static", "dodger", "filtered:agent=static", "filtered:agent=dodger", "filtered:agent=heuristic"]
    assert [float(label.rpartition(", ")[2].rstrip("%")) for label in labels] == [
        round(level(levels, name)["win"], 1) for name in names
    ]
    assert labels[-1].startswith("level: filtered heuristic (heuristic), ")


def test_untrained_learners_do_not_pass_the_gate_and_their_claims_are_not_testable(stored):
    results = stored["results"]
    levels = read_levels(results, "smoke")
    static = level(levels, "static")
    assert static["games"] == 16 and 0 <= static["win_lo"] <= static["win"] <= static["win_hi"] <= 100
    runs = load_runs(stored["learners"], "smoke", results)
    gate = learning_gate(heuristic_curves(stored["learners"], runs), levels).set_index("agent")
    assert set(gate.index) == {"magnet-sa-gs-mg", "dqn"}
    assert gate.loc["dqn", "runs"] == 2 and gate.loc["dqn", "games"] == 8
    assert (gate["static_hi"] == static["win_hi"]).all()
    assert not gate["passed"].any(), gate  # 2 training episodes learn nothing that beats standing still
    assert (gate["win_lo"] <= gate["static_hi"]).all()

    report = write_report("smoke", results, suites=[stored["levels"], stored["learners"]])
    text = report.read_text()
    assert "## Reference levels" in text and "## Learning gate" in text
    rows = _claim_rows(report)
    beats_dqn = rows["MAGnet-SA-GS-MG beats dqn (final win rate, Fig. 2a)"]
    assert NO_LEARNING in beats_dqn and "static" in beats_dqn and "dodger" in beats_dqn
    assert f"`dqn` {gate.loc['dqn', 'win']:.1f}" in beats_dqn and "`magnet-sa-gs-mg`" in beats_dqn
    assert "not tested" in rows["MAGnet-SA-GS-MG beats maddpg (final win rate, Fig. 2a)"]  # not run


def test_the_report_over_the_shipped_suites_names_what_is_not_run(stored, tmp_path):
    results = tmp_path / "results"
    shutil.copytree(stored["results"], results)
    text = write_report("smoke", results).read_text()  # the shipped suites: their runs are not in this tree
    assert "| table1 | not run at this scale |" in text
    assert "| figure-baselines | cpu |" in text  # its folder is here, its units are missing
    assert "not testable at this budget" not in text  # nothing of the shipped suites was run: "not run"


def test_without_levels_no_learner_claim_is_tested(stored, tmp_path):
    results = tmp_path / "results"
    shutil.copytree(stored["results"], results)
    (results / "smoke" / "levels.csv").unlink()
    runs = load_runs(stored["learners"], "smoke", results)
    gate = learning_gate(heuristic_curves(stored["learners"], runs), None)
    assert gate["passed"].isna().all() and gate["static_hi"].isna().all()
    report = write_report("smoke", results, suites=[stored["learners"]])
    beats_dqn = _claim_rows(report)["MAGnet-SA-GS-MG beats dqn (final win rate, Fig. 2a)"]
    assert levels_not_measured("smoke") in beats_dqn
    assert "make levels SCALE=smoke" in beats_dqn


def _edit_last_point(unit: dict, wins: int) -> None:
    """Rewrite the run's last curve point as `wins` of its games, with the Wilson interval the harness stores."""
    path = Path(unit.out) / "curve.parquet"
    curve = pd.read_parquet(path)
    i = curve["episodes"].idxmax()
    games = int(curve.loc[i, "games"])
    lo, hi = wilson(wins, games)
    losses = games - wins
    curve.loc[i, ["wins", "ties", "losses"]] = [wins, 0, losses]
    curve.loc[i, ["win_rate", "win_lo", "win_hi"]] = [wins / games, lo, hi]
    curve.loc[i, ["tie_rate", "loss_rate"]] = [0.0, losses / games]
    curve.to_parquet(path)


def test_a_claim_between_agents_that_both_pass_is_tested(stored, tmp_path):
    """No learner passes the gate within a test's budget (beating always-stop against the heuristic team takes
    far more than a few episodes), so the stored runs' last curve points are rewritten on disk as high win
    counts; the gate and the claims then read them like any run."""
    results = tmp_path / "results"
    shutil.copytree(stored["results"], results)
    learners = stored["learners"]
    units = {u.key: u for u in train_units(learners, "smoke", results)}
    _edit_last_point(units["magnet-sa-gs-mg-vs-heuristic-seed0"], 4)  # 4 of 4
    claim = "MAGnet-SA-GS-MG beats dqn (final win rate, Fig. 2a)"
    assert NO_LEARNING in _claim_rows(write_report("smoke", results, suites=[learners]))[claim]  # dqn did not
    _edit_last_point(units["dqn-vs-heuristic-seed0"], 4)
    _edit_last_point(units["dqn-vs-heuristic-seed1"], 4)
    levels = read_levels(results, "smoke")
    gate = learning_gate(heuristic_curves(learners, load_runs(learners, "smoke", results)), levels)
    assert gate["passed"].all(), gate
    row = _claim_rows(write_report("smoke", results, suites=[learners]))[claim]
    assert "two-proportion z over games" in row and "not testable" not in row
    assert row.rstrip(" |").endswith(("holds", "does not hold", "undecided at this budget"))
    assert float(row.split("|")[3]) == 0.0 and row.rstrip(" |").endswith("undecided at this budget")
    assert row.split("|")[5].strip() == "0.50 [0.50, 0.50]"  # P(X > Y): every final run won 4 of 4, all ties
