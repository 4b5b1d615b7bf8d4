"""Intervals of a rate over runs stay inside [0, 1]: the logit-scale Student-t of `stats.rate_over_runs`.

The table is built from real runs (untrained DQN teams against the heuristic team, real engine and torch).
"""

from __future__ import annotations

import pandas as pd
import pytest
from conftest import run_suite_file, untrained_dqn_suite

from magnet.aggregates import INTERVAL_METHOD as AGGREGATE_METHOD
from magnet.report.figures import curve_bands, head_to_head_blocks
from magnet.report.runs import load_runs
from magnet.stats import RATE_INTERVAL_METHOD, rate_over_runs, t_interval, wilson


@pytest.mark.parametrize(
    "wins, games",
    [
        ([0, 0, 0], [100] * 3),
        ([100] * 3, [100] * 3),
        ([0, 0, 100], [100] * 3),
        ([0, 5], [5, 5]),
        ([0, 0, 13], [100] * 3),
    ],
)
def test_stays_inside_0_1_and_contains_the_mean_of_the_runs(wins, games):
    ci = rate_over_runs(wins, games)
    low, high = ci["ci"]
    assert 0 <= low <= ci["mean"] <= high <= 1
    assert ci["mean"] == pytest.approx(sum(w / g for w, g in zip(wins, games, strict=True)) / len(wins))
    assert ci["runs"] == [w / g for w, g in zip(wins, games, strict=True)] and ci["n"] == len(wins)


def test_a_t_interval_on_the_rate_scale_would_leave_0_1():
    # the committed cpu Table 1's magnet-sa-gs row (runs at 0, 0 and 13 of 100 wins): Student-t reaches -14%
    assert t_interval([0.0, 0.0, 0.13])["ci"][0] < 0
    assert rate_over_runs([0, 0, 13], [100] * 3)["ci"][0] > 0


def test_the_interval_is_widened_to_contain_the_mean_where_the_back_transform_misses_it():
    # nine runs at 0% and one at 50%: the mean logit maps back far below the mean rate (5%)
    wins, games = [0] * 9 + [50], [100] * 10
    ci = rate_over_runs(wins, games)
    assert ci["mean"] == pytest.approx(0.05) and ci["ci"][1] == ci["mean"] and ci["ci"][0] < ci["mean"]


def test_narrows_with_more_games_and_more_runs():
    def width(ci):
        return ci["ci"][1] - ci["ci"][0]

    # the interval is over runs: more games narrow it as the runs' rates come closer together, which is what
    # more games do for runs of equal skill (binomial spread ~ 1 / sqrt(games)); runs at 10, 15 and 20% stay as wide
    base = rate_over_runs([10, 20, 15], [100] * 3)
    more_games = rate_over_runs([1460, 1540, 1500], [10_000] * 3)
    assert width(rate_over_runs([1000, 2000, 1500], [10_000] * 3)) == pytest.approx(width(base), rel=0.05)
    more_runs = rate_over_runs([10, 20, 15] * 3, [100] * 9)
    assert width(more_games) < width(base) and width(more_runs) < width(base)
    assert width(rate_over_runs([3], [200])) < width(rate_over_runs([3], [20]))


def test_one_run_is_wilson_over_its_games():
    ci = rate_over_runs([3], [20])
    assert ci["ci"] == list(wilson(3, 20)) and ci["mean"] == 0.15 and ci["n"] == 1


def test_counts_are_checked():
    for wins, games in (([], []), ([1], [0]), ([3], [2]), ([-1], [4]), ([1, 2], [4])):
        with pytest.raises(ValueError):
            rate_over_runs(wins, games)


SUITE = untrained_dqn_suite("table1", ["table1"], seeds=2)


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("runs-interval")
    suite, results = run_suite_file(root, "table1", SUITE)
    return {"suite": suite, "results": results, "runs": load_runs(suite, "smoke", results)}


def test_table1_lists_each_run_and_its_logit_t_interval(stored):
    out = stored["results"] / "smoke"
    curves = stored["runs"].curves
    last = curves[curves["episodes"] == curves["episodes"].max()].sort_values("seed")
    assert len(last) == 2
    each = ", ".join(f"{v:.1f}" for v in 100 * last["wins"] / last["games"])
    ci = rate_over_runs(last["wins"], last["games"])
    row = pd.read_csv(out / "table1.csv").set_index("agent").loc["dqn"]
    assert row["runs"] == each and row["interval"] == "logit t, 2 runs"
    assert (row["win"], row["lo"], row["hi"]) == tuple(round(100 * v, 1) for v in (ci["mean"], *ci["ci"]))
    md, tex = (out / "table1.md").read_text(), (out / "table1.tex").read_text()
    assert "| runs (win % each) |" in md and f"| {each} |" in md
    assert "& runs &" in tex and f"& {each} &" in tex
    assert RATE_INTERVAL_METHOD in md and "IQM win % [95% bootstrap CI]" in md
    assert "bootstrap" not in md.replace(AGGREGATE_METHOD, "").replace("IQM win % [95% bootstrap CI]", "")


def test_the_curves_bands_are_the_same_interval(stored):
    curves = stored["runs"].curves
    bands = curve_bands(curves, "dqn")
    for r in bands.itertuples():
        point = curves[curves["episodes"] == r.episodes]
        ci = rate_over_runs(point["wins"], point["games"])
        assert (r.mean, r.lo, r.hi) == pytest.approx(tuple(100 * v for v in (ci["mean"], *ci["ci"])))
        assert 0 <= r.lo <= r.mean <= r.hi <= 100 and r.runs == 2
    blocks = head_to_head_blocks(stored["runs"].episodes, 1)
    assert len(blocks) and ((0 <= blocks["lo"]) & (blocks["lo"] <= blocks["mean"]) & (blocks["hi"] <= 100)).all()
