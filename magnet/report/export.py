"""A suite's training runs as marl-eval's raw-data JSON, and a check of that file against marl-eval's documented schema.

marl-eval (InstaDeep's `id-marl-eval`) aggregates and plots runs from one layout, its README's "raw experiment
data" JSON: `{environment: {task: {algorithm: {run: {step: {"step_count": int, metric: [numbers]}, ...,
"absolute_metrics": {metric: [numbers]}}}}}}`. A suite's export, `results/<scale>/<suite>/marl-eval.json`
(docs/suites.md#the-marl-eval-export), fills it from the stored curves (`magnet.runs.load_runs`):

- environment `pommerman`; task: the [[train]] group's task, or its opponent on the standard game (`heuristic`,
  `escape`, `fight`), split into `<task> (<n> evaluations)` where its algorithms were evaluated at different
  numbers of points;
- algorithm: the agent, with the run key's group tag where two groups train one agent against one opponent
  (`ppo-ppo-action-filter`), and `-control` after a negative control's (the same run with no update);
- run `RUN_<training seed>`; step `STEP_<k>`: the run's k-th evaluation point, its `step_count` the training
  episodes before it, counted from the curve's start (the decision stage's, as the reports count them);
- metrics `win_rate`, `tie_rate`, `loss_rate`, `mean_length`, each a list of one number: the value over the
  point's evaluation games, one value per list as marl-eval's own JSON logger writes (the curve keeps counts, not
  single games); `absolute_metrics`: the last evaluation point's.

The package itself is not installed here (it pins an old pandas), so `check_marl_eval_json` checks the file the way
marl-eval's tools read it (`marl_eval.utils.data_processing_utils`) and its checker (`DiagnoseData`) judges it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from ..harness.store import atomic_write_json
from ..suite import RESULTS_DIR, Suite, TrainGroup, group_tag, load_suite, suite_dir
from .runs import load_runs

ENVIRONMENT = "pommerman"
METRICS = ("win_rate", "tie_rate", "loss_rate", "mean_length")
EXPORT_FILE = "marl-eval.json"
STEP_COUNT, ELAPSED, ABSOLUTE = "step_count", "elapsed_time", "absolute_metrics"


class MarlEvalFormatError(ValueError):
    """Data that marl-eval's tools cannot read; the message lists every place and what is wrong there."""


class ExportError(Exception):
    """A suite whose runs cannot be exported as asked; the message names the runs."""


@dataclass
class MarlEvalExport:
    path: Path
    notes: list[str]  # what marl-eval's checker reports across tasks (see `check_marl_eval_json`)


def export_path(suite: Suite, scale: str, results: Path = RESULTS_DIR) -> Path:
    return suite_dir(suite, scale, results) / EXPORT_FILE


def task_name(task: str, opponent: str) -> str:
    """The marl-eval task of a group: its task, or its opponent on the standard game."""
    return opponent if task == "standard" else task


def algorithm_name(suite: Suite, group: TrainGroup, agent: str, control: bool) -> str:
    """The marl-eval algorithm of `agent`'s runs in `group`: the agent and its run key's group tag."""
    return f"{agent}{group_tag(suite, group, agent)}{'-control' if control else ''}"


def marl_eval_data(suite: Suite, scale: str, results: Path = RESULTS_DIR) -> dict:
    """The suite's stored runs in marl-eval's layout (runs that never started are left out; see the module)."""
    runs = load_runs(suite, scale, results)
    data: dict[str, dict] = {}
    owner: dict[tuple[str, str, str], str] = {}
    for frame, control in ((runs.curves, False), (runs.controls, True)):
        if frame.empty:
            continue
        for (label, agent, opponent, seed), curve in frame.groupby(["group", "agent", "opponent", "seed"], sort=False):
            group = _group(suite, label, agent, opponent)
            task, algorithm, run = task_name(group.task, opponent), algorithm_name(suite, group, agent, control), \
                f"RUN_{int(seed)}"  # fmt: skip
            where = f"group {label!r}, {agent} vs {opponent}, seed {seed}"
            if (task, algorithm, run) in owner:
                raise ExportError(f"suite {suite.name!r}: {where} and {owner[task, algorithm, run]} are both "
                                  f"{ENVIRONMENT}/{task}/{algorithm}/{run}")  # fmt: skip
            owner[task, algorithm, run] = where
            data.setdefault(task, {}).setdefault(algorithm, {})[run] = _run(curve.sort_values("episodes"))
    return {ENVIRONMENT: {name: tasks for task, algorithms in data.items()
                          for name, tasks in _by_schedule(task, algorithms).items()}} if data else {}  # fmt: skip


