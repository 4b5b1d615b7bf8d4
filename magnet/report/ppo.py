"""PPO against the heuristic team (`make figure-ppo`, and the long runs of `make figure-ppo-long`): its curves,
whether each run beat its untrained self, and the best run's final agent kept as `ppo-best` when it measures
better than the agent kept before it.

PPO is an addition to the paper's agents (docs/PROTOCOL.md#ppo). Each run's
first curve point is its untrained greedy policy on the same fixed evaluation
games as every later point, so "learned" is read per run: the Wilson 95%
interval of the last point lies wholly above that of the first. The aim line
is the paper's headline win % (MAGnet-SA-GS-MG, Table 1).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from ..harness.settings import column_slug  # noqa: E402
from ..products import makes  # noqa: E402
from ..stats import t_interval, wilson  # noqa: E402
from ..suite import Budget, Suite, group_units  # noqa: E402
from .figures import caption_title, default_line, figure_caption, level_lines, levels_caption, save_figure  # noqa: E402
from .inputs import Inputs  # noqa: E402
from .levels import PAPER_HEADLINE, level, level_name, read_levels  # noqa: E402
from .runs import Runs  # noqa: E402

FILTERED_HEURISTIC = "filtered:agent=heuristic"  # the eval_also team whose final win % the table shows
OUTCOMES = (("win", "wins", "tab:green"), ("tie", "ties", "tab:grey"), ("loss", "losses", "tab:red"))


def run_rows(runs: Runs, levels: pd.DataFrame | None) -> pd.DataFrame:
    """One row per PPO run: its untrained and final greedy win % with Wilson intervals, and the verdicts."""
    rows = []
    if runs.curves.empty:
        return pd.DataFrame(rows)
    frames = runs.episodes.groupby(["group", "seed"])["length"].sum() if not runs.episodes.empty else None
    for (group, seed), curve in runs.curves.groupby(["group", "seed"], sort=False):
        filtered = bool(curve["filtered"].iloc[0])
        dodger = level(levels, level_name("dodger", filtered))  # a filtered run is judged by the filtered dodger
        curve = curve.sort_values("episodes")
        first, last = curve.iloc[0], curve.iloc[-1]
        lo0, hi0 = wilson(int(first["wins"]), int(first["games"]))
        lo, hi = wilson(int(last["wins"]), int(last["games"]))
        also = f"{column_slug(FILTERED_HEURISTIC)}_win_rate"  # the run's eval_also column, when it has one
        rows.append({
            "group": group, "seed": int(seed), "filtered": filtered, "episodes": int(last["episodes"]),
            "games": int(last["games"]),
            "untrained": 100 * first["wins"] / first["games"], "untrained_lo": 100 * lo0, "untrained_hi": 100 * hi0,
            "final": 100 * last["wins"] / last["games"], "final_lo": 100 * lo, "final_hi": 100 * hi,
            "final_tie": 100 * last["ties"] / last["games"], "bombs_per_agent": float(last["bombs_per_agent"]),
            "opponent_kills": float(last["opponent_kills"]), "own_bomb_deaths": float(last["own_bomb_deaths"]),
            "final_vs_filtered": 100 * float(last[also]) if also in curve and pd.notna(last[also]) else None,
            "learned": bool(lo > hi0), "above_dodger": None if dodger is None else bool(100 * lo > dodger["win_hi"]),
            "team_steps": None if frames is None else int(frames.get((group, seed), 0)),
            "train_seconds": float(last["train_seconds"]),
        })  # fmt: skip
    return pd.DataFrame(rows)


def _panel(ax, curves: pd.DataFrame, title: str) -> None:
    """Per outcome: each run's curve with its Wilson band (thin), the mean over runs with its t band (thick)."""
    for outcome, count, color in OUTCOMES:
        for _, curve in curves.groupby("seed"):
            curve = curve.sort_values("episodes")
            bands = [wilson(int(k), int(n)) for k, n in zip(curve[count], curve["games"], strict=True)]
            ax.plot(curve["episodes"], 100 * curve[count] / curve["games"], color=color, linewidth=0.7, alpha=0.6)
            ax.fill_between(curve["episodes"], [100 * b[0] for b in bands], [100 * b[1] for b in bands],
                            color=color, alpha=0.08, linewidth=0)  # fmt: skip
        points = []
        runs = curves["seed"].nunique()
        for episodes, at in curves.groupby("episodes"):
            if at["seed"].nunique() < runs:  # the mean over runs only where every run has reached
                continue
            ti = t_interval(100 * at[count] / at["games"])
            lo, hi = ti["ci"] if ti["ci"] is not None else (ti["mean"], ti["mean"])
            points.append((episodes, ti["mean"], lo, hi))
        frame = pd.DataFrame(points, columns=["episodes", "mean", "lo", "hi"])
        ax.plot(frame["episodes"], frame["mean"], color=color, linewidth=2, marker="o", markersize=3,
                label=f"{outcome} %, mean of {runs} run(s)")  # fmt: skip
        ax.fill_between(frame["episodes"], frame["lo"], frame["hi"], color=color, alpha=0.2, linewidth=0)
    ax.axhline(PAPER_HEADLINE, color="tab:purple", linestyle=(0, (1, 3)), linewidth=1,
               label=f"paper's headline, MAGnet-SA-GS-MG {PAPER_HEADLINE}% wins")  # fmt: skip
    ax.set_title(title)
    ax.set_xlabel("Number of training episodes")
    ax.set_ylabel("% of evaluation games")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)


