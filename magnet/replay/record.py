"""Replays: every state and action of one game, written compactly and read back checked.

A replay file (`*.jsonl.gz`, format `magnet-bench replay v1`) is gzipped JSON
Lines, so a damaged file can still be read up to the damage and an error names
the first step that cannot be:

- line 1, the header: `format`, `steps` (T, the number of steps played),
  `agents` (4 names, by seat), `config` (the reference's environment id),
  `result` (`{"id", "name"}`: 0 Win, 2 Tie), `winners` (agent ids, [] for a
  tie), `error` (the agent fault that ended the game, or null) and `game`
  (where it was played: tournament index, game seed, teams, ...);
- lines 2 .. T+2, one per state k = 0..T: `{"step": k, "state": STATE,
  "actions": [a0, a1, a2, a3], "graphs": [GRAPH, ...]}`. STATE is the
  conformance JSON state (`magnet.pommerman.state`); `actions` are the actions
  played from state k (absent on the last state); `graphs` (only where an
  agent made any) are the relevance graphs the agents produced choosing them.

A GRAPH is one relevance graph (docs/PROTOCOL.md#relevance-graph) of R rows: `rows` (the agent id
of each row), `columns` (the agent ids behind agent columns 0..3), `weights`
(R x 125 numbers: agent columns 0..3, then cell row*11+col at column 4 + row*11
+ col) and `types` (125 vertex types 0..6, -1 = inactive). Weights are kept to
4 significant digits: enough to draw, not to resume training.

Deflate sees each state next to the last, so a game of 800 steps takes about
30 kB; two graph rows a step add at most about 0.75 kB a step (600 kB for 800
steps of incompressible weights).

`Recorder` records games of `magnet.harness.play.play_games`; agents that
produce graphs expose them through `take_graphs()` (see `Recorder`).
"""

from __future__ import annotations

import gzip
import json
import os
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..pommerman import state as state_json
from ..pommerman.constants import (
    NUM_ACTIONS,
    NUM_CELLS,
    RESULT_NAMES,
    RESULT_TIE,
    RESULT_WIN,
)

FORMAT = "magnet-bench replay v1"
SUFFIX = ".jsonl.gz"
TEAM_CONFIG = "PommeTeamCompetition-v0"
GRAPH_COLUMNS = 4 + NUM_CELLS  # agent columns, then one per cell
NUM_VERTEX_TYPES = 7  # docs/PROTOCOL.md#relevance-graph: ally, enemy, bomb, kick, range, extra bomb, wood
MAX_BLAST_ANY = 10  # the largest blast any reference config allows (a replay may come from any)


class ReplayError(ValueError):
    """A file that is not a replay, or one that is damaged; the message names the file and the first bad step."""


@dataclass
class Replay:
    """One game: states 0..T, the actions played from states 0..T-1, and the relevance graphs where recorded.

    `header` holds the agents, config, result, winners, error and game info (see
    the module docstring); `graphs[k]` is the list of graphs made choosing
    `actions[k]` (None when nothing recorded graphs).
    """

    header: dict
    states: list[state_json.StateArrays]
    actions: np.ndarray  # int64[T, 4]
    graphs: list[list[dict]] | None = None
    source: str = "replay"  # the file it came from, for messages

    @property
    def steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def agents(self) -> list[str]:
        return list(self.header.get("agents") or ["?"] * 4)

    @property
    def result(self) -> int | None:
        result = self.header.get("result")
        return None if result is None else int(result["id"])

    @property
    def winners(self) -> list[int]:
        return list(self.header.get("winners") or [])

    def state(self, k: int) -> dict:
        """State k as a conformance JSON state."""
        s = self.states[k]
        return state_json.to_json(s.board, s.items, s.flames, s.agents, s.bombs, s.step_count)

    def describe(self) -> str:
        """A few lines: agents by seat, length, result, graphs."""
        result = self.header.get("result") or {}
        outcome = result.get("name", "unknown")
        if self.result == RESULT_WIN and self.winners:
            outcome += f" for agents {self.winners[0]} and {self.winners[1]}" if len(self.winners) == 2 else ""
        if self.header.get("error"):
            outcome += f" (ended by an agent error: {self.header['error']})"
        lines = [f"{self.source}: {self.header.get('config', '?')}, {self.steps} steps, {outcome}"]
        for i, name in enumerate(self.agents):
            lines.append(f"  agent {i} (team {i % 2}): {name}")
        if self.graphs is not None:
            n = sum(1 for g in self.graphs if g)
            lines.append(f"  relevance graphs on {n} of {self.steps} steps")
        return "\n".join(lines)


