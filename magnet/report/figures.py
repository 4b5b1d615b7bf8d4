"""The paper's figures from a suite's runs: mean curves with 95% bands (docs/PROTOCOL.md#bootstrap), PNG and PDF.

A win-rate curve over runs is the mean of the runs' win % at each evaluation point, its band the logit-scale t
interval over runs (`stats.rate_over_runs`); at the last point a diamond with an error bar, repeated in the
legend, gives the interquartile mean of the runs' final win % with its stratified bootstrap interval
(`tables.iqm_interval`), the figure MARL papers report.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ..aggregates import INTERVAL_METHOD as AGGREGATE_METHOD  # noqa: E402
from ..products import makes  # noqa: E402
from ..rungs import levels_frame  # noqa: E402
from ..stats import RATE_INTERVAL_METHOD, rate_over_runs, t_interval, wilson  # noqa: E402
from ..suite import Budget, Suite, load_suite  # noqa: E402
from .gate import LEVEL_LABELS, learning_gate, on_task, rival_curves, where_trained  # noqa: E402
from .graphloss import graph_loss_effects, power_sentence  # noqa: E402
from .inputs import Inputs  # noqa: E402
from .levels import level, level_name, read_levels  # noqa: E402
from .runs import Runs, final_points, load_runs, paper_results  # noqa: E402
from .tables import iqm_interval  # noqa: E402

LABELS = {
    "magnet-sa-gs-mg": "MAGNet-SA-GS-MG", "magnet-sa-gs": "MAGNet-SA-GS", "magnet-sa-mg": "MAGNet-SA-MG",
    "magnet-sa": "MAGNet-SA", "magnet-gs-mg": "MAGNet-GS-MG", "magnet-gs": "MAGNet-GS", "magnet-mg": "MAGNet-MG",
    "magnet": "MAGNet", "dqn": "DQN", "mctsnet": "MCTSNet", "maddpg": "MADDPG",
}  # fmt: skip


LEVELS_DRAWN = ("static", "dodger")  # the reference levels drawn beside the Default line
# with the filter, the heuristic's filtered level is drawn too (the unfiltered heuristic's is the Default line)
FILTERED_ALSO = "heuristic"
FINAL_IQM = (
    " Lines: the mean of the runs' win % at each point, inside the band named above; diamonds just right of the "
    "last point (and the legend's figure): the interquartile mean of the runs' final win % (the mean with 3 runs or "
    f"fewer), its error bar a {AGGREGATE_METHOD} within each opponent and task."
)


def figure_caption(budget: Budget, scale: str, what: str, staged: str = "", bands: str = RATE_INTERVAL_METHOD) -> str:
    """`staged`: who plays the graph episodes first, where not every curve's learner does (Fig. 2a: MAGnet);
    `bands`: how the bands over runs are taken."""
    after = f"after {budget.graph_episodes:,} graph episodes" if budget.graph_episodes else ""
    if after:
        after = f" ({staged} {after})" if staged else f" {after}"
    return (
        f"{what} — scale {scale} ({budget.profile} profile): {budget.episodes:,} training episodes"
        + after
        + f", {budget.seeds} run(s), {budget.eval_games} evaluation games per point; bands: 95% {bands}."
        + budget.note
    )


def caption_title(fig, text: str, fontsize: float = 9) -> None:
    """The caption as the figure's title, wrapped to the figure's width: on one line it widened the saved image."""
    chars = max(40, int(fig.get_figwidth() * 130 / fontsize))  # about 14 characters per inch at 9 pt
    fig.suptitle(textwrap.fill(text, chars), fontsize=fontsize, y=1.0, va="bottom")


def save_figure(fig, out: Path, name: str, dpi: int = 120) -> list[Path]:
    paths = [out / f"{name}.png", out / f"{name}.pdf"]
    for path in paths:
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return paths


def _win_band(wins, games) -> dict:
    """Mean win % over runs with its 95% band (`stats.rate_over_runs`), in %."""
    ci = rate_over_runs(wins, games)
    return {"mean": 100 * ci["mean"], "lo": 100 * ci["ci"][0], "hi": 100 * ci["ci"][1], "runs": ci["n"]}


def curve_bands(curves: pd.DataFrame, agent: str) -> pd.DataFrame:
    """Per evaluation point of `agent`: mean win % over runs with its 95% band (`stats.rate_over_runs`)."""
    rows = []
    for episodes, group in curves[curves["agent"] == agent].groupby("episodes"):
        rows.append({"episodes": int(episodes), **_win_band(group["wins"], group["games"])})
    return pd.DataFrame(rows)


def final_iqm(curves: pd.DataFrame, agent: str) -> dict:
    """The interquartile mean of `agent`'s runs' final win % with its bootstrap interval (`tables.iqm_interval`),
    and the episodes of the last point (`episodes`), where the figures draw it."""
    points = final_points(curves, agent)
    return iqm_interval(points) | {"episodes": int(points["episodes"].max())}


def _curves(ax, runs: Runs, agents: list[str]) -> None:
    """Each agent's mean curve with its band, and its final IQM as a diamond with an error bar (`FINAL_IQM`), the
    diamonds set a little apart to the right of the last point so that they do not hide one another."""
    for k, agent in enumerate(agents):
        agg = curve_bands(runs.curves, agent) if not runs.curves.empty else pd.DataFrame()
        if agg.empty:
            continue
        final = final_iqm(runs.curves, agent)
        label = f"{LABELS.get(agent, agent)} (final IQM {final['iqm']:.1f} [{final['lo']:.1f}, {final['hi']:.1f}])"
        (line,) = ax.plot(agg["episodes"], agg["mean"], label=label, marker="o", markersize=3)
        ax.fill_between(agg["episodes"], agg["lo"], agg["hi"], color=line.get_color(), alpha=0.2, linewidth=0)
        # a percentile interval may leave out its own estimate: the error bar is then cut at the marker
        below, above = max(0.0, final["iqm"] - final["lo"]), max(0.0, final["hi"] - final["iqm"])
        dodge = 0.012 * (k + 1) * max(1, int(agg["episodes"].max()) - int(agg["episodes"].min()))
        ax.errorbar([final["episodes"] + dodge], [final["iqm"]], yerr=[[below], [above]], fmt="D", markersize=5,
                    markerfacecolor="none", color=line.get_color(), capsize=3)  # fmt: skip
    ax.set_xlabel("Number of episodes")
    ax.set_ylabel("Win %")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)


def default_line(ax, runs: Runs, label: str = "Default") -> None:
    summary = runs.matches.get(label)
    if summary is None:
        return
    lo, hi = (100 * v for v in wilson(summary["wins"], summary["games"]))
    rate = 100 * summary["win_rate"]
    ax.axhline(rate, color="black", linestyle="--", label=f"{label} (heuristic vs heuristic)")
    ax.axhspan(lo, hi, color="black", alpha=0.1, linewidth=0)


def level_lines(ax, levels: pd.DataFrame | None, filtered: bool = False) -> None:
    """The reference levels a learner must clear (always stop, dodger) as labelled horizontal lines; with
    `filtered`, beside them the same agents and the heuristic through the action filter (what a filtered learner
    is judged by)."""
    for shown, color in ((False, "dimgrey"), *(((True, "tab:brown"),) if filtered else ())):
        names = (*LEVELS_DRAWN, FILTERED_ALSO) if shown else LEVELS_DRAWN
        for name, style in zip(names, (":", "-.", "--")[: len(names)], strict=True):
            row = level(levels, level_name(name, shown))
            if row is None:
                continue
            label = f"level: {'filtered ' if shown else ''}{LEVEL_LABELS.get(name, name)}, {row['win']:.1f}%"
            ax.axhline(row["win"], color=color, linestyle=style, linewidth=1.2, label=label)
            ax.axhspan(row["win_lo"], row["win_hi"], color=color, alpha=0.08, linewidth=0)


def levels_caption(levels: pd.DataFrame | None, scale: str) -> str:
    if levels is None:
        return f" Reference levels not measured at this scale (make levels SCALE={scale})."
    return (f" Grey lines: reference levels (fixed agents against the heuristic team on the same evaluation seeds, "
            f"results/{scale}/levels.csv), shaded: their Wilson 95% intervals.")  # fmt: skip


def ppo_lines(ax, scale: str, results: Path, suite: Suite | str = "ppo") -> str:
    """PPO (an addition, trained by its own suite) as labelled lines: each group's final win %, pooled over its runs;
    the caption's sentence for them ("" when the PPO suite has no runs at this scale)."""
    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    if scale not in suite.scales:
        return ""
    curves = load_runs(suite, scale, results).curves
    if curves.empty:
        return ""
    for (group, runs), style in zip(curves.groupby("group", sort=False), ("-", "--"), strict=False):
        ppo = runs[runs["agent"] == "ppo"]
        (pooled,) = learning_gate(ppo, None).itertuples()  # a group trains one agent against one team
        rate, episodes = pooled.win, int(ppo["episodes"].max())  # the runs' last points, pooled as the gate does
        ax.axhline(rate, color="tab:olive", linestyle=style, linewidth=1.2,
                   label=f"{group} (an addition), {episodes:,} episodes: {rate:.1f}%")  # fmt: skip
    return (" Olive lines: PPO, an addition to the paper's agents (suites/ppo.toml), its final win % pooled over its "
            "runs, which train for more episodes than this figure's axis.")  # fmt: skip


