"""The graph gate (docs/PROTOCOL.md#graph-gate): its figures respond to what they measure, an untrained graph fails
it, it does not depend on the batch, every MAGnet run's curve carries it, and the reports gate module claims by it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from torch import nn

from magnet.agents import make
from magnet.harness.evaluation import evaluation_games
from magnet.harness.play import play_games
from magnet.harness.training import TrainSettings, train
from magnet.model.graph import NUM_COLS, self_mask
from magnet.model.graphgate import EVENT_SHARE_MIN, GATE_COLUMNS, REACH_MIN, gate_passed, graph_gate
from magnet.report.gate import graph_gates

torch.set_num_threads(1)
GAMES = evaluation_games(0, 6)  # 6 heuristic-vs-heuristic games: 60 to 100 event entries


class ConstantGraph(nn.Module):
    """A graph network whose W_t is `value` at every entry but the rows' own columns (the gate reads what it makes)."""

    def __init__(self, inner: nn.Module, value: float, shared: bool) -> None:
        super().__init__()
        self.inner, self.value, self.shared = inner, value, shared

    def forward(self, stack: torch.Tensor, w_prev: torch.Tensor) -> torch.Tensor:
        w = torch.full_like(self.inner(stack, w_prev), self.value)
        return w.masked_fill(torch.from_numpy(self_mask(self.shared)), 0.0)


def gate_of(player, batch: int = 6) -> dict:
    return graph_gate(player, make("heuristic"), GAMES, batch, make("heuristic"), play_games)


GATE_GROUP = pytest.mark.xdist_group("graph-gate")  # the tests on one untrained learner: its gate measured once


@pytest.fixture(scope="module")
def untrained():
    learner = make("magnet", seed=0)
    return learner, gate_of(learner.greedy_agent())


@GATE_GROUP
def test_an_untrained_graph_fails_the_gate_on_both_counts(untrained):
    _, g = untrained
    assert set(g) == set(GATE_COLUMNS)
    assert g["graph_gate_events"] >= 20  # the probe games do hold events
    assert abs(g["graph_event_share"]) < 0.05 and g["graph_reach_shuffle"] < REACH_MIN
    assert g["graph_gate"] is False


@GATE_GROUP
def test_the_event_share_reads_the_graph_at_its_event_entries(untrained):
    learner, _ = untrained
    player = learner.greedy_agent()
    player.graph = ConstantGraph(player.graph, 50.0, learner.config.graph_sharing)
    g = gate_of(player)
    kill, powerup = g["graph_event_share_kill"], g["graph_event_share_powerup"]
    assert kill == pytest.approx(0.5) and powerup == pytest.approx(5.0)  # 50 of 100 and 50 of 10
    assert g["graph_event_share"] >= EVENT_SHARE_MIN


@GATE_GROUP
def test_the_reach_grows_with_the_actors_use_of_the_graph(untrained):
    """Scaling the actor's weights on its graph input by 1,000 scales the logits' change with W by about that."""
    learner, base = untrained
    player = learner.greedy_agent()
    first = player.actor.net[0]  # MLPActor: concat(ConvEnc(E_M), g) with g = both graph rows, 2 x 125, last
    with torch.no_grad():
        first.weight[:, -2 * NUM_COLS :] *= 1000.0
    g = gate_of(player)
    assert g["graph_reach_zero"] > 50 * base["graph_reach_zero"]
    assert g["graph_reach_shuffle"] > 50 * base["graph_reach_shuffle"]
    assert g["graph_event_share"] == pytest.approx(base["graph_event_share"])  # the graph itself is unchanged


@GATE_GROUP
def test_the_gate_does_not_depend_on_the_batch(untrained):
    learner, g = untrained
    other = gate_of(learner.greedy_agent(), batch=4)
    assert other["graph_gate_events"] == g["graph_gate_events"]
    for key in GATE_COLUMNS:
        assert other[key] == pytest.approx(g[key], rel=1e-4, abs=1e-9), key


def test_the_verdict_needs_both_the_events_and_the_reach():
    good = {"graph_event_share": EVENT_SHARE_MIN, "graph_reach_shuffle": REACH_MIN}
    assert gate_passed(good)
    assert not gate_passed(good | {"graph_event_share": EVENT_SHARE_MIN * 0.99})
    assert not gate_passed(good | {"graph_reach_shuffle": REACH_MIN * 0.99})
    assert not gate_passed(good | {"graph_event_share": None})  # no event in the probe games: nothing learned shown


def test_every_magnet_run_measures_the_gate_at_each_evaluation(tmp_path):
    small = {"graph_batch": 4, "batch_size": 4, "warmup_steps": 2, "graph_update_every": 16, "ddpg_update_every": 4,
             "probe_games": 2}  # fmt: skip
    settings = TrainSettings("magnet-mg", episodes=2, graph_episodes=1, batch_games=1, eval_games=2, eval_every=2,
                             eval_start=0, opponent="random", overrides=small)  # fmt: skip
    curve = train(settings, out=tmp_path / "run").curve
    assert curve["episodes"].tolist() == [0, 2, 3]
    assert set(GATE_COLUMNS) <= set(curve.columns) and curve["graph_gate"].notna().all()
    assert (curve["graph_gate_events"] >= 0).all()
    stored = pd.read_parquet(tmp_path / "run" / "curve.parquet")
    assert stored["graph_reach_shuffle"].tolist() == curve["graph_reach_shuffle"].tolist()


