"""What the reports may judge: intervals over runs, and the learning gate a learner passes before it is compared.

A learner that never beats standing still has learned nothing a win rate can
show: against the heuristic team, always Stop wins whenever the heuristic
agents blow themselves up. So a paper claim that compares learned agents is
tested only for agents that pass rung (b), "beats always-stop": the Wilson
95% lower bound of the agent's pooled final greedy evaluation games (every
run's last curve point, wins / games) lies above the upper bound of the
`static` reference level. Without measured levels the gate is undecided
(None), and so is every claim behind it. The gate itself is `magnet.rungs.learning_gate`
(a gated suite's runner judges rung (b) with it); this module adds what the reports show beside it.

Intervals over runs are logit-scale t intervals (`magnet.stats.rate_over_runs`),
which stay inside [0, 100] where a Student-t interval over three runs need not.
"""

from __future__ import annotations

import pandas as pd

from ..model.config import VARIANTS
from ..rungs import fight_gate
from ..rungs import learning_gate as learning_gate
from ..suite import Suite
from .runs import Runs

LEVEL_LABELS = {
    "static": "always stop (static)",
    "mover": "random mover, never bombs (mover)",
    "random": "random (random)",
    "dodger": "dodger, heuristic that never bombs (dodger)",
    "heuristic": "heuristic (heuristic)",
}
NO_LEARNING = "not testable at this budget: no learning against the heuristic team"
NO_FIGHT_LEARNING = "not testable at this budget: the fight rung's learning check fails (or its control passes)"
NOT_COMPLETE = "not complete"  # a check whose runs, controls or random team are still to play: not graded yet
FIGHT_NOT_COMPLETE = "not testable yet: the fight rung's runs, controls or random team are still to play"


def levels_not_measured(scale: str) -> str:
    return f"not testable: reference levels not measured (make levels SCALE={scale})"


def runs_text(values) -> str:
    """Each run's win %, as the tables list them: "12.0, 15.0, 18.0"."""
    return ", ".join(f"{v:.1f}" for v in values)


def heuristic_curves(suite: Suite, runs: Runs) -> pd.DataFrame:
    """The curve points of the suite's runs whose greedy evaluations were standard games against the heuristic
    team: runs trained against it, and head-to-head runs (both teams learning), which the harness evaluates
    against it, both teams (the other team's rows from `rival_curves`)."""
    if runs.curves.empty:
        return runs.curves
    standard = [g for g in suite.train if g.task == "standard"]

    def rows_of(groups) -> list[bool]:
        pairs = {(a, g.opponent) for g in groups for a in g.agents}
        return [(a, o) in pairs for a, o in zip(runs.curves["agent"], runs.curves["opponent"], strict=True)]

    keep = rows_of(g for g in standard if g.opponent == "heuristic" or g.opponent_learns)
    rivals = rows_of(g for g in standard if g.opponent_learns)
    return pd.concat([runs.curves[keep], rival_curves(runs.curves[rivals])], ignore_index=True)


def suite_gates(suite: Suite, runs: Runs, levels: pd.DataFrame | None) -> pd.DataFrame:
    """The gate each learner of the suite passes before a claim compares it, one row per (agent, opponent,
    filtered): rung (b) where its runs were evaluated against the heuristic team, rung (f) (the learning check with
    negative controls, `magnet.rungs.fight_gate`) where they trained on a fight task."""
    frames = [f for f in (learning_gate(heuristic_curves(suite, runs), levels), fight_gate(suite, runs)) if len(f)]
    return pd.concat(frames, ignore_index=True) if frames else learning_gate(runs.curves.iloc[0:0], levels)


def where_trained(suite: Suite) -> str:
    """The task and opponent of a suite's runs, in words, for a table's caption and the label of a claim."""
    pairs = sorted({(g.task, g.opponent) for g in suite.train})
    return "; ".join(("the standard game" if task == "standard" else f"the {task} task") + f" against `{opponent}`"
                     for task, opponent in pairs)  # fmt: skip


