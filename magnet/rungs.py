"""The rungs of the learning ladder, judged on a suite's stored runs: what a gated suite decides between groups.

(a) escape: the learning check on the escape task passes and its negative control fails. Per run, on the same
fixed evaluation games: the trained greedy policy against the untrained greedy policy (the run's first curve
point), the uniformly random team (a fixed match-up of the suite on the same task and opponent) and the
negative control (the same run with no update at all). A run passes when the trained policy's Wilson 95% lower
bound lies above the upper bounds of all three; a learner passes when every run passes and it has at least
two. A control must fail the same test (against the untrained policy and the random team): a control that
passes means something other than learning moved the measure. The measure is the task's
(`magnet.harness.tasks.MEASURES`: both agents alive on the escape task, the win in the reference game).

(f) fight: the same learning check on a fight task (`magnet.harness.tasks`: each agent starts a few cells
from an opponent of the always-stop team; a game is won only by killing both, a tie after a short cap), judged
on the win; between (a) and (b), a learner shows it can kill before it is asked to beat the heuristic team.

(b) against the heuristic team, the pooled final greedy win %'s Wilson lower bound lies above the always-stop
level's upper bound: the learning gate, which the reports also ask of every learner a claim compares (a
learner that never beats standing still has learned nothing a win rate can show). (c) the same above the
dodger level's upper bound; (d) above 50%: the learner beats the heuristic team. The levels are fixed agents'
matches against the heuristic team on the same evaluation games.

A learner that plays through the action filter (`action_filter = true`) is judged against the filtered levels
(`filtered:agent=static`, `filtered:agent=dodger`, `filtered:agent=random`: the same fixed agents through the same
filter): what the filter gives for free is not counted as learned. Its rung is not judged where the suite did
not play the filtered level. The ladder names it "<agent> + filter" and gates it apart from the unfiltered one.

A ladder suite is gated: a group's learners train only where they passed every earlier group, so a learner
that fails a rung costs nothing more. The runner reads that decision from here, below the reports, which
draw their tables (`magnet.report.ladder`, `checks`, `gate`, `levels`) from the same functions.
"""

from __future__ import annotations

import pandas as pd

from .harness.tasks import FIGHT_DISTANCES, MEASURES
from .runs import Runs, final_points
from .stats import wilson
from .suite import Suite, TrainGroup, run_key_prefix

LEVEL_COLUMNS = ["agent", "games", "wins", "ties", "losses", "win", "win_lo", "win_hi", "tie", "loss", "mean_length"]
MIN_SEEDS = 2
RANDOM_TEAM = "random"
COMPARED = ("untrained", "trained", "random", "control")
# complete: the random team and the control have been played; decided: complete, or the trained policy is not
# above its untrained policy and the random team, a run that fails whatever its control shows
CHECK_COLUMNS = [
    *("agent", "learner", "filtered", "opponent", "task", "measure", "seed", "episodes"),
    *(f"{name}_{k}" for name in COMPARED for k in ("count", "games", "rate", "lo", "hi")),
    *("passes", "control_passes", "complete", "decided"),
]
RUNGS = ("a", "f", "b", "c", "d")  # in the order a learner takes them
# the gates' columns (`learning_gate`, `fight_gate`): the rung that gates and the bar it sets, in words
GATE_COLUMNS = [*("agent", "opponent", "filtered", "runs", "wins", "games", "win", "win_lo", "win_hi", "per_run"),
                *("static_hi", "passed", "rung", "bar")]  # fmt: skip
