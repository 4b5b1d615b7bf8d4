"""Reports: a suite's tables and figures from its stored runs, and `results/<scale>/REPORT.md` over all suites.

Reports only read what the runs stored (imports point downward: report ->
suite definitions, stats); rerunning a report never retrains anything.
"""

from __future__ import annotations

from pathlib import Path

from ..products import PRODUCTS, Product, maker
from ..suite import RESULTS_DIR, Suite, load_suite
from .inputs import Inputs
from .runs import load_runs


def products() -> dict[str, Product]:
    """The table of products with every row's function: the report modules that make them, loaded (each claims
    its rows with `magnet.products.makes` when imported)."""
    from . import checks, costs, figures, graphvis, ladder, levels, ppo, sweep, tables  # noqa: F401

    return PRODUCTS


def write_products(suite: Suite | str, scale: str, results: Path = RESULTS_DIR) -> dict:
    """Write what the suite produces under results/<scale>/ (tables, figures, checks); the paths written."""
    products()
    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    budget = suite.budget_with_note(scale)
    runs = load_runs(suite, scale, results)
    out = Path(results) / scale
    out.mkdir(parents=True, exist_ok=True)
    inputs = Inputs(suite, runs, budget, scale, out, Path(results))
    written = {product: [str(p) for p in maker(product)(inputs)] for product in suite.produces}
    return {"suite": suite.name, "scale": scale, "written": written, "missing": runs.missing}
