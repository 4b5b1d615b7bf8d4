"""Reference levels: each fixed agent of the levels suite against the heuristic team, as a table to read learners by.

`write_levels` turns the suite's match summaries (`magnet.rungs.levels_frame`) into
results/<scale>/levels.md and levels.csv (one row per match, in suite order); `read_levels` and `level`
give other reports those rows, so a learner's win % can be drawn beside the
win % of "always stop" and the other levels.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..products import makes
from ..rungs import LEVEL_COLUMNS, levels_frame
from ..rungs import level as level
from ..rungs import level_name as level_name
from ..suite import Suite
from .inputs import Inputs

COLUMNS = LEVEL_COLUMNS
PAPER_HEADLINE = 71.3  # MAGnet-SA-GS-MG's win % against the heuristic team in the paper's Table 1


def filter_note(frame: pd.DataFrame) -> str:
    """What the action filter gives with no learning, in words, where the filtered heuristic was played."""
    row = level(frame, "filtered:agent=heuristic")
    if row is None:
        return ""
    reach = "reaches" if row["win_hi"] >= PAPER_HEADLINE else "stays below"
    return (
        f"The heuristic through the action filter, with no learning, wins {row['win']:.1f}% "
        f"[{row['win_lo']:.1f}, {row['win_hi']:.1f}]: it {reach} the paper's headline ({PAPER_HEADLINE}%, "
        "MAGnet-SA-GS-MG). A learner that plays through the filter is judged against the `filtered:` levels."
    )


def _opponents(suite: Suite) -> str:
    names = sorted({m.team_b for m in suite.tournaments})
    return " and ".join(f"the `{name}` team" for name in names)


@makes("levels")
def write_levels(inputs: Inputs) -> list[Path]:
    """levels.md (with its caption) and levels.csv under `out`."""
    suite, runs, budget, scale, out = inputs.suite, inputs.runs, inputs.budget, inputs.scale, inputs.out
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
    note = filter_note(frame)
    if note:
        lines += ["", note]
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