def task_level_lines(ax, levels: pd.DataFrame) -> str:
    """A suite's own fixed match-ups on its task (the random team on the near fight, ...) as labelled lines, with
    the caption's sentence for them: on another task the levels against the heuristic team do not apply."""
    for r, style in zip(levels.to_dict("records"), (":", "-.", "--", (0, (1, 3))), strict=False):
        label = f"level: {LEVEL_LABELS.get(r['agent'], r['agent'])}, {r['win']:.1f}%"
        ax.axhline(r["win"], color="dimgrey", linestyle=style, linewidth=1.2, label=label)
        ax.axhspan(r["win_lo"], r["win_hi"], color="dimgrey", alpha=0.08, linewidth=0)
    return (" Grey lines: the suite's fixed match-ups on the same task and evaluation games, shaded: their Wilson 95% "
            "intervals." if len(levels) else "")  # fmt: skip


@makes("figure-baselines")
def figure_baselines(inputs: Inputs) -> list[Path]:
    suite, runs, budget, scale, out = inputs.suite, inputs.runs, inputs.budget, inputs.scale, inputs.out
    agents = [a for a in ("magnet-sa-gs-mg", "maddpg", "dqn", "mctsnet") if a in set(runs.curves.get("agent", []))]
    fig, (ours, paper) = plt.subplots(1, 2, figsize=(12, 4.5))
    name = on_task("figure-baselines", suite)
    _curves(ours, runs, agents)
    if name != "figure-baselines":  # another task: its own levels, no PPO lines (PPO's are of the standard game)
        what, additions = f"Win % on {where_trained(suite)}", task_level_lines(ours, levels_frame(suite, runs))
    else:
        levels = read_levels(Path(out).parent, scale)
        default_line(ours, runs)
        level_lines(ours, levels)
        what = "Win % against the heuristic team"
        additions = levels_caption(levels, scale) + ppo_lines(ours, scale, Path(out).parent)
    ours.set_title("This suite")
    ours.legend(fontsize=8)
    data = paper_results()["figure2a"]
    for key, series in data["series"].items():
        paper.plot(data["episodes"], series, label=LABELS.get(key, "Default"), marker="o", markersize=3)
    paper.set_title("Paper, Fig. 2a (digitised)")
    paper.set_xlabel("Number of episodes")
    paper.set_ylim(0, 100)
    paper.grid(alpha=0.3)
    paper.legend(fontsize=8)
    caption = figure_caption(budget, scale, what, staged="MAGnet's")
    caption_title(fig, caption + FINAL_IQM + additions)
    return save_figure(fig, out, name)