def make_header(
    agents: Sequence[str],
    result: int | None,
    winners: Sequence[int] = (),
    *,
    steps: int,
    config: str = TEAM_CONFIG,
    error: str | None = None,
    game: dict | None = None,
) -> dict:
    """A header for `save`: result is RESULT_WIN / RESULT_TIE (None while unknown)."""
    if len(agents) != 4:
        raise ValueError(f"a replay names 4 agents, got {len(agents)}")
    return {
        "format": FORMAT,
        "steps": int(steps),
        "agents": [str(a) for a in agents],
        "config": config,
        "result": None if result is None else {"id": int(result), "name": RESULT_NAMES[int(result)]},
        "winners": [int(w) for w in winners],
        "error": error,
        "game": dict(game or {}),
    }


# -- writing ---------------------------------------------------------------------


def _graph_json(graph: dict) -> dict:
    weights = np.asarray(graph["weights"], dtype=np.float64)
    return {
        "rows": [int(r) for r in graph["rows"]],
        "columns": [int(c) for c in graph["columns"]],
        "weights": [[float(f"{w:.4g}") for w in row] for row in weights.reshape(len(graph["rows"]), -1)],
        "types": [int(t) for t in graph["types"]],
    }


def dumps(replay: Replay) -> bytes:
    """The replay file's bytes (gzipped JSON Lines)."""
    header = dict(replay.header, format=FORMAT, steps=replay.steps)
    lines = [json.dumps(header, separators=(",", ":"))]
    for k in range(replay.steps + 1):
        line: dict[str, Any] = {"step": k, "state": replay.state(k)}
        if k < replay.steps:
            line["actions"] = [int(a) for a in replay.actions[k]]
            if replay.graphs is not None and replay.graphs[k]:
                line["graphs"] = [_graph_json(g) for g in replay.graphs[k]]
        lines.append(json.dumps(line, separators=(",", ":")))
    return gzip.compress(("\n".join(lines) + "\n").encode(), compresslevel=9, mtime=0)


def save(replay: Replay, path: str | Path) -> Path:
    """Write the replay to `path` (under a temporary name, then renamed into place)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(dumps(replay))
    os.replace(tmp, path)
    return path


# -- reading -----------------------------------------------------------------------


def _gunzip(data: bytes) -> tuple[str, bool]:
    """As much text as the gzip stream holds, and whether it is complete (a truncated file keeps its start)."""
    d = zlib.decompressobj(wbits=31)
    try:
        out = d.decompress(data)
    except zlib.error:
        out, ok = b"", False
        d = zlib.decompressobj(wbits=31)
        for i in range(0, len(data), 4096):  # decode block by block to keep what precedes the damage
            try:
                out += d.decompress(data[i : i + 4096])
            except zlib.error:
                break
        return out.decode("utf-8", errors="replace"), ok
    return out.decode("utf-8", errors="replace"), d.eof


def read_text(path: str | Path) -> tuple[str, bool]:
    """A file's text, gunzipped if it is gzip; and whether it is complete."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ReplayError(f"{path}: cannot be read ({e.strerror or e})") from None
    if data[:2] == b"\x1f\x8b":
        return _gunzip(data)
    return data.decode("utf-8", errors="replace"), True


def result_ok(result: Any) -> bool:
    """A header's result: {"id": a result code, "name": its name (optional)}."""
    return (isinstance(result, dict) and type(result.get("id")) is int and result["id"] in RESULT_NAMES
            and isinstance(result.get("name", ""), str))  # fmt: skip


def _actions(value: Any, where: str) -> list[int]:
    if not isinstance(value, list) or len(value) != 4 or not all(type(a) is int for a in value):
        raise ReplayError(f"{where}: actions must be 4 integers 0..{NUM_ACTIONS - 1}, got {value!r}")
    bad = [a for a in value if not 0 <= a < NUM_ACTIONS]
    if bad:
        raise ReplayError(f"{where}: action {bad[0]} is not in 0..{NUM_ACTIONS - 1}")
    return value


