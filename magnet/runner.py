"""Running a suite: its units through a backend, the ladder's gate between groups, then what it produces.

This sits above the suite definitions (`magnet.suite`) and the reports
(`magnet.report`): a gated suite reads its finished groups back to decide which
learners go on to the next group (`magnet.rungs`, below the reports), and every
suite ends by writing its products (`magnet.products`, made by the reports) and its runs as marl-eval's JSON
(`magnet.report.export`, docs/suites.md#the-marl-eval-export).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from .harness.backends import Unit, run_units
from .report import write_products
from .report.export import ExportError, MarlEvalFormatError, write_marl_eval
from .rungs import passed_group
from .runs import load_runs
from .suite import (
    RESULTS_DIR,
    Suite,
    graph_game_done,
    graph_game_units,
    group_units,
    load_suite,
    match_done,
    run_graph_game_unit,
    run_match_unit,
    run_training_unit,
    suite_dir,
    tournament_units,
    train_units,
    unit_done,
)
from .workers import DEFAULT_STALL_S


def run_suite(
    suite: Suite | str | Path,
    scale: str = "cpu",
    *,
    workers: int | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    results: Path = RESULTS_DIR,
    progress: bool = True,
    stall_s: float | None = DEFAULT_STALL_S,
) -> dict:
    """Run every unit of the suite that is not finished on disk; then write what the suite produces.

    `stall_s`: the floor of the local workers' watchdog (`magnet.workers.Watchdog`; None: not watched)."""
    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    suite.budget(scale)
    base = suite_dir(suite, scale, results)
    base.mkdir(parents=True, exist_ok=True)

    def run(units: list[dict], matches: list[dict], games: Sequence[dict] = ()) -> None:
        pending = [Unit(u.key, run_training_unit, {"unit": u}) for u in units if not unit_done(u)]
        pending += [Unit(u["key"], run_match_unit, u) for u in matches if not match_done(u)]
        pending += [Unit(u["key"], run_graph_game_unit, u) for u in games if not graph_game_done(u)]
        if pending:
            run_units(pending, backend=backend, workers=workers, ray_address=ray_address, progress=progress,
                      log_dir=base / "logs", stall_s=stall_s)  # fmt: skip

    # the fixed matches first: they take seconds, the rungs are judged against them, and a suite stopped part way
    # (hours of training units) still has the levels its report reads
    run([], tournament_units(suite, scale, results))
    if not suite.gated:
        run(train_units(suite, scale, results), [])
    else:  # one group at a time
        failed: set[str] = set()
        for group in suite.train:
            taking = [a for a in group.agents if group.learner(a) not in failed]  # filtered and not: apart
            run(group_units(suite, group, scale, results, taking), [])
            passed = passed_group(suite, load_runs(suite, scale, results), group)
            failed |= {group.learner(a) for a in taking if a not in passed}
    run([], [], graph_game_units(suite, scale, results))  # Fig. 4's games: played by runs trained above
    out = write_products(suite, scale, results)
    try:
        export = write_marl_eval(suite, scale, results)  # None: the suite trains nothing
    except (ExportError, MarlEvalFormatError) as err:  # the products stand; only the export is left out
        print(f"marl-eval export not written: {err}", file=sys.stderr)
        export = None
    if export is not None:
        out["written"]["marl-eval"] = [str(export.path)]
    return out
