"""Suites: files checked before anything runs, units skipped when done, reports and the regression check."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import textwrap
from pathlib import Path

import pandas as pd
import pytest
import torch

from magnet.harness.checkpoint import list_checkpoints
from magnet.harness.learners import rival_settings
from magnet.harness.seeding import EVALUATION_ROOT, evaluation_seeds
from magnet.harness.training import train
from magnet.products import PRODUCTS, makes
from magnet.provenance import cpu_kind, cpu_model
from magnet.replay import load
from magnet.report import products
from magnet.report.inputs import Inputs
from magnet.report.regression import compare, snapshot, update_reference
from magnet.runner import run_suite
from magnet.runs import load_runs
from magnet.suite import (
    SUITES_DIR,
    SuiteError,
    graph_game_done,
    graph_game_replay,
    graph_game_units,
    load_suite,
    train_units,
)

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


GROUP = """
[[train]]
label = "graph pre-training"
agents = ["magnet"]
opponent = "random"
budget.smoke = {episodes = 0, graph_episodes = 12, seeds = 3}
"""


def test_a_train_group_may_have_budgets_of_its_own(tmp_path):
    suite = load_suite(write(tmp_path, TINY.replace("[[tournament]]", GROUP + "\n[[tournament]]")))
    units = {u.key: u.settings for u in train_units(suite, "smoke", tmp_path)}
    assert units["dqn-vs-random-seed0"].episodes == 8 and "dqn-vs-random-seed1" not in units
    magnet = [u for k, u in units.items() if k.startswith("magnet")]
    assert len(magnet) == 3  # the group's seeds
    # stage 1 alone: no decision episode, 12 graph episodes, the curve from the start of the decision stage
    assert all((s.episodes, s.graph_episodes, s.total_episodes) == (0, 12, 12) for s in magnet)
    assert all(s.evaluation_points() == [12] and s.eval_games == 6 for s in magnet)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("budget.smoke", "budget.cpu"), r"tiny\.toml:\d+: \[\[train\]\] budget\.cpu: the suite has no \[scale\.cpu\]"),
        (("seeds = 3}", "sedes = 3}"), r"unknown key 'sedes' in \[train\.budget\.smoke\]"),
        (
            ("episodes = 0, graph_episodes = 12", "episodes = 0, graph_episodes = 0"),
            r"episodes must be a positive whole number, got 0",
        ),
    ],
)
def test_bad_group_budgets_are_named(tmp_path, edit, message):
    with pytest.raises(SuiteError, match=message):
        load_suite(write(tmp_path, TINY.replace("[[tournament]]", GROUP.replace(*edit) + "\n[[tournament]]")))


SCALED = """
[[train]]
agents = ["magnet"]
opponent = "magnet-gs"
opponent_learns = true
config = {graph_batch = 16}
opponent_config = {graph_batch = 8}
scale_config.smoke = {warmup_steps = 50, graph_batch = 32}
"""


def test_scale_config_overrides_the_group_config_at_that_scale_only(tmp_path):
    text = TINY.replace("[[tournament]]", SCALED + "\n[[tournament]]")
    text += "\n[scale.cpu]\ngraph_episodes = 4\nepisodes = 8\nseeds = 1\neval_games = 6\neval_every = 8\n"
    suite = load_suite(write(tmp_path, text + "batch_games = 4\n"))
    units = {scale: train_units(suite, scale, tmp_path) for scale in ("smoke", "cpu")}
    at = {scale: next(u for u in found if u.settings.agent == "magnet") for scale, found in units.items()}
    smoke, cpu = at["smoke"].settings, at["cpu"].settings
    assert smoke.overrides == smoke.opponent_overrides == {"graph_batch": 32, "warmup_steps": 50}
    assert (cpu.overrides, cpu.opponent_overrides) == ({"graph_batch": 16}, {"graph_batch": 8})
    assert (smoke.graph_episodes, cpu.graph_episodes) == (0, 4)
    assert rival_settings(cpu).graph_episodes == 4  # the learning opponent pre-trains its graph as long
    assert at["smoke"].out != at["cpu"].out
    assert suite.budget_with_note("smoke").note == (
        " Config at this scale: magnet, magnet-gs: warmup_steps = 50, graph_batch = 32."
    )
    assert suite.budget_with_note("cpu").note == ""


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            ("scale_config.smoke", "scale_config.paper"),
            r"tiny\.toml:\d+: \[\[train\]\] scale_config\.paper: the suite has no",
        ),
        (("scale_config.smoke = {", "scale_config = 3 #"), r"scale_config must be a table of scale tables"),
    ],
)
def test_bad_scale_configs_are_named(tmp_path, edit, message):
    with pytest.raises(SuiteError, match=message):
        load_suite(write(tmp_path, TINY.replace("[[tournament]]", SCALED.replace(*edit) + "\n[[tournament]]")))


def test_every_shipped_suite_loads():
    names = {p.stem for p in SUITES_DIR.glob("*.toml")}
    assert {"smoke", "demo", "table1", "figure-baselines", "figure-modules", "figure-graph-loss"} <= names
    for path in SUITES_DIR.glob("*.toml"):
        suite = load_suite(path)
        assert suite.scales, path


# TINY with the learning check's protocol: the escape task, a negative control per run, the random team's level
TINY_CHECK = TINY.replace('opponent = "random"', 'opponent = "static"\ntask = "escape"\ncontrols = true').replace(
    "[[tournament]]",
    '[[tournament]]\nlabel = "random team"\nteam_a = "random"\nteam_b = "static"\ntask = "escape"\n\n[[tournament]]',
    1,
)


def test_suite_runs_skips_finished_units_and_checks_against_its_reference(tmp_path):
    suite = load_suite(write(tmp_path, TINY_CHECK))
    results, reference = tmp_path / "results", tmp_path / "reference"
    out = run_suite(suite, "smoke", results=results, workers=2, progress=False)
    assert out["missing"] == []
    check = pd.read_csv(results / "smoke" / "learning-check.csv")
    assert list(check["agent"]) == ["dqn"] and int(check["trained_games"].iloc[0]) == 6
    assert int(check["random_games"].iloc[0]) == 6 and not check["control_passes"].iloc[0]
    unit = train_units(suite, "smoke", results)[0]
    (checkpoint,) = list_checkpoints(tmp_path / unit.out / "checkpoints")[-1:]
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
    ref["exact"]["match Default"]["wins"] -= 1
    ref["holds"] = {"stage-1 graph loss falls (fixed games), magnet": True}  # a check that held must still hold
    ref_path.write_text(json.dumps(ref))
    bad, _ = compare(suite, "smoke", results, reference)
    assert len(bad) == 1 and bad[0].startswith("stage-1 graph loss falls (fixed games), magnet: missing (reference at")
    # a learned rate far outside the new run's interval: a regression against a reference of this CPU model, only
    # printed against another model's (float rounding differs there from the first update on)
    ref["holds"] = {}
    now = snapshot(suite, "smoke", results)["statistical"]
    trained = next(k for k in now if k.startswith("trained "))
    far = 0 if now[trained]["wins"] / now[trained]["games"] >= 0.5 else now[trained]["games"]
    ref["statistical"][trained] = {"wins": far, "games": now[trained]["games"]}
    ref_path.write_text(json.dumps(ref))
    bad, _ = compare(suite, "smoke", results, reference)
    assert len(bad) == 1 and bad[0].startswith(trained)
    ref["cpu"] = "another CPU model"
    ref_path.write_text(json.dumps(ref))
    bad, good = compare(suite, "smoke", results, reference)
    assert bad == [] and any(g.startswith(trained) and "not compared" in g for g in good)


def test_a_unit_stopped_part_way_is_missing_until_it_finishes(tmp_path):
    """Read as finished, a run stopped at its middle point would stand in a table as a run of half its episodes."""
    suite = load_suite(write(tmp_path, TINY.replace("eval_every = 8", "eval_every = 4")))
    results = tmp_path / "results"
    unit = train_units(suite, "smoke", results)[0]
    train(unit.settings, out=unit.out, stop_after=4)
    runs = load_runs(suite, "smoke", results)
    assert unit.key in runs.missing and runs.curves.empty
    train(unit.settings, out=unit.out, resume=True)
    runs = load_runs(suite, "smoke", results)
    assert unit.key not in runs.missing and sorted(runs.curves["episodes"]) == [0, 4, 8]


COSTS = """
[suite]
name = "tinycosts"
produces = ["costs"]

