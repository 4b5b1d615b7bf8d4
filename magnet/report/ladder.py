"""The learning ladder's table: which rung each learner reaches at a budget, the rungs taken in order.

The rungs are decided in `magnet.rungs`, below the reports, because a gated suite's runner asks the same
question between groups; this module only lays the answers out per learner, with what is not run yet.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..products import makes
from ..rungs import RUNG_NAMES, RUNGS, group_results
from ..suite import Suite
from .inputs import Inputs
from .runs import Runs

NOT_RUN = "not run"  # a rung the learner may take whose runs have no results yet


def ladder_frame(suite: Suite, runs: Runs) -> pd.DataFrame:
    """One row per learner: each rung passed / failed / not reached, the highest rung reached, its runs' seconds."""
    rows: dict[str, dict] = {}
    for group in suite.train:
        waiting = {k.split("-vs-")[0] for k in runs.missing if f"-vs-{group.opponent}-seed" in k}
        for agent, result in group_results(suite, runs, group).items():
            if agent in waiting:  # some of its runs for this rung have no results yet: not graded on the rest
                continue
            row = rows.setdefault(agent, {"agent": agent, **dict.fromkeys(RUNGS)})
            row.update(result["rungs"])
            for key in ("win", "win_lo", "win_hi"):
                if key in result:
                    row[f"heuristic_{key}"] = result[key]
    seconds = {}
    for frame in (runs.curves, runs.controls):
        if not frame.empty:
            for (agent, _seed, _opponent), g in frame.groupby(["agent", "seed", "opponent"]):
                seconds[agent] = seconds.get(agent, 0.0) + float(g["train_seconds"].max())
    names = [a for g in suite.train for a in g.agents]
    unfinished = {u.split("-vs-")[0] for u in runs.missing}  # an interrupted ladder: eligible, but not yet run
    out = []
    for agent in dict.fromkeys(names):
        row = rows.get(agent, {"agent": agent, **dict.fromkeys(RUNGS)})
        reached = "-"
        for rung in RUNGS:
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
    marks = {True: "passed", False: "failed", None: "not reached", NOT_RUN: "not run yet"}
    lines = [
        f"The learning ladder at scale `{scale}` (suite `{suite.name}`; each group's budget and config are in the "
        "suite file): rungs in order, a learner trains for a rung only where it passed the ones before. "
        + " ".join(f"({k}) {v}." for k, v in RUNG_NAMES.items())
        + " Rungs (b)-(d) pool every run's final greedy games against the heuristic team and compare the Wilson 95% "
        "lower bound with the level's upper bound (the levels are the suite's own matches on the same evaluation "
        "games). Seconds: the learner's runs and negative controls, training and evaluations, summed.",
        "",
        "| learner | (a) escape | (b) > always stop | (c) > dodger | (d) > 50% | reached | win % vs heuristic | "
        "seconds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        win = "-"
        if not pd.isna(r.get("heuristic_win", float("nan"))):
            win = f"{r['heuristic_win']:.1f} [{r['heuristic_win_lo']:.1f}, {r['heuristic_win_hi']:.1f}]"
        cells = " | ".join(marks[r[k] if r[k] in (True, False, NOT_RUN) else None] for k in RUNGS)
        lines.append(f"| `{r['agent']}` | {cells} | {r['reached']} | {win} | {r['seconds']:,.0f} |")
    md, csv = out / "ladder.md", out / "ladder.csv"
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(frame.to_csv(index=False))
    return [md, csv]
