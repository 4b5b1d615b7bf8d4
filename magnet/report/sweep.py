"""Learning per core-second across a knob's settings (docs/PROTOCOL.md#update-ratio).

A sweep suite's `[[train]]` groups train one learner on one task and differ only in a config value (the
update-to-data ratio). Each run's curve gives, at every evaluation point, the task's measure on the same fixed
games and the run's own training clock (evaluations left out); a run trains on one core, so its seconds are
core-seconds. Per setting the table pools the seeds' games at each point (Wilson 95%), and, so that settings
are compared at equal compute, at the cheapest setting's final core-seconds: each setting's last point reached
within that much training time.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from ..harness.tasks import MEASURES  # noqa: E402
from ..products import makes  # noqa: E402
from ..stats import wilson  # noqa: E402
from ..suite import Suite  # noqa: E402
from .inputs import Inputs  # noqa: E402
from .runs import Runs  # noqa: E402

COLUMNS = ["group", "setting", "seed", "episodes", "core_seconds", "count", "games", "rate", "lo", "hi"]


def varied(suite: Suite) -> dict[str, str]:
    """Each group's label -> its setting of the config keys that differ between the suite's groups."""
    keys = sorted({k for g in suite.train for k in g.config})
    differ = [k for k in keys if len({repr(g.config.get(k)) for g in suite.train}) > 1]
    return {g.label: ", ".join(f"{k} = {g.config.get(k)}" for k in differ) or g.label for g in suite.train}


def sweep_frame(suite: Suite, runs: Runs) -> pd.DataFrame:
    """One row per (group, seed, evaluation point): the measure and the training core-seconds so far."""
    rows = []
    settings = varied(suite)
    for group in suite.train:
        measure = MEASURES[group.task]
        count = "wins" if measure == "win" else measure
        if runs.curves.empty:
            continue
        mine = runs.curves[runs.curves["group"] == group.label]
        for seed, curve in mine.groupby("seed"):
            curve = curve.sort_values("episodes")
            # a point's train_seconds is read before its own evaluation: it holds those of the points before it
            spent = curve["eval_seconds"].fillna(0) if "eval_seconds" in curve else 0.0
            evals = spent.cumsum() - spent if "eval_seconds" in curve else 0.0
            core = (curve["train_seconds"] - evals).clip(lower=0)  # the clocks are stored rounded to 1 ms
            for (_, r), seconds in zip(curve.iterrows(), core, strict=True):
                k, n = int(r[count]), int(r["games"])
                lo, hi = wilson(k, n)
                rows.append({"group": group.label, "setting": settings[group.label], "seed": int(seed),
                             "episodes": int(r["episodes"]), "core_seconds": float(seconds), "count": k,
                             "games": n, "rate": 100 * k / n, "lo": 100 * lo, "hi": 100 * hi})  # fmt: skip
    return pd.DataFrame(rows, columns=COLUMNS)


def _pooled(points: pd.DataFrame) -> str:
    k, n = int(points["count"].sum()), int(points["games"].sum())
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def summary(frame: pd.DataFrame) -> tuple[pd.DataFrame, float]:
    """Per setting: final pooled rate and mean core-seconds, and the pooled rate within the cheapest setting's
    final mean core-seconds (each seed's last point at or under it)."""
    finals = frame.loc[frame.groupby(["group", "seed"])["episodes"].idxmax()]
    budget = float(finals.groupby("group", sort=False)["core_seconds"].mean().min())
    rows = []
    for group, g in frame.groupby("group", sort=False):
        last = finals[finals["group"] == group]
        within = g[g["core_seconds"] <= budget * 1.0001]
        within = within.loc[within.groupby("seed")["episodes"].idxmax()] if len(within) else within
        rows.append({"group": group, "setting": g["setting"].iloc[0], "seeds": int(last["seed"].nunique()),
                     "episodes": int(last["episodes"].max()), "core_seconds": float(last["core_seconds"].mean()),
                     "final": _pooled(last), "within_budget": _pooled(within) if len(within) else "-",
                     "within_episodes": int(within["episodes"].mean()) if len(within) else 0})  # fmt: skip
    return pd.DataFrame(rows), budget


@makes("update-ratio")
def write_update_ratio(inputs: Inputs) -> list[Path]:
    suite, runs, budget, scale, out = inputs.suite, inputs.runs, inputs.budget, inputs.scale, inputs.out
    frame = sweep_frame(suite, runs)
    name = suite.name
    md, csv = out / f"{name}.md", out / f"{name}.csv"
    figures = [out / f"{name}.png", out / f"{name}.pdf"]
    measure = MEASURES[suite.train[0].task] if suite.train else "win"
    lines = [
        f"{suite.title} at scale `{scale}` ({budget.note or 'budgets in the suite file'}). Measure: '{measure}' on "
        "the same fixed evaluation games at every point, pooled over seeds, Wilson 95%; core-seconds: each run's "
        "training clock without its evaluations (one core per run). 'Within budget': each setting's last point "
        "reached within the cheapest setting's final core-seconds.",
        "",
    ]
    if frame.empty:
        lines.append("No finished runs at this scale.")
    else:
        table, cheapest = summary(frame)
        lines += [
            f"| setting | runs | episodes | core-s per run | final | within {cheapest:.0f} core-s (episodes) |",
            "|---|---|---|---|---|---|",
        ]
        for r in table.to_dict("records"):
            lines.append(f"| {r['setting']} | {r['seeds']} | {r['episodes']} | {r['core_seconds']:.0f} | "
                         f"{r['final']} | {r['within_budget']} ({r['within_episodes']}) |")  # fmt: skip
        lines += ["", "| setting | seed | episodes | core-s | rate % [95% CI] |", "|---|---|---|---|---|"]
        for r in frame.to_dict("records"):
            lines.append(f"| {r['setting']} | {r['seed']} | {r['episodes']} | {r['core_seconds']:.0f} | "
                         f"{r['count']}/{r['games']} = {r['rate']:.1f} [{r['lo']:.1f}, {r['hi']:.1f}] |")  # fmt: skip
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        for setting, g in frame.groupby("setting", sort=False):
            pooled = g.groupby("episodes").agg(core=("core_seconds", "mean"), k=("count", "sum"), n=("games", "sum"))
            ax.plot(pooled["core"], 100 * pooled["k"] / pooled["n"], marker="o", label=setting)
        ax.set_xlabel("training core-seconds per run (mean over seeds)")
        ax.set_ylabel(f"'{measure}' % (pooled over seeds)")
        ax.set_title(suite.title, fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        for path in figures:
            fig.savefig(path, dpi=120)
        plt.close(fig)
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(frame.to_csv(index=False))
    return [md, csv] + (figures if not frame.empty else [])