[[train]]
agents = ["magnet"]
opponent = "random"
config = {graph_batch = 4, batch_size = 4, warmup_steps = 0, graph_update_every = 16, ddpg_update_every = 16}

[scale.smoke]
graph_episodes = 2
episodes = 2
seeds = 1
eval_games = 2
eval_every = 2
batch_games = 2
"""


def test_costs_per_team_step_come_from_the_runs_and_price_the_suites(tmp_path):
    suite = load_suite(write(tmp_path, COSTS, "tinycosts.toml"))
    results = tmp_path / "results"
    run_suite(suite, "smoke", results=results, workers=1, progress=False)
    costs = pd.read_csv(results / "smoke" / "tinycosts-costs.csv")
    (row,) = costs.to_dict("records")
    (unit,) = train_units(suite, "smoke", results)
    episodes = pd.read_parquet(Path(unit.out) / "episodes.parquet")
    assert row["stage1_steps"] + row["stage2_steps"] == episodes["length"].sum()
    assert row["stage1_steps"] > 0 and row["stage2_steps"] > 0 and row["stage1_ms"] > 0 and row["stage2_ms"] > 0
    text = (results / "smoke" / "tinycosts-costs.md").read_text()
    assert "| table1 | cpu |" in text and "| table1 | paper |" in text
    table1 = next(line for line in text.splitlines() if line.startswith("| table1 | cpu |"))
    assert "magnet-sa-gs-mg" in table1  # measured only `magnet`: the others are named as not measured


FIGURES = """
[suite]
name = "tinyfigures"
produces = ["table1", "figure-modules", "figure-baselines", "figure-graph-loss", "figure-graph-vis"]

