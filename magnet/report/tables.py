"""Table 1 beside the paper's numbers, and the learning check, as Markdown, CSV and LaTeX.

Each learner's row gives the mean win % over runs with its logit-scale t interval (`stats.rate_over_runs`, the
interval the learning claims are read with) and, beside it, the runs' interquartile mean with its stratified
bootstrap interval (`aggregates.iqm_over_runs`), the figure MARL papers report (docs/PROTOCOL.md#bootstrap).
The strata are what the runs were trained for: their opponent and task (`run_strata`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..aggregates import INTERVAL_METHOD as AGGREGATE_METHOD
from ..aggregates import improvement_over_runs, iqm_over_runs
from ..model.config import SWITCH_LABELS, VARIANTS
from ..products import makes
from ..rungs import FIGHT_BAR, learning_check_frame, levels_frame, verdicts
from ..stats import RATE_INTERVAL_METHOD, rate_over_runs
from .gate import LEVEL_LABELS, NOT_COMPLETE, gate_row, learning_gate, on_task, runs_text, suite_gates, where_trained
from .inputs import Inputs
from .levels import read_levels
from .runs import Runs, final_points, paper_results

SWITCHES = tuple((label.lower(), label) for label in SWITCH_LABELS)  # (key, column): ("sa", "SA"), ...
STRATA = ("opponent", "task")  # a run's stratum: the team it trained against and how its games start


def switches(agent: str) -> dict[str, bool]:
    """The agent's switches by key, from MAGnet's variant table; an agent that is no variant has none on."""
    on = VARIANTS.get(agent, (False,) * len(SWITCHES))
    return {key: bool(flag) for (key, _), flag in zip(SWITCHES, on, strict=True)}


def _interval(points: pd.DataFrame) -> dict:
    """Mean win % over runs, its 95% interval over runs (`stats.rate_over_runs`), each run's win % and its label."""
    ci = rate_over_runs(points["wins"], points["games"])
    label = f"logit t, {ci['n']} runs" if ci["n"] > 1 else f"Wilson, 1 run of {int(points['games'].iloc[0])} games"
    return {"mean": 100 * ci["mean"], "lo": 100 * ci["ci"][0], "hi": 100 * ci["ci"][1],
            "runs": [100 * r for r in ci["runs"]], "interval": label}  # fmt: skip


def run_strata(points: pd.DataFrame) -> dict[tuple, np.ndarray]:
    """Each run's win % at its point (one row per run), grouped by stratum (`STRATA`, the columns the points have):
    the runs an aggregate over runs resamples within (docs/PROTOCOL.md#bootstrap)."""
    if points.empty:
        raise ValueError("an aggregate over runs needs at least one run's point")
    keys = [c for c in STRATA if c in points]
    rates = (100 * points["wins"] / points["games"]).astype(np.float64)
    if not keys:
        return {(): rates.to_numpy()}
    return {key if isinstance(key, tuple) else (key,): rates.loc[g.index].to_numpy()
            for key, g in points.groupby(keys, sort=True, dropna=False)}  # fmt: skip


def iqm_interval(points: pd.DataFrame) -> dict:
    """The runs' interquartile mean win % with its 95% stratified bootstrap interval (`aggregates.iqm_over_runs`):
    `iqm`, `lo`, `hi` in %."""
    boot = iqm_over_runs(list(run_strata(points).values()))
    return {"iqm": boot["estimate"], "lo": boot["ci"][0], "hi": boot["ci"][1]}


def final_runs(curves: pd.DataFrame, agents: list[str]) -> pd.DataFrame:
    """The last curve point of every run of `agents`, one row per run."""
    found = [final_points(curves, agent) for agent in agents] if not curves.empty else []
    return pd.concat(found, ignore_index=True) if found else pd.DataFrame()


def improvement(curves: pd.DataFrame, better: list[str], worse: list[str]) -> dict | None:
    """P(X > Y) of the runs of `better` over those of `worse` at their last points, with its 95% stratified
    bootstrap interval (`aggregates.improvement_over_runs`) over the strata both sides have; None when a side has
    no runs or they share no stratum."""
    x_points, y_points = final_runs(curves, better), final_runs(curves, worse)
    if x_points.empty or y_points.empty:
        return None
    x, y = run_strata(x_points), run_strata(y_points)
    shared = sorted(set(x) & set(y), key=str)
    if not shared:
        return None
    boot = improvement_over_runs([x[k] for k in shared], [y[k] for k in shared])
    return {"estimate": boot["estimate"], "ci": boot["ci"], "runs": boot["runs"], "method": AGGREGATE_METHOD}


