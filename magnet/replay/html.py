"""A replay as one self-contained HTML page: no network, no server, just open the file.

The page embeds the game (per state: the board as 121 hex digits, the agents'
fields, the bombs; per step: the actions and any relevance graphs) and the
engine's tile pictures as one PNG data URL, and draws the board on a canvas
exactly as `render_rgb` does (same tiles, no smoothing). Controls: play/pause,
step back/forward, first/last, a scrub bar, speed, bomb timers on/off and, where
graphs were recorded, the agent whose relevance graph is drawn over the board
(one line from the agent to each active vertex, width by weight).
Keys: space play/pause, left/right a step, Home/End.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from pathlib import Path

import numpy as np

from ..pommerman.constants import BOARD_SIZE
from ..pommerman.render import COLOURS, NUM_CODES, render_rgb
from .record import Replay

DEFAULT_CELL_PX = 40


def tile_sheet(cell_px: int) -> str:
    """The pictures of the 14 codes as one PNG data URL: code c at cell (c // 11, c % 11) of an 11x11 board."""
    from PIL import Image

    codes = np.zeros(NUM_CODES + (-NUM_CODES % BOARD_SIZE), dtype=np.int8)
    codes[:NUM_CODES] = np.arange(NUM_CODES)
    board = np.zeros((BOARD_SIZE, BOARD_SIZE), dtype=np.int8)
    board.reshape(-1)[: codes.size] = codes
    rows = codes.size // BOARD_SIZE
    picture = render_rgb(board, cell_px)[: rows * cell_px]
    buf = io.BytesIO()
    Image.fromarray(picture).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def page_data(replay: Replay, cell_px: int = DEFAULT_CELL_PX) -> dict:
    """What the page's script reads (see the module docstring)."""
    graphs = None
    if replay.graphs is not None:
        graphs = [
            [
                {"rows": g["rows"], "columns": g["columns"], "types": np.asarray(g["types"]).tolist(),
                 "weights": [[float(f"{w:.4g}") for w in row] for row in np.asarray(g["weights"], dtype=float)]}
                for g in step
            ]
            or None
            for step in replay.graphs
        ]  # fmt: skip
    result = replay.header.get("result") or {}
    winners = replay.winners
    outcome = result.get("name", "unknown result")
    if replay.result == 0 and winners:
        outcome = f"Win for agents {' and '.join(map(str, winners))} (team {winners[0] % 2})"
    if replay.header.get("error"):
        outcome += f"; ended by an agent error: {replay.header['error']}"
    return {
        "title": Path(replay.source).name,
        "config": replay.header.get("config", "?"),
        "agents": replay.agents,
        "outcome": outcome,
        "steps": replay.steps,
        "cell": int(cell_px),
        "tiles": tile_sheet(int(cell_px)),
        "colours": {f"agent{i}": "#" + bytes(COLOURS[f"agent{i}"]).hex() for i in range(4)},
        "step_count": [s.step_count for s in replay.states],
        "boards": ["".join(f"{v:x}" for v in s.board.reshape(-1)) for s in replay.states],
        "agent_fields": [s.agents.tolist() for s in replay.states],  # row, col, alive, ammo, blast, kick
        "bombs": [s.bombs.tolist() for s in replay.states],  # row, col, bomber, life, blast, direction
        "actions": replay.actions.tolist(),
        "graphs": graphs,
    }


def render_page(replay: Replay, cell_px: int = DEFAULT_CELL_PX) -> str:
    """The page's text."""
    # the data sits in a <script>: with <, > and & written as JSON escapes no string in it (an agent's name, an
    # error) can end the script or start markup; the page shows every string through textContent
    data = json.dumps(page_data(replay, cell_px), separators=(",", ":"))
    data = data.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    fill = {"TITLE": html.escape(f"{Path(replay.source).name}: Pommerman replay"), "BOARD": str(BOARD_SIZE * cell_px),
            "DATA": data}  # fmt: skip
    return re.sub(r"__(TITLE|BOARD|DATA)__", lambda m: fill[m.group(1)], TEMPLATE)  # one pass: no value is re-read


def save_html(replay: Replay, path: str | Path, cell_px: int = DEFAULT_CELL_PX) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_page(replay, cell_px), encoding="utf-8")
    return path