[[train]]
agents = ["magnet-sa-gs-mg", "magnet-sa-mg"]
opponent = "random"
config = {graph_batch = 4, batch_size = 4, warmup_steps = 0, graph_update_every = 16, ddpg_update_every = 16}
scale_config.smoke = {warmup_steps = 2}

[scale.smoke]
graph_episodes = 2
episodes = 4
seeds = 1
eval_games = 2
eval_every = 2
batch_games = 2
"""


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def test_every_product_is_drawn_from_real_runs_with_its_caption(tmp_path):
    suite = load_suite(write(tmp_path, FIGURES, "tinyfigures.toml"))
    results = tmp_path / "results"
    out = run_suite(suite, "smoke", results=results, workers=1, progress=False)
    assert out["missing"] == []
    written = out["written"]
    for product in ("figure-modules", "figure-baselines", "figure-graph-loss", "figure-graph-vis"):
        png, pdf = (Path(p) for p in written[product])
        assert pdf.read_bytes()[:5] == b"%PDF-", pdf
        width, height = _png_size(png)
        assert width > 0 and height > 0
    # the caption is wrapped to the figure: a 12-inch figure at 120 dpi stays within 1,440 pixels and a margin
    width, _ = _png_size(Path(written["figure-modules"][0]))
    assert width <= 1500, width
    table = (results / "smoke" / "table1.md").read_text()
    assert "Config at this scale" in table and "warmup_steps = 2" in table
    assert "| `magnet-sa-gs-mg` |" in table and "| `magnet-sa-mg` |" in table
    # Fig. 4's games are units of the suite, stored in its folder: evaluation game 0, with a team's shared graph
    # (two rows) and a team's individual graphs (one row each); the figure only reads them
    games = {u["agent"]: u for u in graph_game_units(suite, "smoke", results)}
    assert list(games) == ["magnet-sa-gs-mg", "magnet-sa-mg"]
    stored = {agent: graph_game_replay(unit) for agent, unit in games.items()}
    for agent, rows in (("magnet-sa-gs-mg", {2}), ("magnet-sa-mg", {1})):
        replay = load(stored[agent])
        assert replay.header["game"]["game_seed"] == evaluation_seeds(EVALUATION_ROOT, 1)[0]
        assert {len(g["rows"]) for step in replay.graphs if step for g in step} == rows, agent
    stamps = {agent: path.stat().st_mtime_ns for agent, path in stored.items()}
    run_suite(suite, "smoke", results=results, workers=1, progress=False)  # done: no game is played again
    assert {agent: path.stat().st_mtime_ns for agent, path in stored.items()} == stamps
    meta = Path(games["magnet-sa-mg"]["out"]) / "game.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "checkpoint": "episode-000000001.pt"}))
    assert not graph_game_done(games["magnet-sa-mg"])  # a game an older checkpoint played is played again


def test_every_product_is_made_by_one_function_from_the_inputs_its_row_names():
    """One table of products: the suite checks `produces` against it, and once the report is loaded every row has
    its function, which takes the report's Inputs and reads exactly the fields the row names."""
    fields = {f.name for f in dataclasses.fields(Inputs)}
    table = products()
    assert table is PRODUCTS and "ladder" in table and not table["levels"].listed
    for name, product in table.items():
        assert product.make is not None and product.make.__module__.startswith("magnet.report."), name
        (function,) = ast.parse(textwrap.dedent(inspect.getsource(product.make))).body
        (arg,) = function.args.args
        uses = [n for n in ast.walk(function) if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)]
        read = {n.attr for n in uses if n.value.id == arg.arg}
        assert read == set(product.inputs) and read <= fields, (name, read)
    with pytest.raises(ValueError, match="unknown product 'table2'"):
        makes("table2")
    with pytest.raises(ValueError, match="'table1' is already made by write_table1"):
        makes("table1")(lambda inputs: [])


def test_a_tournament_only_suite_needs_no_training_budget(tmp_path):
    text = '[suite]\nname = "only"\n\n[[tournament]]\nteam_a = "static"\nteam_b = "heuristic"\n'
    suite = load_suite(write(tmp_path, text + "\n[scale.smoke]\neval_games = 5\n", "only.toml"))
    assert suite.train == () and suite.budget("smoke").eval_games == 5 and train_units(suite, "smoke") == []
    assert load_suite("levels").budget("cpu").eval_games == 1000
    with pytest.raises(SuiteError, match=r"\[scale\.smoke\] needs episodes \(the suite has \[\[train\]\] groups\)"):
        load_suite(write(tmp_path, TINY.replace("episodes = 8\n", ""), "tiny.toml"))


def test_the_cpu_kind_names_what_the_float_kernels_depend_on():
    """Two VMs can both say "AMD EPYC" and round differently: the kind adds the vendor's numbers and torch's ISA."""
    kind = cpu_kind()
    assert kind.startswith(cpu_model()) and f"torch {torch.backends.cpu.get_cpu_capability()}" in kind
