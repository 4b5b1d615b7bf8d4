"""results/<scale>/REPORT.md: every table and figure made at that scale, budgets, machine, and the paper's claims.

Each claim is tested on what the suites stored: Welch's t over runs when each
side has at least two runs, otherwise a two-proportion z-test over the
evaluation games; the verdict is "holds", "does not hold" or "undecided at
this budget" (p >= 0.05), never a judgement call.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ..provenance import provenance
from ..stats import binomial_vs_half, two_proportions, verdict, welch
from ..suite import RESULTS_DIR, SUITES_DIR, Suite, load_suite
from .runs import Runs, final_points, load_runs
from .tables import SWITCHES, switches


def _compare_agents(curves: pd.DataFrame, better: list[str], worse: list[str]) -> dict | None:
    """Test mean final win rate of the `better` runs against the `worse` runs."""
    a = pd.concat([final_points(curves, x) for x in better]) if better else pd.DataFrame()
    b = pd.concat([final_points(curves, x) for x in worse]) if worse else pd.DataFrame()
    if a.empty or b.empty:
        return None
    if len(a) >= 2 and len(b) >= 2:
        return welch(a["win_rate"], b["win_rate"])
    return two_proportions(int(a["wins"].sum()), int(a["games"].sum()), int(b["wins"].sum()), int(b["games"].sum()))


def _claims(loaded: dict[str, tuple[Suite, Runs]], scale: str) -> list[dict]:
    claims = []
    modules = loaded.get("table1")
    for key, label in SWITCHES:
        test = None
        if modules is not None and not modules[1].curves.empty:
            agents = sorted(set(modules[1].curves["agent"]))
            on = [a for a in agents if switches(a)[key]]
            off = [a for a in agents if not switches(a)[key]]
            test = _compare_agents(modules[1].curves, on, off)
        claims.append({"claim": f"the {label} module raises the win rate (Table 1, variants with vs without)",
                       "test": test})  # fmt: skip
    baselines = loaded.get("figure-baselines")
    for other in ("dqn", "mctsnet", "maddpg"):
        test = None
        if baselines is not None and not baselines[1].curves.empty:
            test = _compare_agents(baselines[1].curves, ["magnet-sa-gs-mg"], [other])
        claims.append({"claim": f"MAGnet-SA-GS-MG beats {other} (final win rate, Fig. 2a)", "test": test})
    loss = loaded.get("figure-graph-loss")
    for key, label in (("sa", "self-attention"), ("gs", "graph sharing")):
        test = None
        frame = loss[1].extra.get("graph_loss") if loss is not None else None
        if frame is not None and not frame.empty:
            last = frame.loc[frame.groupby(["agent", "seed"])["episodes"].idxmax()]
            with_it = last[[switches(a)[key] for a in last["agent"]]]["graph_loss_per_row"]
            without = last[[not switches(a)[key] for a in last["agent"]]]["graph_loss_per_row"]
            test = welch(without, with_it)  # positive difference: the module lowers the loss
        claims.append({"claim": f"{label} lowers the final graph loss (Fig. 3b)", "test": test})
    h2h = loaded.get("figure-graph-evaluation")
    test = None
    if h2h is not None and not h2h[1].episodes.empty:
        ep = h2h[1].episodes
        block = h2h[0].budget(scale).block_episodes
        last = ep[ep["episode"] >= max(0, int(ep["episode"].max()) + 1 - block)]
        test = binomial_vs_half(int((last["result"] == "win").sum()), len(last))
    claims.append({"claim": "the shared graph beats individual graphs head to head (Fig. 3a, last block)",
                   "test": test})  # fmt: skip
    return claims


def write_report(scale: str, results: Path = RESULTS_DIR) -> Path:
    out = Path(results) / scale
    out.mkdir(parents=True, exist_ok=True)
    loaded: dict[str, tuple[Suite, Runs]] = {}
    for path in sorted(SUITES_DIR.glob("*.toml")):
        suite = load_suite(path)
        if scale in suite.scales and (out / suite.name).is_dir():
            loaded[suite.name] = (suite, load_runs(suite, scale, results))
    prov = provenance()
    lines = [f"# magnet-bench report, scale `{scale}`", ""]
    lines += [f"Machine: {prov['machine']}", "", f"Versions: {json.dumps(prov['versions'])}; commit "
              f"{prov.get('commit')}", ""]  # fmt: skip
    lines += ["## Suites and budgets", "", "| suite | profile | graph episodes | episodes | runs | eval games | "
              "units missing | training wall time (summed) |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, (suite, runs) in loaded.items():
        b = suite.budget(scale)
        lines.append(f"| {name} | {b.profile} | {b.graph_episodes:,} | {b.episodes:,} | {b.seeds} | "
                     f"{b.eval_games:,} | {len(runs.missing)} | {runs.seconds / 3600:.2f} h |")  # fmt: skip
    lines += ["", "## Tables and figures", ""]
    for path in sorted(out.glob("*.md")):
        if path.name != "REPORT.md":
            lines += [f"### {path.stem}", "", path.read_text(), ""]
    for path in sorted(out.glob("*.png")):
        lines += [f"![{path.stem}]({path.name})", ""]
    lines += ["## The paper's claims", "", "| claim | test | difference | p | verdict |", "|---|---|---|---|---|"]
    for c in _claims(loaded, scale):
        t = c["test"]
        if t is None:
            lines.append(f"| {c['claim']} | not run{': ' + c['note'] if 'note' in c else ''} | - | - | not tested |")
            continue
        p = "-" if t["p"] is None else f"{t['p']:.3g}"
        v = verdict(t)
        lines.append(f"| {c['claim']} | {t['test']} (n = {t['n']}) | {t['difference']:+.3f} | {p} | "
                     f"{v if v != 'undecided' else 'undecided at this budget'} |")  # fmt: skip
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