STATIC_BAR = "above always stop's upper bound"
FIGHT_BAR = "every run above its untrained policy, the random team and its no-update control; every control fails"
RUNG_NAMES = {
    "a": "escape the opening bomb (learning check with negative control)",
    "f": "fight: kill the always-stop team from a near start (learning check with negative control)",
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


def level_name(agent: str, filtered: bool) -> str:
    """The level a learner is judged against: the fixed agent, or the same agent through the action filter."""
    return f"filtered:agent={agent}" if filtered else agent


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
    """The uniformly random team's summary (through the filter, for a filtered group) against the group's
    opponent on its task, if the suite plays it."""
    team = level_name(RANDOM_TEAM, group.filtered)
    for match in suite.tournaments:
        if (match.team_a, match.team_b, match.task) == (team, group.opponent, group.task):
            summary = runs.matches.get(match.label)
            if summary is None:
                return None
            key = "wins" if measure == "win" else measure
            lo, hi = summary[f"{measure}_ci"]
            return {"count": int(summary[key]), "games": int(summary["games"]),
                    "rate": 100 * summary[f"{measure}_rate"], "lo": 100 * lo, "hi": 100 * hi}  # fmt: skip
    return None


def _of_group(curves: pd.DataFrame, group: TrainGroup, *agents: str) -> pd.DataFrame:
    """The rows of `curves` that `agents` of `group` trained (its label keeps two groups of one agent apart)."""
    if curves.empty:
        return curves
    mine = curves["agent"].isin(agents) & (curves["opponent"] == group.opponent)
    if "group" in curves:
        mine &= curves["group"] == group.label
    return curves[mine]


def learning_check_frame(suite: Suite, runs: Runs) -> pd.DataFrame:
    """One row per (learner, seed) of the suite's groups that train with negative controls."""
    rows = []
    for group in suite.train:
        if not group.controls:
            continue
        measure = MEASURES[group.task]
        rand = _random_level(suite, runs, group, measure)
        for agent in group.agents:
            mine = _of_group(runs.curves, group, agent)
            for seed, curve in mine.groupby("seed"):
                untrained = _point(curve.loc[curve["episodes"].idxmin()], measure)
                trained = _point(curve.loc[curve["episodes"].idxmax()], measure)
                control = None
                if not runs.controls.empty:
                    c = _of_group(runs.controls, group, agent)
                    c = c[c["seed"] == seed]
                    if len(c):
                        control = _point(c.loc[c["episodes"].idxmax()], measure)
                bars = [p["hi"] for p in (untrained, rand) if p is not None]
                row = {"agent": agent, "learner": group.learner(agent), "filtered": group.filtered,
                       "opponent": group.opponent, "task": group.task, "measure": measure, "seed": int(seed),
                       "episodes": int(curve["episodes"].max())}  # fmt: skip
                for name, p in zip(COMPARED, (untrained, trained, rand, control), strict=True):
                    for k in ("count", "games", "rate", "lo", "hi"):
                        row[f"{name}_{k}"] = None if p is None else p[k]
                complete = rand is not None and control is not None
                above = trained["lo"] > max(bars)
                row["passes"] = bool(complete and above and trained["lo"] > control["hi"])
                row["control_passes"] = None if control is None else bool(control["lo"] > max(bars))
                row["complete"] = complete
                row["decided"] = complete or (rand is not None and not above)
                rows.append(row)
    return pd.DataFrame(rows, columns=CHECK_COLUMNS)


def verdicts(frame: pd.DataFrame) -> pd.DataFrame:
    """Per learner: the check passes (every run, at least MIN_SEEDS) and its control fails (every run); complete:
    every run's random team and control were played (a verdict short of them is not one yet); control_settled: a
    control that passes, which fails the learner whatever is still to play; settled: that, or a run that fails
    (`decided`, with or without its control)."""
    rows = []
    for (agent, learner, task), g in frame.groupby(["agent", "learner", "task"], sort=False):
        controls = g["control_passes"]
        fails = g["decided"].astype(bool) & ~g["passes"].astype(bool)
        control_settled = bool(controls.eq(True).any())
        rows.append({"agent": agent, "learner": learner, "task": task, "seeds": len(g),
                     "passes": bool(len(g) >= MIN_SEEDS and g["passes"].all()),
                     "control_fails": bool(controls.notna().all() and not controls.fillna(False).any()),
                     "complete": bool(g["complete"].all()), "control_settled": control_settled,
                     "settled": bool(fails.any()) or control_settled})  # fmt: skip
    return pd.DataFrame(rows)


def waiting(suite: Suite, runs: Runs, group: TrainGroup, agent: str) -> bool:
    """Some of `agent`'s runs or controls in `group` have no results yet (their unit keys in `runs.missing`)."""
    prefix = run_key_prefix(suite, group, agent)
    return any(k.startswith(prefix) for k in runs.missing)


def _fight_waiting(suite: Suite, runs: Runs, agent: str, opponent: str, filtered: bool) -> bool:
    """Some of `agent`'s runs in the suite's fight groups against `opponent` (through the filter or not) are
    still to play."""
    return any(waiting(suite, runs, g, agent) for g in suite.train
               if agent in g.agents and g.opponent == opponent and g.task in FIGHT_DISTANCES
               and g.filtered == filtered)  # fmt: skip


def fight_gate(suite: Suite, runs: Runs) -> pd.DataFrame:
    """Rung (f) as the gate a claim between learners on a fight task asks (the fight-task counterpart of
    `learning_gate`, in its columns): per (agent, opponent, filtered) of the suite's fight groups with negative
    controls, the runs' pooled final greedy games, each run's win %, and passed: every run passes the learning
    check (at least MIN_SEEDS) and every control fails; None while a run, its control or the random team is still
    to play and nothing has failed yet (a suite stopped part way is not graded; a finished run below its
    untrained policy or the random team fails without its control). `bar` names the bar;
    `random_hi` is the random team's Wilson upper bound on the task (the highest over the groups' tasks),
    `static_hi` None (no level is read)."""
    checked = learning_check_frame(suite, runs)
    checked = checked[checked["task"].isin(list(FIGHT_DISTANCES))] if len(checked) else checked
    rows = []
    for (agent, opponent, filtered), g in checked.groupby(["agent", "opponent", "filtered"], sort=False):
        (v,) = verdicts(g).to_dict("records")
        wins, games = int(g["trained_count"].sum()), int(g["trained_games"].sum())
        lo, hi = wilson(wins, games)
        complete = v["complete"] and not _fight_waiting(suite, runs, agent, opponent, bool(filtered))
        settled = v["settled"]  # a run that fails, or a control that passes, settles the rung
        rows.append({
            "agent": agent, "opponent": opponent, "filtered": bool(filtered), "runs": len(g), "wins": wins,
            "games": games, "win": 100 * wins / games, "win_lo": 100 * lo, "win_hi": 100 * hi,
            "per_run": [float(x) for x in g.sort_values("seed")["trained_rate"]], "static_hi": None,
            "passed": bool(v["passes"] and v["control_fails"]) if complete or settled else None, "rung": "f",
            "bar": FIGHT_BAR,
            "random_hi": None if g["random_hi"].isna().all() else float(g["random_hi"].max()),
        })  # fmt: skip
    return pd.DataFrame(rows, columns=[*GATE_COLUMNS, "random_hi"])


# -- rung (b): the learning gate --------------------------------------------------------------


def learning_gate(curves: pd.DataFrame, levels: pd.DataFrame | None, at: int | None = None) -> pd.DataFrame:
    """Rung (b) per (agent, training opponent) of `curves` (greedy evaluations against the heuristic team).

    Columns: agent, opponent, filtered (the learner plays through the action filter), runs, wins, games (pooled
    over every run's last point, or its point at `at`), win, win_lo, win_hi (pooled win % with its Wilson 95%
    interval), per_run (each run's win %), static_hi (the Wilson upper bound of the `static` level, %, or of
    `filtered:agent=static` for a filtered learner; None without that level), passed (win_lo > static_hi; None
    without the level), rung "b" and its bar in words."""
    rows = []
    if curves.empty:
        return pd.DataFrame(rows, columns=GATE_COLUMNS)
    # curves made elsewhere (a rival's, an older table's) may not say: unfiltered
    curves = curves.assign(filtered=curves["filtered"].fillna(False).astype(bool) if "filtered" in curves else False)
    for (agent, opponent, filtered), group in curves.groupby(["agent", "opponent", "filtered"], sort=False):
        points = final_points(group, agent, at).sort_values("seed")
        if points.empty:
            continue
        wins, games = int(points["wins"].sum()), int(points["games"].sum())
        lo, hi = wilson(wins, games)
        static = level(levels, level_name("static", bool(filtered)))
        static_hi = None if static is None else float(static["win_hi"])
        rows.append({
            "agent": agent, "opponent": opponent, "filtered": bool(filtered), "runs": len(points), "wins": wins,
            "games": games,
            "win": 100 * wins / games, "win_lo": 100 * lo, "win_hi": 100 * hi,
            "per_run": [float(v) for v in 100 * points["wins"] / points["games"]], "static_hi": static_hi,
            "passed": None if static_hi is None else bool(100 * lo > static_hi), "rung": "b",
            "bar": STATIC_BAR,
        })  # fmt: skip
    return pd.DataFrame(rows, columns=GATE_COLUMNS)


# -- the ladder: the rungs a group decides ---------------------------------------------------


def _heuristic_levels(suite: Suite, runs: Runs) -> pd.DataFrame:
    """The suite's fixed agents against the heuristic team in the reference game (the levels a rung is above)."""
    standard = [m.label for m in suite.tournaments if m.team_b == "heuristic" and m.task == "standard"]
    only = Runs(runs.curves, runs.extra, {k: v for k, v in runs.matches.items() if k in standard}, runs.missing,
                runs.seconds, runs.episodes, runs.controls)  # fmt: skip
    return levels_frame(suite, only)


def _fighting(curves: pd.DataFrame) -> dict:
    """How the final greedy policies fought, averaged over runs: opponents killed per game, deaths by the agent's
    own bomb per agent (so a win rate is read beside whether it kills and whether it kills itself)."""
    points = curves.loc[curves.groupby("seed")["episodes"].idxmax()] if not curves.empty else curves
    if points.empty:
        return {}
    return {"kills": float(points["opponent_kills"].mean()), "own_bomb_deaths": float(points["own_bomb_deaths"].mean())}


def rungs_of(group: TrainGroup) -> tuple[str, ...]:
    """The rungs a group decides: (a) on the escape task, (f) on a fight task, (b)-(d) in the reference game."""
    if group.task == "standard":
        return ("b", "c", "d")
    return ("f",) if group.task in FIGHT_DISTANCES else ("a",)


def group_results(suite: Suite, runs: Runs, group: TrainGroup) -> dict[str, dict]:
    """Per agent of `group`: the rungs it decides ({"a": bool}, {"f": bool} or {"b", "c", "d": bool}) and its
    figures."""
    out: dict[str, dict] = {}
    if group.task != "standard":  # rung (a) or (f): the learning check on its task
        (rung,) = rungs_of(group)
        checked = learning_check_frame(suite, runs)
        if checked.empty:
            return out
        mine = checked[(checked["task"] == group.task) & (checked["learner"].isin(map(group.learner, group.agents)))]
        for v in verdicts(mine).to_dict("records"):
            out[v["agent"]] = {"rungs": {rung: bool(v["passes"] and v["control_fails"])}, "runs": v["seeds"],
                               **_fighting(_of_group(runs.curves, group, v["agent"]))}  # fmt: skip
        return out
    levels = _heuristic_levels(suite, runs)
    curves = _of_group(runs.curves, group, *group.agents)
    gate = learning_gate(curves, levels)
    dodger = level(levels, level_name("dodger", group.filtered))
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
