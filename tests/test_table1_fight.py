"""Table 1 on the near fight (docs/PROTOCOL.md#table1-fight): each variant gated by rung (f), the learning check
with negative controls, its module claims read on the runs that pass the graph gate and labelled by the task."""

from __future__ import annotations

import dataclasses

import pandas as pd
import pytest

from magnet.model.config import VARIANTS
from magnet.report.gate import FIGHT_NOT_COMPLETE, NO_FIGHT_LEARNING, NOT_COMPLETE, on_task, suite_gates
from magnet.report.inputs import Inputs
from magnet.report.paper import gated_claims, graph_gate_lines
from magnet.report.tables import check_lines, write_table1
from magnet.rungs import learning_check_frame
from magnet.runs import Runs
from magnet.stats import wilson
from magnet.suite import load_suite

SUITE = load_suite("table1-fight")
GROUP = SUITE.train[0]
GAMES = 100


def _point(agent: str, seed: int, episodes: int, wins: int, ok: bool) -> dict:
    lo, hi = wilson(wins, GAMES)
    return {"agent": agent, "opponent": "static", "seed": seed, "episodes": episodes, "wins": wins, "games": GAMES,
            "win_rate": wins / GAMES, "win_lo": lo, "win_hi": hi, "group": GROUP.label, "task": "fight",
            "filtered": False, "graph_event_share": 0.7 if ok else 0.0, "graph_gate": ok,
            "graph_reach_shuffle": 0.2 if ok else 0.0, "graph_flip_shuffle": 0.05}  # fmt: skip


def fight_runs(sa_wins: int = 80, other_wins: int = 50, control_wins: int = 0, random_wins: int = 21) -> Runs:
    """The suite's eight variants, 2 runs each, as stored: an untrained point (no wins) and a final one (variants
    with SA win `sa_wins` of 100, the others `other_wins`), each run's no-update control at `control_wins`, and
    the random team's match on the fight at `random_wins` of 400."""
    curves, controls = [], []
    for agent, (sa, _, _) in VARIANTS.items():
        for seed in (0, 1):
            curves += [_point(agent, seed, 0, 0, False), _point(agent, seed, 192, sa_wins if sa else other_wins, True)]
            controls += [_point(agent, seed, 0, 0, False), _point(agent, seed, 192, control_wins, False)]
    lo, hi = wilson(random_wins, 400)
    random = {"games": 400, "wins": random_wins, "ties": 400 - random_wins, "losses": 0, "mean_length": 40.0,
              "win_rate": random_wins / 400, "win_ci": [lo, hi]}  # fmt: skip
    return Runs(pd.DataFrame(curves), {}, {"random team, fight": random}, [], 0.0, pd.DataFrame(),
                pd.DataFrame(controls))  # fmt: skip


def module_claims(runs: Runs) -> dict[str, dict]:
    claims = gated_claims({"table1-fight": (SUITE, runs)}, "cpu", None)  # no heuristic levels: rung (f) needs none
    return {c["claim"].split(" module")[0].removeprefix("the "): c for c in claims
            if "variants with vs without" in c["claim"] and "table1-fight" in c["claim"]}  # fmt: skip


def test_every_variant_that_learns_to_fight_passes_rung_f_and_the_module_claims_are_tested():
    gates = suite_gates(SUITE, fight_runs(), None).set_index("agent")
    assert set(gates.index) == set(VARIANTS) and (gates["rung"] == "f").all() and gates["passed"].all()
    assert gates.loc["magnet-sa", "games"] == 2 * GAMES and gates.loc["magnet-sa", "per_run"] == [80.0, 80.0]
    claims = module_claims(fight_runs())
    assert set(claims) == {"SA", "GS", "MG"}
    sa = claims["SA"]
    assert "fight task against `static`" in sa["claim"] and "blocked" not in sa, sa
    assert "graph gate" in sa["test"]["test"] and sa["test"]["difference"] == pytest.approx(0.3)
    assert claims["GS"]["test"]["difference"] == pytest.approx(0.0)