def check_graph(graph: Any, where: str) -> dict:
    """A graph dict (lists or arrays), checked; the message names `where` and the field."""
    if not isinstance(graph, dict):
        raise ReplayError(f"{where}: a graph must be an object, got {type(graph).__name__}")
    missing = [k for k in ("rows", "columns", "weights", "types") if k not in graph]
    if missing:
        raise ReplayError(f"{where}: graph lacks field {missing[0]!r}")
    rows = np.asarray(graph["rows"])
    columns = np.asarray(graph["columns"])
    if rows.ndim != 1 or not 1 <= rows.size <= 4 or rows.dtype.kind not in "iu" or rows.min() < 0 or rows.max() > 3:
        raise ReplayError(f"{where}.rows: expected 1 to 4 agent ids 0..3, got {graph['rows']!r}")
    if columns.shape != (4,) or columns.dtype.kind not in "iu" or sorted(columns.tolist()) != [0, 1, 2, 3]:
        raise ReplayError(f"{where}.columns: expected the 4 agent ids in column order, got {graph['columns']!r}")
    try:
        weights = np.asarray(graph["weights"], dtype=np.float64)
    except (TypeError, ValueError):
        raise ReplayError(f"{where}.weights: expected {rows.size} rows of {GRAPH_COLUMNS} numbers") from None
    if weights.shape != (rows.size, GRAPH_COLUMNS) or not np.isfinite(weights).all():
        raise ReplayError(f"{where}.weights: expected {rows.size} rows of {GRAPH_COLUMNS} finite numbers")
    types = np.asarray(graph["types"])
    if types.shape != (GRAPH_COLUMNS,) or (types.size and types.dtype.kind not in "iu"):
        raise ReplayError(f"{where}.types: expected {GRAPH_COLUMNS} vertex types")
    if types.min() < -1 or types.max() >= NUM_VERTEX_TYPES:
        raise ReplayError(f"{where}.types: vertex types are -1 (inactive) or 0..{NUM_VERTEX_TYPES - 1}")
    return {"rows": rows.tolist(), "columns": columns.tolist(), "weights": weights, "types": types.astype(np.int8)}


def parse(text: str, source: str) -> Replay:
    """A replay from the text of a file in this project's format (see `magnet.replay.reader.load`)."""
    lines = text.split("\n")
    header = json.loads(lines[0])
    steps = header.get("steps")
    if type(steps) is not int or steps < 0:
        raise ReplayError(f"{source}: header: steps must be a non-negative integer, got {steps!r}")
    agents = header.get("agents")
    if not isinstance(agents, list) or len(agents) != 4 or not all(isinstance(a, str) for a in agents):
        raise ReplayError(f"{source}: header: agents must list 4 names")
    result = header.get("result")
    if result is not None and not result_ok(result):
        raise ReplayError(f"{source}: header: result must be null or {{'id': 0..3, 'name': ...}}, got {result!r}")
    winners = header.get("winners", [])
    if not isinstance(winners, list) or not all(type(w) is int and 0 <= w <= 3 for w in winners):
        raise ReplayError(f"{source}: header: winners must be agent ids, got {winners!r}")
    if not isinstance(header.get("game", {}), dict):
        raise ReplayError(f"{source}: header: game must be an object")
    body = lines[1:]
    cut = not text.endswith("\n")  # then the last line is incomplete
    if not cut:
        body.pop()
    states, actions, graphs, any_graph = [], [], [], False
    for k in range(steps + 1):
        where = f"{source}: step {k}"
        if k >= len(body) or (k == len(body) - 1 and cut):
            got = min(k, len(body))
            raise ReplayError(f"{where}: the file ends here (truncated: {got} of {steps + 1} states are complete)")
        try:
            line = json.loads(body[k])
        except json.JSONDecodeError as e:
            raise ReplayError(f"{where}: not valid JSON ({e.msg})") from None
        except RecursionError:
            raise ReplayError(f"{where}: not valid JSON (nested too deeply)") from None
        if not isinstance(line, dict) or line.get("step") != k or "state" not in line:
            raise ReplayError(f"{where}: expected {{'step': {k}, 'state': ...}}, got {str(line)[:80]}")
        try:
            st = state_json.from_json(line["state"], max_blast=MAX_BLAST_ANY, where=f"{where}: state")
        except ValueError as e:
            raise ReplayError(str(e)) from None
        if states and st.step_count != states[-1].step_count + 1:
            raise ReplayError(f"{where}: step_count {st.step_count} follows {states[-1].step_count}")
        states.append(st)
        if k < steps:
            actions.append(_actions(line.get("actions"), where))
            made = [check_graph(g, f"{where}: graphs[{i}]") for i, g in enumerate(line.get("graphs") or [])]
            any_graph |= bool(made)
            graphs.append(made)
        elif "actions" in line:
            raise ReplayError(f"{where}: the last state carries actions (the header says {steps} steps)")
    if len(body) > steps + 1:
        raise ReplayError(f"{source}: step {steps + 1}: more states than the header's {steps} steps")
    acts = np.array(actions, dtype=np.int64).reshape(steps, 4)
    return Replay(header, states, acts, graphs if any_graph else None, source)


