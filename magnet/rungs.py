"""The rungs of the learning ladder, judged on a suite's stored runs: what a gated suite decides between groups.

(a) escape: the learning check on the escape task passes and its negative control fails. Per run, on the same
fixed evaluation games: the trained greedy policy against the untrained greedy policy (the run's first curve
point), the uniformly random team (a fixed match-up of the suite on the same task and opponent) and the
negative control (the same run with no update at all). A run passes when the trained policy's Wilson 95% lower
bound lies above the upper bounds of all three; a learner passes when every run passes and it has at least
two. A control must fail the same test (against the untrained policy and the random team): a control that
passes means something other than learning moved the measure. The measure is the task's
(`magnet.harness.tasks.MEASURES`: both agents alive on the escape task, the win in the reference game).

(b) against the heuristic team, the pooled final greedy win %'s Wilson lower bound lies above the always-stop
level's upper bound: the learning gate, which the reports also ask of every learner a claim compares (a
learner that never beats standing still has learned nothing a win rate can show). (c) the same above the
dodger level's upper bound; (d) above 50%: the learner beats the heuristic team. The levels are fixed agents'
matches against the heuristic team on the same evaluation games.

A ladder suite is gated: a group's learners train only where they passed every earlier group, so a learner
that fails a rung costs nothing more. The runner reads that decision from here, below the reports, which
draw their tables (`magnet.report.ladder`, `checks`, `gate`, `levels`) from the same functions.
"""

from __future__ import annotations

import pandas as pd

from .harness.tasks import MEASURES
from .runs import Runs, final_points
from .stats import wilson
from .suite import Suite, TrainGroup

LEVEL_COLUMNS = ["agent", "games", "wins", "ties", "losses", "win", "win_lo", "win_hi", "tie", "loss", "mean_length"]
MIN_SEEDS = 2
RANDOM_TEAM = "random"
COMPARED = ("untrained", "trained", "random", "control")
CHECK_COLUMNS = [
    *("agent", "opponent", "task", "measure", "seed", "episodes"),
    *(f"{name}_{k}" for name in COMPARED for k in ("count", "games", "rate", "lo", "hi")),
    *("passes", "control_passes"),
]
RUNGS = ("a", "b", "c", "d")
RUNG_NAMES = {
    "a": "escape the opening bomb (learning check with negative control)",
    "b": "beat always stop against the heuristic team",
    "c": "beat the dodger level",
    "d": "beat the heuristic team (> 50% wins)",
}


# -- the levels: fixed agents against the heuristic team --------------------------------------


def levels_frame(suite: Suite, runs: Runs) -> pd.DataFrame:
    """One row per finished match, in suite order: team A's counts, win % with its Wilson 95% interval (percent)."""
    rows = []
    for match in suite.tournaments:
        summary = runs.matches.get(match.label)
        if summary is None:
            continue
        n, wins, ties, losses = (int(summary[k]) for k in ("games", "wins", "ties", "losses"))
        lo, hi = wilson(wins, n)
        rows.append({"agent": match.team_a, "games": n, "wins": wins, "ties": ties, "losses": losses,
                     "win": round(100 * wins / n, 1), "win_lo": round(100 * lo, 1), "win_hi": round(100 * hi, 1),
                     "tie": round(100 * ties / n, 1), "loss": round(100 * losses / n, 1),
                     "mean_length": round(float(summary["mean_length"]), 1)})  # fmt: skip
    return pd.DataFrame(rows, columns=LEVEL_COLUMNS)


def level(frame: pd.DataFrame | None, agent: str) -> dict | None:
    """The levels row of `agent` (team A's name) as a dict; None when it is not in the table."""
    if frame is None:
        return None
    rows = frame[frame["agent"] == agent]
    return rows.iloc[0].to_dict() if len(rows) else None


# -- rung (a): the learning check -------------------------------------------------------------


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
    return pd.DataFrame(rows, columns=CHECK_COLUMNS)


def verdicts(frame: pd.DataFrame) -> pd.DataFrame:
    """Per learner: the check passes (every run, at least MIN_SEEDS) and its control fails (every run)."""
    rows = []
    for (agent, task), g in frame.groupby(["agent", "task"], sort=False):
        controls = g["control_passes"]
        rows.append({"agent": agent, "task": task, "seeds": len(g),
                     "passes": bool(len(g) >= MIN_SEEDS and g["passes"].all()),
                     "control_fails": bool(controls.notna().all() and not controls.fillna(False).any())})  # fmt: skip
    return pd.DataFrame(rows)


# -- rung (b): the learning gate --------------------------------------------------------------


def learning_gate(curves: pd.DataFrame, levels: pd.DataFrame | None, at: int | None = None) -> pd.DataFrame:
    """Rung (b) per (agent, training opponent) of `curves` (greedy evaluations against the heuristic team).

    Columns: agent, opponent, runs, wins, games (pooled over every run's last point, or its point at `at`), win,
    win_lo, win_hi (pooled win % with its Wilson 95% interval), per_run (each run's win %), static_hi (the
    `static` level's Wilson upper bound, %; None without levels) and passed (win_lo > static_hi; None without
    levels)."""
    static = level(levels, "static")
    rows = []
    if curves.empty:
        return pd.DataFrame(rows, columns=["agent", "opponent", "runs", "wins", "games", "win", "win_lo", "win_hi",
                                           "per_run", "static_hi", "passed"])  # fmt: skip
    for (agent, opponent), group in curves.groupby(["agent", "opponent"], sort=False):
        points = final_points(group, agent, at).sort_values("seed")
        if points.empty:
            continue
        wins, games = int(points["wins"].sum()), int(points["games"].sum())
        lo, hi = wilson(wins, games)
        static_hi = None if static is None else float(static["win_hi"])
        rows.append({
            "agent": agent, "opponent": opponent, "runs": len(points), "wins": wins, "games": games,
            "win": 100 * wins / games, "win_lo": 100 * lo, "win_hi": 100 * hi,
            "per_run": [float(v) for v in 100 * points["wins"] / points["games"]], "static_hi": static_hi,
            "passed": None if static_hi is None else bool(100 * lo > static_hi),
        })  # fmt: skip
    return pd.DataFrame(rows)


# -- the ladder: the rungs a group decides ---------------------------------------------------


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