FIGHTING = (("bombs_per_agent", "bombs laid per agent", "tab:orange"), ("opponent_kills", "kills per game", "tab:blue"),
            ("own_bomb_deaths", "own-bomb deaths per game", "tab:brown"))  # fmt: skip


def mean_over_runs(curves: pd.DataFrame, column: str) -> pd.Series:
    """The mean of `column` over the runs at each evaluation point that every run has reached."""
    runs = curves["seed"].nunique()
    reached = curves.groupby("episodes")["seed"].transform("nunique") == runs
    return curves[reached].groupby("episodes")[column].mean()


def versus_filtered(ax, curves: pd.DataFrame) -> None:
    """Each run's win % against the filtered heuristic team on the same games (its eval_also), and their mean."""
    column = f"{column_slug(FILTERED_HEURISTIC)}_win_rate"
    if column not in curves or curves[column].isna().all():
        return
    for _, curve in curves.groupby("seed"):
        curve = curve.sort_values("episodes")
        ax.plot(curve["episodes"], 100 * curve[column], color="darkgreen", linestyle="--", linewidth=0.6, alpha=0.6)
    mean = 100 * mean_over_runs(curves, column)
    ax.plot(mean.index, mean.values, color="darkgreen", linestyle="--", linewidth=1.6,
            label="win % against the filtered heuristic team, same games")  # fmt: skip


