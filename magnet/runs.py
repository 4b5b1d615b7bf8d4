"""Reading a suite's finished runs back from disk: curves, episodes and match summaries per run.

Below the reports and the runner alike: the reports draw their tables from these, and a gated suite's runner
reads a finished group back to decide which learners train in the next one (`magnet.rungs`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .suite import Suite, graph_game_done, graph_game_units, group_units, tournament_units


@dataclass
class Runs:
    """Every evaluation point of every finished run: one row per (agent, seed, point)."""

    # agent, opponent, seed, group (its [[train]] label), filtered (through the action filter), task, episodes (from
    # the curve's start), ...
    curves: pd.DataFrame
    extra: dict[str, pd.DataFrame]  # the learners' own curves (e.g. graph_loss), with agent, opponent, seed, group
    # and run (the unit's key: two groups of one agent share seeds, so only the key tells their runs apart)
    matches: dict[str, dict]  # fixed match-ups: label -> tournament summary
    missing: list[str]  # units with no results yet
    seconds: float  # training wall time summed over runs
    episodes: pd.DataFrame  # every training episode: agent, opponent, seed, episode (from the curve's start), result
    controls: pd.DataFrame  # the negative controls' curves (same runs, no update), kept apart from `curves`


def load_runs(suite: Suite, scale: str, results: Path) -> Runs:
    """Whatever of the suite's units is on disk; a unit without results is listed in `missing`, so a report
    over an interrupted suite says what it lacks instead of failing. A unit stopped part way is missing too: its
    curve ends short of its budget (e.g. at the end of graph pre-training), and read as finished it would stand in
    a table as a run of that many episodes."""
    from .harness.store import tables_episodes

    frames, extra, missing, seconds, played, controls = [], {}, [], 0.0, [], []
    grouped = [(group.label, unit) for group in suite.train for unit in group_units(suite, group, scale, results)]
    for label, unit in grouped:
        out, s = Path(unit.out), unit.settings
        if not (out / "curve.parquet").is_file():
            missing.append(unit.key)
            continue
        curve = pd.read_parquet(out / "curve.parquet")
        done = tables_episodes(out)
        if curve.empty or (curve["episodes"].max() if done is None else done) < s.total_episodes:
            missing.append(unit.key)
            continue
        # curves and episodes are counted in decision-stage episodes: the graph pre-training stage comes before 0
        filtered = bool(s.overrides.get("action_filter", False))  # the learner plays through the action filter
        rival_filtered = bool(s.opponent_overrides.get("action_filter", False))  # head to head: the other learner
        curve = curve.assign(agent=s.agent, opponent=s.opponent, seed=s.seed, group=label, filtered=filtered,
                             rival_filtered=rival_filtered, task=s.task,
                             episodes=curve["episodes"] - s.stage1)  # fmt: skip
        seconds += float(curve["train_seconds"].max())
        if not s.learn:
            controls.append(curve)
            continue
        frames.append(curve)
        if (out / "episodes.parquet").is_file():
            ep = pd.read_parquet(out / "episodes.parquet")
            played.append(ep.assign(agent=s.agent, opponent=s.opponent, seed=s.seed, group=label, filtered=filtered,
                                    episode=ep["episode"] - s.stage1))  # fmt: skip
        for path in sorted(out.glob("curve_*.parquet")):
            name = path.stem.removeprefix("curve_")
            tags = {"agent": s.agent, "opponent": s.opponent, "seed": s.seed, "group": label, "run": unit.key}
            extra.setdefault(name, []).append(pd.read_parquet(path).assign(**tags))
    matches = {}
    for unit in tournament_units(suite, scale, results):
        path = Path(unit["out"]) / "summary.json"
        if path.is_file():
            matches[unit["label"]] = json.loads(path.read_text())
        else:
            missing.append(unit["key"])
    missing += [unit["key"] for unit in graph_game_units(suite, scale, results) if not graph_game_done(unit)]
    curves = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    extra_frames = {k: pd.concat(v, ignore_index=True) for k, v in extra.items()}
    episodes = pd.concat(played, ignore_index=True) if played else pd.DataFrame()
    control_curves = pd.concat(controls, ignore_index=True) if controls else pd.DataFrame()
    return Runs(curves, extra_frames, matches, missing, seconds, episodes, control_curves)


def final_points(curves: pd.DataFrame, agent: str, at: int | None = None) -> pd.DataFrame:
    """Each run's curve point at `at` episodes (default: its last point)."""
    df = curves[curves["agent"] == agent]
    if at is None:
        return df.loc[df.groupby("seed")["episodes"].idxmax()]
    return df[df["episodes"] == at]