def _level_rows(levels: pd.DataFrame | None) -> list[dict]:
    """The reference levels as rows under the learners: Wilson 95% over their games, nothing to compare in the paper."""
    rows = []
    for r in [] if levels is None else levels.to_dict("records"):
        rows.append({"kind": "level", "agent": r["agent"], "SA": "-", "GS": "-", "MG": "-", "episodes": None,
                     "win": r["win"], "lo": r["win_lo"], "hi": r["win_hi"], "iqm": None, "iqm_lo": None,
                     "iqm_hi": None, "runs": "-",
                     "interval": f"Wilson, {int(r['games'])} games", "beats_static": None, "gate": "-", "paper": None,
                     "paper_pm": None, "difference": None, "paper_inside": None})  # fmt: skip
    return rows


def table1_frame(
    runs: Runs,
    agents: list[str],
    at: int | None = None,
    levels: pd.DataFrame | None = None,
    gates: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """One row per agent (its final or `at` points over runs), then one per reference level when they are measured.

    `beats_static` is the agent's gate: the learning gate (`gate.learning_gate`) by default, True or False, None
    without levels, or its row of `gates` (the suite's `gate.suite_gates`: rung (f) on a fight task); `iqm`,
    `iqm_lo`, `iqm_hi`: the runs' interquartile mean win % with its stratified bootstrap interval (`iqm_interval`),
    None for levels (fixed agents have no runs to aggregate). The paper's value is compared only where `gates` is
    None or holds rung (b) rows (the paper's protocol)."""
    paper = paper_results()["table1"]["rows"]
    rows = []
    for agent in agents:
        points = final_points(runs.curves, agent, at) if not runs.curves.empty else pd.DataFrame()
        row = {"kind": "learner", "agent": agent, **{label: "+" if on else "-" for (key, label), on in
                                                     zip(SWITCHES, switches(agent).values(), strict=True)}}  # fmt: skip
        if points is None or len(points) == 0:
            row.update(episodes=None, win=None, lo=None, hi=None, iqm=None, iqm_lo=None, iqm_hi=None, runs="-",
                       interval="not run", beats_static=None, gate="-")  # fmt: skip
        else:
            points = points.sort_values("seed")
            ci = _interval(points)
            iqm = iqm_interval(points)
            heuristic = gate_row(
                learning_gate(points, levels, at) if gates is None else gates, agent, str(points["opponent"].iloc[0])
            )
            row.update(episodes=int(points["episodes"].max()), win=round(ci["mean"], 1), lo=round(ci["lo"], 1),
                       hi=round(ci["hi"], 1), iqm=round(iqm["iqm"], 1), iqm_lo=round(iqm["lo"], 1),
                       iqm_hi=round(iqm["hi"], 1), runs=runs_text(ci["runs"]), interval=ci["interval"],
                       beats_static=None if heuristic is None else heuristic["passed"],
                       gate=_gate_text(heuristic, levels))  # fmt: skip
        p = paper.get(agent)
        row["paper"] = p["win"] if p else None
        row["paper_pm"] = p["pm"] if p else None
        if p and row["win"] is not None and (gates is None or (gates["rung"] == "b").all()):
            row["difference"] = round(row["win"] - p["win"], 1)
            row["paper_inside"] = bool(row["lo"] <= p["win"] <= row["hi"])
        else:
            row["difference"] = row["paper_inside"] = None
        rows.append(row)
    return pd.DataFrame(rows + _level_rows(levels))


def _gate_text(row: dict | None, levels: pd.DataFrame | None) -> str:
    if row is None:
        return "not evaluated against the heuristic team"
    if row["rung"] == "f":
        return NOT_COMPLETE if row["passed"] is None else ("yes" if row["passed"] else "no")
    if row["passed"] is None:
        return "levels not measured" if levels is None else "no always-stop level"
    return "yes" if row["passed"] else "no"


def _missing(value) -> bool:
    return value is None or (not isinstance(value, str) and pd.isna(value))


def _markdown(frame: pd.DataFrame, caption: str, gate: str = "beats always stop") -> str:
    head = ("| agent | SA | GS | MG | episodes | win % [95% CI] | IQM win % [95% bootstrap CI] | runs (win % each) | "
            f"{gate} | paper win % | difference | paper inside CI |")  # fmt: skip
    lines = [caption, "", head, "|" + "---|" * 12]
    for r in frame.itertuples():
        ours = "not run" if _missing(r.win) else f"{r.win:.1f} [{r.lo:.1f}, {r.hi:.1f}]"
        iqm = "-" if _missing(r.iqm) else f"{r.iqm:.1f} [{r.iqm_lo:.1f}, {r.iqm_hi:.1f}]"
        paper = "-" if _missing(r.paper) else f"{r.paper:.1f} ± {r.paper_pm:.1f}"
        diff = "-" if _missing(r.difference) else f"{r.difference:+.1f}"
        inside = "-" if _missing(r.paper_inside) else ("yes" if r.paper_inside else "no")
        episodes = "-" if _missing(r.episodes) else f"{int(r.episodes):,}"
        name = f"level: {LEVEL_LABELS.get(r.agent, r.agent)}" if r.kind == "level" else f"`{r.agent}`"
        lines.append(f"| {name} | {r.SA} | {r.GS} | {r.MG} | {episodes} | {ours} | {iqm} | {r.runs} | {r.gate} | "
                     f"{paper} | {diff} | {inside} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _latex(frame: pd.DataFrame, caption: str) -> str:
    lines = [r"\begin{table}[t]", r"\centering", r"\begin{tabular}{cccrrrr}", r"\hline",
             r"SA & GS & MG & win \% (this suite) & IQM win \% & runs & win \% (paper) \\", r"\hline"]  # fmt: skip
    for r in frame.itertuples():
        ours = "--" if _missing(r.win) else f"{r.win:.1f} [{r.lo:.1f}, {r.hi:.1f}]"
        iqm = "--" if _missing(r.iqm) else f"{r.iqm:.1f} [{r.iqm_lo:.1f}, {r.iqm_hi:.1f}]"
        paper = "--" if _missing(r.paper) else f"{r.paper:.1f} $\\pm$ {r.paper_pm:.1f}"
        if r.kind == "level":
            lines.append(f"\\multicolumn{{3}}{{l}}{{level: {LEVEL_LABELS.get(r.agent, r.agent)}}} & {ours} & "
                         f"-- & -- & {paper} \\\\")  # fmt: skip
        else:
            lines.append(f"{r.SA} & {r.GS} & {r.MG} & {ours} & {iqm} & {r.runs} & {paper} \\\\")
    lines += [r"\hline", r"\end{tabular}", f"\\caption{{{caption.replace('%', chr(92) + '%')}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"


@makes("table1")
def write_table1(inputs: Inputs) -> list[Path]:
    name = on_task("table1", inputs.suite)
    if name != "table1":
        return _write_table1_on_task(inputs, name)
    runs, agents, budget, scale, out = inputs.runs, inputs.suite.agents(), inputs.budget, inputs.scale, inputs.out
    levels = read_levels(Path(out).parent, scale)
    where = (
        f" Levels: fixed agents as team A against the heuristic team on the same evaluation seeds (the levels "
        f"suite, results/{scale}/levels.csv), Wilson 95% over their games."
        if levels is not None
        else f" Reference levels not measured at this scale (make levels SCALE={scale}): no learner is gated."
    )
    caption = (
        f"Table 1 at scale `{scale}` ({budget.profile} profile): win % against the heuristic team after "
        f"{budget.episodes:,} stage-2 episodes (stage 1: {budget.graph_episodes:,} graph episodes), "
        f"{budget.seeds} run(s), {budget.eval_games:,} greedy evaluation games per run; 95% interval: "
        f"{RATE_INTERVAL_METHOD}; IQM: the interquartile mean of the runs' win % (the mean of the middle half; the "
        f"mean itself with 3 runs or fewer), its interval a {AGGREGATE_METHOD}, within each opponent and task; "
        "'runs' lists each run's win %. 'beats always stop': the Wilson 95% lower bound of "
        "the runs' pooled final evaluation games lies above the always-stop level's upper bound (the learning "
        "gate; only agents that pass it are compared in REPORT.md)." + where + " Paper: 50,000 graph episodes, "
        "then 50,000 or 500,000 decision episodes (ambiguity 1); its ± is unexplained." + budget.note
    )
    frame = table1_frame(runs, agents, levels=levels)
    tables = [("table1", frame, caption)]
    for at in budget.checkpoint_episodes:
        tables.append((f"table1-at-{at}", table1_frame(runs, agents, at, levels),
                       caption + f" Here: at {at:,} episodes."))  # fmt: skip
    return _write_tables(out, tables)


def _write_tables(
    out: Path, tables: list[tuple[str, pd.DataFrame, str]], gate: str = "beats always stop", footer: str = ""
) -> list[Path]:
    """Each table as .md (with `footer` under it), .tex and .csv."""
    written = []
    for name, df, cap in tables:
        for suffix, text in ((".md", _markdown(df, cap, gate) + footer), (".tex", _latex(df, cap)),
                             (".csv", df.to_csv(index=False))):  # fmt: skip
            path = out / f"{name}{suffix}"
            path.write_text(text)
            written.append(path)
    return written


def _cell(r: dict, name: str) -> str:
    if r[f"{name}_count"] is None or pd.isna(r[f"{name}_count"]):
        return "-"
    return (f"{int(r[f'{name}_count'])}/{int(r[f'{name}_games'])} = {r[f'{name}_rate']:.1f} "
            f"[{r[f'{name}_lo']:.1f}, {r[f'{name}_hi']:.1f}]")  # fmt: skip


def check_lines(frame: pd.DataFrame) -> list[str]:
    """The learning check (`magnet.rungs.learning_check_frame`) as Markdown: one row per run, then per learner."""
    lines = [
        "| learner | task | opponent | measure | seed | untrained | random team | control | trained | passes | "
        "control passes |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        cp = "-" if r["control_passes"] is None else ("yes" if r["control_passes"] else "no")
        lines.append(f"| `{r['learner']}` | {r['task']} | {r['opponent']} | {r['measure']} | {r['seed']} | "
                     f"{_cell(r, 'untrained')} | {_cell(r, 'random')} | {_cell(r, 'control')} | "
                     f"{_cell(r, 'trained')} | {_passes(r['passes'], r['decided'])} | {cp} |")  # fmt: skip
    if not frame.empty:
        lines += ["", "| learner | task | runs | check passes | control fails |", "|---|---|---|---|---|"]
        for v in verdicts(frame).to_dict("records"):
            control_decided = v["complete"] or v["control_settled"]  # a control that passes: "no" now
            lines.append(f"| `{v['learner']}` | {v['task']} | {v['seeds']} | "
                         f"{_passes(v['passes'], v['complete'] or v['settled'])} | "
                         f"{_passes(v['control_fails'], control_decided)} |")  # fmt: skip
    return lines


def _passes(value: bool, decided: bool) -> str:
    """A check's verdict, or NOT_COMPLETE while it waits on its random team or control."""
    return ("yes" if value else "no") if decided else NOT_COMPLETE


def _write_table1_on_task(inputs: Inputs, name: str) -> list[Path]:
    """Table 1's variants on another task (the near fight): each gated by rung (f), the learning check with
    negative controls on its own games, and shown beside the suite's own levels on that task (the random team);
    the paper's column is its standard-game value, shown for reference and not compared."""
    suite, runs, budget, scale = inputs.suite, inputs.runs, inputs.budget, inputs.scale
    gates = suite_gates(suite, runs, None)
    caption = (
        f"Table 1 on {where_trained(suite)} at scale `{scale}` ({budget.profile} profile, suite `{suite.name}`): "
        f"win % of each variant's greedy team after {budget.episodes:,} stage-2 episodes (stage 1: "
        f"{budget.graph_episodes:,} graph episodes), {budget.seeds} run(s), {budget.eval_games:,} fixed evaluation "
        f"games per run on that task; 95% interval: {RATE_INTERVAL_METHOD}; IQM as in Table 1. 'passes rung (f)': "
        f"{FIGHT_BAR} (the learning check, Wilson 95%; only variants that pass it are compared in REPORT.md). "
        "Levels: the suite's own fixed match-ups on the same task and games. Paper: its value on the standard "
        "game against the heuristic team, another protocol, so no difference is read." + budget.note
    )
    if runs.missing:  # a suite stopped part way: what the table does not hold yet
        lacking = ", ".join(runs.missing[:6]) + (", ..." if len(runs.missing) > 6 else "")
        caption += f" Partial: {len(runs.missing)} of the suite's units have no results yet ({lacking})."
    frame = table1_frame(runs, suite.agents(), levels=levels_frame(suite, runs), gates=gates)
    check = [
        "",
        "Rung (f) per run: the trained greedy team against its untrained point, the random team and its "
        "no-update control on the same games (win, Wilson 95%).",
        "",
        *check_lines(learning_check_frame(suite, runs)),
    ]
    return _write_tables(inputs.out, [(name, frame, caption)], gate="passes rung (f)", footer="\n".join(check) + "\n")


def graph_loss_check_frame(runs: Runs) -> pd.DataFrame:
    """Per MAGnet agent and [[train]] group, over seeds: the stage-1 graph loss per row at the start and the end.

    "fixed games": Eq. 5 of the graph network at stage 1's start and end, on the same fixed games for every
    point and seed (the learner's "graph_probe" curve, `magnet.model.probe`); "online": of the graphs made while
    playing the first and the last block of training games. Each run is read on its own (groups of one agent
    share seeds, and a run without a stage 1, such as an escape-task run, has its start probe only, on its own
    task's games). The loss falls when every seed's end lies below every seed's start (the ranges over seeds do
    not overlap)."""
    fixed = runs.extra.get("graph_probe")
    online = runs.extra.get("graph_loss")
    if online is not None and "online_loss_per_row" in online:
        online = online[(online["stage"] == 1)].dropna(subset=["online_loss_per_row"])
    else:
        online = None
    measures = []
    for measure, curve, column in (("fixed games", fixed, "fixed_graph_loss_per_row"),
                                   ("online blocks", online, "online_loss_per_row")):  # fmt: skip
        if curve is None or curve.empty:
            continue
        for (agent, group, _), g in curve.groupby(["agent", "group", "run"], sort=False, dropna=False):
            loss = g.sort_values("episodes")[column]
            if len(loss) >= 2:
                measures.append((measure, agent, group, int(g["seed"].iloc[0]), loss.iloc[0], loss.iloc[-1]))
    rows = []
    frame = pd.DataFrame(measures, columns=["measure", "agent", "group", "seed", "first", "last"])
    for (measure, agent, group), g in frame.groupby(["measure", "agent", "group"], sort=False, dropna=False):
        first, last = g["first"].to_numpy(float), g["last"].to_numpy(float)
        rows.append({
            "agent": agent, "group": group, "measure": measure, "seeds": len(g), "first_mean": first.mean(),
            "first_min": first.min(), "first_max": first.max(), "last_mean": last.mean(), "last_min": last.min(),
            "last_max": last.max(), "falls": bool(last.max() < first.min()),
        })  # fmt: skip
    return pd.DataFrame(rows)


def graph_loss_lines(frame: pd.DataFrame) -> list[str]:
    if frame.empty:
        return []
    lines = [
        "",
        "Stage-1 graph loss per graph row (Eq. 5): mean [min, max] over seeds at the start and at the end of "
        "stage 1; 'falls' means every seed's end lies below every seed's start. 'fixed games': the graph network "
        "scored at stage 1's start and end on the same fixed games (heuristic team in the learner's "
        "seats, evaluation seeds); 'online blocks': the graphs made while playing the first and the last block of "
        "training games, whose events differ from block to block.",
        "",
        "| agent | group | measure | seeds | start | end | falls |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        start = f"{r['first_mean']:.3f} [{r['first_min']:.3f}, {r['first_max']:.3f}]"
        end = f"{r['last_mean']:.3f} [{r['last_min']:.3f}, {r['last_max']:.3f}]"
        group = r["group"] if isinstance(r["group"], str) and r["group"] else "-"
        lines.append(f"| `{r['agent']}` | {group} | {r['measure']} | {r['seeds']} | {start} | {end} | "
                     f"{'yes' if r['falls'] else 'no'} |")  # fmt: skip
    return lines