@makes("figure-modules")
def figure_modules(inputs: Inputs) -> list[Path]:
    runs, budget, scale, out = inputs.runs, inputs.budget, inputs.scale, inputs.out
    sa = ["magnet-sa-gs-mg", "magnet-sa-gs", "magnet-sa-mg", "magnet-sa"]
    every = sa + ["magnet-gs-mg", "magnet-gs", "magnet-mg", "magnet"]
    levels = read_levels(Path(out).parent, scale)
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, agents in ((left, sa), (right, every)):
        _curves(ax, runs, agents)
        default_line(ax, runs)
        level_lines(ax, levels)
    left.set_title("Self-attention variants (the paper's Fig. 2b)")
    right.set_title("All eight module combinations")
    for ax in (left, right):  # below the axes: "best" finds no free corner among wide bands, and 10 entries are wide
        ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    caption = figure_caption(budget, scale, "Win % vs stage-2 episodes") + FINAL_IQM
    caption_title(fig, caption + levels_caption(levels, scale))
    return save_figure(fig, out, "figure-modules")


def graph_loss_blocks(frame: pd.DataFrame) -> pd.DataFrame:
    """Per (agent, block): mean graph loss per row over runs, with the band (t over runs, or none). The loss is
    that of the graphs made while playing the block's games (older runs: of the block's replay minibatches)."""
    rows = []
    column = "online_loss_per_row" if "online_loss_per_row" in frame else "graph_loss_per_row"
    for (agent, episodes), group in frame.dropna(subset=[column]).groupby(["agent", "episodes"]):
        values = group[column].to_numpy(dtype=float)
        ti = t_interval(values)
        lo, hi = ti["ci"] if ti["ci"] is not None else (np.nan, np.nan)
        rows.append({"agent": agent, "episodes": int(episodes), "mean": ti["mean"], "lo": lo, "hi": hi,
                     "runs": len(values)})  # fmt: skip
    return pd.DataFrame(rows)


