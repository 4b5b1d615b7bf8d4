"""results/<scale>/REPORT.md: every table and figure made at that scale, budgets, machine, and the paper's claims.

Each claim is tested on what the suites stored: Welch's t over runs when each
side has at least two runs, otherwise a two-proportion z-test over the
evaluation games; the verdict is "holds", "does not hold" or "undecided at
this budget" (p >= 0.05), never a judgement call. A claim that compares
learned agents is tested only when every agent it compares passes the
learning gate at that scale (`gate.learning_gate`: its pooled final win %
against the heuristic team lies above always-stop's); otherwise its verdict
says why it is not testable. Claims about the stage-1 graph loss are not gated.

Beside the test, a claim that compares learned agents over runs (the SA, GS
and MG module claims of Table 1, MAGnet against each baseline of Fig. 2a)
shows the probability of improvement P(X > Y) of the claimed-better runs over
the others at their final points, with its 95% stratified bootstrap interval
(`tables.improvement`, docs/statistics.md#aggregates-over-runs). It is shown,
not read: the verdict stays that of the Welch t (or z) test. The test states
an error rate at alpha 0.05 that the protocol fixed in advance; a percentile
bootstrap over three runs a side under-covers (docs/PROTOCOL.md#bootstrap),
and P(X > Y) of three runs a side counts nine pairs of runs, so neither would
make a verdict more trustworthy.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ..aggregates import INTERVAL_METHOD as AGGREGATE_METHOD
from ..model.config import VARIANTS
from ..model.graphgate import EVENT_SHARE_MIN, REACH_MIN
from ..products import PRODUCTS
from ..provenance import provenance
from ..stats import binomial_vs_half, two_proportions, verdict, welch
from ..suite import RESULTS_DIR, SUITES_DIR, Suite, load_suite
from .gate import (
    FIGHT_NOT_COMPLETE,
    GRAPH_BUDGET_NOTE,
    GRAPH_NOT_MEASURED,
    GRAPH_NOT_REACHING,
    NO_FIGHT_LEARNING,
    NO_LEARNING,
    NOT_COMPLETE,
    gate_row,
    graph_gates,
    levels_not_measured,
    on_task,
    passing_runs,
    runs_text,
    suite_gates,
    where_trained,
)
from .graphloss import MEASURES, MODULES, RELATIVE_EFFECT, effect_lines, graph_loss_effects, rules_out
from .levels import filter_note, level, read_levels
from .runs import Runs, final_points, load_runs
from .tables import SWITCHES, improvement, switches

LEVELS_SHOWN = ("static", "dodger", "heuristic")  # the levels a not-testable claim's row shows


def _compare_agents(curves: pd.DataFrame, better: list[str], worse: list[str]) -> dict | None:
    """Test mean final win rate of the `better` runs against the `worse` runs."""
    a = pd.concat([final_points(curves, x) for x in better]) if better else pd.DataFrame()
    b = pd.concat([final_points(curves, x) for x in worse]) if worse else pd.DataFrame()
    if a.empty or b.empty:
        return None
    if len(a) >= 2 and len(b) >= 2:
        return welch(a["win_rate"], b["win_rate"])
    return two_proportions(int(a["wins"].sum()), int(a["games"].sum()), int(b["wins"].sum()), int(b["games"].sum()))


def learning_gates(loaded: dict[str, tuple[Suite, Runs]], levels: pd.DataFrame | None) -> dict[str, pd.DataFrame]:
    """Per suite: the gate of each learner, rung (b) against the heuristic team or rung (f) on a fight task."""
    return {name: suite_gates(suite, runs, levels) for name, (suite, runs) in loaded.items()}


def claim_suites(loaded: dict[str, tuple[Suite, Runs]], product: str) -> list[str]:
    """The suites whose runs a product's claims are read on: the shipped suite of that name (Table 1's module
    claims on `table1`, Fig. 2a's on `figure-baselines`), then any that makes the product on another task
    (`gate.on_task`: the near fight), each with its own claims, labelled by task."""
    others = sorted(name for name, (suite, _) in loaded.items()
                    if product in suite.produces and on_task(product, suite) != product)  # fmt: skip
    return [product, *others]


def _where(name: str, product: str, loaded: dict[str, tuple[Suite, Runs]], scale: str) -> str:
    """A claim label's protocol where it is not the paper's: " on the fight task against `static`, suite ..."."""
    if name == product or name not in loaded:
        return ""
    return f" on {where_trained(loaded[name][0])}, suite `{name}`, {scale}"


def _find_gate(gates: dict[str, pd.DataFrame], where: str, agent: str, opponent: str = "heuristic") -> dict | None:
    """The gate row of `agent` in suite `where`, else in any suite at the scale that evaluates it the same way."""
    found = gate_row(gates[where], agent, opponent) if where in gates else None
    for gate in [] if found is not None else gates.values():
        found = gate_row(gate, agent, opponent)
        if found is not None:
            break
    return found


def _gate_claim(claim: dict, gates: dict[str, pd.DataFrame], levels: pd.DataFrame | None, scale: str) -> dict:
    """Set `blocked` (the verdict instead of the test) and `shown` (levels and pooled rates) where a compared agent
    does not pass its gate: rung (f) on a fight task, else rung (b) against the heuristic team; a claim whose runs
    are missing stays "not run"."""
    if claim["test"] is None or not claim.get("compares"):
        return claim
    rows = {f"{agent}" + (f" (vs {opp})" if opp != "heuristic" else ""): _find_gate(gates, where, agent, opp)
            for where, agent, opp in claim["compares"]}  # fmt: skip
    found = [r for r in rows.values() if r is not None]
    fight = any(r["rung"] == "f" for r in found)  # gated by rung (f), not by the levels
    shown = _fight_levels(found) if fight else _heuristic_team_levels(levels)
    pooled = [f"`{name}` {r['win']:.1f} [{r['win_lo']:.1f}, {r['win_hi']:.1f}]" for name, r in rows.items() if r]
    claim["shown"] = ("levels: " + ", ".join(shown) + "; " if shown else "") + "pooled win %: " + ", ".join(pooled)
    absent = [name for name, r in rows.items() if r is None]
    gated_by = "learning check with negative controls" if fight else "evaluation against the heuristic team"
    if any(r["passed"] is False for r in found):  # a compared agent that fails settles it, whatever has not run
        claim["blocked"] = (NO_FIGHT_LEARNING if fight else NO_LEARNING) + (
            f"; no {gated_by} yet for {', '.join(absent)}" if absent else "")  # fmt: skip
    elif absent:
        claim["blocked"] = f"not testable: no {gated_by} for {', '.join(absent)}"
    elif fight and any(r["passed"] is None for r in found):
        claim["blocked"] = FIGHT_NOT_COMPLETE
    elif not fight and (levels is None or any(r["passed"] is None for r in found)):
        claim["blocked"] = levels_not_measured(scale)
    elif "graph" in claim:
        claim["blocked"] = graph_blocked(claim["graph"], [agent for _, agent, _ in claim["compares"]])
        if claim["blocked"] is None:
            del claim["blocked"]
    return claim


def _fight_levels(gate_rows: list[dict]) -> list[str]:
    """The level a claim gated by rung (f) is read against: the random team's upper bound on the task."""
    randoms = [r["random_hi"] for r in gate_rows if pd.notna(r.get("random_hi"))]
    return [f"random team's upper bound {max(randoms):.1f}"] if randoms else []