def _by_schedule(task: str, algorithms: dict) -> dict[str, dict]:
    """One task, or one per schedule where its algorithms differ in evaluation points or in runs
    (`<task> (<n> evaluations)`, `<task> (<k> runs)`, or both): marl-eval's tools read every algorithm of a task at
    the first one's steps and runs. An algorithm whose runs differ in points (a run not finished) stays under
    `task`, for the check to name."""
    points = {algorithm: {len(run) - 1 for run in runs.values()} for algorithm, runs in algorithms.items()}
    seeds = {algorithm: tuple(sorted(runs)) for algorithm, runs in algorithms.items()}
    even = [a for a in algorithms if len(points[a]) == 1]
    split_points = len({next(iter(points[a])) for a in even}) > 1
    split_runs = len({seeds[a] for a in even}) > 1
    if not (split_points or split_runs):
        return {task: algorithms}
    split: dict[str, dict] = {}
    for algorithm, runs in algorithms.items():
        parts = []
        if algorithm in even and split_points:
            parts.append(f"{next(iter(points[algorithm]))} evaluations")
        if algorithm in even and split_runs:
            parts.append(f"{len(runs)} runs" if len({len(seeds[a]) for a in even}) > 1
                         else "runs " + " ".join(r.removeprefix("RUN_") for r in seeds[algorithm]))  # fmt: skip
        split.setdefault(f"{task} ({', '.join(parts)})" if parts else task, {})[algorithm] = runs
    return split


def write_marl_eval(suite: Suite | str, scale: str, results: Path = RESULTS_DIR) -> MarlEvalExport | None:
    """Write the suite's `marl-eval.json` from what is stored, checked first; None for a suite that trains nothing."""
    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    data = marl_eval_data(suite, scale, results)
    if not data:
        return None
    notes = check_marl_eval_json(data)
    path = export_path(suite, scale, results)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, data)
    return MarlEvalExport(path, notes)


def _group(suite: Suite, label: str, agent: str, opponent: str) -> TrainGroup:
    """The [[train]] group a stored curve came from (a label, an agent and an opponent name one group)."""
    return next(g for g in suite.train if g.label == label and agent in g.agents and g.opponent == opponent)


def _run(curve: pd.DataFrame) -> dict:
    points = [row for _, row in curve.iterrows()]
    run: dict[str, Any] = {
        f"STEP_{k}": {STEP_COUNT: int(row["episodes"]), **_metrics(row)} for k, row in enumerate(points)
    }
    run[ABSOLUTE] = _metrics(points[-1])  # last: marl-eval's older tools take a run's last key as its absolute metrics
    return run


def _metrics(row: pd.Series) -> dict[str, list[float]]:
    return {name: [float(row[name])] for name in METRICS}


# -- the check ---------------------------------------------------------------------------------------------------


