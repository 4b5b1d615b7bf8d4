"""Reference levels: each fixed agent of the levels suite against the heuristic team, as a table to read learners by.

`write_levels` turns the suite's match summaries into results/<scale>/levels.md
and levels.csv (one row per match, in suite order); `read_levels` and `level`
give other reports those rows, so a learner's win % can be drawn beside the
win % of "always stop" and the other levels.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..stats import wilson
from ..suite import Budget, Suite
from .runs import Runs

COLUMNS = ["agent", "games", "wins", "ties", "losses", "win", "win_lo", "win_hi", "tie", "loss", "mean_length"]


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
    return pd.DataFrame(rows, columns=COLUMNS)


def _opponents(suite: Suite) -> str:
    names = sorted({m.team_b for m in suite.tournaments})
    return " and ".join(f"the `{name}` team" for name in names)


def write_levels(suite: Suite, runs: Runs, budget: Budget, scale: str, out: Path) -> list[Path]:
    """levels.md (with its caption) and levels.csv under `out`."""
    frame = levels_frame(suite, runs)
    lines = [
        f"Reference levels at scale `{scale}`: each fixed agent as team A against {_opponents(suite)} (team B), "
        f"{budget.eval_games:,} games on the evaluation seeds the learners are measured on (game i seeded by "
        "SeedSequence(0, spawn_key=(evaluation, 0, i)); team A on seats 0 and 2 in even games, 1 and 3 in odd ones). "
        "Win, tie and loss in % of games; win % with its Wilson 95% interval over games; mean game length in steps.",
        "",
        "| agent | games | wins | ties | losses | win % [95% CI] | tie % | loss % | mean length |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        lines.append(f"| `{r['agent']}` | {r['games']:,} | {r['wins']} | {r['ties']} | {r['losses']} | "
                     f"{r['win']:.1f} [{r['win_lo']:.1f}, {r['win_hi']:.1f}] | {r['tie']:.1f} | {r['loss']:.1f} | "
                     f"{r['mean_length']:.1f} |")  # fmt: skip
    missing = [m.label for m in suite.tournaments if m.label not in runs.matches]
    if missing:
        lines += ["", f"Not played yet: {', '.join(missing)}."]
    md, csv = out / "levels.md", out / "levels.csv"
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(frame.to_csv(index=False))
    return [md, csv]


def read_levels(results: Path, scale: str) -> pd.DataFrame | None:
    """The levels table written at `scale` under `results`; None when the levels suite has not been run there."""
    path = Path(results) / scale / "levels.csv"
    return pd.read_csv(path) if path.is_file() else None


def level(frame: pd.DataFrame | None, agent: str) -> dict | None:
    """The levels row of `agent` (team A's name) as a dict; None when it is not in the table."""
    if frame is None:
        return None
    rows = frame[frame["agent"] == agent]
    return rows.iloc[0].to_dict() if len(rows) else None