def _heuristic_team_levels(levels: pd.DataFrame | None) -> list[str]:
    """The levels a claim gated by rung (b) is read against: fixed agents against the heuristic team."""
    return [f"{name} {r['win']:.1f} [{r['win_lo']:.1f}, {r['win_hi']:.1f}]"
            for name, r in ((n, level(levels, n)) for n in LEVELS_SHOWN) if r]  # fmt: skip


def graph_blocked(graph: pd.DataFrame, agents: list[str]) -> str | None:
    """Why a claim about SA, GS or MG cannot be read (docs/PROTOCOL.md#graph-gate): a compared variant's graph
    gate not measured, or none of its runs passing; None where every variant has a run that passes."""
    rows = {r["agent"]: r for r in graph.to_dict("records")} if len(graph) else {}
    if any(a not in rows or rows[a]["passed"] is None for a in agents):
        return GRAPH_NOT_MEASURED
    failing = [a for a in agents if not rows[a]["passing_seeds"]]
    if failing:
        runs = sum(rows[a]["runs"] for a in agents)
        passing = sum(len(rows[a]["passing_seeds"]) for a in agents)
        return f"{GRAPH_NOT_REACHING} ({passing} of {runs} runs pass the graph gate; none of {', '.join(failing)})"
    return None


def gated_claims(loaded: dict[str, tuple[Suite, Runs]], scale: str, levels: pd.DataFrame | None) -> list[dict]:
    """The paper's claims as REPORT.md judges them: each tested, or blocked by the learning or the graph gate; a
    module claim blocked because some of its variants do not learn is followed by the same claim over the pairs of
    variants that both learn (`_pairs_that_learn`)."""
    gates = learning_gates(loaded, levels)
    claims = []
    for claim in _claims(loaded, scale, levels):
        claims.append(_gate_claim(claim, gates, levels, scale))
        within = _pairs_that_learn(claim, gates, loaded, scale)
        if within is not None:
            claims.append(_gate_claim(within, gates, levels, scale))
    return claims