# -- recording ----------------------------------------------------------------------


def _snapshot(env, g: int) -> state_json.StateArrays:
    """Game g of a BatchedPommerman as (copied) arrays."""
    return state_json.StateArrays(
        env.board[g].copy(), env.items[g].copy(), env.flames[g, : env.num_flames[g]].copy(),
        env.agents[g].copy(), env.bombs[g, : env.num_bombs[g]].copy(), int(env.step_count[g]),
    )  # fmt: skip


@dataclass
class GameLog:
    """One game being recorded from a slot of a BatchedPommerman."""

    states: list[state_json.StateArrays]
    actions: list[np.ndarray] = field(default_factory=list)
    graphs: list[list[dict]] = field(default_factory=list)

    @classmethod
    def start(cls, env, slot: int) -> GameLog:
        return cls([_snapshot(env, slot)])

    def step(self, env, slot: int, actions: np.ndarray, graphs: list[dict] | None = None) -> None:
        """After env.step: the actions just played in `slot`, the graphs made choosing them, the new state."""
        self.actions.append(np.asarray(actions, dtype=np.int64).copy())
        self.graphs.append(list(graphs or []))
        self.states.append(_snapshot(env, slot))

    def replay(self, header: dict, source: str = "replay") -> Replay:
        acts = np.array(self.actions, dtype=np.int64).reshape(len(self.actions), 4)
        any_graph = any(self.graphs)
        return Replay(dict(header, steps=len(self.actions)), self.states, acts, self.graphs if any_graph else None,
                      source)  # fmt: skip


def _row_graphs(rec: dict, t: int, where: str) -> list[dict]:
    """Step t of a per-game record (rows with their own columns and types) as graphs; rows that agree share one."""
    seats, columns = [int(x) for x in rec["seats"]], np.asarray(rec["columns"])
    weights, types = np.asarray(rec["weights"])[t], np.asarray(rec["types"])[t]
    if len(seats) == 2 and np.array_equal(columns[0], columns[1]) and np.array_equal(types[0], types[1]):
        return [check_graph({"rows": seats, "columns": columns[0], "weights": weights, "types": types[0]}, where)]
    return [
        check_graph({"rows": [s], "columns": columns[j], "weights": weights[j : j + 1], "types": types[j]}, where)
        for j, s in enumerate(seats)
    ]


def split_graphs(
    made: Any, slots: Sequence[int] | None = None, steps: dict[int, int] | None = None
) -> dict[int, list[dict]]:
    """What an agent's `take_graphs()` returned, as a list of graph dicts per game slot.

    The hook returns None or a list (or one) of either kind of dict:

    - a batch of graphs made by one `act` call: `games` int[n] (slots),
      `rows` int[n, R] (agent ids), `columns` int[n, 4], `weights` float[n, R, 125],
      `types` int[n, 125];
    - a record of one game in one slot (MAGnet's, `magnet.model.acting`): `slot`,
      `seats` [2] (the rows' agents), `columns` int[2, 4] and, per graph made,
      `step` int[T] (the step count it was made at), `weights` float[T, 2, 125],
      `types` int[T, 2, 125] (per row). Rows with the same columns and types
      (a shared graph) become one graph of two rows, else one graph per row.
      With `steps` (slot -> step count) only graphs made at that step are kept.

    Only `slots` are kept (all when None).
    """
    out: dict[int, list[dict]] = {}
    if made is None:
        return out
    keep = None if slots is None else set(int(s) for s in slots)
    for block in [made] if isinstance(made, dict) else list(made):
        if "slot" in block:
            g = int(block["slot"])
            if keep is not None and g not in keep:
                continue
            where = f"take_graphs() for game slot {g}"
            for t, step in enumerate(np.asarray(block["step"]).reshape(-1).tolist()):
                if steps is None or steps.get(g) == step:
                    out.setdefault(g, []).extend(_row_graphs(block, t, where))
            continue
        games = np.asarray(block["games"]).reshape(-1)
        rows, columns = np.asarray(block["rows"]), np.asarray(block["columns"])
        weights, types = np.asarray(block["weights"]), np.asarray(block["types"])
        for i, g in enumerate(games.tolist()):
            if keep is not None and g not in keep:
                continue
            graph = {"rows": rows[i], "columns": columns[i], "weights": weights[i], "types": types[i]}
            out.setdefault(int(g), []).append(check_graph(graph, f"take_graphs() for game slot {g}"))
    return out


