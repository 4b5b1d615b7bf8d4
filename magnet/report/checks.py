"""The learning check's table: rungs (a) and (f) of the ladder (`magnet.rungs`, where the protocol is written), per
run and per learner, with the stage-1 graph-loss check beside it.
"""

from __future__ import annotations

from pathlib import Path

from ..products import makes
from ..rungs import MIN_SEEDS, learning_check_frame
from .inputs import Inputs
from .tables import check_lines, graph_loss_check_frame, graph_loss_lines


@makes("learning-check")
def write_learning_check(inputs: Inputs) -> list[Path]:
    suite, runs, scale, out = inputs.suite, inputs.runs, inputs.scale, inputs.out
    frame = learning_check_frame(suite, runs)
    graph = graph_loss_check_frame(runs)
    lines = [
        f"Learning check at scale `{scale}` (suite `{suite.name}`; each group's budget and config are in the suite "
        "file): per run, on the same fixed evaluation games, the trained greedy policy against the untrained greedy "
        "policy, the uniformly random team and the negative control (the same run, same seed and games, with no "
        "update); Wilson 95% intervals. A run passes when the trained lower bound lies above the upper bounds of "
        f"all three; a learner passes when every run passes (at least {MIN_SEEDS}). The control must fail: its "
        "lower bound may not lie above the untrained and random upper bounds. Measure: 'both_alive' (both "
        "learners alive at the end) on the escape task, 'win' on the fight tasks and in the reference game. A "
        "learner `+ filter` plays through the action filter (a departure from the paper); its random team is the "
        "filtered random team.",
        "",
        *check_lines(frame),
    ]
    lines += graph_loss_lines(graph)
    md, csv = out / "learning-check.md", out / "learning-check.csv"
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(frame.to_csv(index=False))
    written = [md, csv]
    if not graph.empty:
        written.append(out / "graph-loss-check.csv")
        written[-1].write_text(graph.to_csv(index=False))
    return written
