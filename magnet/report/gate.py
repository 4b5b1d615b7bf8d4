"""What the reports may judge: intervals over runs, and the learning gate a learner passes before it is compared.

A learner that never beats standing still has learned nothing a win rate can
show: against the heuristic team, always Stop wins whenever the heuristic
agents blow themselves up. So a paper claim that compares learned agents is
tested only for agents that pass rung (b), "beats always-stop": the Wilson
95% lower bound of the agent's pooled final greedy evaluation games (every
run's last curve point, wins / games) lies above the upper bound of the
`static` reference level. Without measured levels the gate is undecided
(None), and so is every claim behind it.

Intervals over runs are percentile bootstraps (`runs_interval`), which stay
inside [0, 100] where a Student-t interval over three runs need not.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..stats import CONFIDENCE, wilson
from ..suite import Suite
from .levels import level
from .runs import Runs, final_points

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
BOOTSTRAP_METHOD = (
    f"percentile bootstrap over runs ({BOOTSTRAP_RESAMPLES:,} resamples, seed {BOOTSTRAP_SEED}: runs drawn with "
    "replacement, then each drawn run's evaluation games drawn with replacement; zero width when every game of "
    "every run has the same result)"
)
LEVEL_LABELS = {
    "static": "always stop (static)",
    "mover": "random mover, never bombs (mover)",
    "random": "random (random)",
    "dodger": "dodger, heuristic that never bombs (dodger)",
    "heuristic": "heuristic (heuristic)",
}
NO_LEARNING = "not testable at this budget: no learning against the heuristic team"


def levels_not_measured(scale: str) -> str:
    return f"not testable: reference levels not measured (make levels SCALE={scale})"


def runs_interval(wins, games, n_resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> dict:
    """Mean win % over runs with its 95% percentile bootstrap interval, stratified as runs and the games in them.

    Each resample draws as many runs as there are, with replacement, then redraws each drawn run's games with
    replacement (a binomial draw at that run's win rate), and takes the mean over runs of the redrawn win %.
    One run is a bootstrap over its games. The generator is seeded, so the interval is a function of the counts,
    and every resampled rate is a proportion, so the interval lies inside [0, 100]."""
    k, n = np.asarray(wins, dtype=np.int64), np.asarray(games, dtype=np.int64)
    if k.size == 0 or k.shape != n.shape or (n <= 0).any():
        raise ValueError("every run needs its wins and a positive number of games")
    rates = k / n
    rng = np.random.default_rng(seed)
    drawn = rng.integers(0, k.size, size=(n_resamples, k.size))
    dist = 100 * (rng.binomial(n[drawn], rates[drawn]) / n[drawn]).mean(axis=1)
    alpha = 1.0 - CONFIDENCE
    lo, hi = np.quantile(dist, [alpha / 2, 1 - alpha / 2])
    runs = [float(r) for r in 100 * rates]
    return {"mean": float(100 * rates.mean()), "lo": float(lo), "hi": float(hi), "runs": runs}


def runs_text(values) -> str:
    """Each run's win %, as the tables list them: "12.0, 15.0, 18.0"."""
    return ", ".join(f"{v:.1f}" for v in values)


def heuristic_curves(suite: Suite, runs: Runs) -> pd.DataFrame:
    """The curve points of the suite's runs whose greedy evaluations were standard games against the heuristic
    team: runs trained against it, and head-to-head runs (both teams learning), which the harness evaluates
    against it."""
    if runs.curves.empty:
        return runs.curves
    pairs = {(a, g.opponent) for g in suite.train for a in g.agents
             if g.task == "standard" and (g.opponent == "heuristic" or g.opponent_learns)}  # fmt: skip
    keep = [(a, o) in pairs for a, o in zip(runs.curves["agent"], runs.curves["opponent"], strict=True)]
    return runs.curves[keep]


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


def gate_row(gate: pd.DataFrame, agent: str, opponent: str = "heuristic") -> dict | None:
    """The gate row of `agent` trained against `opponent`; None when it has no such runs."""
    if gate.empty:
        return None
    rows = gate[(gate["agent"] == agent) & (gate["opponent"] == opponent)]
    return rows.iloc[0].to_dict() if len(rows) else None