def _module_claims(name: str, loaded: dict[str, tuple[Suite, Runs]], scale: str) -> list[dict]:
    """Table 1's SA, GS and MG claims on suite `name`'s runs (each variant with the module against those without),
    on the runs that pass the graph gate where every variant has one; labelled by task where it is not Table 1's.
    Every variant the suite trains is compared, so one with no runs yet leaves the claim not testable."""
    if name not in loaded:
        return [{"claim": f"the {label} module raises the win rate (Table 1, variants with vs without)",
                 "test": None} for _, label in SWITCHES]  # fmt: skip
    suite, runs = loaded[name]
    opponents = {a: g.opponent for g in suite.train for a in g.agents if a in VARIANTS}
    where = _where(name, "table1", loaded, scale)
    return [_module_claim(name, runs.curves, opponents, key, f"the {label} module raises the win rate (Table 1"
                          f"{where}, variants with vs without)") for key, label in SWITCHES]  # fmt: skip


def _module_claim(name: str, curves: pd.DataFrame, opponents: dict[str, str], key: str, text: str) -> dict:
    """One module claim over the runs of the variants `opponents` names (each with the team it trained against):
    those with switch `key` on against those with it off, on the runs that pass the graph gate where each of them
    has one."""
    test = better = None
    agents = sorted(set(opponents) & set(curves["agent"])) if not curves.empty else []
    graph = graph_gates(curves[curves["agent"].isin(agents)]) if agents else pd.DataFrame()
    if agents:
        tested = passing_runs(curves, graph)  # the runs whose graphs pass
        on = [a for a in agents if switches(a)[key]]
        off = [a for a in agents if not switches(a)[key]]
        gated = len(tested) and set(tested["agent"]) >= set(agents)  # every variant has a run the gate passes
        runs = tested if gated else curves
        test, better = _compare_agents(runs, on, off), improvement(runs, on, off)
        if gated and test is not None:
            test = test | {"test": f"{test['test']}, on the runs that pass the graph gate"}
    return {"claim": text, "test": test, "improvement": better, "graph": graph, "switch": key, "suite": name,
            "compares": [(name, a, opp) for a, opp in sorted(opponents.items())]}  # fmt: skip