def test_graph_gates_report_each_runs_last_point_and_old_runs_as_not_measured():
    rows = []
    for seed, (share, reach) in enumerate([(0.3, 0.2), (0.01, 0.0)]):
        for episodes in (0, 10):
            rows.append({"agent": "magnet", "opponent": "heuristic", "seed": seed, "episodes": episodes,
                         "graph_event_share": share * episodes / 10, "graph_reach_shuffle": reach,
                         "graph_flip_shuffle": 0.0,
                         "graph_gate": gate_passed({"graph_event_share": share * episodes / 10,
                                                    "graph_reach_shuffle": reach})})  # fmt: skip
    old = [{"agent": "magnet-gs", "opponent": "heuristic", "seed": 0, "episodes": 10, "graph_gate": np.nan}]
    gates = graph_gates(pd.DataFrame(rows + old)).set_index("agent")
    assert gates.loc["magnet", "passing_seeds"] == [0] and gates.loc["magnet", "passed"] is False
    assert gates.loc["magnet", "event_share"] == pytest.approx([0.3, 0.01])
    assert gates.loc["magnet-gs", "passed"] is None


def table1_runs(passing: dict[str, list[int]], sa_wins: int = 80, other_wins: int = 40):
    """Table 1's eight variants, 2 runs each, as stored curves at their last point; `passing` names each variant's
    seeds whose graph gate passes. Variants with SA win `sa_wins` of 100 games on the seeds that pass, the others
    `other_wins`; runs that fail the gate win 50."""
    from magnet.model.config import VARIANTS
    from magnet.runs import Runs
    from magnet.suite import load_suite

    rows = []
    for agent, (sa, _, _) in VARIANTS.items():
        for seed in (0, 1):
            ok = seed in passing.get(agent, [])
            wins = (sa_wins if sa else other_wins) if ok else 50
            rows.append({"agent": agent, "opponent": "heuristic", "seed": seed, "episodes": 80, "wins": wins,
                         "games": 100, "win_rate": wins / 100, "group": "table1", "task": "standard",
                         "filtered": False, "graph_event_share": 0.5 if ok else 0.0, "graph_gate": ok,
                         "graph_reach_shuffle": 0.5 if ok else 0.0, "graph_flip_shuffle": 0.1})  # fmt: skip
    runs = Runs(pd.DataFrame(rows), {}, {}, [], 0.0, pd.DataFrame(), pd.DataFrame())
    return {"table1": (load_suite("table1"), runs)}


def module_claims(loaded) -> dict[str, dict]:
    from pathlib import Path

    from magnet.report.levels import read_levels
    from magnet.report.paper import gated_claims

    levels = read_levels(Path(__file__).resolve().parent.parent / "results", "cpu")  # the committed levels
    claims = gated_claims(loaded, "cpu", levels)
    return {c["claim"].split(" module")[0].removeprefix("the "): c for c in claims if "module raises" in c["claim"]}


def test_module_claims_are_tested_on_the_runs_that_pass_the_graph_gate():
    from magnet.model.config import VARIANTS

    claims = module_claims(table1_runs({agent: [0] for agent in VARIANTS}))
    sa = claims["SA"]
    assert "blocked" not in sa and "graph gate" in sa["test"]["test"]
    assert sa["test"]["difference"] == pytest.approx(0.4)  # 80% vs 40% on the passing runs; the others' 50% left out
    assert claims["GS"]["test"]["difference"] == pytest.approx(0.0)


def test_a_variant_whose_graph_never_passes_makes_the_module_claims_not_testable():
    from magnet.model.config import VARIANTS
    from magnet.report.gate import GRAPH_NOT_MEASURED, GRAPH_NOT_REACHING

    passing = {agent: [0] for agent in VARIANTS if agent != "magnet"}
    claims = module_claims(table1_runs(passing))
    assert all(c["blocked"].startswith(GRAPH_NOT_REACHING) for c in claims.values())
    assert "7 of 16 runs pass" in claims["SA"]["blocked"] and "none of magnet" in claims["SA"]["blocked"]
    loaded = table1_runs({agent: [0] for agent in VARIANTS})
    loaded["table1"][1].curves["graph_gate"] = np.nan  # runs made before the gate
    assert all(c["blocked"] == GRAPH_NOT_MEASURED for c in module_claims(loaded).values())


def test_the_report_says_what_a_pass_would_cost_where_no_run_passes():
    from magnet.model.config import VARIANTS
    from magnet.report.paper import GRAPH_BUDGET_NOTE, graph_gate_lines

    assert GRAPH_BUDGET_NOTE in graph_gate_lines(table1_runs({}))
    assert GRAPH_BUDGET_NOTE not in graph_gate_lines(table1_runs({"magnet": [1]}))  # one run passes
    loaded = table1_runs({agent: [0] for agent in VARIANTS})
    loaded["table1"][1].curves["graph_gate"] = np.nan  # runs made before the gate: nothing was measured
    assert GRAPH_BUDGET_NOTE not in graph_gate_lines(loaded)
