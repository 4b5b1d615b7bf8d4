"""What training costs: measured seconds per team step of each stage, and the wall time a suite's budgets imply.

A run's curve records the training seconds at every evaluation point and its
episode records the length of every training game, so a short run of each
agent gives its cost per team step in stage 1 (the heuristic team plays, the
graph trains) and in the decision stage, on the machine it ran on. A suite's
budgets then give the team steps it needs: episodes times a game length. The
lengths of short runs are those of untrained play (stage-2 games of a policy
that explores die early), so the stage-2 length is a range: from the length
measured in the runs (exploring play, the low estimate) to that of an untrained
greedy team (the high one); a policy that learns to survive plays longer still.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..products import makes
from ..suite import SUITES_DIR, load_suite, train_units
from .inputs import Inputs
from .runs import Runs

# Mean game lengths on the evaluation seeds (SeedSequence(0)): heuristic vs heuristic 313 steps (500 games, the
# smoke suite's Default match); an untrained greedy MAGnet team against the heuristic team 179 steps (100
# games); uniformly random agents against it 28 steps (200 games).
STAGE1_LENGTH = 313.0
STAGE2_LENGTH = 179.0


def run_costs(runs: Runs) -> pd.DataFrame:
    """Per run: team steps and seconds of stage 1 and of the decision stage, and milliseconds per team step."""
    rows = []
    if runs.curves.empty or runs.episodes.empty:
        return pd.DataFrame(rows)
    for (agent, opponent, seed), curve in runs.curves.groupby(["agent", "opponent", "seed"]):
        curve = curve.sort_values("episodes")
        mine = runs.episodes[(runs.episodes["agent"] == agent) & (runs.episodes["seed"] == seed)
                             & (runs.episodes["opponent"] == opponent)]  # fmt: skip
        steps1 = int(mine.loc[mine["episode"] < 0, "length"].sum())
        steps2 = int(mine.loc[mine["episode"] >= 0, "length"].sum())
        # a point's train_seconds is read before its own evaluation, so it holds the evaluations of earlier points
        evals = curve["eval_seconds"].fillna(0).to_numpy() if "eval_seconds" in curve else np.zeros(len(curve))
        at_start = float(curve["train_seconds"].iloc[0])  # stage 1's end (the first point), no evaluation before it
        total = float(curve["train_seconds"].iloc[-1]) - evals[:-1].sum()
        row = {"agent": agent, "opponent": opponent, "seed": int(seed), "stage1_steps": steps1,
               "stage1_seconds": at_start if steps1 else 0.0, "stage2_steps": steps2,
               "stage2_seconds": total - at_start}  # fmt: skip
        row["stage1_ms"] = 1000 * row["stage1_seconds"] / steps1 if steps1 else np.nan
        row["stage2_ms"] = 1000 * row["stage2_seconds"] / steps2 if steps2 else np.nan
        timed = curve.dropna(subset=["eval_seconds"]) if "eval_seconds" in curve else curve.iloc[:0]
        row["eval_seconds_per_game"] = float(timed["eval_seconds"].sum() / timed["games"].sum()) if len(timed) else 0.0
        row["stage1_length"] = float(mine.loc[mine["episode"] < 0, "length"].mean()) if steps1 else np.nan
        row["stage2_length"] = float(mine.loc[mine["episode"] >= 0, "length"].mean()) if steps2 else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def project(
    suite_name: str, scale: str, per_agent: pd.DataFrame, workers: int = 2, stage2_length: float | None = None
) -> dict:
    """Core-hours and wall hours (on `workers` cores, units spread evenly) of a suite's training at a scale,
    decision-stage games `stage2_length` steps long (None: each agent's measured length)."""
    suite = load_suite(suite_name)
    if scale not in suite.scales:
        return {"suite": suite_name, "scale": scale, "missing": ["no such scale"]}
    seconds, missing, longest = 0.0, set(), 0.0
    for unit in train_units(suite, scale, Path("/nonexistent")):
        run = unit.settings
        learners = [run.agent] + ([run.opponent] if run.opponent_learns else [])
        missing |= {a for a in learners if a not in per_agent.index}
        if any(a not in per_agent.index for a in learners):
            continue
        graph = run.stage1
        s = 0.0
        for agent in learners:  # head to head: both teams learn, each at its own cost
            cost = per_agent.loc[agent]
            s += graph * STAGE1_LENGTH * np.nan_to_num(cost["stage1_ms"]) / 1000
            length = cost["stage2_length"] if stage2_length is None else stage2_length
            s += run.episodes * length * cost["stage2_ms"] / 1000
        s += len(run.evaluation_points()) * run.eval_games * per_agent.loc[run.agent, "eval_seconds_per_game"]
        seconds += s
        longest = max(longest, s)
    return {
        "suite": suite_name,
        "scale": scale,
        "core_hours": seconds / 3600,
        "wall_hours": max(seconds / workers, longest) / 3600,
        "workers": workers,
        "missing": sorted(missing),
    }


@makes("costs")
def write_costs(inputs: Inputs) -> list[Path]:
    """<stem>.md and .csv: the runs' measured costs, and every shipped suite priced by them. The costs suite's own
    stem is "costs"; another suite's runs price the suites in <suite>-costs."""
    runs, scale, out = inputs.runs, inputs.scale, inputs.out
    stem = "costs" if inputs.suite.name == "costs" else f"{inputs.suite.name}-costs"
    frame = run_costs(runs)
    columns = ["stage1_ms", "stage2_ms", "eval_seconds_per_game", "stage2_length"]
    per_agent = frame.groupby("agent")[columns].mean() if not frame.empty else pd.DataFrame()
    lines = [
        f"Measured training cost per team step (scale `{scale}` runs; seconds from each run's curve, team steps "
        "from its training games; greedy evaluations left out where the run timed them, graph probes and "
        "checkpoints included), and the wall time every shipped suite's "
        f"training implies at the cpu and paper scales: stage-1 games taken as {STAGE1_LENGTH:.0f} steps "
        f"(heuristic vs heuristic), decision-stage games from their measured length (exploring play: low) to "
        f"{STAGE2_LENGTH:.0f} steps (an untrained greedy MAGnet team against the heuristic team: high); greedy "
        "evaluations at the runs' measured seconds per game (a run evaluating a few games at a time prices them high: "
        "the per-step network cost is shared by fewer games); both teams' costs "
        "where both learn; 2 workers, units spread evenly. Engine time is in the figures.",
        "",
        "| agent | runs | stage-1 ms / team step | stage-2 ms / team step | evaluation s / game | stage-1 game "
        "| stage-2 game |",
        "|---|---|---|---|---|---|---|",
    ]
    for agent, g in frame.groupby("agent"):
        lines.append(f"| `{agent}` | {len(g)} | {g['stage1_ms'].mean():.1f} | {g['stage2_ms'].mean():.1f} | "
                     f"{g['eval_seconds_per_game'].mean():.2f} | "
                     f"{g['stage1_length'].mean():.0f} | {g['stage2_length'].mean():.0f} |")  # fmt: skip
    lines += [
        "",
        "| suite | scale | core-hours (low – high) | wall hours on 2 cores (low – high) | agents not measured |",
    ]
    lines.append("|---|---|---|---|---|")
    for path in sorted(SUITES_DIR.glob("*.toml")):
        for target in ("cpu", "paper"):
            low = project(path.stem, target, per_agent)
            high = project(path.stem, target, per_agent, stage2_length=STAGE2_LENGTH)
            if "core_hours" not in low:
                continue
            lines.append(f"| {path.stem} | {target} | {low['core_hours']:,.1f} – {high['core_hours']:,.1f} | "
                         f"{low['wall_hours']:,.1f} – {high['wall_hours']:,.1f} | "
                         f"{', '.join(low['missing']) or '-'} |")  # fmt: skip
    md, csv = out / f"{stem}.md", out / f"{stem}.csv"
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(frame.to_csv(index=False))
    return [md, csv]