def fight_panel(ax, curves: pd.DataFrame) -> None:
    """How the greedy team fights at each point: bombs laid per agent, opponents killed and own-bomb deaths per
    game, each run thin and the mean over runs thick."""
    for column, label, color in FIGHTING:
        for _, curve in curves.groupby("seed"):
            curve = curve.sort_values("episodes")
            ax.plot(curve["episodes"], curve[column], color=color, linewidth=0.6, alpha=0.6)
        mean = mean_over_runs(curves, column)
        ax.plot(mean.index, mean.values, color=color, linewidth=1.8, marker="o", markersize=3, label=label)
    ax.set_xlabel("Number of training episodes")
    ax.set_ylabel("per agent / per game, evaluation games")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def write_table(rows: pd.DataFrame, levels: pd.DataFrame | None, budget: Budget, scale: str, out: Path,
                best: str, stem: str = "ppo") -> Path:  # fmt: skip
    def shown(name: str) -> str:
        row = level(levels, name)
        return "not measured" if row is None else f"{row['win']:.1f}% [{row['win_lo']:.1f}, {row['win_hi']:.1f}]"

    lines = [
        f"PPO (an addition to the paper's agents, docs/PROTOCOL.md#ppo) against the heuristic team at scale `{scale}`: "
        f"{budget.episodes:,} training episodes per run in rounds of {budget.batch_games} games, sparse reward (the "
        f"game's own), greedy evaluations on the same {budget.eval_games:,} fixed games at every point. Win % with "
        "Wilson 95% intervals over games; a run learned when its final interval lies wholly above its untrained one; "
        f"above the dodger level (the heuristic that never bombs: {shown('dodger')}) likewise, and a run with the "
        f"action filter (a departure from the paper) above the filtered dodger ({shown('filtered:agent=dodger')}): "
        f"the filter alone lifts the heuristic to {shown('filtered:agent=heuristic')}, with no learning. Bombs, kills "
        "and own-bomb deaths are those of the final evaluation's games; the win % against the filtered heuristic "
        "team is on the same games, for the runs that measure it."
        + budget.note,
        "",
        "| group | run seed | untrained win % | final win % (episodes) | final tie % | vs filtered heuristic % | "
        "bombs per agent | kills per game | own-bomb deaths per game | learned | above dodger | team steps | "
        "training s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows.to_dict("records"):
        above = "not measured" if r["above_dodger"] is None else ("yes" if r["above_dodger"] else "no")
        steps = "" if r["team_steps"] is None else f"{r['team_steps']:,}"
        versus = "not measured" if r["final_vs_filtered"] is None or pd.isna(r["final_vs_filtered"]) else (
            f"{r['final_vs_filtered']:.1f}")  # fmt: skip
        lines.append(f"| {r['group']} | {r['seed']} | {r['untrained']:.1f} [{r['untrained_lo']:.1f}, "
                     f"{r['untrained_hi']:.1f}] | {r['final']:.1f} [{r['final_lo']:.1f}, {r['final_hi']:.1f}] "
                     f"({r['episodes']:,}) | {r['final_tie']:.1f} | {versus} | {r['bombs_per_agent']:.2f} | "
                     f"{r['opponent_kills']:.2f} | {r['own_bomb_deaths']:.2f} | {'yes' if r['learned'] else 'no'} | "
                     f"{above} | {steps} | {r['train_seconds']:,.0f} |")  # fmt: skip
    lines += ["", best]
    path = out / f"{stem}.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def kept_level(path: Path, settings) -> tuple[str, float]:
    """The kept agent at `path` measured now on the fixed games a run's final point played (`settings`: that
    run's): its win % with the Wilson interval, in words, and the interval's top (in %)."""
    from ..agents import build
    from ..harness.evaluation import evaluate_agent
    from ..harness.learners import checkpoint_agent

    opponent = build(settings.eval_opponent or settings.opponent)
    summary = evaluate_agent(checkpoint_agent(str(path)), opponent, settings.eval_games, eval_seed=settings.eval_seed)
    lo, hi = wilson(summary["wins"], summary["games"])
    rate = 100 * summary["wins"] / summary["games"]
    return f"{rate:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] on the same {summary['games']:,} games", 100 * hi


def best_checkpoint(suite: Suite, best: pd.Series, scale: str, results: Path) -> tuple[Path, object] | None:
    """The newest checkpoint of the run `best` names (its group and seed), with the run's settings."""
    from ..harness.checkpoint import list_checkpoints

    for group in suite.train:
        if group.label == best["group"]:
            for unit in group_units(suite, group, scale, results):
                if unit.settings.seed == best["seed"] and unit.settings.learn:
                    found = list_checkpoints(Path(unit.out) / "checkpoints")
                    return (found[-1], unit.settings) if found else None
    return None


def keep_best(suite: Suite, rows: pd.DataFrame, scale: str, results: Path, out: Path) -> tuple[str, Path | None]:
    """Copy the newest checkpoint of the run with the highest final win % into `out` under its name in the table
    of kept agents (ppo-best.pt), unless an agent is kept there already that this run does not beat: the run's
    final interval must lie wholly above the kept agent's, measured now on the same games. What was kept, in
    words, and the path written (None when nothing was)."""
    from .kept import KEPT_AGENTS

    name = Path(KEPT_AGENTS["ppo-best"].path).name
    if rows.empty:
        return "No finished run: `ppo-best` not written.", None
    best = rows.sort_values(["final", "seed"], ascending=[False, True]).iloc[0]
    found = best_checkpoint(suite, best, scale, results)
    if found is None:
        return "The best run's checkpoint was not found: `ppo-best` not written.", None
    checkpoint, settings = found
    run = (f"the final checkpoint of run seed {best['seed']} of \"{best['group']}\", {best['final']:.1f}% "
           f"[{best['final_lo']:.1f}, {best['final_hi']:.1f}] wins in its last evaluation")  # fmt: skip
    before = ""
    if (out / name).is_file():
        level_text, top = kept_level(out / name, settings)
        if not best["final_lo"] > top:
            return (f"`ppo-best` (`results/{scale}/{name}`) is kept as it was, {level_text}: the best run here, "
                    f"{run}, does not lie wholly above it."), None  # fmt: skip
        before = f"; it replaces the agent kept before it, {level_text}"
    shutil.copyfile(checkpoint, out / name)
    return (f"`ppo-best` (`results/{scale}/{name}`, e.g. `magnet-bench tournament ppo-best heuristic`): "
            f"{run}{before}."), out / name  # fmt: skip


def ppo_report(suite: Suite, runs: Runs, budget: Budget, scale: str, out: Path, results: Path, stem: str, what: str,
               fighting: bool = False) -> list[Path]:  # fmt: skip
    """figure-<stem>.png/pdf (one panel per [[train]] group; with `fighting`, the win % against the filtered
    heuristic team in it and a second row of how each group fights), <stem>.md, <stem>.csv and the kept best
    agent."""
    results = Path(results)
    levels = read_levels(Path(out).parent, scale)
    groups = [g.label for g in suite.train]
    rows_of_panels = 2 if fighting else 1
    fig, axes = plt.subplots(rows_of_panels, len(groups), figsize=(6.5 * len(groups), 4.5 * rows_of_panels),
                             squeeze=False)  # fmt: skip
    for k, group in enumerate(groups):
        ax = axes[0][k]
        curves = runs.curves[runs.curves["group"] == group] if not runs.curves.empty else runs.curves
        if not curves.empty:
            _panel(ax, curves, group)
            if fighting:
                versus_filtered(ax, curves)
                fight_panel(axes[1][k], curves)
        default_line(ax, runs)
        level_lines(ax, levels, filtered=not curves.empty and bool(curves["filtered"].any()))
    handles, labels = max((ax.get_legend_handles_labels() for ax in axes[0]), key=lambda hl: len(hl[1]))
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=4, fontsize=7)  # one for all
    caption = figure_caption(budget, scale, what, bands="Wilson per run (thin), Student-t over runs (thick)")
    caption += " Sparse reward; the action filter only where the panel says so." + levels_caption(levels, scale)
    caption_title(fig, caption)
    paths = save_figure(fig, out, f"figure-{stem}")
    rows = run_rows(runs, levels)
    best, kept = keep_best(suite, rows, scale, results, out)
    csv = out / f"{stem}.csv"
    csv.write_text(rows.to_csv(index=False))
    return [*paths, write_table(rows, levels, budget, scale, out, best, stem), csv, *([kept] if kept else [])]


@makes("figure-ppo")
def figure_ppo(inputs: Inputs) -> list[Path]:
    """figure-ppo.png/pdf, ppo.md, ppo.csv and the kept best agent."""
    what = "PPO (an addition) against the heuristic team: win, tie and loss %"
    return ppo_report(inputs.suite, inputs.runs, inputs.budget, inputs.scale, inputs.out, inputs.results, "ppo", what)


@makes("figure-ppo-long")
def figure_ppo_long(inputs: Inputs) -> list[Path]:
    """figure-ppo-long.png/pdf, ppo-long.md, ppo-long.csv and the kept best agent, for PPO's long runs."""
    what = "PPO's long runs (an addition) against the heuristic team: win, tie and loss %"
    return ppo_report(
        inputs.suite,
        inputs.runs,
        inputs.budget,
        inputs.scale,
        inputs.out,
        inputs.results,
        "ppo-long",
        what,
        fighting=True,
    )
