"""The stored runs as the reports read them (`magnet.runs`), and the paper's digitised results beside them."""

from __future__ import annotations

import json
from pathlib import Path

from ..runs import Runs as Runs
from ..runs import final_points as final_points
from ..runs import load_runs as load_runs
from ..suite import Suite, suite_dir

PAPER_RESULTS = Path(__file__).resolve().parent.parent.parent / "results" / "paper" / "paper-results.json"


def paper_results() -> dict:
    return json.loads(PAPER_RESULTS.read_text())


def suite_results(suite: Suite, scale: str, results: Path) -> Path:
    return suite_dir(suite, scale, results)
