"""Reports: a suite's tables and figures from its stored runs, and `results/<scale>/REPORT.md` over all suites.

Reports only read what the runs stored (imports point downward: report ->
suite definitions, stats); rerunning a report never retrains anything.
"""

from __future__ import annotations

from pathlib import Path

from ..suite import RESULTS_DIR, Suite, load_suite
from .runs import load_runs


def write_products(suite: Suite | str, scale: str, results: Path = RESULTS_DIR) -> dict:
    """Write what the suite produces under results/<scale>/ (tables, figures, checks); the paths written."""
    from . import checks, costs, figures, graphvis, ladder, levels, ppo, sweep, tables

    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    budget = suite.budget_with_note(scale)
    runs = load_runs(suite, scale, results)
    out = Path(results) / scale
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, list[str]] = {}
    # the costs suite's own file is costs.md; another suite's runs price the suites in <suite>-costs.md
    costs_stem = "costs" if suite.name == "costs" else f"{suite.name}-costs"
    makers = {
        "table1": lambda: tables.write_table1(runs, suite.agents(), budget, scale, out),
        "learning-check": lambda: checks.write_learning_check(suite, runs, budget, scale, out),
        "figure-baselines": lambda: figures.figure_baselines(runs, budget, scale, out),
        "figure-modules": lambda: figures.figure_modules(runs, budget, scale, out),
        "figure-graph-loss": lambda: figures.figure_graph_loss(runs, budget, scale, out),
        "figure-graph-evaluation": lambda: figures.figure_graph_evaluation(runs, budget, scale, out),
        "figure-graph-vis": lambda: graphvis.figure_graph_vis(suite, budget, scale, out, results),
        "costs": lambda: costs.write_costs(runs, scale, out, costs_stem),
        "levels": lambda: levels.write_levels(suite, runs, budget, scale, out),
        "ladder": lambda: ladder.write_ladder(suite, runs, budget, scale, out),
        "figure-ppo": lambda: ppo.figure_ppo(suite, runs, budget, scale, out, Path(results)),
        "update-ratio": lambda: sweep.write_update_ratio(suite, runs, budget, scale, out),
    }
    for product in suite.produces:
        if product in makers:
            written[product] = [str(p) for p in makers[product]()]
        else:
            written[product] = []
    return {"suite": suite.name, "scale": scale, "written": written, "missing": runs.missing}