@makes("figure-graph-loss")
def figure_graph_loss(inputs: Inputs) -> list[Path]:
    runs, budget, scale, out = inputs.runs, inputs.budget, inputs.scale, inputs.out
    frame = runs.extra.get("graph_loss")
    fig, (raw, norm, fixed) = plt.subplots(1, 3, figsize=(17, 4.5))
    probe = runs.extra.get("graph_probe")
    if probe is not None and not probe.empty:
        points = graph_loss_blocks(probe.rename(columns={"fixed_graph_loss_per_row": "graph_loss_per_row"}))
        for agent, group in points.groupby("agent"):
            group = group.sort_values("episodes")
            (line,) = fixed.plot(group["episodes"], group["mean"], marker="o", markersize=3,
                                 label=LABELS.get(agent, agent))  # fmt: skip
            fixed.fill_between(group["episodes"], group["lo"], group["hi"], color=line.get_color(), alpha=0.2)
    if frame is not None and "stage" in frame:
        frame = frame[frame["stage"] == 1]  # stage 2's blocks score graphs of the learners' own play, not Fig. 3b's
    if frame is not None and not frame.empty:
        blocks = graph_loss_blocks(frame)
        for agent, group in blocks.groupby("agent"):
            group = group.sort_values("episodes")
            first = group["mean"].iloc[0]
            (line,) = raw.plot(group["episodes"], group["mean"], marker="o", markersize=3,
                               label=LABELS.get(agent, agent))  # fmt: skip
            raw.fill_between(group["episodes"], group["lo"], group["hi"], color=line.get_color(), alpha=0.2)
            label = LABELS.get(agent, agent)
            norm.plot(group["episodes"], group["mean"] / first, marker="o", markersize=3, label=label)
    for ax, title in (
        (raw, "Graph loss per graph row (Eq. 5), training games"),
        (norm, "Normalised by the first block"),
        (fixed, "On fixed games (same steps every point; primary)"),
    ):
        ax.set_xlabel("Stage-1 episodes")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    bands = "Student-t over runs of the loss (none with one run)"
    caption = figure_caption(budget, scale, "Graph loss during graph pre-training", bands=bands)
    caption_title(fig, caption + power_sentence(graph_loss_effects(runs)))
    return save_figure(fig, out, "figure-graph-loss")


