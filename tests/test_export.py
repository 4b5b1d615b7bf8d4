"""The marl-eval export of a suite's runs, and the check of marl-eval's documented raw-data layout
(docs/suites.md#the-marl-eval-export).

The suite here trains real DQN runs (real engine, real torch updates): 2 seeds of 8 episodes against the random
team in two groups, one evaluated every 4 episodes with negative controls, one at the start and the end only, 4
evaluation games a point. marl-eval itself is not installed (it pins an old pandas), so the file is checked
against the schema its README documents, the way its tools read it.
"""

from __future__ import annotations

import copy
import json

import pandas as pd
import pytest

from magnet.cli import main
from magnet.report.export import (
    ABSOLUTE,
    ENVIRONMENT,
    EXPORT_FILE,
    METRICS,
    MarlEvalFormatError,
    check_marl_eval_json,
    marl_eval_data,
)
from magnet.runner import run_suite
from magnet.suite import load_suite, train_units

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SUITE = """
[suite]
name = "tiny-export"
produces = []

[[train]]
label = "dense"
agents = ["dqn"]
opponent = "random"
controls = true
config = {learning_starts = 32, batch_size = 8}

[[train]]
label = "sparse"
agents = ["dqn"]
opponent = "random"
config = {learning_starts = 32, batch_size = 8}
budget.smoke = {eval_every = 8}

[scale.smoke]
episodes = 8
seeds = 2
eval_games = 4
eval_every = 4
batch_games = 4
"""

pytestmark = pytest.mark.xdist_group("export")  # its module-scoped run made once, on one worker


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """The suite run once: (suite file, results folder, the run's output)."""
    root = tmp_path_factory.mktemp("export")
    path = root / "tiny-export.toml"
    path.write_text(SUITE)
    out = run_suite(load_suite(path), "smoke", results=root / "results", workers=1, progress=False)
    return path, root / "results", out


def documented_example() -> dict:
    """The layout of marl-eval's README ("Data Structure for Raw Experiment data"), with two of everything."""

    def step(count: int, value: float) -> dict:
        return {"step_count": count, "return": [value, value + 1.0], "win_rate": [0.5, 0.25]}

    def run(value: float) -> dict:
        return {"step_1": step(0, value), "step_2": step(100, value), ABSOLUTE: {"return": [value] * 20,
                                                                                  "win_rate": [0.5] * 20}}  # fmt: skip

    algorithms = {"algo_1": {"run_1": run(1.0), "run_2": run(2.0)}, "algo_2": {"run_1": run(3.0), "run_2": run(4.0)}}
    return {"env": {"task_1": algorithms, "task_2": copy.deepcopy(algorithms)}}


def test_a_suite_run_writes_its_runs_as_marl_eval_json(stored):
    path, results, out = stored
    target = results / "smoke" / "tiny-export" / EXPORT_FILE
    assert out["written"]["marl-eval"] == [str(target)]
    data = json.loads(target.read_text())
    notes = check_marl_eval_json(data)
    # the two groups were evaluated at 3 and 2 points: one task each, as marl-eval reads a task at one schedule
    assert sorted(data[ENVIRONMENT]) == ["random (2 evaluations)", "random (3 evaluations)"]
    assert sorted(data[ENVIRONMENT]["random (3 evaluations)"]) == ["dqn-dense", "dqn-dense-control"]
    assert sorted(data[ENVIRONMENT]["random (2 evaluations)"]) == ["dqn-sparse"]
    assert notes and "different algorithms" in notes[0]

    suite = load_suite(path)
    units = train_units(suite, "smoke", results)
    assert len(units) == 6
    for unit in units:
        s = unit.settings
        algorithm = f"{s.agent}-{'dense' if s.eval_every == 4 else 'sparse'}{'' if s.learn else '-control'}"
        task = f"random ({3 if s.eval_every == 4 else 2} evaluations)"
        run = data[ENVIRONMENT][task][algorithm][f"RUN_{s.seed}"]
        curve = pd.read_parquet(f"{unit.out}/curve.parquet")
        steps = [k for k in run if k != ABSOLUTE]
        assert steps == [f"STEP_{k}" for k in range(len(curve))] and list(run)[-1] == ABSOLUTE
        assert [run[k]["step_count"] for k in steps] == [int(e) for e in curve["episodes"]]
        for metric in METRICS:
            assert [run[k][metric] for k in steps] == [[float(v)] for v in curve[metric]], (unit.key, metric)
            assert run[ABSOLUTE][metric] == [float(curve[metric].iloc[-1])]