def on_task(product: str, suite: Suite) -> str:
    """The file name of a product made on a suite's runs: the product's own for the paper's protocol (the standard
    game), else with the tasks it names ("table1-fight": Table 1's variants on the near fight), so the two sit side
    by side and a report reads each as its own protocol."""
    tasks = sorted({g.task for g in suite.train} - {"standard"})
    return "-".join([product, *tasks])


def rival_curves(curves: pd.DataFrame) -> pd.DataFrame:
    """Head-to-head runs' curve points seen from the other team: its greedy evaluations against the heuristic team
    on the same games (the harness's rival_* columns), with agent and opponent swapped; none for runs that
    predate them."""
    if curves.empty or "rival_games" not in curves:
        return curves.iloc[0:0]
    found = curves.dropna(subset=["rival_games"])
    return pd.DataFrame({
        "agent": found["opponent"], "opponent": found["agent"], "seed": found["seed"], "episodes": found["episodes"],
        "wins": found["rival_wins"].astype(int), "games": found["rival_games"].astype(int),
        "win_rate": found["rival_win_rate"], "win_lo": found["rival_win_lo"], "win_hi": found["rival_win_hi"],
        "filtered": found["rival_filtered"] if "rival_filtered" in found else False,
    })  # fmt: skip


def gate_row(gate: pd.DataFrame, agent: str, opponent: str = "heuristic") -> dict | None:
    """The gate row of `agent` trained against `opponent`; None when it has no such runs."""
    if gate.empty:
        return None
    rows = gate[(gate["agent"] == agent) & (gate["opponent"] == opponent)]
    return rows.iloc[0].to_dict() if len(rows) else None


GRAPH_NOT_REACHING = "not testable: the graph does not reach the decisions"
GRAPH_NOT_MEASURED = "not testable: the graph gate was not measured in these runs"
# REPORT.md's graph-gate section where measured runs hold and none passes: where the cost of a pass is measured
GRAPH_BUDGET_NOTE = (
    "No MAGnet run here passes the graph gate, so the module claims below are not testable. The gate's figures "
    "at longer stage-1 budgets and with the stage-1 and stage-2 options, and the cost model's estimate of the "
    "budget a pass would need, are in [docs/PROTOCOL.md](../../docs/PROTOCOL.md#graph-gate-budget)."
)


def graph_gates(curves: pd.DataFrame) -> pd.DataFrame:
    """Per (agent, opponent) of MAGnet runs: each run's graph gate at its last curve point (`magnet.model.graphgate`:
    the event entries' share of their targets, the shuffled graphs' logit reach, passed), and the runs that pass.
    Runs from before the gate was measured count as not measured ("passed" None)."""
    if curves.empty or "agent" not in curves:
        return pd.DataFrame()
    rows = []
    magnet = curves[curves["agent"].isin(list(VARIANTS))]
    for (agent, opponent), df in magnet.groupby(["agent", "opponent"], sort=True):
        last = df.loc[df.groupby("seed")["episodes"].idxmax()].sort_values("seed")
        measured = "graph_gate" in last and bool(last["graph_gate"].notna().all())
        rows.append({
            "agent": agent, "opponent": opponent, "runs": len(last),
            "event_share": list(last["graph_event_share"]) if measured else [],
            "reach_shuffle": list(last["graph_reach_shuffle"]) if measured else [],
            "flip_shuffle": list(last["graph_flip_shuffle"]) if measured else [],
            "passing_seeds": [int(s) for s, p in zip(last["seed"], last["graph_gate"], strict=True) if p]
            if measured else [],
            "passed": (bool(last["graph_gate"].all()) if measured else None),
        })  # fmt: skip
    return pd.DataFrame(rows)


def passing_runs(curves: pd.DataFrame, graph: pd.DataFrame) -> pd.DataFrame:
    """The curve rows of the runs whose graph gate passes at their last point (`graph_gates`' passing seeds)."""
    keep = {(r["agent"], r["opponent"], seed) for r in graph.to_dict("records") for seed in r["passing_seeds"]}
    if not keep:
        return curves.iloc[0:0]
    rows = [(a, o, int(s)) in keep for a, o, s in zip(curves["agent"], curves["opponent"], curves["seed"], strict=True)]
    return curves[rows]
