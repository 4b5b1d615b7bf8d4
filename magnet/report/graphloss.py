"""Fig. 3b's claims: does self-attention, or graph sharing, lower the stage-1 graph loss? (docs/PROTOCOL.md#fig3b)

The four graph networks (SA+/- x GS+/-; message generation plays no part in
stage 1) form a 2 x 2 design, and a module's effect is its main effect: the
loss without it minus the loss with it, averaged over the other switch's two
levels, one value per run (`stats.contrast`, Welch-Satterthwaite over runs).
Positive means the module lowers the loss. The primary measure is the loss on
fixed games (the same steps and events for every network, run and point:
`magnet.model.probe`); the secondary one is the loss of the graphs made while
playing the last block of training games (events that differ from block to
block). Each effect comes with its 95% interval, p, its size relative to the
loss without the module, and the power the design had to detect a difference
of `RELATIVE_EFFECT` of that loss, from the runs' own spread.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..stats import contrast, contrast_power, runs_for_power, verdict
from .runs import Runs
from .tables import switches

GRAPH_NETWORKS = ("magnet", "magnet-gs", "magnet-sa", "magnet-sa-gs")  # the four cells; MG is off in all of them
MODULES = (("sa", "self-attention"), ("gs", "graph sharing"))
MEASURES = {  # measure: (the learner curve, its column)
    "fixed games": ("graph_probe", "fixed_graph_loss_per_row"),
    "online blocks": ("graph_loss", "online_loss_per_row"),
}
RELATIVE_EFFECT = 0.10  # the difference the design is sized to detect: 10% of the loss without the module
POWER = 0.80


def loss_points(runs: Runs, measure: str) -> pd.DataFrame:
    """agent, seed, episodes, loss: the stage-1 graph loss per row of the four networks' runs, point by point."""
    curve, column = MEASURES[measure]
    frame = runs.extra.get(curve)
    if frame is None or frame.empty or column not in frame:
        return pd.DataFrame(columns=["agent", "seed", "episodes", "loss"])
    if "stage" in frame:
        frame = frame[frame["stage"] == 1]
    frame = frame[frame["agent"].isin(GRAPH_NETWORKS)].dropna(subset=[column])
    return frame[["agent", "seed", "episodes", column]].rename(columns={column: "loss"}).reset_index(drop=True)


def _cells(points: pd.DataFrame, key: str, at: int) -> tuple[list[np.ndarray], list[float]] | None:
    """The four cells' losses at episode `at` (without the module first) and the main effect's weights."""
    here = points[points["episodes"] == at]
    without = [a for a in GRAPH_NETWORKS if not switches(a)[key]]
    with_it = [a for a in GRAPH_NETWORKS if switches(a)[key]]
    cells = [here.loc[here["agent"] == a, "loss"].to_numpy(float) for a in without + with_it]
    if any(c.size == 0 for c in cells):
        return None
    return cells, [0.5, 0.5, -0.5, -0.5]


def module_effect(points: pd.DataFrame, key: str, at: int | None = None) -> dict | None:
    """The module's main effect on the loss at `at` (default: the last point every run reached), with power.

    Adds to `stats.contrast`'s result: `at`, `relative` (the effect over the mean loss without the module),
    `sd` (the runs' pooled standard deviation), `power` (to detect `RELATIVE_EFFECT` of the loss without the
    module with these runs) and `runs_needed` (per network, for `POWER`)."""
    if points.empty:
        return None
    if at is None:
        at = int(points.groupby(["agent", "seed"])["episodes"].max().min())
    found = _cells(points, key, at)
    if found is None:
        return None
    cells, weights = found
    test = contrast(cells, weights)
    base = float(np.mean([c.mean() for c in cells[:2]]))
    variances = [c.var(ddof=1) for c in cells if c.size >= 2]
    sd = float(np.sqrt(np.mean(variances))) if variances else float("nan")
    delta = RELATIVE_EFFECT * base
    runs = min(c.size for c in cells)
    enough = not np.isnan(sd) and runs >= 2
    return test | {
        "at": at, "relative": test["difference"] / base if base else float("nan"), "base": base, "sd": sd,
        "power": contrast_power(sd, runs, weights, delta) if enough else None,
        "runs_needed": runs_for_power(sd, weights, delta, POWER) if enough else None,
    }  # fmt: skip


def rules_out(effect: dict) -> bool:
    """The 95% interval lies inside +-`RELATIVE_EFFECT` of the loss without the module: whichever way the verdict
    goes, a difference that large is excluded (two one-sided tests at 2.5% each)."""
    ci, base = effect.get("ci"), effect.get("base")
    if ci is None or base is None or pd.isna(base):
        return False
    bound = RELATIVE_EFFECT * abs(base)
    return -bound < ci[0] and ci[1] < bound