@pytest.mark.parametrize(("control_wins", "sa_wins", "other_wins"), [(30, 80, 50), (0, 80, 10)])
def test_a_control_that_passes_or_a_variant_below_the_random_team_blocks_the_claims(control_wins, sa_wins, other_wins):
    """A control at 30 of 100 lies above its untrained point and the random team (21 of 400): something other than
    learning moved the measure. Variants at 10 of 100 do not clear the random team's upper bound."""
    runs = fight_runs(sa_wins, other_wins, control_wins)
    assert not suite_gates(SUITE, runs, None)["passed"].all()
    for claim in module_claims(runs).values():
        assert claim["blocked"] == NO_FIGHT_LEARNING and "random team's upper bound" in claim["shown"]


def test_the_table_is_written_under_its_tasks_name_with_the_gate_and_the_random_level(tmp_path):
    assert on_task("table1", SUITE) == "table1-fight" and on_task("table1", load_suite("table1")) == "table1"
    budget = SUITE.budget_with_note("cpu")
    written = write_table1(Inputs(SUITE, fight_runs(), budget, "cpu", tmp_path, tmp_path))
    assert {p.name for p in written} == {"table1-fight.md", "table1-fight.csv", "table1-fight.tex"}
    frame = pd.read_csv(tmp_path / "table1-fight.csv").set_index("agent")
    assert frame.loc["magnet-sa", "win"] == pytest.approx(80.0) and frame.loc["magnet-sa", "gate"] == "yes"
    assert frame.loc["random", "kind"] == "level" and frame.loc["random", "win"] == pytest.approx(5.2)
    assert frame.loc["magnet", "difference"] != frame.loc["magnet", "difference"]  # NaN: another protocol
    md = (tmp_path / "table1-fight.md").read_text()
    assert "passes rung (f)" in md and "the fight task against `static`" in md and "Partial" not in md
    assert md.count("| `magnet-sa` | fight | static | win |") == 2  # rung (f) per run under the table


def test_the_graph_gate_section_lists_the_fight_runs():
    lines = graph_gate_lines({"table1-fight": (SUITE, fight_runs())})
    rows = [line for line in lines if line.startswith("| table1-fight |")]
    assert len(rows) == len(VARIANTS) and all("2 of 2 |" in row for row in rows)


BASELINES = load_suite("figure-baselines-fight")


def baseline_runs(magnet_wins: int, baseline_wins: int) -> Runs:
    """Fig. 2a's four learners on the near fight, 2 runs each, with controls at 0 and the random team's match."""
    curves, controls = [], []
    for group in BASELINES.train:
        (agent,) = group.agents
        wins = magnet_wins if agent == "magnet-sa-gs-mg" else baseline_wins
        for seed in (0, 1):
            points = [_point(agent, seed, 0, 0, False), _point(agent, seed, 192, wins, agent.startswith("magnet"))]
            curves += [p | {"group": group.label} for p in points]
            controls += [p | {"group": group.label, "wins": 0, "win_lo": 0.0, "win_hi": wilson(0, GAMES)[1]}
                         for p in points]  # fmt: skip
    runs = fight_runs()
    return Runs(pd.DataFrame(curves), {}, runs.matches, [], 0.0, pd.DataFrame(), pd.DataFrame(controls))


def test_fig_2a_on_the_near_fight_is_gated_by_rung_f_and_labelled_by_its_task(tmp_path):
    from magnet.report.figures import figure_baselines

    claims = gated_claims({"figure-baselines-fight": (BASELINES, baseline_runs(80, 40))}, "cpu", None)
    fight = {c["claim"]: c for c in claims if "figure-baselines-fight" in c["claim"]}
    assert len(fight) == 3
    beats_dqn = next(c for name, c in fight.items() if "beats dqn" in name)
    assert "fight task against `static`" in beats_dqn["claim"] and "blocked" not in beats_dqn
    assert beats_dqn["test"]["difference"] == pytest.approx(0.4)
    low = gated_claims({"figure-baselines-fight": (BASELINES, baseline_runs(80, 10))}, "cpu", None)
    assert all(c["blocked"] == NO_FIGHT_LEARNING for c in low if "figure-baselines-fight" in c["claim"])  # below random
    budget = BASELINES.budget_with_note("cpu")
    written = figure_baselines(Inputs(BASELINES, baseline_runs(80, 40), budget, "cpu", tmp_path, tmp_path))
    assert {p.name for p in written} == {"figure-baselines-fight.png", "figure-baselines-fight.pdf"}