class Recorder:
    """Records games of `play_games` as replay files, one per game: `<folder>/game-<index>.jsonl.gz`.

    `keep(spec)` says which games to record (`first(n)`: game index < n). The
    loop calls `start(env, agents)` once, then `dealt(slots, specs)` whenever
    games are dealt, `stepped(actions, running)` after every engine step and
    `finished(slot, record)` as each game ends (its harness record gives the
    result, teams and seats).

    Relevance graphs: an agent with a `take_graphs()` method is asked after
    every step for the graphs its `act` calls made since the last call (None,
    or dicts as described in `split_graphs`); they are stored with the step
    whose actions they chose. `record_graphs(True)` is called first on agents
    that have it. Agents without `take_graphs` record nothing.
    """

    def __init__(self, folder: str | Path, keep: Callable[[Any], bool], config: str = TEAM_CONFIG) -> None:
        self.folder = Path(folder)
        self.keep = keep
        self.config = config
        self.logs: dict[int, GameLog] = {}
        self.written: list[Path] = []
        self.env = None
        self.agents: tuple = ()

    @staticmethod
    def first(n: int | None) -> Callable[[Any], bool]:
        """Keep games with index < n (every game when n is None)."""
        return (lambda spec: True) if n is None else (lambda spec: spec.index < n)

    def start(self, env, agents: Sequence[Any]) -> None:
        self.env, self.agents = env, tuple(agents)
        self.logs.clear()
        for agent in self.agents:
            if hasattr(agent, "take_graphs") and hasattr(agent, "record_graphs"):
                agent.record_graphs(True)  # MAGnet keeps its graphs only when asked to

    def _take(self) -> dict[int, list[dict]]:
        graphs: dict[int, list[dict]] = {}
        for agent in self.agents:
            take = getattr(agent, "take_graphs", None)
            if take is None:
                continue
            steps = {slot: log.states[-1].step_count for slot, log in self.logs.items()}
            for slot, made in split_graphs(take(), self.logs, steps).items():
                graphs.setdefault(slot, []).extend(made)
        return graphs

    def dealt(self, slots: Sequence[int], specs: Sequence[Any]) -> None:
        self._take()  # graphs of games that ended without a step (forfeits) belong to no recorded step
        for slot, spec in zip(slots, specs, strict=True):
            self.logs.pop(int(slot), None)
            if self.keep(spec):
                self.logs[int(slot)] = GameLog.start(self.env, int(slot))

    def stepped(self, actions: np.ndarray, running: np.ndarray) -> None:
        graphs = self._take()
        for slot, log in self.logs.items():
            if running[slot]:
                log.step(self.env, slot, actions[slot], graphs.get(slot))

    def finished(self, slot: int, record: dict) -> Path | None:
        log = self.logs.pop(int(slot), None)
        if log is None:
            return None
        a_seats = (0, 2) if record["seats_a"] == "02" else (1, 3)
        agents = [record["team_a"] if s in a_seats else record["team_b"] for s in range(4)]
        result = RESULT_WIN if record["result"] == "win" else RESULT_TIE
        winners: list[int] = []
        if record.get("winner") is not None:
            winners = sorted(a_seats if record["winner"] == "A" else {0, 1, 2, 3} - set(a_seats))
        game = {k: record[k] for k in ("game", "game_seed", "root_seed", "seats_a", "team_a", "team_b")}
        header = make_header(agents, result, winners, steps=len(log.actions), config=self.config,
                             error=record.get("error"), game=game)  # fmt: skip
        path = save(log.replay(header), self.folder / f"game-{int(record['game']):06d}{SUFFIX}")
        self.written.append(path)
        return path
