"""Fig. 4: the relevance graphs a trained team produced, beside the board they were made on (docs/PROTOCOL.md#figures).

The game is evaluation game 0 of the fixed evaluation list, played by each
agent's trained greedy player against the heuristic team and recorded with
its graphs: a unit of the suite (`magnet.suite.graph_game_units`), so this
module only reads the stored replay. Each chosen step is drawn as (A) the
board and (B/C) the graph rows of that step. Edges: the `top` largest
weights of each row (self excluded); a spring layout whose spring strength
grows with the weight, so a shorter edge means a higher relevance.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import networkx as nx  # noqa: E402
import numpy as np  # noqa: E402

from ..pommerman.render import render_rgb  # noqa: E402
from ..products import makes  # noqa: E402
from ..replay import load  # noqa: E402
from ..suite import Suite, first_run_seed, graph_game_replay, graph_game_units  # noqa: E402
from .figures import caption_title, save_figure  # noqa: E402
from .inputs import Inputs  # noqa: E402

# vertex type -> colour (docs/PROTOCOL.md#figures: own team red, opponents purple, walls green, bombs black)
TYPE_COLOURS = {0: "red", 1: "purple", 2: "black", 3: "orange", 4: "deepskyblue", 5: "gold", 6: "green"}
TYPE_NAMES = {2: "bomb", 3: "kick", 4: "range", 5: "extra bomb", 6: "wood"}


def _vertex_name(col: int, columns: list[int]) -> str:
    if col < 4:
        return f"agent {columns[col]}"
    cell = col - 4
    return f"{cell // 11},{cell % 11}"


def graph_of(graph: dict, top: int) -> nx.Graph:
    """The row agents' strongest edges as a weighted networkx graph (node attribute `type`)."""
    g = nx.Graph()
    weights = np.asarray(graph["weights"], dtype=float).reshape(len(graph["rows"]), -1)
    types = np.asarray(graph["types"]).reshape(-1)
    columns = list(graph["columns"])
    for r, agent in enumerate(graph["rows"]):
        me = f"agent {agent}"
        g.add_node(me, type=0)
        candidates = [c for c in range(weights.shape[1]) if types[c] >= 0 and _vertex_name(c, columns) != me]
        for c in sorted(candidates, key=lambda c: -weights[r, c])[:top]:
            name = _vertex_name(c, columns)
            kind = int(types[c])
            label = name if c < 4 else f"{TYPE_NAMES.get(kind, '?')} {name}"
            g.add_node(label, type=kind)
            g.add_edge(me, label, weight=max(float(weights[r, c]), 1e-3))
    return g


def _draw_graph(ax, graph: dict, top: int, title: str) -> None:
    g = graph_of(graph, top)
    pos = nx.spring_layout(g, weight="weight", seed=0)
    colours = [TYPE_COLOURS.get(g.nodes[n]["type"], "grey") for n in g.nodes]
    widths = np.array([g.edges[e]["weight"] for e in g.edges])
    widths = 0.5 + 3 * widths / widths.max() if len(widths) else widths
    nx.draw_networkx(g, pos, ax=ax, node_color=colours, width=widths, font_size=6, node_size=120,
                     edge_color="grey")  # fmt: skip
    ax.set_title(title, fontsize=8)
    ax.axis("off")


def stored_games(suite: Suite, scale: str, results: Path) -> dict:
    """Each drawn agent's stored game (a replay with its graphs), as the suite's run recorded it."""
    replays = {}
    for unit in graph_game_units(suite, scale, results):
        path = graph_game_replay(unit)
        if path is None:
            raise FileNotFoundError(f"{unit['out']}: Fig. 4's game of {unit['agent']} is not stored (or was played "
                                    f"by an older checkpoint of {unit['run']}); run the suite to play it")  # fmt: skip
        replays[unit["agent"]] = load(path)
    return replays


@makes("figure-graph-vis")
def figure_graph_vis(inputs: Inputs) -> list[Path]:
    suite, budget, scale, out, results = inputs.suite, inputs.budget, inputs.scale, inputs.out, inputs.results
    replays = stored_games(suite, scale, results)
    agents = list(replays)
    steps = list(budget.vis_steps)
    fig, axes = plt.subplots(len(steps), 3 * len(agents), figsize=(12 * len(agents), 4 * len(steps)),
                             squeeze=False)  # fmt: skip
    for i, step in enumerate(steps):
        for n, agent in enumerate(agents):
            replay = replays[agent]
            k = min(step, replay.steps - 1)
            board_ax = axes[i, 3 * n]
            board_ax.imshow(render_rgb(replay.states[k].board, 24))
            board_ax.set_title(f"board at step {k} of {agent}'s game", fontsize=8)
            board_ax.axis("off")
            graphs = (replay.graphs or [[]] * replay.steps)[k] or []
            for j in range(2):
                ax = axes[i, 3 * n + 1 + j]
                if j < len(graphs):
                    rows = ", ".join(f"agent {r}" for r in graphs[j]["rows"])
                    kind = "shared graph" if len(graphs[j]["rows"]) == 2 else "individual graph"
                    _draw_graph(ax, graphs[j], budget.vis_top, f"{agent}: {kind} ({rows})")
                else:
                    ax.axis("off")
    caption_title(
        fig,
        f"Relevance graphs, scale {scale} ({budget.profile} profile; the first runs, seed "
        f"{first_run_seed(suite)}, after "
        f"{budget.graph_episodes:,} graph and {budget.episodes:,} training episodes): evaluation game 0 against the "
        f"heuristic team; the {budget.vis_top} strongest edges per agent; red: own team, purple: opponents, "
        "green: wood, black: bombs." + budget.note,
    )
    return save_figure(fig, out, "figure-graph-vis", dpi=110)