def _pairs_that_learn(claim: dict, gates: dict[str, pd.DataFrame], loaded: dict[str, tuple[Suite, Runs]],
                      scale: str) -> dict | None:  # fmt: skip
    """Where some of a module claim's variants do not pass their learning gate (or have not run), the same claim
    over the pairs of variants that differ only in that module and both pass (docs/PROTOCOL.md#pairs-that-learn);
    None where every variant passes or no pair does."""
    if "switch" not in claim or claim["test"] is None:
        return None
    key, name = claim["switch"], claim["suite"]
    passing = {agent for where, agent, opp in claim["compares"]
               if (row := _find_gate(gates, where, agent, opp)) is not None and row["passed"]}  # fmt: skip
    if passing >= {agent for _, agent, _ in claim["compares"]}:
        return None
    by_switches = {tuple(flags): agent for agent, flags in VARIANTS.items()}
    pairs = []
    for agent in sorted(passing):
        if switches(agent)[key]:
            partner = by_switches[tuple(not v if k == key else v for k, v in switches(agent).items())]
            if partner in passing:
                pairs.append((agent, partner))
    if not pairs:
        return None
    label = dict(SWITCHES)[key]
    where = _where(name, "table1", loaded, scale)
    shown = ", ".join(f"`{a}` vs `{b}`" for a, b in pairs)
    text = (f"the {label} module raises the win rate (Table 1{where}, over the pairs that differ only in {label} and "
            f"both pass their learning gate: {shown})")  # fmt: skip
    opponents = {a: opp for _, a, opp in claim["compares"] if any(a in pair for pair in pairs)}
    return _module_claim(name, loaded[name][1].curves, opponents, key, text)


def _baseline_claims(name: str, loaded: dict[str, tuple[Suite, Runs]], scale: str) -> list[dict]:
    """Fig. 2a's claims on suite `name`'s runs: MAGnet-SA-GS-MG's final win rate above each baseline's."""
    claims = []
    curves = loaded[name][1].curves if name in loaded else pd.DataFrame()
    opponents = dict(zip(curves["agent"], curves["opponent"], strict=True)) if not curves.empty else {}
    where = _where(name, "figure-baselines", loaded, scale)
    for other in ("dqn", "mctsnet", "maddpg"):
        test = better = None
        if not curves.empty:
            test = _compare_agents(curves, ["magnet-sa-gs-mg"], [other])
            better = improvement(curves, ["magnet-sa-gs-mg"], [other])
        compares = [(name, a, opponents.get(a, "heuristic")) for a in ("magnet-sa-gs-mg", other)]
        claims.append({"claim": f"MAGnet-SA-GS-MG beats {other} (final win rate, Fig. 2a{where})", "test": test,
                       "improvement": better, "compares": compares})  # fmt: skip
    return claims


def _claims(loaded: dict[str, tuple[Suite, Runs]], scale: str, levels: pd.DataFrame | None = None) -> list[dict]:
    """The paper's claims with their tests; `compares` names (suite, agent, training opponent) of each learned agent
    a claim compares, `blocked` says why the test is not read where one of them did not learn, and `improvement`
    (claims between learned agents over runs) is P(X > Y) with its bootstrap interval (`tables.improvement`)."""
    claims = []
    for name in claim_suites(loaded, "table1"):
        claims += _module_claims(name, loaded, scale)
    for name in claim_suites(loaded, "figure-baselines"):
        claims += _baseline_claims(name, loaded, scale)
    loss = loaded.get("figure-graph-loss")
    effects = graph_loss_effects(loss[1]) if loss is not None else pd.DataFrame()
    for key, label in MODULES:
        test = None
        for measure in MEASURES:  # the fixed-games loss where it was measured, else the online one
            found = effects[(effects["key"] == key) & (effects["measure"] == measure)] if len(effects) else effects
            if test is None and len(found):
                test = found.iloc[0].to_dict() | {"test": f"main effect over runs, {measure} loss"}
        claims.append({"claim": f"{label} lowers the final graph loss (Fig. 3b)", "test": test})
    h2h = loaded.get("figure-graph-evaluation")
    test, compares = None, []
    if h2h is not None and not h2h[1].episodes.empty:
        ep = h2h[1].episodes
        block = h2h[0].budget(scale).block_episodes
        last = ep[ep["episode"] >= max(0, int(ep["episode"].max()) + 1 - block)]
        test = binomial_vs_half(int((last["result"] == "win").sum()), len(last))
        # both teams are evaluated against the heuristic team in the head-to-head runs (the other team's rows:
        # gate.rival_curves); runs that predate that gate the individual-graph team on Table 1's runs
        rivals = "rival_games" in h2h[1].curves and h2h[1].curves["rival_games"].notna().any()
        for group in (g for g in h2h[0].train if g.opponent_learns):
            compares += [("figure-graph-evaluation", a, group.opponent) for a in group.agents]
            compares += ([("figure-graph-evaluation", group.opponent, a) for a in group.agents] if rivals
                         else [("table1", group.opponent, "heuristic")])  # fmt: skip
    claims.append({"claim": "the shared graph beats individual graphs head to head (Fig. 3a, last block)",
                   "test": test, "compares": compares})  # fmt: skip
    return claims


