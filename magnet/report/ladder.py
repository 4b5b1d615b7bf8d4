"""The learning ladder's table: which rung each learner reaches at a budget, the rungs taken in order.

The rungs are decided in `magnet.rungs`, below the reports, because a gated suite's runner asks the same
question between groups; this module only lays the answers out per learner, with what is not run yet.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..products import makes
from ..rungs import RUNG_NAMES, RUNGS, group_results, rungs_of, waiting
from ..suite import Suite
from .inputs import Inputs
from .runs import Runs

NOT_RUN = "not run"  # a rung the learner may take whose runs have no results yet
NO_GROUP = "no group"  # a rung the suite does not train this learner for (e.g. escape, for a filtered learner)


def ladder_frame(suite: Suite, runs: Runs) -> pd.DataFrame:
    """One row per learner: each rung passed / failed / not reached, the highest rung reached, its runs' seconds."""
    rows: dict[str, dict] = {}
    for group in suite.train:
        for agent, result in group_results(suite, runs, group).items():
            if waiting(suite, runs, group, agent):  # runs of this rung lack results: not graded on the rest
                continue
            learner = group.learner(agent)  # filtered and unfiltered: a row each
            row = rows.setdefault(learner, {"agent": learner, **dict.fromkeys(RUNGS)})
            row.update(result["rungs"])
            for key in ("win", "win_lo", "win_hi"):
                if key in result:
                    row[f"heuristic_{key}"] = result[key]
            if "f" in result["rungs"] and "kills" in result:  # how the fight was won or lost
                row["fight_kills"], row["fight_own_bomb_deaths"] = result["kills"], result["own_bomb_deaths"]
    seconds: dict[str, float] = {}
    for frame in (runs.curves, runs.controls):
        if not frame.empty:
            for (agent, _seed, _group, filtered), g in frame.groupby(["agent", "seed", "group", "filtered"]):
                learner = f"{agent} + filter" if filtered else agent
                seconds[learner] = seconds.get(learner, 0.0) + float(g["train_seconds"].max())
    names = [g.learner(a) for g in suite.train for a in g.agents]
    # an interrupted ladder: eligible, but not yet run
    unfinished = {g.learner(a) for g in suite.train for a in g.agents if waiting(suite, runs, g, a)}
    offered: dict[str, set[str]] = {}  # the rungs the suite has a group for, per learner
    for g in suite.train:
        for a in g.agents:
            offered.setdefault(g.learner(a), set()).update(rungs_of(g))
    out = []
    for agent in dict.fromkeys(names):
        row = rows.get(agent, {"agent": agent, **dict.fromkeys(RUNGS)})
        row |= {rung: NO_GROUP for rung in RUNGS if rung not in offered[agent]}
        reached = "-"
        for rung in RUNGS:
            if row[rung] == NO_GROUP:
                continue
            if row.get(rung) is not True:
                if row.get(rung) is None and agent in unfinished:
                    row[rung] = NOT_RUN
                break
            reached = rung
        out.append({**row, "reached": reached, "seconds": round(seconds.get(agent, 0.0), 1)})
    return pd.DataFrame(out)


@makes("ladder")
def write_ladder(inputs: Inputs) -> list[Path]:
    suite, runs, scale, out = inputs.suite, inputs.runs, inputs.scale, inputs.out
    frame = ladder_frame(suite, runs)
    marks = {True: "passed", False: "failed", None: "not reached", NOT_RUN: "not run yet", NO_GROUP: "-"}
    lines = [
        f"The learning ladder at scale `{scale}` (suite `{suite.name}`; each group's budget and config are in the "
        "suite file): rungs in order, a learner trains for a rung only where it passed the ones before. "
        + " ".join(f"({k}) {v}." for k, v in RUNG_NAMES.items())
        + " Rungs (b)-(d) pool every run's final greedy games against the heuristic team and compare the Wilson 95% "
        "lower bound with the level's upper bound (the levels are the suite's own matches on the same evaluation "
        "games). A learner `+ filter` plays through the action filter (a departure from the paper) and is judged "
        "against the filtered levels (the same fixed agents through the same filter): the filtered random team on "
        "(a) and (f), the filtered always-stop and dodger teams on (b) and (c). Seconds: the learner's runs and "
        "negative controls, training and evaluations, summed. Kills per game and own-bomb deaths per agent: the final "
        "greedy evaluations of rung (f), averaged over runs.",
        "",
        "| learner | (a) escape | (f) fight | (b) > always stop | (c) > dodger | (d) > 50% | reached | "
        "fight: kills per game, own-bomb deaths per agent | win % vs heuristic | seconds |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        win = "-"
        if not pd.isna(r.get("heuristic_win", float("nan"))):
            win = f"{r['heuristic_win']:.1f} [{r['heuristic_win_lo']:.1f}, {r['heuristic_win_hi']:.1f}]"
        cells = " | ".join(marks[r[k] if r[k] in (True, False, NOT_RUN, NO_GROUP) else None] for k in RUNGS)
        fight = "-"
        if not pd.isna(r.get("fight_kills", float("nan"))):
            fight = f"{r['fight_kills']:.2f}, {r['fight_own_bomb_deaths']:.2f}"
        lines.append(f"| `{r['agent']}` | {cells} | {r['reached']} | {fight} | {win} | {r['seconds']:,.0f} |")
    md, csv = out / "ladder.md", out / "ladder.csv"
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(frame.to_csv(index=False))
    return [md, csv]