def head_to_head_blocks(episodes: pd.DataFrame, block: int) -> pd.DataFrame:
    """Team A's win % per block of training episodes after stage 1, over runs with its band (`_win_band`)."""
    df = episodes[episodes["episode"] >= 0].assign(block=lambda d: d["episode"] // block)
    per_run = (
        df.groupby(["agent", "opponent", "seed", "block"])["result"]
        .agg(wins=lambda r: int((r == "win").sum()), games="size")
        .reset_index()
    )
    rows = []
    for (agent, opponent, b), group in per_run.groupby(["agent", "opponent", "block"]):
        rows.append({"agent": agent, "opponent": opponent, "episodes": int((b + 1) * block),
                     **_win_band(group["wins"], group["games"])})  # fmt: skip
    return pd.DataFrame(rows)


def team_levels(curves: pd.DataFrame) -> pd.DataFrame:
    """Each team of the head-to-head runs against the heuristic team at the first and the last evaluation point:
    wins / games pooled over runs with the Wilson 95% interval (team, agent, point, episodes, wins, games, win,
    lo, hi); the other team's rows come from `gate.rival_curves`, empty for runs that predate them."""
    rows = []
    if curves.empty:
        return pd.DataFrame(rows)
    for team, frame in (("shared", curves), ("individual", rival_curves(curves))):
        for agent, group in frame.groupby("agent"):
            for point, pick in (("start", "idxmin"), ("end", "idxmax")):
                at = group.loc[getattr(group.groupby("seed")["episodes"], pick)()]
                wins, games = int(at["wins"].sum()), int(at["games"].sum())
                lo, hi = wilson(wins, games)
                rows.append({"team": team, "agent": agent, "point": point, "episodes": int(at["episodes"].max()),
                             "wins": wins, "games": games, "win": 100 * wins / games, "lo": 100 * lo,
                             "hi": 100 * hi})  # fmt: skip
    return pd.DataFrame(rows)


@makes("figure-graph-evaluation")
def figure_graph_evaluation(inputs: Inputs) -> list[Path]:
    runs, budget, scale, out = inputs.runs, inputs.budget, inputs.scale, inputs.out
    fig, (ax, own) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    if not runs.episodes.empty:
        blocks = head_to_head_blocks(runs.episodes, budget.block_episodes)
        for (agent, opponent), group in blocks.groupby(["agent", "opponent"]):
            label = f"{LABELS.get(agent, agent)} vs {LABELS.get(opponent, opponent)}"
            (line,) = ax.plot(group["episodes"], group["mean"], marker="o", markersize=3, label=label)
            ax.fill_between(group["episodes"], group["lo"], group["hi"], color=line.get_color(), alpha=0.2)
    paper = paper_results()["figure3a"]
    # The paper's curve on its own (top) axis: its 500,000 episodes would squeeze a smaller budget's curve onto x = 0.
    top = ax.twiny()
    top.plot(paper["episodes"], paper["shared_vs_separated"], color="grey", linestyle=":",
             label="paper, Fig. 3a (digitised; top axis, x as drawn)")  # fmt: skip
    top.set_xlabel("Paper's stage-2 episodes", fontsize=8, color="grey")
    top.tick_params(axis="x", labelsize=7, colors="grey")
    ax.axhline(50, color="black", linewidth=0.8)
    ax.set_xlabel("Stage-2 episodes (both teams learning)")
    ax.set_ylabel("Win % of the shared-graph team")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    handles = ax.get_legend_handles_labels()[0] + top.get_legend_handles_labels()[0]
    ax.legend(handles=handles, fontsize=8, loc="upper left")
    levels = read_levels(Path(out).parent, scale)
    teams = team_levels(runs.curves)
    for k, (agent, group) in enumerate(teams.groupby("agent", sort=False) if len(teams) else []):
        group = group.set_index("point").loc[["start", "end"]]
        x = np.arange(2) + (k - 0.5) * 0.2
        err = [group["win"] - group["lo"], group["hi"] - group["win"]]
        own.errorbar(x, group["win"], yerr=err, fmt="o", capsize=4, label=LABELS.get(agent, agent))
    level_lines(own, levels)
    own.set_xticks([0, 1], ["first evaluation", "last evaluation"])
    own.set_xlim(-0.6, 1.6)
    own.set_ylim(0, 100)
    own.set_ylabel("Win % against the heuristic team")
    own.set_title("Each team against the heuristic team (pooled over runs)")
    own.grid(alpha=0.3)
    own.legend(fontsize=8)
    what = f"Shared vs individual graphs, blocks of {budget.block_episodes}"
    own_caption = (" Right: each team's greedy policy against the heuristic team on the same evaluation games, "
                   "Wilson 95% over the pooled games; a head to head between teams that did not learn is not a "
                   "verdict (docs/PROTOCOL.md#learning-gate).")  # fmt: skip
    caption_title(fig, figure_caption(budget, scale, what) + own_caption + levels_caption(levels, scale), 8)
    return save_figure(fig, out, "figure-graph-evaluation")
