"""Suites: files checked before anything runs, units skipped when done, reports and the regression check."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from magnet.harness.checkpoint import list_checkpoints
from magnet.report.regression import compare, update_reference
from magnet.suite import SUITES_DIR, SuiteError, load_suite, run_suite, train_units

TINY = """
[suite]
name = "tiny"
produces = ["learning-check"]

[[train]]
agents = ["dqn"]
opponent = "random"
config = {learning_starts = 64, batch_size = 8}

[[tournament]]
label = "Default"
team_a = "heuristic"
team_b = "heuristic"

[scale.smoke]
episodes = 8
seeds = 1
eval_games = 6
eval_every = 8
batch_games = 4
"""


def write(tmp_path, text, name="tiny.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("eval_games = 6", "eval_gmes = 6"), r"tiny\.toml:19: unknown key 'eval_gmes' in \[scale\.smoke\]"),
        (('agents = ["dqn"]', 'agents = ["dqm"]'), r"tiny\.toml:7: unknown agent 'dqm'"),
        (("eval_every = 8", "eval_every = 80"), r"tiny\.toml:20: eval_every \(80\) is longer than the training budget"),
        (("episodes = 8", "episodes = -1"), r"tiny\.toml:17: episodes must be a positive whole number"),
        (("[scale.smoke]", "[scale.huge]"), r"tiny\.toml:16: unknown scale 'huge'"),
        (('produces = ["learning-check"]', 'produces = ["table2"]'), r"tiny\.toml:4: unknown product 'table2'"),
    ],
)
def test_bad_suite_files_name_file_line_and_key(tmp_path, edit, message):
    with pytest.raises(SuiteError, match=message):
        load_suite(write(tmp_path, TINY.replace(*edit)))


def test_every_shipped_suite_loads():
    names = {p.stem for p in SUITES_DIR.glob("*.toml")}
    assert {"smoke", "demo", "table1", "figure-baselines", "figure-modules", "figure-graph-loss"} <= names
    for path in SUITES_DIR.glob("*.toml"):
        suite = load_suite(path)
        assert suite.scales, path


def test_suite_runs_skips_finished_units_and_checks_against_its_reference(tmp_path):
    suite = load_suite(write(tmp_path, TINY))
    results, reference = tmp_path / "results", tmp_path / "reference"
    out = run_suite(suite, "smoke", results=results, workers=2, progress=False)
    assert out["missing"] == []
    check = pd.read_csv(results / "smoke" / "learning-check.csv")
    assert list(check["agent"]) == ["dqn"] and int(check["games"].iloc[0]) == 6
    unit = train_units(suite, "smoke", results)[0]
    (checkpoint,) = list_checkpoints(tmp_path / unit["out"] / "checkpoints")[-1:]
    stamp = checkpoint.stat().st_mtime_ns
    run_suite(suite, "smoke", results=results, workers=2, progress=False)  # everything is done: nothing reruns
    assert checkpoint.stat().st_mtime_ns == stamp

    update_reference(suite, "smoke", results, reference)
    bad, good = compare(suite, "smoke", results, reference)
    assert bad == [] and len(good) >= 4
    ref_path = reference / "smoke" / "tiny.json"
    ref = json.loads(ref_path.read_text())
    ref["exact"]["match Default"]["wins"] += 1
    ref_path.write_text(json.dumps(ref))
    bad, _ = compare(suite, "smoke", results, reference)
    assert len(bad) == 1 and bad[0].startswith("match Default: expected")
