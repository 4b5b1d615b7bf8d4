"""Table 1 beside the paper's numbers, and the learning check, as Markdown, CSV and LaTeX."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..stats import t_interval, wilson
from ..suite import Budget
from .runs import Runs, final_points, paper_results

SWITCHES = (("sa", "SA"), ("gs", "GS"), ("mg", "MG"))


def switches(agent: str) -> dict[str, bool]:
    parts = set(agent.split("-")[1:])
    return {key: key in parts for key, _ in SWITCHES}


def _interval(points: pd.DataFrame) -> tuple[float, float, float, str]:
    """Mean win % over runs and its 95% interval (t over runs; Wilson over games with one run)."""
    rates = 100 * points["win_rate"].to_numpy()
    if len(points) >= 2:
        ti = t_interval(rates)
        return ti["mean"], ti["ci"][0], ti["ci"][1], f"t, {len(points)} runs"
    g = points.iloc[0]
    lo, hi = wilson(int(g["wins"]), int(g["games"]))
    return float(rates[0]), 100 * lo, 100 * hi, f"Wilson, 1 run of {int(g['games'])} games"


def table1_frame(runs: Runs, agents: list[str], at: int | None = None) -> pd.DataFrame:
    paper = paper_results()["table1"]["rows"]
    rows = []
    for agent in agents:
        points = final_points(runs.curves, agent, at) if not runs.curves.empty else pd.DataFrame()
        row = {"agent": agent, **{label: "+" if on else "-" for (key, label), on in
                                  zip(SWITCHES, switches(agent).values(), strict=True)}}  # fmt: skip
        if points is None or len(points) == 0:
            row.update(episodes=None, win=None, lo=None, hi=None, interval="not run")
        else:
            mean, lo, hi, how = _interval(points)
            row.update(episodes=int(points["episodes"].max()), win=round(mean, 1), lo=round(lo, 1), hi=round(hi, 1),
                       interval=how)  # fmt: skip
        p = paper.get(agent)
        row["paper"] = p["win"] if p else None
        row["paper_pm"] = p["pm"] if p else None
        if p and row["win"] is not None:
            row["difference"] = round(row["win"] - p["win"], 1)
            row["paper_inside"] = bool(row["lo"] <= p["win"] <= row["hi"])
        else:
            row["difference"] = row["paper_inside"] = None
        rows.append(row)
    return pd.DataFrame(rows)


def _markdown(frame: pd.DataFrame, caption: str) -> str:
    head = "| agent | SA | GS | MG | episodes | win % [95% CI] | paper win % | difference | paper inside CI |"
    lines = [caption, "", head, "|" + "---|" * 9]
    for r in frame.itertuples():
        ours = "not run" if r.win is None or pd.isna(r.win) else f"{r.win:.1f} [{r.lo:.1f}, {r.hi:.1f}]"
        paper = "-" if r.paper is None or pd.isna(r.paper) else f"{r.paper:.1f} ± {r.paper_pm:.1f}"
        diff = "-" if r.difference is None or pd.isna(r.difference) else f"{r.difference:+.1f}"
        inside = "-" if r.paper_inside is None or pd.isna(r.paper_inside) else ("yes" if r.paper_inside else "no")
        episodes = "-" if r.episodes is None or pd.isna(r.episodes) else f"{int(r.episodes):,}"
        lines.append(f"| `{r.agent}` | {r.SA} | {r.GS} | {r.MG} | {episodes} | {ours} | {paper} | {diff} | {inside} |")
    return "\n".join(lines) + "\n"


def _latex(frame: pd.DataFrame, caption: str) -> str:
    lines = [r"\begin{table}[t]", r"\centering", r"\begin{tabular}{cccrr}", r"\hline",
             r"SA & GS & MG & win \% (this suite) & win \% (paper) \\", r"\hline"]  # fmt: skip
    for r in frame.itertuples():
        ours = "--" if r.win is None or pd.isna(r.win) else f"{r.win:.1f} [{r.lo:.1f}, {r.hi:.1f}]"
        paper = "--" if r.paper is None or pd.isna(r.paper) else f"{r.paper:.1f} $\\pm$ {r.paper_pm:.1f}"
        lines.append(f"{r.SA} & {r.GS} & {r.MG} & {ours} & {paper} \\\\")
    lines += [r"\hline", r"\end{tabular}", f"\\caption{{{caption.replace('%', chr(92) + '%')}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def write_table1(runs: Runs, agents: list[str], budget: Budget, scale: str, out: Path) -> list[Path]:
    caption = (
        f"Table 1 at scale `{scale}` ({budget.profile} profile): win % against the heuristic team after "
        f"{budget.episodes:,} stage-2 episodes (stage 1: {budget.graph_episodes:,} graph episodes), "
        f"{budget.seeds} run(s), {budget.eval_games:,} greedy evaluation games per run; 95% interval: Student-t "
        "over runs (Wilson over games with one run). Paper: 50,000 graph episodes, then 50,000 or 500,000 "
        "decision episodes (ambiguity 1); its ± is unexplained." + budget.note
    )
    frame = table1_frame(runs, agents)
    written = []
    tables = [("table1", frame, caption)]
    for at in budget.checkpoint_episodes:
        tables.append((f"table1-at-{at}", table1_frame(runs, agents, at), caption + f" Here: at {at:,} episodes."))
    for name, df, cap in tables:
        for suffix, text in ((".md", _markdown(df, cap)), (".tex", _latex(df, cap)), (".csv", df.to_csv(index=False))):
            path = out / f"{name}{suffix}"
            path.write_text(text)
            written.append(path)
    return written


def _quarter_rates(episodes: pd.DataFrame) -> dict:
    """Win % with Wilson 95% in the first and the last quarter of a run's training games."""
    ep = episodes.sort_values("episode")
    q = max(1, len(ep) // 4)
    out = {}
    for name, part in (("first", ep.head(q)), ("last", ep.tail(q))):
        k, n = int((part["result"] == "win").sum()), len(part)
        lo, hi = wilson(k, n)
        out.update({f"train_{name}_win": 100 * k / n, f"train_{name}_lo": 100 * lo, f"train_{name}_hi": 100 * hi})
    out["train_quarter"] = q
    return out


def learning_check_frame(runs: Runs) -> pd.DataFrame:
    """Per run: the untrained (first point) and trained (last point) greedy win % with Wilson 95%, and the win %
    of the training games themselves (the learner's exploring policy) in the first and the last quarter."""
    rows = []
    for (agent, opponent, seed), group in runs.curves.groupby(["agent", "opponent", "seed"]):
        if len(group) < 2:  # no before and after (graph pre-training alone: see the graph-loss check)
            continue
        first, last = group.loc[group["episodes"].idxmin()], group.loc[group["episodes"].idxmax()]
        row = {
            "agent": agent, "opponent": opponent, "seed": int(seed), "episodes": int(last["episodes"]),
            "games": int(last["games"]), "untrained_win": 100 * first["win_rate"],
            "untrained_lo": 100 * first["win_lo"], "untrained_hi": 100 * first["win_hi"],
            "trained_win": 100 * last["win_rate"], "trained_lo": 100 * last["win_lo"],
            "trained_hi": 100 * last["win_hi"], "learned": bool(last["win_lo"] > first["win_hi"]),
        }  # fmt: skip
        if not runs.episodes.empty:
            mine = runs.episodes[(runs.episodes["agent"] == agent) & (runs.episodes["opponent"] == opponent)
                                 & (runs.episodes["seed"] == seed) & (runs.episodes["episode"] >= 0)]  # fmt: skip
            if len(mine):
                row.update(_quarter_rates(mine))
                row["learned_in_training"] = bool(row["train_last_lo"] > row["train_first_hi"])
        rows.append(row)
    return pd.DataFrame(rows)


def graph_loss_check_frame(runs: Runs) -> pd.DataFrame:
    """Per MAGnet agent, over seeds: the stage-1 graph loss per row at the start and at the end, two ways.

    "fixed games": Eq. 5 of the graph network at stage 1's start and end, on the same fixed games for every
    point and seed (the learner's "graph_probe" curve, `magnet.model.probe`); "online": of the graphs made while
    playing the first and the last block of training games. The loss falls when every seed's end lies below
    every seed's start (the ranges over seeds do not overlap)."""
    measures = []
    fixed = runs.extra.get("graph_probe")
    if fixed is not None and not fixed.empty:
        for (agent, seed), g in fixed.groupby(["agent", "seed"]):
            g = g.sort_values("episodes")["fixed_graph_loss_per_row"]
            if len(g) >= 2:
                measures.append(("fixed games", agent, int(seed), g.iloc[0], g.iloc[-1]))
    online = runs.extra.get("graph_loss")
    if online is not None and "online_loss_per_row" in online:
        stage1 = online[(online["stage"] == 1)].dropna(subset=["online_loss_per_row"])
        for (agent, seed), g in stage1.groupby(["agent", "seed"]):
            g = g.sort_values("episodes")["online_loss_per_row"]
            if len(g) >= 2:
                measures.append(("online blocks", agent, int(seed), g.iloc[0], g.iloc[-1]))
    rows = []
    frame = pd.DataFrame(measures, columns=["measure", "agent", "seed", "first", "last"])
    for (measure, agent), g in frame.groupby(["measure", "agent"], sort=False):
        first, last = g["first"].to_numpy(float), g["last"].to_numpy(float)
        rows.append({
            "agent": agent, "measure": measure, "seeds": len(g), "first_mean": first.mean(), "first_min": first.min(),
            "first_max": first.max(), "last_mean": last.mean(), "last_min": last.min(), "last_max": last.max(),
            "falls": bool(last.max() < first.min()),
        })  # fmt: skip
    return pd.DataFrame(rows)


def _graph_loss_lines(frame: pd.DataFrame) -> list[str]:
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
        "| agent | measure | seeds | start | end | falls |",
        "|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        start = f"{r['first_mean']:.3f} [{r['first_min']:.3f}, {r['first_max']:.3f}]"
        end = f"{r['last_mean']:.3f} [{r['last_min']:.3f}, {r['last_max']:.3f}]"
        lines.append(f"| `{r['agent']}` | {r['measure']} | {r['seeds']} | {start} | {end} | "
                     f"{'yes' if r['falls'] else 'no'} |")  # fmt: skip
    return lines


def write_learning_check(runs: Runs, budget: Budget, scale: str, out: Path) -> list[Path]:
    frame = learning_check_frame(runs)
    graph = graph_loss_check_frame(runs)
    lines = [
        f"Learning check at scale `{scale}` ({budget.profile} profile, {budget.episodes:,} training episodes unless "
        "the suite gives a group its own budget): greedy win % of each learner before and after training over "
        f"{budget.eval_games} evaluation games on fixed seeds, "
        "and the win % of its training games (its exploring policy) in the first and the last quarter of training; "
        "Wilson 95% intervals. 'learned' means the later interval lies above the earlier one. The training-game "
        "measure also moves with an exploration schedule (DQN's epsilon decays), so it is evidence only for learners "
        "whose exploration is fixed (MADDPG's Gumbel sampling).",
        "",
        "| agent | opponent | seed | greedy, untrained | greedy, trained | learned (greedy) | training games, first "
        "quarter | training games, last quarter | learned (training games) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        g0 = f"{r['untrained_win']:.1f} [{r['untrained_lo']:.1f}, {r['untrained_hi']:.1f}]"
        g1 = f"{r['trained_win']:.1f} [{r['trained_lo']:.1f}, {r['trained_hi']:.1f}]"
        t0 = t1 = "-"
        if "train_first_win" in r and not pd.isna(r["train_first_win"]):
            t0 = f"{r['train_first_win']:.1f} [{r['train_first_lo']:.1f}, {r['train_first_hi']:.1f}]"
            t1 = f"{r['train_last_win']:.1f} [{r['train_last_lo']:.1f}, {r['train_last_hi']:.1f}]"
        lt = "-" if t0 == "-" else ("yes" if r["learned_in_training"] else "no")
        lines.append(f"| `{r['agent']}` | {r['opponent']} | {r['seed']} | {g0} | {g1} | "
                     f"{'yes' if r['learned'] else 'no'} | {t0} | {t1} | {lt} |")  # fmt: skip
    lines += _graph_loss_lines(graph)
    md, csv = out / "learning-check.md", out / "learning-check.csv"
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(frame.to_csv(index=False))
    written = [md, csv]
    if not graph.empty:
        written.append(out / "graph-loss-check.csv")
        written[-1].write_text(graph.to_csv(index=False))
    return written
