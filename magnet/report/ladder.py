"""The learning ladder: which rung each learner reaches at a budget, the rungs taken in order.

(a) escape: the learning check on the escape task passes and its negative
control fails (`magnet.report.checks`); (b) against the heuristic team, the
pooled final greedy win %'s Wilson lower bound lies above the always-stop
level's upper bound (the reports' learning gate, `magnet.report.gate`);
(c) the same above the dodger level's upper bound; (d) above 50%: the learner
beats the heuristic team. A ladder suite is gated: a group's learners train
only where they passed every earlier group, so a learner that fails a rung
costs nothing more. The levels come from the ladder suite's own fixed matches.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..suite import Budget, Suite, TrainGroup
from .checks import learning_check_frame, verdicts
from .gate import learning_gate
from .levels import level, levels_frame
from .runs import Runs

RUNGS = ("a", "b", "c", "d")
NOT_RUN = "not run"  # a rung the learner may take whose runs have no results yet
RUNG_NAMES = {
    "a": "escape the opening bomb (learning check with negative control)",
    "b": "beat always stop against the heuristic team",
    "c": "beat the dodger level",
    "d": "beat the heuristic team (> 50% wins)",
}


def _heuristic_levels(suite: Suite, runs: Runs) -> pd.DataFrame:
    """The suite's fixed agents against the heuristic team in the reference game (the levels a rung is above)."""
    standard = [m.label for m in suite.tournaments if m.team_b == "heuristic" and m.task == "standard"]
    only = Runs(runs.curves, runs.extra, {k: v for k, v in runs.matches.items() if k in standard}, runs.missing,
                runs.seconds, runs.episodes, runs.controls)  # fmt: skip
    return levels_frame(suite, only)


def group_results(suite: Suite, runs: Runs, group: TrainGroup) -> dict[str, dict]:
    """Per agent of `group`: the rungs it decides ({"a": bool} or {"b", "c", "d": bool}) and its figures."""
    out: dict[str, dict] = {}
    if group.task != "standard":  # rung (a): the learning check on its task (rungs (b)-(d) may have controls too)
        checked = learning_check_frame(suite, runs)
        if checked.empty:
            return out
        for v in verdicts(checked[checked["task"] == group.task]).to_dict("records"):
            if v["agent"] in group.agents:
                out[v["agent"]] = {"rungs": {"a": bool(v["passes"] and v["control_fails"])}, "runs": v["seeds"]}
        return out
    levels = _heuristic_levels(suite, runs)
    curves = runs.curves[runs.curves["agent"].isin(group.agents) & (runs.curves["opponent"] == group.opponent)]
    gate = learning_gate(curves, levels)
    dodger = level(levels, "dodger")
    for r in gate.to_dict("records"):
        if r["passed"] is None or dodger is None:
            continue
        lo = r["win_lo"]
        rungs = {"b": bool(r["passed"]), "c": bool(lo > dodger["win_hi"]), "d": bool(lo > 50)}
        out[r["agent"]] = {"rungs": rungs, "runs": r["runs"], "win": r["win"], "win_lo": lo, "win_hi": r["win_hi"]}
    return out


def passed_group(suite: Suite, runs: Runs, group: TrainGroup) -> set[str]:
    """The agents of `group` that passed its first rung (the one the next group needs)."""
    return {a for a, r in group_results(suite, runs, group).items() if r["rungs"][min(r["rungs"])]}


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


def write_ladder(suite: Suite, runs: Runs, budget: Budget, scale: str, out: Path) -> list[Path]:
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