def _checkpoints(points: pd.DataFrame) -> list[int]:
    """Start, middle and end: the first point, the point nearest half way, the last point every run reached."""
    end = int(points.groupby(["agent", "seed"])["episodes"].max().min())
    shared = sorted(e for e in points["episodes"].unique() if e <= end)
    middle = min(shared, key=lambda e: (abs(e - end / 2), e))
    return sorted({shared[0], middle, end})


def graph_loss_effects(runs: Runs) -> pd.DataFrame:
    """One row per (module, measure): the effect at the end, its test and power, and the effect at the start, the
    middle and the end, with whether the two sides' curves cross after the start."""
    rows = []
    for measure in MEASURES:
        points = loss_points(runs, measure)
        if points.empty:
            continue
        at = _checkpoints(points)
        for key, label in MODULES:
            final = module_effect(points, key)
            if final is None:
                continue
            along = [module_effect(points, key, e) for e in at]
            signs = {np.sign(e["difference"]) for e, x in zip(along, at, strict=True) if x > 0 and e is not None}
            rows.append({
                "module": label, "key": key, "measure": measure, **final,
                "verdict": verdict(final), "points": at,
                "along": [None if e is None else e["difference"] for e in along],
                "crosses": len(signs - {0.0}) > 1,
            })  # fmt: skip
    return pd.DataFrame(rows)


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None or pd.isna(x) else f"{x:.{digits}g}"


def effect_lines(effects: pd.DataFrame) -> list[str]:
    """The REPORT.md section: every effect with its interval, p, size, power and the curves' course."""
    if effects.empty:
        return []
    lines = [
        "## Fig. 3b: does a module lower the stage-1 graph loss?", "",
        "Main effect over runs in the 2 x 2 design of the four graph networks (the loss without the module minus "
        "with it, averaged over the other switch; positive: the module lowers the loss), Welch-Satterthwaite "
        f"95% interval. Relative: over the loss without the module. Power: to detect a difference of "
        f"{RELATIVE_EFFECT:.0%} of that loss at alpha 0.05 with these runs and their pooled spread; runs needed: "
        f"per network for {POWER:.0%} power. 'fixed games' (primary): the same fixed games for every network, run "
        "and point; 'online blocks': the graphs made while playing the last block of training games. 'Interval inside "
        "+-10%': a difference of 10% of the loss either way is excluded, whatever the verdict.", "",
        "| module | measure | episodes | difference [95% CI] | relative | p | runs | power (10%) | runs needed "
        "| interval inside +-10% | effect at start / middle / end | curves cross | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in effects.to_dict("records"):
        ci = "" if r["ci"] is None else f" [{r['ci'][0]:+.3g}, {r['ci'][1]:+.3g}]"
        along = " / ".join(f"{_fmt(d)} ({e:,})" for d, e in zip(r["along"], r["points"], strict=True))
        power = "-" if pd.isna(r["power"]) else f"{r['power']:.2f}"
        needed = str(int(r["runs_needed"])) if not pd.isna(r["runs_needed"]) else "-" if power == "-" else "over 1,000"
        decided = r["verdict"] if r["verdict"] != "undecided" else "undecided at this budget"
        lines.append(f"| {r['module']} | {r['measure']} | {r['at']:,} | {r['difference']:+.3g}{ci} | "
                     f"{100 * r['relative']:+.1f}% | {_fmt(r['p'])} | {min(r['n'])} per network | {power} | {needed} "
                     f"| {'yes' if rules_out(r) else 'no'} | {along} | {'yes' if r['crosses'] else 'no'} "
                     f"| {decided} |")  # fmt: skip
    return lines + [""]


def power_sentence(effects: pd.DataFrame) -> str:
    """One caption sentence: the primary measure's power for each module (empty without runs)."""
    primary = effects[effects["measure"] == "fixed games"] if not effects.empty else effects
    if primary.empty:
        return ""
    parts = [f"{r['module']} {r['difference']:+.3g} ({100 * r['relative']:+.1f}%, p {_fmt(r['p'])}, power "
             f"{'-' if pd.isna(r['power']) else format(r['power'], '.2f')})"
             for r in primary.to_dict("records")]  # fmt: skip
    return (
        f" Fixed-games loss at the end, main effect (without minus with) over {min(primary.iloc[0]['n'])} runs "
        f"per network: {'; '.join(parts)}; power is to detect {RELATIVE_EFFECT:.0%} of the loss."
    )