def test_a_table_of_a_suite_stopped_part_way_says_what_it_lacks(tmp_path):
    runs = fight_runs()
    runs.missing.extend(["magnet-vs-static-seed2", "magnet-vs-static-seed2-control"])
    write_table1(Inputs(SUITE, runs, SUITE.budget_with_note("cpu"), "cpu", tmp_path, tmp_path))
    md = (tmp_path / "table1-fight.md").read_text()
    assert "Partial: 2 of the suite's units have no results yet (magnet-vs-static-seed2, " in md
    frame = pd.read_csv(tmp_path / "table1-fight.csv").set_index("agent")
    assert frame.loc["magnet", "gate"] == NOT_COMPLETE and frame.loc["magnet-mg", "gate"] == "yes"


def test_a_rung_with_a_run_or_control_still_to_play_is_not_graded():
    """Read as failing, a variant whose third run is still training would block the claims as 'does not learn'."""
    unfinished = fight_runs()
    unfinished.missing.append("magnet-vs-static-seed2")  # as `load_runs` lists a unit stopped part way
    runs = fight_runs()
    c = runs.controls
    no_control = dataclasses.replace(runs, controls=c[(c["agent"] != "magnet-mg") | (c["seed"] != 1)])
    for runs, agent in ((unfinished, "magnet"), (no_control, "magnet-mg")):
        gates = suite_gates(SUITE, runs, None).set_index("agent")
        assert gates.loc[agent, "passed"] is None and gates.drop(index=agent)["passed"].all()
        assert all(claim["blocked"] == FIGHT_NOT_COMPLETE for claim in module_claims(runs).values())
    failed = fight_runs(other_wins=10)  # a finished run below the random team settles the rung: still to play or not
    failed.missing.append("magnet-vs-static-seed2")
    settled = suite_gates(SUITE, failed, None).set_index("agent").loc["magnet", "passed"]
    assert settled is not None and not settled
    lines = check_lines(learning_check_frame(SUITE, no_control))
    assert sum(NOT_COMPLETE in line for line in lines if line.startswith("| `magnet-mg` |")) == 2  # run and learner
    assert all(f"| `{agent}` | fight | 2 | yes | yes |" in lines for agent in VARIANTS if agent != "magnet-mg")


def test_a_run_below_the_random_team_fails_before_its_control_has_played():
    """A control can only fail a run, never pass one: a finished run that does not clear the random team reads "no"
    at once, its row and its variant's gate, while a run above it still waits on its control."""
    runs = fight_runs(sa_wins=80, other_wins=10)  # the variants without SA end below the random team (21 of 400)
    c = runs.controls
    runs = dataclasses.replace(runs, controls=c[~c["agent"].isin(["magnet", "magnet-sa"]) | (c["seed"] != 1)])
    check = learning_check_frame(SUITE, runs).set_index(["agent", "seed"])
    assert not check.loc[("magnet", 1), "complete"] and check.loc[("magnet", 1), "decided"]
    assert not check.loc[("magnet-sa", 1), "decided"]  # 80 of 100 clears the random team: its control decides
    gates = suite_gates(SUITE, runs, None).set_index("agent")
    assert gates.loc["magnet", "passed"] is not None and not gates.loc["magnet", "passed"]
    assert gates.loc["magnet-sa", "passed"] is None
    lines = check_lines(learning_check_frame(SUITE, runs))
    magnet = [line for line in lines if line.startswith("| `magnet` |")]
    assert len(magnet) == 3 and magnet[0].endswith("| no | no |")
    assert magnet[1].endswith("| no | - |")  # seed 1: no control, and "no" all the same
    assert magnet[-1] == "| `magnet` | fight | 2 | no | not complete |"  # the missing control's own verdict waits
    sa = [line for line in lines if line.startswith("| `magnet-sa` |")]
    assert sum(NOT_COMPLETE in line for line in sa) == 2  # the run without its control, and the learner


