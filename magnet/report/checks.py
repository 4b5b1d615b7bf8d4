"""The learning check, one protocol for every learner: does its update learn, on games where learning shows?

Per run, on the same fixed evaluation games: the trained greedy policy
against the untrained greedy policy (the run's first curve point), the
uniformly random team (a fixed match-up of the suite on the same task and
opponent) and the negative control (the same run with no update at all). A run
passes when the trained policy's Wilson 95% lower bound lies above the upper
bounds of all three; a learner passes when every run passes and it has at
least two. A control must fail the same test (against the untrained policy and
the random team): a control that passes means something other than learning
moved the measure. The measure is the task's (`magnet.harness.tasks.MEASURES`:
both agents alive on the escape task, the win in the reference game).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..harness.tasks import MEASURES
from ..suite import Budget, Suite, TrainGroup
from .runs import Runs
from .tables import graph_loss_check_frame, graph_loss_lines

MIN_SEEDS = 2
RANDOM_TEAM = "random"
COMPARED = ("untrained", "trained", "random", "control")
COLUMNS = [
    *("agent", "opponent", "task", "measure", "seed", "episodes"),
    *(f"{name}_{k}" for name in COMPARED for k in ("count", "games", "rate", "lo", "hi")),
    *("passes", "control_passes"),
]


def _point(row: pd.Series, measure: str) -> dict:
    """(count, games, rate %, lo %, hi %) of one curve row under `measure`."""
    count = "wins" if measure == "win" else measure
    rate, lo, hi = (f"{measure}_rate", f"{measure}_lo", f"{measure}_hi")
    return {"count": int(row[count]), "games": int(row["games"]), "rate": 100 * float(row[rate]),
            "lo": 100 * float(row[lo]), "hi": 100 * float(row[hi])}  # fmt: skip


def _random_level(suite: Suite, runs: Runs, group: TrainGroup, measure: str) -> dict | None:
    """The uniformly random team's summary against the group's opponent on its task, if the suite plays it."""
    for match in suite.tournaments:
        if (match.team_a, match.team_b, match.task) == (RANDOM_TEAM, group.opponent, group.task):
            summary = runs.matches.get(match.label)
            if summary is None:
                return None
            key = "wins" if measure == "win" else measure
            lo, hi = summary[f"{measure}_ci"]
            return {"count": int(summary[key]), "games": int(summary["games"]),
                    "rate": 100 * summary[f"{measure}_rate"], "lo": 100 * lo, "hi": 100 * hi}  # fmt: skip
    return None


def learning_check_frame(suite: Suite, runs: Runs) -> pd.DataFrame:
    """One row per (learner, seed) of the suite's groups that train with negative controls."""
    rows = []
    for group in suite.train:
        if not group.controls:
            continue
        measure = MEASURES[group.task]
        rand = _random_level(suite, runs, group, measure)
        for agent in group.agents:
            mine = runs.curves[(runs.curves["agent"] == agent) & (runs.curves["opponent"] == group.opponent)]
            for seed, curve in mine.groupby("seed"):
                untrained = _point(curve.loc[curve["episodes"].idxmin()], measure)
                trained = _point(curve.loc[curve["episodes"].idxmax()], measure)
                control = None
                if not runs.controls.empty:
                    c = runs.controls[(runs.controls["agent"] == agent) & (runs.controls["seed"] == seed)
                                      & (runs.controls["opponent"] == group.opponent)]  # fmt: skip
                    if len(c):
                        control = _point(c.loc[c["episodes"].idxmax()], measure)
                bars = [p["hi"] for p in (untrained, rand) if p is not None]
                row = {"agent": agent, "opponent": group.opponent, "task": group.task, "measure": measure,
                       "seed": int(seed), "episodes": int(curve["episodes"].max())}  # fmt: skip
                for name, p in zip(COMPARED, (untrained, trained, rand, control), strict=True):
                    for k in ("count", "games", "rate", "lo", "hi"):
                        row[f"{name}_{k}"] = None if p is None else p[k]
                complete = rand is not None and control is not None
                row["passes"] = bool(complete and trained["lo"] > max([*bars, control["hi"]]))
                row["control_passes"] = None if control is None else bool(control["lo"] > max(bars))
                rows.append(row)
    return pd.DataFrame(rows, columns=COLUMNS)


def verdicts(frame: pd.DataFrame) -> pd.DataFrame:
    """Per learner: the check passes (every run, at least MIN_SEEDS) and its control fails (every run)."""
    rows = []
    for (agent, task), g in frame.groupby(["agent", "task"], sort=False):
        controls = g["control_passes"]
        rows.append({"agent": agent, "task": task, "seeds": len(g),
                     "passes": bool(len(g) >= MIN_SEEDS and g["passes"].all()),
                     "control_fails": bool(controls.notna().all() and not controls.fillna(False).any())})  # fmt: skip
    return pd.DataFrame(rows)


def _cell(r: dict, name: str) -> str:
    if r[f"{name}_count"] is None or pd.isna(r[f"{name}_count"]):
        return "-"
    return (f"{int(r[f'{name}_count'])}/{int(r[f'{name}_games'])} = {r[f'{name}_rate']:.1f} "
            f"[{r[f'{name}_lo']:.1f}, {r[f'{name}_hi']:.1f}]")  # fmt: skip


def write_learning_check(suite: Suite, runs: Runs, budget: Budget, scale: str, out: Path) -> list[Path]:
    frame = learning_check_frame(suite, runs)
    graph = graph_loss_check_frame(runs)
    lines = [
        f"Learning check at scale `{scale}` (suite `{suite.name}`; each group's budget and config are in the suite "
        "file): per run, on the same fixed evaluation games, the trained greedy policy against the untrained greedy "
        "policy, the uniformly random team and the negative control (the same run, same seed and games, with no "
        "update); Wilson 95% intervals. A run passes when the trained lower bound lies above the upper bounds of "
        f"all three; a learner passes when every run passes (at least {MIN_SEEDS}). The control must fail: its "
        "lower bound may not lie above the untrained and random upper bounds. Measure: 'both_alive' (both "
        "learners alive at the end) on the escape task, 'win' in the reference game.",
        "",
        "| agent | task | opponent | measure | seed | untrained | random team | control | trained | passes | "
        "control passes |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        cp = "-" if r["control_passes"] is None else ("yes" if r["control_passes"] else "no")
        lines.append(f"| `{r['agent']}` | {r['task']} | {r['opponent']} | {r['measure']} | {r['seed']} | "
                     f"{_cell(r, 'untrained')} | {_cell(r, 'random')} | {_cell(r, 'control')} | "
                     f"{_cell(r, 'trained')} | {'yes' if r['passes'] else 'no'} | {cp} |")  # fmt: skip
    if not frame.empty:
        lines += ["", "| agent | task | runs | check passes | control fails |", "|---|---|---|---|---|"]
        for v in verdicts(frame).to_dict("records"):
            lines.append(f"| `{v['agent']}` | {v['task']} | {v['seeds']} | {'yes' if v['passes'] else 'no'} | "
                         f"{'yes' if v['control_fails'] else 'no'} |")  # fmt: skip
    lines += graph_loss_lines(graph)
    md, csv = out / "learning-check.md", out / "learning-check.csv"
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(frame.to_csv(index=False))
    written = [md, csv]
    if not graph.empty:
        written.append(out / "graph-loss-check.csv")
        written[-1].write_text(graph.to_csv(index=False))
    return written