def check_marl_eval_json(data: Any) -> list[str]:
    """Raise MarlEvalFormatError naming every break of the layout marl-eval's tools read; else return the notes its
    checker (`DiagnoseData`) would print for differences between the tasks of one environment.

    Errors: the nesting, names (strings, lower case as marl-eval looks them up, unique once lower-cased, no comma in
    an algorithm's), every step's integer `step_count`, every metric a non-empty list of finite
    numbers, `absolute_metrics` present, last and holding the steps' metrics, and within each task the same runs for
    every algorithm, the same steps for every run and the same metrics at every step (its per-task tools index
    every algorithm's runs and steps by the first one's). Notes: tasks of one environment with other algorithms,
    run counts, step counts or metrics, which marl-eval's aggregates over tasks need equal (its per-task tools
    do not)."""
    errors: list[str] = []
    if not isinstance(data, dict) or not data:
        raise MarlEvalFormatError("marl-eval data: expected a non-empty object of environments")
    notes: list[str] = []
    for env, tasks in _items(data, "marl-eval data", errors, looked_up=True):
        shapes = {task: _check_task(f"{env}/{task}", algorithms, errors)
                  for task, algorithms in _items(tasks, env, errors, looked_up=True)}  # fmt: skip
        notes += _task_notes(env, shapes)
    if errors:
        raise MarlEvalFormatError("not marl-eval's raw-data layout:\n  " + "\n  ".join(errors))
    return notes


def _items(node: Any, where: str, errors: list[str], looked_up: bool = False) -> list[tuple[str, Any]]:
    """The entries of an object level, after checking its names: strings, unique once lower-cased, and lower case
    where marl-eval looks them up by name (`looked_up`: environments, tasks, algorithms)."""
    if not isinstance(node, dict) or not node:
        errors.append(f"{where}: expected a non-empty object, got {_kind(node)}")
        return []
    seen: dict[str, str] = {}
    for name in node:
        if not isinstance(name, str) or not name:
            errors.append(f"{where}: the name {name!r} is not a non-empty string")
            continue
        if name.lower() in seen:
            errors.append(f"{where}: {name!r} and {seen[name.lower()]!r} are one name once lower-cased")
        elif looked_up and name != name.lower():
            errors.append(f"{where}: {name!r} must be lower case (marl-eval looks it up in lower case)")
        seen[name.lower()] = name
    return [(name, value) for name, value in node.items() if isinstance(name, str) and name]


def _check_task(where: str, algorithms: Any, errors: list[str]) -> tuple:
    """Check one task's algorithms; (its algorithms, run count, step count, metrics) for the notes."""
    runs_of, steps_of, metrics = {}, {}, set()
    for algorithm, runs in _items(algorithms, where, errors, looked_up=True):
        here = f"{where}/{algorithm}"
        if "," in algorithm:
            errors.append(f"{here}: an algorithm name must hold no comma (marl-eval splits names at commas)")
        run_items = _items(runs, here, errors)
        runs_of[algorithm] = sorted(name for name, _ in run_items)
        for run, steps in run_items:
            found = _check_run(f"{here}/{run}", steps, errors)
            if found is not None:
                steps_of[f"{here}/{run}"], step_metrics = found
                metrics |= step_metrics
    if len({tuple(r) for r in runs_of.values()}) > 1:
        errors.append(f"{where}: the algorithms hold different runs ("
                      + "; ".join(f"{a}: {', '.join(r)}" for a, r in runs_of.items()) + ")")  # fmt: skip
    if len({tuple(s) for s in steps_of.values()}) > 1:
        first, keys = next(iter(steps_of.items()))
        odd = [f"{run} has {len(s)} ({s[0]}..{s[-1]})" for run, s in steps_of.items() if s != keys]
        errors.append(f"{where}: the runs hold different steps ({first} has {len(keys)}; {'; '.join(odd)})")
    run_counts = {len(r) for r in runs_of.values()}
    step_counts = {len(s) for s in steps_of.values()}
    return tuple(sorted(runs_of)), run_counts, step_counts, frozenset(metrics)