def _mg_fails(runs: Runs) -> Runs:
    """The variants with MG at 0 of 100 at their final points: below the random team, so they fail rung (f)."""
    curves = runs.curves.copy()
    mg = curves["agent"].map(lambda a: VARIANTS[a].message_generation) & (curves["episodes"] > 0)
    curves.loc[mg, ["wins", "win_rate", "win_lo", "win_hi"]] = [0, 0.0, *wilson(0, GAMES)]
    return dataclasses.replace(runs, curves=curves)


def test_where_some_variants_do_not_learn_each_claim_is_also_read_over_the_pairs_that_both_learn():
    """MG's variants fail: SA and GS are read on the four variants without MG, matched pair by pair; MG has no
    pair and stays blocked. The full rows stay as they were, blocked."""
    claims = gated_claims({"table1-fight": (SUITE, _mg_fails(fight_runs()))}, "cpu", None)
    modules = [c for c in claims if "module raises" in c["claim"] and "table1-fight" in c["claim"]]
    full = [c for c in modules if "variants with vs without" in c["claim"]]
    assert len(full) == 3 and all(c["blocked"] == NO_FIGHT_LEARNING for c in full)
    pairs = {c["switch"]: c for c in modules if "pairs that differ only in" in c["claim"]}
    assert set(pairs) == {"sa", "gs"}  # no MG pair: every variant with MG fails
    sa, gs = pairs["sa"], pairs["gs"]
    assert "`magnet-sa` vs `magnet`, `magnet-sa-gs` vs `magnet-gs`" in sa["claim"] and "blocked" not in sa
    assert {a for _, a, _ in sa["compares"]} == {"magnet", "magnet-gs", "magnet-sa", "magnet-sa-gs"}
    assert sa["test"]["n"] == [4, 4]  # two pairs, 2 runs each
    assert sa["test"]["difference"] == pytest.approx(0.3)  # 80 of 100 against 50
    assert "graph gate" in sa["test"]["test"]
    assert gs["test"]["difference"] == pytest.approx(0.0)  # GS changes nothing between the pairs
    assert "`magnet-gs` vs `magnet`, `magnet-sa-gs` vs `magnet-sa`" in gs["claim"]


def test_pairs_are_read_on_the_variants_that_have_run_and_not_where_every_variant_learns():
    every = gated_claims({"table1-fight": (SUITE, fight_runs())}, "cpu", None)
    assert not any("pairs that differ" in c["claim"] for c in every)  # every variant passes: the full rows are read
    runs = fight_runs()
    keep = ~runs.curves["agent"].isin(["magnet-sa-mg", "magnet-gs-mg", "magnet-sa-gs-mg"])  # not run yet
    partial = dataclasses.replace(runs, curves=runs.curves[keep], controls=runs.controls[
        ~runs.controls["agent"].isin(["magnet-sa-mg", "magnet-gs-mg", "magnet-sa-gs-mg"])])  # fmt: skip
    claims = {c["switch"]: c for c in gated_claims({"table1-fight": (SUITE, partial)}, "cpu", None)
              if "pairs that differ" in c["claim"]}  # fmt: skip
    assert set(claims) == {"sa", "gs", "mg"}
    full = [c for c in gated_claims({"table1-fight": (SUITE, partial)}, "cpu", None)
            if "table1-fight" in c["claim"] and "variants with vs without" in c["claim"]]  # fmt: skip
    assert all(c["blocked"].startswith("not testable: no learning check") and "magnet-sa-mg" in c["blocked"]
               for c in full)  # a variant not run yet leaves the full claim untested, not read on the rest  # fmt: skip
    assert "`magnet-mg` vs `magnet`" in claims["mg"]["claim"] and "magnet-sa-mg" not in claims["mg"]["claim"]
    failing = [c for c in gated_claims({"table1-fight": (SUITE, _mg_fails(partial))}, "cpu", None)
               if "table1-fight" in c["claim"] and "variants with vs without" in c["claim"]]  # fmt: skip
    for c in failing:  # a variant that fails settles the claim; the row still names what has not run
        assert c["blocked"].startswith(f"{NO_FIGHT_LEARNING}; no learning check with negative controls yet for ")
        assert "magnet-gs-mg (vs static), magnet-sa-gs-mg (vs static), magnet-sa-mg (vs static)" in c["blocked"]
    assert claims["mg"]["test"]["n"] == [2, 2]  # one pair, 2 runs a side