TEMPLATE = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>__TITLE__</title>
<style>
  body { font: 14px/1.4 system-ui, sans-serif; margin: 16px; color: #222; background: #f6f5f0; }
  h1 { font-size: 17px; margin: 0 0 4px 0; }
  #meta { color: #555; margin-bottom: 10px; }
  #main { display: flex; gap: 20px; align-items: flex-start; }
  #stage { position: relative; width: __BOARD__px; height: __BOARD__px; flex: none; }
  #stage canvas { position: absolute; left: 0; top: 0; image-rendering: pixelated; }
  #controls { margin: 10px 0; display: flex; gap: 6px; align-items: center; flex-wrap: wrap; }
  #controls button { min-width: 44px; height: 30px; font-size: 14px; }
  #scrub { width: __BOARD__px; }
  #step { font-variant-numeric: tabular-nums; min-width: 130px; display: inline-block; }
  table { border-collapse: collapse; }
  td, th { padding: 3px 8px; border-bottom: 1px solid #ddd; text-align: left; font-variant-numeric: tabular-nums; }
  .swatch { display: inline-block; width: 12px; height: 12px; border-radius: 6px; border: 1px solid #222; }
  .dead td { color: #999; }
  #graph-info { margin-top: 10px; max-width: 420px; color: #333; }
  #legend { color: #555; margin-top: 10px; font-size: 12px; max-width: 420px; }
</style>
</head>
<body>
<h1 id="title"></h1>
<div id="meta"></div>
<div id="main">
  <div>
    <div id="stage">
      <canvas id="board" width="__BOARD__" height="__BOARD__"></canvas>
      <canvas id="overlay" width="__BOARD__" height="__BOARD__"></canvas>
    </div>
    <div id="controls">
      <button id="first" title="first step (Home)">|&#x25C0;</button>
      <button id="prev" title="step back (left arrow)">&#x25C0;</button>
      <button id="play" title="play / pause (space)">play</button>
      <button id="next" title="step forward (right arrow)">&#x25B6;</button>
      <button id="last" title="last step (End)">&#x25B6;|</button>
      <label>speed <select id="speed">
        <option value="2">2/s</option><option value="5">5/s</option><option value="10" selected>10/s</option>
        <option value="20">20/s</option><option value="50">50/s</option></select></label>
      <label><input type="checkbox" id="timers" checked> bomb timers</label>
    </div>
    <input type="range" id="scrub" min="0" max="0" value="0" step="1">
    <div><span id="step"></span> <span id="count"></span></div>
  </div>
  <div>
    <table id="stats">
      <thead><tr><th></th><th>agent</th><th>name</th><th>ammo</th><th>blast</th><th>kick</th><th>next action</th>
      </tr></thead>
      <tbody></tbody>
    </table>
    <div id="graph-controls" style="margin-top:10px"><label>relevance graph of
      <select id="graph-agent"><option value="-1">no agent</option></select></label></div>
    <div id="graph-info"></div>
    <div id="legend">Tiles: dark grey rigid wall, brown wood, black disc bomb (number: steps to explode), orange flames,
      green square extra bomb, purple plus range, teal triangle kick; agents 0, 2 (team 0) blue, 1, 3 (team 1) red.
      Graph edges: width by weight; colour by vertex type (ally, enemy, bomb, kick, range, extra bomb, wood).</div>
  </div>
</div>
<script id="replay-data" type="application/json">__DATA__</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("replay-data").textContent);
const N = 11, PX = D.cell, T = D.steps;
const ACTIONS = ["stop", "up", "down", "left", "right", "bomb"];
const TYPE_NAMES = ["ally", "enemy", "bomb", "kick", "range", "extra bomb", "wood"];
const TYPE_COLOURS = ["#2454de", "#d02424", "#121212", "#0096a0", "#963ecc", "#2ea848", "#7a4a1c"];
const $ = (id) => document.getElementById(id);
const board = $("board").getContext("2d"), overlay = $("overlay").getContext("2d");
const sprite = new Image();
let k = 0, timer = null;

function code(s, r, c) { return parseInt(D.boards[s][r * N + c], 16); }

function drawBoard(s) {
  board.imageSmoothingEnabled = false;
  for (let r = 0; r < N; r++) {
    for (let c = 0; c < N; c++) {
      const v = code(s, r, c);
      board.drawImage(sprite, (v % N) * PX, Math.floor(v / N) * PX, PX, PX, c * PX, r * PX, PX, PX);
    }
  }
}

function centre(cell) { return [(cell % N + 0.5) * PX, (Math.floor(cell / N) + 0.5) * PX]; }

function drawTimers(s) {
  overlay.font = "bold " + Math.round(PX * 0.38) + "px sans-serif";
  overlay.textAlign = "center";
  overlay.textBaseline = "middle";
  for (const b of D.bombs[s]) {
    const [x, y] = centre(b[0] * N + b[1]);
    overlay.fillStyle = "#fff";
    overlay.fillText(String(b[3]), x + PX * 0.02, y + PX * 0.04);
  }
}

function graphOf(s, agent) {
  if (!D.graphs || s >= T || !D.graphs[s]) return null;
  for (const g of D.graphs[s]) {
    const r = g.rows.indexOf(agent);
    if (r >= 0) return [g, r];
  }
  return null;
}

function drawGraph(s, agent) {
  const info = $("graph-info");
  const found = graphOf(s, agent);
  if (!found) { info.textContent = agent >= 0 ? "no graph at this step" : ""; return; }
  const [g, r] = found;
  const fields = D.agent_fields[s];
  const me = fields[agent];
  const [x0, y0] = centre(me[0] * N + me[1]);
  const edges = [];
  for (let j = 0; j < g.types.length; j++) {
    if (g.types[j] < 0) continue;
    let cell, label;
    if (j < 4) {
      const a = g.columns[j];
      if (a === agent || !fields[a][2]) continue;
      cell = fields[a][0] * N + fields[a][1];
      label = "agent " + a;
    } else {
      cell = j - 4;
      label = TYPE_NAMES[g.types[j]] + " (" + Math.floor(cell / N) + ", " + (cell % N) + ")";
    }
    edges.push({cell: cell, w: g.weights[r][j], type: g.types[j], label: label});
  }
  const wmax = Math.max(1e-9, ...edges.map((e) => Math.abs(e.w)));
  overlay.lineCap = "round";
  for (const e of edges) {
    if (e.w <= 0) continue;
    const [x1, y1] = centre(e.cell);
    overlay.strokeStyle = TYPE_COLOURS[e.type];
    overlay.globalAlpha = 0.75;
    overlay.lineWidth = 0.5 + 0.18 * PX * e.w / wmax;
    overlay.beginPath(); overlay.moveTo(x0, y0); overlay.lineTo(x1, y1); overlay.stroke();
  }
  overlay.globalAlpha = 1;
  edges.sort((a, b) => b.w - a.w);
  info.textContent = "agent " + agent + ", strongest edges: " +
    edges.slice(0, 5).map((e) => e.label + " " + e.w.toPrecision(3)).join("; ");
}

function drawStats(s) {
  const body = $("stats").tBodies[0];
  body.textContent = "";
  const fields = D.agent_fields[s];
  for (let i = 0; i < 4; i++) {
    const [row, col, alive, ammo, blast, kick] = fields[i];
    const tr = document.createElement("tr");
    if (!alive) tr.className = "dead";
    const act = s < T ? ACTIONS[D.actions[s][i]] : "";
    const cells = ["", i + " (team " + (i % 2) + ")" + (alive ? "" : " dead"), D.agents[i], ammo, blast,
                   kick ? "yes" : "no", act];
    cells.forEach((text, j) => {
      const td = document.createElement("td");
      if (j === 0) {
        const sw = document.createElement("span");
        sw.className = "swatch"; sw.style.background = D.colours["agent" + i];
        td.appendChild(sw);
      } else { td.textContent = String(text); }
      td.dataset.field = ["", "agent", "name", "ammo", "blast", "kick", "action"][j];
      tr.appendChild(td);
    });
    body.appendChild(tr);
  }
}

function show(s) {
  k = Math.max(0, Math.min(T, s));
  drawBoard(k);
  overlay.clearRect(0, 0, N * PX, N * PX);
  if ($("timers").checked) drawTimers(k);
  drawGraph(k, parseInt($("graph-agent").value, 10));
  drawStats(k);
  $("scrub").value = String(k);
  $("step").textContent = "step " + k + " / " + T;
  $("count").textContent = "(game step_count " + D.step_count[k] + ")";
  document.body.dataset.step = String(k);
}

function pause() {
  if (timer !== null) { clearInterval(timer); timer = null; }
  $("play").textContent = "play";
}

function play() {
  if (k >= T) show(0);
  pause();
  $("play").textContent = "pause";
  timer = setInterval(() => { if (k >= T) pause(); else show(k + 1); }, 1000 / parseFloat($("speed").value));
}

function toggle() { if (timer === null) play(); else pause(); }

function init() {
  $("title").textContent = D.title + ": " + D.agents.join(", ");
  $("meta").textContent = D.config + ", " + T + " steps, " + D.outcome;
  $("scrub").max = String(T);
  if (D.graphs) {
    const sel = $("graph-agent");
    const seen = new Set();
    for (const step of D.graphs) for (const g of step || []) for (const a of g.rows) seen.add(a);
    [...seen].sort().forEach((a) => {
      const o = document.createElement("option");
      o.value = String(a); o.textContent = "agent " + a + " (" + D.agents[a] + ")";
      sel.appendChild(o);
    });
  } else {
    $("graph-controls").style.display = "none";
  }
  $("first").onclick = () => { pause(); show(0); };
  $("prev").onclick = () => { pause(); show(k - 1); };
  $("next").onclick = () => { pause(); show(k + 1); };
  $("last").onclick = () => { pause(); show(T); };
  $("play").onclick = toggle;
  $("scrub").oninput = () => { pause(); show(parseInt($("scrub").value, 10)); };
  $("speed").onchange = () => { if (timer !== null) play(); };
  $("timers").onchange = () => show(k);
  $("graph-agent").onchange = () => show(k);
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "SELECT" || e.target.tagName === "INPUT" && e.target.type !== "range") return;
    const keys = {" ": toggle, "ArrowLeft": () => { pause(); show(k - 1); },
                  "ArrowRight": () => { pause(); show(k + 1); }, "Home": () => { pause(); show(0); },
                  "End": () => { pause(); show(T); }};
    if (keys[e.key]) { e.preventDefault(); keys[e.key](); }
  });
  show(0);
  document.body.dataset.ready = "1";
}

sprite.onload = init;
sprite.src = D.tiles;
</script>
</body>
</html>
"""