def _check_run(where: str, steps: Any, errors: list[str]) -> tuple[list[str], set[str]] | None:
    """Check one run; (its step names in order, its metric names), or None where it is not an object."""
    items = _items(steps, where, errors)
    if not items:
        return None
    names = [name for name, _ in items]
    if ABSOLUTE not in names:
        errors.append(f"{where}: no {ABSOLUTE!r} (the final evaluation's metrics)")
    elif names[-1] != ABSOLUTE:
        errors.append(f"{where}: {ABSOLUTE!r} must be the run's last entry")
    step_names = [n for n in names if n != ABSOLUTE]
    if not step_names:
        errors.append(f"{where}: no evaluation step")
    metric_sets = []
    for name, step in items:
        here = f"{where}/{name}"
        if name != ABSOLUTE and "absolute" in name.lower():
            errors.append(f"{here}: a step's name must not contain 'absolute' (marl-eval reads it as the absolute "
                          "metrics)")  # fmt: skip
        if not isinstance(step, dict) or not step:
            errors.append(f"{here}: expected a non-empty object of metrics, got {_kind(step)}")
            continue
        if name != ABSOLUTE:
            count = step.get(STEP_COUNT)
            if not isinstance(count, int) or isinstance(count, bool):
                errors.append(f"{here}: {STEP_COUNT!r} must be an integer, got {_kind(count)}")
            if ELAPSED in step and not _is_number(step[ELAPSED]):
                errors.append(f"{here}: {ELAPSED!r} must be a number, got {_kind(step[ELAPSED])}")
        elif STEP_COUNT in step:
            errors.append(f"{here}: {STEP_COUNT!r} belongs to the steps, not to {ABSOLUTE!r}")
        metric_names = [m for m in step if m not in (STEP_COUNT, ELAPSED)]
        if not metric_names:
            errors.append(f"{here}: no metric")
        for metric in metric_names:
            _check_metric(f"{here}/{metric}", metric, step[metric], errors)
        metric_sets.append((here, frozenset(metric_names)))
    if metric_sets and len({m for _, m in metric_sets}) > 1:
        first, keys = metric_sets[0]
        odd = [f"{here} has {sorted(m)}" for here, m in metric_sets if m != keys]
        errors.append(f"{where}: the steps hold different metrics ({first} has {sorted(keys)}; {'; '.join(odd)})")
    return step_names, set().union(*(m for _, m in metric_sets)) if metric_sets else set()


def _check_metric(where: str, name: str, values: Any, errors: list[str]) -> None:
    if name != name.lower():
        errors.append(f"{where}: a metric name must be lower case (marl-eval looks metrics up in lower case)")
    if STEP_COUNT in name:
        errors.append(f"{where}: a metric name must not contain {STEP_COUNT!r} (marl-eval skips it as a count)")
    if not isinstance(values, list) or not values:
        errors.append(f"{where}: expected a non-empty list of numbers, got {_kind(values)}")
    elif not all(_is_number(v) and math.isfinite(v) for v in values):
        bad = next(v for v in values if not (_is_number(v) and math.isfinite(v)))
        errors.append(f"{where}: every value must be a finite number, found {bad!r}")


def _task_notes(env: str, shapes: dict[str, tuple]) -> list[str]:
    """What `DiagnoseData.check_data` reports for `env`: tasks that differ in algorithms, runs, steps or metrics."""
    if len(shapes) < 2:
        return []
    notes = []
    algorithms = {task: shape[0] for task, shape in shapes.items()}
    if len(set(algorithms.values())) > 1:
        shared = sorted(set.intersection(*(set(a) for a in algorithms.values())))
        counts = "; ".join(f"{task}: {len(names)}" for task, names in algorithms.items())
        notes.append(
            f"{env}: the tasks train different algorithms ({counts}; in every task: {', '.join(shared) or 'none'})"
        )
    for index, what in ((1, "runs per algorithm"), (2, "steps per run")):
        if len(set().union(*(shape[index] for shape in shapes.values()))) > 1:
            notes.append(f"{env}: the tasks differ in {what} ("
                         + "; ".join(f"{t}: {', '.join(map(str, sorted(s[index])))}" for t, s in shapes.items())
                         + ")")  # fmt: skip
    if len({shape[3] for shape in shapes.values()}) > 1:
        notes.append(f"{env}: the tasks hold different metrics")
    return notes


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _kind(value: Any) -> str:
    """A value as an error shows it: its type and the start of its repr."""
    return f"{type(value).__name__} {value!r:.40}"
