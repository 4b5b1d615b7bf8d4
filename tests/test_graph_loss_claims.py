"""Fig. 3b's claims on real stage-1 runs of the four graph networks: the main effect of each module, read from the
run folders on disk, its interval, power and course, and the report's verdict row (docs/PROTOCOL.md#fig3b)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import TINY_GRAPH_SCALE, run_suite_file

from magnet.report.graphloss import GRAPH_NETWORKS, graph_loss_effects
from magnet.report.paper import write_report
from magnet.report.runs import load_runs
from magnet.stats import contrast

SUITE = (
    """
[suite]
name = "figure-graph-loss"
produces = ["figure-graph-loss"]

[[train]]
agents = ["magnet-sa-gs", "magnet-sa", "magnet-gs", "magnet"]
opponent = "random"
config = {graph_batch = 4, graph_update_every = 8, graph_curve_block = 2, probe_games = 2, batch_size = 4}
"""
    + TINY_GRAPH_SCALE
)


pytestmark = pytest.mark.xdist_group("graph-loss-claims")  # its module-scoped runs made once, on one worker


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return run_suite_file(tmp_path_factory.mktemp("tinyloss"), "figure-graph-loss", SUITE)


def _final_fixed_losses(results) -> dict[str, list[float]]:
    """Per network, each run's last fixed-games loss, straight from the run folders' parquet files."""
    found: dict[str, list[float]] = {a: [] for a in GRAPH_NETWORKS}
    for run in sorted((results / "smoke" / "runs").iterdir()):
        probe = pd.read_parquet(run / "curve_graph_probe.parquet").sort_values("episodes")
        agent = run.name.split("-vs-")[0]
        found[agent].append(float(probe["fixed_graph_loss_per_row"].iloc[-1]))
    return found


def test_each_modules_main_effect_is_the_four_cells_contrast_with_its_power_and_course(tiny):
    suite, results = tiny
    effects = graph_loss_effects(load_runs(suite, "smoke", results))
    assert set(zip(effects["key"], effects["measure"], strict=True)) == {
        (k, m) for k in ("sa", "gs") for m in ("fixed games", "online blocks")
    }
    final = _final_fixed_losses(results)
    assert all(len(v) == 2 for v in final.values())
    for key, without, with_it in (("sa", ["magnet", "magnet-gs"], ["magnet-sa", "magnet-sa-gs"]),
                                  ("gs", ["magnet", "magnet-sa"], ["magnet-gs", "magnet-sa-gs"])):  # fmt: skip
        row = effects[(effects["key"] == key) & (effects["measure"] == "fixed games")].iloc[0]
        want = np.mean([np.mean(final[a]) for a in without]) - np.mean([np.mean(final[a]) for a in with_it])
        assert row["difference"] == pytest.approx(want, rel=1e-9)
        again = contrast([final[a] for a in without + with_it], [0.5, 0.5, -0.5, -0.5])
        assert row["ci"] == pytest.approx(again["ci"]) and row["p"] == pytest.approx(again["p"])
        assert row["at"] == 4 and row["points"] == [0, 2, 4]  # start, middle, end of the 4-episode stage 1
        assert row["along"][-1] == pytest.approx(row["difference"])
        assert 0.0 < row["power"] <= 1.0
        assert pd.isna(row["runs_needed"]) or row["runs_needed"] >= 2  # none: more than a thousand runs
        assert row["relative"] == pytest.approx(row["difference"] / np.mean([np.mean(final[a]) for a in without]))


def test_the_report_gives_both_graph_loss_claims_their_test_interval_and_power(tiny):
    suite, results = tiny
    text = write_report("smoke", results, [suite]).read_text()
    assert "## Fig. 3b: does a module lower the stage-1 graph loss?" in text
    for label in ("self-attention", "graph sharing"):
        (row,) = [line for line in text.splitlines() if line.startswith(f"| {label} lowers the final graph loss")]
        assert "main effect over runs, fixed games loss (n = [2, 2, 2, 2])" in row
        assert row.count("[") >= 2 and "not run" not in row  # the difference's interval is shown
    section = text.split("## Fig. 3b")[1].split("## The paper's claims")[0]
    assert section.count("| fixed games |") == 2 and section.count("| online blocks |") == 2
