"""The CI regression check: a suite's outcome against the reference kept under results/reference/<suite>/.

Deterministic outcomes must be equal: the fixed match-ups' counts and each
run's first round of training games (played before any learning changed the
policy). Learned outcomes must agree statistically: each reference win rate
(greedy before and after training, and the training games' own in the first
and last quarter) lies inside the new run's 99% Wilson interval. Checks that held must still hold (the
stage-1 graph loss falls, as the learning check judges it). A learned outcome (the trained rate, the training
games' first and last quarter: a learner's gradient steps start inside the first quarter) is compared only
against a reference made on the same CPU kind (`provenance.cpu_kind`: the model name, the vendor's family /
model / stepping and the instruction set torch dispatches to): another CPU's float kernels round differently,
a run's updates drift apart from the first one on, and a learner that has not converged ends at another rate
(the DQN check read 359 and 44 of 400 on two CPU kinds, same code and seed); there the checks that held (the
learning check passes, its control fails) are the test, and the rate is printed beside them.
`update_reference` rewrites the reference deliberately (`make smoke-update`), stamped with its commit and CPU kind.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ..harness.tasks import MEASURES
from ..provenance import cpu_kind, git_commit
from ..rungs import learning_check_frame, verdicts
from ..stats import wilson
from ..suite import RESULTS_DIR, Suite, train_units
from .runs import load_runs
from .tables import graph_loss_check_frame

REFERENCE_DIR = Path(__file__).resolve().parent.parent.parent / "results" / "reference"
CHECK_CONFIDENCE = 0.99


def snapshot(suite: Suite, scale: str, results: Path = RESULTS_DIR) -> dict:
    """What the regression check compares, read from the suite's stored runs."""
    runs = load_runs(suite, scale, results)
    if runs.missing:
        raise ValueError(f"suite {suite.name} ({scale}) is not finished: missing {', '.join(runs.missing)}")
    exact: dict = {}
    for label, summary in runs.matches.items():
        exact[f"match {label}"] = {k: summary[k] for k in ("games", "wins", "ties", "losses", "mean_length")}
    statistical: dict = {}
    for unit in train_units(suite, scale, results):
        run = unit.settings
        episodes = pd.read_parquet(Path(unit.out) / "episodes.parquet").sort_values("episode")
        first = episodes.head(run.batch_games)
        exact[f"first round {unit.key}"] = {"results": list(first["result"]), "lengths": list(first["length"])}
        kept = runs.curves if run.learn else runs.controls
        filtered = bool(run.overrides.get("action_filter", False))
        curve = kept[(kept["agent"] == run.agent) & (kept["seed"] == run.seed) & (kept["opponent"] == run.opponent)
                     & (kept["task"] == run.task) & (kept["filtered"] == filtered)]  # fmt: skip
        measure = MEASURES[run.task]
        count = "wins" if measure == "win" else measure
        q = max(1, len(episodes) // 4)
        for name, part in (("first", episodes.head(q)), ("last", episodes.tail(q))):
            wins = int((part["result"] == "win").sum())
            statistical[f"training games, {name} quarter, {unit.key}"] = {"wins": wins, "games": len(part)}
        for name, row in (("untrained", curve.loc[curve["episodes"].idxmin()]),
                          ("trained", curve.loc[curve["episodes"].idxmax()])):  # fmt: skip
            statistical[f"{name} {measure} rate {unit.key}"] = {"wins": int(row[count]), "games": int(row["games"])}
    holds = {}
    graph = graph_loss_check_frame(runs)
    for r in graph.to_dict("records"):
        twins = ((graph["measure"] == r["measure"]) & (graph["agent"] == r["agent"])).sum()
        which = f" ({r['group']})" if twins > 1 else ""  # an agent with stage 1 in two groups: name the group
        holds[f"stage-1 graph loss falls ({r['measure']}), {r['agent']}{which}"] = r["falls"]
    checked = learning_check_frame(suite, runs)
    if not checked.empty:
        for v in verdicts(checked).to_dict("records"):
            holds[f"learning check passes ({v['task']}), {v['learner']}"] = v["passes"]
            holds[f"negative control fails ({v['task']}), {v['learner']}"] = v["control_fails"]
    return {"suite": suite.name, "scale": scale, "cpu": cpu_kind(), "exact": exact, "statistical": statistical,
            "holds": holds}  # fmt: skip


# Outcomes that depend on the updates' float rounding (DQN's first gradient step comes inside its first quarter).
LEARNED = ("trained ", "training games, first quarter", "training games, last quarter")


def _reference_path(suite: Suite, scale: str, reference: Path) -> Path:
    return Path(reference) / scale / f"{suite.name}.json"


def update_reference(suite: Suite, scale: str, results: Path = RESULTS_DIR, reference: Path = REFERENCE_DIR) -> Path:
    ref = {**snapshot(suite, scale, results), "commit": git_commit()}
    path = _reference_path(suite, scale, reference)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(ref, indent=1) + "\n")
    return path


def compare(
    suite: Suite, scale: str, results: Path = RESULTS_DIR, reference: Path = REFERENCE_DIR
) -> tuple[list[str], list[str]]:
    """(regressions, agreements): one line each, saying what moved and by how much."""
    path = _reference_path(suite, scale, reference)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no reference for suite {suite.name} at {scale}; run `make smoke-update`")
    ref = json.loads(path.read_text())
    new = snapshot(suite, scale, results)
    commit = ref.get("commit") or "unknown commit"
    bad, good = [], []
    for key, want in ref["exact"].items():
        got = new["exact"].get(key)
        if got == want:
            good.append(f"{key}: equal")
        else:
            bad.append(f"{key}: expected {want} (reference at {commit}), got {got}")
    for key, want in ref["statistical"].items():
        got = new["statistical"].get(key)
        if got is None:
            bad.append(f"{key}: missing from this run (reference at {commit})")
            continue
        lo, hi = wilson(got["wins"], got["games"], CHECK_CONFIDENCE)
        rate, ref_rate = got["wins"] / got["games"], want["wins"] / want["games"]
        line = (f"{key}: reference {100 * ref_rate:.1f}% (at {commit}), now {100 * rate:.1f}% "
                f"[99% CI {100 * lo:.1f}, {100 * hi:.1f}], moved {100 * (rate - ref_rate):+.1f} points")  # fmt: skip
        if lo <= ref_rate <= hi:
            good.append(line)
        elif key.startswith(LEARNED) and ref.get("cpu") != new["cpu"]:
            good.append(f"{line}; not compared: reference made on {ref.get('cpu') or 'another CPU'}")
        else:
            bad.append(line)
    for key, want in ref.get("holds", {}).items():
        got = new["holds"].get(key)
        line = f"{key}: {'yes' if got else 'no' if got is not None else 'missing'} (reference at {commit}: "
        (bad if want and not got else good).append(line + f"{'yes' if want else 'no'})")
    return bad, good