def _levels_lines(levels: pd.DataFrame | None, scale: str) -> list[str]:
    lines = ["## Reference levels", ""]
    if levels is None:
        return lines + [f"Not measured at this scale (make levels SCALE={scale}): no claim about learned agents is "
                        "testable.", ""]  # fmt: skip
    lines += [f"Fixed agents as team A against the heuristic team on the evaluation seeds (results/{scale}/levels.csv);"
              " win % with its Wilson 95% interval over games.", "",
              "| agent | games | win % [95% CI] | tie % | loss % | mean length |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for r in levels.to_dict("records"):
        lines.append(f"| `{r['agent']}` | {int(r['games']):,} | {r['win']:.1f} [{r['win_lo']:.1f}, {r['win_hi']:.1f}] "
                     f"| {r['tie']:.1f} | {r['loss']:.1f} | {r['mean_length']:.1f} |")  # fmt: skip
    note = filter_note(levels)
    return lines + ([""] + [note] if note else []) + [""]


def _gate_lines(gates: dict[str, pd.DataFrame], levels: pd.DataFrame | None) -> list[str]:
    lines = [
        "## Learning gate", "",
        "Rung (b), beats always-stop: an agent passes when the Wilson 95% lower bound of its pooled final greedy "
        "evaluation games against the heuristic team (every run's last curve point, wins / games) lies above the "
        "upper bound of the always-stop (`static`) level. A learner trained on a fight task is gated by rung (f) "
        "instead: its learning check with negative controls on that task (docs/PROTOCOL.md#learning-check). Only "
        "claims whose compared agents all pass are tested.",
        "", "| suite | agent | trained against | runs (win % each) | pooled wins / games | pooled win % [95% CI] "
        "| the gate's bar | passed |", "|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for name, gate in gates.items():
        for r in gate.to_dict("records"):
            bound = (
                r["bar"]
                if r["rung"] == "f"
                else ("-" if r["static_hi"] is None or pd.isna(r["static_hi"]) else f"{r['bar']}, {r['static_hi']:.1f}")
            )
            unknown = NOT_COMPLETE if r["rung"] == "f" else "levels not measured"
            passed = unknown if r["passed"] is None else ("yes" if r["passed"] else "no")
            lines.append(f"| {name} | `{r['agent']}` | {r['opponent']} | {runs_text(r['per_run'])} | {r['wins']} / "
                         f"{r['games']} | {r['win']:.1f} [{r['win_lo']:.1f}, {r['win_hi']:.1f}] | {bound} | "
                         f"{passed} |")  # fmt: skip
    if not any(len(g) for g in gates.values()):
        lines.append("| - | no runs evaluated against the heuristic team at this scale | - | - | - | - | - | - |")
    return lines + [""]


def graph_gate_lines(loaded: dict[str, tuple[Suite, Runs]]) -> list[str]:
    """REPORT.md's graph gate section: each MAGnet agent's runs at their last point (docs/PROTOCOL.md#graph-gate)."""
    lines = [
        "## Graph gate", "",
        f"Does the relevance graph reach the decisions? At each run's last evaluation point, on its fixed probe games: "
        f"the event entries' weight as a share of their targets (passes at {EVENT_SHARE_MIN}) and the change of the "
        f"actor's logits when the graphs are shuffled between states, over the logits' spread across states (passes "
        f"at {REACH_MIN}); with the share of greedy actions the shuffle flips. Claims about SA, GS and MG are tested "
        "only on runs that pass.", "",
        "| suite | agent | trained against | runs | event share (each run) | shuffled reach (each run) "
        "| greedy actions flipped (each run) | runs passing |", "|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    found = measured = passing = 0
    for name, (_, runs) in loaded.items():
        for r in graph_gates(runs.curves).to_dict("records"):
            found += 1
            measured += r["passed"] is not None
            passing += len(r["passing_seeds"])
            if r["passed"] is None:
                lines.append(f"| {name} | `{r['agent']}` | {r['opponent']} | {r['runs']} | not measured | - | - | - |")
                continue
            share, reach, flip = (", ".join(f"{v:.3g}" for v in r[k]) for k in ("event_share", "reach_shuffle",
                                                                                  "flip_shuffle"))  # fmt: skip
            lines.append(f"| {name} | `{r['agent']}` | {r['opponent']} | {r['runs']} | {share} | {reach} | {flip} | "
                         f"{len(r['passing_seeds'])} of {r['runs']} |")  # fmt: skip
    if not found:
        lines.append("| - | no MAGnet runs at this scale | - | - | - | - | - | - |")
    if measured and not passing:
        lines += ["", GRAPH_BUDGET_NOTE]
    return lines + [""]


def _claim_line(c: dict) -> str:
    """One row of the claims table: the test, its difference and p, P(X > Y) over runs where the claim has one
    (shown beside the test; the verdict is the test's), and the verdict."""
    t = c["test"]
    if t is None:
        return f"| {c['claim']} | not run{': ' + c['note'] if 'note' in c else ''} | - | - | - | not tested |"
    if "blocked" in c:
        return f"| {c['claim']} | {c['shown']} | - | - | - | {c['blocked']} |"
    better = c.get("improvement")
    shown = "-" if better is None else f"{better['estimate']:.2f} [{better['ci'][0]:.2f}, {better['ci'][1]:.2f}]"
    p = "-" if t["p"] is None else f"{t['p']:.3g}"
    v = verdict(t)
    ci = "" if t.get("ci") is None else f" [{t['ci'][0]:+.3f}, {t['ci'][1]:+.3f}]"
    decided = v if v != "undecided" else "undecided at this budget"
    if rules_out(t):
        decided += f" (a difference of {RELATIVE_EFFECT:.0%} either way is excluded)"
    return f"| {c['claim']} | {t['test']} (n = {t['n']}) | {t['difference']:+.3f}{ci} | {p} | {shown} | {decided} |"


def write_report(scale: str, results: Path = RESULTS_DIR, suites: list[Suite] | None = None) -> Path:
    """REPORT.md at `scale` over `suites` (default: every shipped suite); a suite with no folder there is "not run"."""
    out = Path(results) / scale
    out.mkdir(parents=True, exist_ok=True)
    if suites is None:
        suites = [load_suite(path) for path in sorted(SUITES_DIR.glob("*.toml"))]
    loaded: dict[str, tuple[Suite, Runs]] = {}
    not_run = []
    for suite in suites:
        if scale not in suite.scales:
            continue
        if (out / suite.name).is_dir():
            loaded[suite.name] = (suite, load_runs(suite, scale, results))
        else:
            not_run.append(suite.name)
    levels = read_levels(results, scale)
    gates = learning_gates(loaded, levels)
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
    for name in not_run:
        lines.append(f"| {name} | not run at this scale | - | - | - | - | all | - |")
    lines += [""] + _levels_lines(levels, scale) + _gate_lines(gates, levels) + graph_gate_lines(loaded)
    lines += ["## Tables and figures", ""]
    own = {"REPORT.md", *(f"{p.name}.md" for p in PRODUCTS.values() if not p.listed)}  # sections of their own
    for path in sorted(out.glob("*.md")):
        if path.name not in own:
            lines += [f"### {path.stem}", "", path.read_text(), ""]
    for path in sorted(out.glob("*.png")):
        lines += [f"![{path.stem}]({path.name})", ""]
    if "figure-graph-loss" in loaded:
        lines += effect_lines(graph_loss_effects(loaded["figure-graph-loss"][1]))
    lines += ["## The paper's claims", "", f"P(X > Y): the probability that a run of the claimed-better side ends "
              f"above a run of the other (ties half), with its {AGGREGATE_METHOD}; shown beside the test, which "
              "decides the verdict.", "", "| claim | test | difference | p | P(X > Y) [95% CI] | verdict |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    lines += [_claim_line(c) for c in gated_claims(loaded, scale, levels)]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