def test_the_export_command_rewrites_the_same_file_from_what_is_stored(stored, tmp_path, monkeypatch, capsys):
    path, results, _ = stored
    target = results / "smoke" / "tiny-export" / EXPORT_FILE
    written = target.read_bytes()
    target.unlink()
    monkeypatch.chdir(results.parent)  # the command reads results/ under the working folder
    assert main(["export", str(path), "--scale", "smoke"]) == 0
    assert target.read_bytes() == written
    assert f"marl-eval: {target.relative_to(results.parent)}" in capsys.readouterr().out

    assert main(["export", str(path), "--scale", "cpu"]) == 2  # the suite has no cpu budget
    assert "cpu" in capsys.readouterr().err
    monkeypatch.chdir(tmp_path)  # no stored run here
    assert main(["export", str(path), "--scale", "smoke"]) == 1
    assert "has no stored run at scale 'smoke'" in capsys.readouterr().err


def test_an_unfinished_run_is_named_not_exported(stored, tmp_path):
    path, results, _ = stored
    suite = load_suite(path)
    unit = next(u for u in train_units(suite, "smoke", results) if u.settings.eval_every == 8 and u.settings.seed == 1)
    curve = pd.read_parquet(f"{unit.out}/curve.parquet")
    try:
        curve.iloc[:1].to_parquet(f"{unit.out}/curve.parquet", index=False)  # as if stopped after its first point
        with pytest.raises(
            MarlEvalFormatError, match=r"pommerman/random: the runs hold different steps .*dqn-sparse/RUN_1 has 1"
        ):
            check_marl_eval_json(marl_eval_data(suite, "smoke", results))
    finally:
        curve.to_parquet(f"{unit.out}/curve.parquet", index=False)


def test_the_documented_layout_passes_and_tasks_that_differ_are_noted():
    data = documented_example()
    assert check_marl_eval_json(data) == []
    del data["env"]["task_2"]["algo_2"]
    assert check_marl_eval_json(data) == [
        "env: the tasks train different algorithms (task_1: 2; task_2: 1; in every task: algo_1)"
    ]


def broken(change) -> dict:
    data = documented_example()
    change(data["env"]["task_1"])
    return data


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t: t["algo_1"]["run_1"].pop(ABSOLUTE), r"env/task_1/algo_1/run_1: no 'absolute_metrics'"),
        (
            lambda t: t["algo_1"]["run_1"].update(
                {
                    ABSOLUTE: t["algo_1"]["run_1"].pop(ABSOLUTE),
                    "step_3": {"step_count": 200, "return": [1.0], "win_rate": [0.5]},
                }
            ),
            r"'absolute_metrics' must be the run's last entry",
        ),  # fmt: skip
        (lambda t: t["algo_1"]["run_1"]["step_1"].update(step_count=0.5), r"step_1: 'step_count' must be an integer"),
        (lambda t: t["algo_1"]["run_1"]["step_1"].pop("step_count"), r"step_1: 'step_count' must be an integer"),
        (lambda t: t["algo_1"]["run_1"]["step_1"].update({"return": 1.0}), r"step_1/return: expected a non-empty list"),
        (lambda t: t["algo_1"]["run_1"]["step_1"].update({"return": []}), r"step_1/return: expected a non-empty list"),
        (lambda t: t["algo_1"]["run_1"]["step_1"].update({"return": [1.0, "2"]}), r"finite number, found '2'"),
        (lambda t: t["algo_1"]["run_1"]["step_1"].update({"return": [float("nan")]}), r"finite number, found nan"),
        (lambda t: t["algo_1"]["run_1"]["step_1"].update({"return": [True]}), r"finite number, found True"),
        (lambda t: t["algo_1"]["run_1"]["step_1"].pop("win_rate"), r"run_1: the steps hold different metrics"),
        (lambda t: t["algo_1"]["run_1"][ABSOLUTE].pop("win_rate"), r"run_1: the steps hold different metrics"),
        (lambda t: t["algo_1"]["run_1"]["step_1"].update({"Return": [1.0]}), r"Return: a metric name must be lower"),
        (lambda t: t["algo_1"]["run_2"].pop("step_2"), r"env/task_1: the runs hold different steps"),
        (lambda t: t["algo_2"].pop("run_2"), r"env/task_1: the algorithms hold different runs"),
        (lambda t: t.update({"algo,3": t.pop("algo_2")}), r"algo,3: an algorithm name must hold no comma"),
        (lambda t: t.update({"Algo_2": t.pop("algo_2")}), r"'Algo_2' must be lower case"),
        (lambda t: t["algo_1"].update({"RUN_1": t["algo_1"]["run_2"]}), r"'RUN_1' and 'run_1' are one name"),
        (lambda t: t["algo_1"]["run_1"].update({"absolute_step": {}}), r"a step's name must not contain 'absolute'"),
        (lambda t: t.update(algo_1=[]), r"env/task_1/algo_1: expected a non-empty object, got list"),
    ],
)
def test_each_break_of_the_layout_is_named(change, message):
    with pytest.raises(MarlEvalFormatError, match=message):
        check_marl_eval_json(broken(change))


def test_data_that_is_not_an_object_of_environments_is_refused():
    for data in (None, [], {}, "pommerman"):
        with pytest.raises(MarlEvalFormatError, match="expected a non-empty object of environments"):
            check_marl_eval_json(data)
