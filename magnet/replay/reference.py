"""The reference playground's replay format: its `game_state.json`, read and written.

The reference (`pommerman`, run with `record_json_dir`) saves one JSON file per
step and joins them at the end into `game_state.json`:

    {"agents": [4 agent strings], "config": "PommeTeamCompetition-v0",
     "finished_at": ISO time, "result": {"id": 0, "name": "Win"},
     "winners": [0, 2],                       # absent on a tie
     "state": [STEP, ...]}                    # in directory order, not sorted

where each STEP is `Pomme.get_json_info()`: `board_size`, `step_count`,
`board`, `agents`, `bombs`, `flames`, `items` and `intended_actions` (the
actions that led to this state; [] on the first), every value itself
JSON-encoded as a string. Later tools (the competition's viewer data) store the
values decoded and put `winners` inside `result`; both are read. The agent,
bomb, flame and item entries are the conformance state's (which was modelled on
them), so a step converts one to one.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from ..pommerman import state as state_json
from ..pommerman.constants import RESULT_NAMES, RESULT_TIE, RESULT_WIN
from .record import MAX_BLAST_ANY, TEAM_CONFIG, Replay, ReplayError, make_header, result_ok

STEP_KEYS = ("board", "agents", "bombs", "flames", "items", "step_count")
ACTION_KEY = "intended_actions"
AGENT_ORDER = ("agent_id", "is_alive", "position", "ammo", "blast_strength", "can_kick")  # the reference's to_json


def _complete_states(text: str) -> list[Any] | None:
    """The step objects that parse before the damage in a broken file (None if it has no state list)."""
    m = re.search(r'"state"\s*:\s*\[', text)
    if m is None:
        return None
    decoder = json.JSONDecoder()
    found, i = [], m.end()
    while True:
        while i < len(text) and text[i] in " \t\r\n,":
            i += 1
        if i >= len(text) or text[i] == "]":
            return found
        try:
            obj, i = decoder.raw_decode(text, i)
        except (json.JSONDecodeError, RecursionError):
            return found
        found.append(obj)


def _decoded(step: Any, key: str, where: str) -> Any:
    value = step[key]
    if isinstance(value, str):  # the reference JSON-encodes every value
        try:
            return json.loads(value)
        except json.JSONDecodeError as e:
            raise ReplayError(f"{where}.{key}: not valid JSON ({e.msg})") from None
        except RecursionError:  # json recurses into nested lists and objects
            raise ReplayError(f"{where}.{key}: not valid JSON (nested too deeply)") from None
    return value


def _step_count(step: Any, i: int, source: str) -> int:
    where = f"{source}: state[{i}]"
    if not isinstance(step, dict):
        raise ReplayError(f"{where}: expected a step object, got {type(step).__name__}")
    if "step_count" not in step:
        raise ReplayError(f"{where}: lacks 'step_count'")
    count = _decoded(step, "step_count", where)
    if type(count) is not int or count < 0:
        raise ReplayError(f"{where}.step_count: expected a non-negative integer, got {count!r}")
    return count


def _action_list(value: Any, where: str) -> list[int]:
    """Four actions; a radio game's [action, message, message] entries give their action."""
    if not isinstance(value, list) or len(value) != 4:
        raise ReplayError(f"{where}.{ACTION_KEY}: expected 4 actions, got {value!r}")
    out = []
    for a in value:
        if isinstance(a, list) and a:
            a = a[0]
        if type(a) is not int or not 0 <= a <= 5:
            raise ReplayError(f"{where}.{ACTION_KEY}: action {a!r} is not an integer 0..5")
        out.append(a)
    return out


def parse_reference(text: str, complete: bool, source: str) -> Replay:
    """A Replay from the text of a reference `game_state.json` (see the module docstring)."""
    try:
        obj = json.loads(text)
    except RecursionError:
        raise ReplayError(f"{source}: not a replay: not valid JSON (nested too deeply)") from None
    except json.JSONDecodeError as e:
        found = _complete_states(text)
        if found is None:
            raise ReplayError(f"{source}: not a replay: not valid JSON ({e.msg}, line {e.lineno})") from None
        counts = [s.get("step_count") if isinstance(s, dict) else None for s in found]
        try:
            counts = [_decoded({"c": c}, "c", source) for c in counts]
        except ReplayError:
            counts = []
        after = f"step {max(counts) + 1}" if counts and all(type(c) is int for c in counts) else f"state[{len(found)}]"
        ends = not complete or e.pos >= len(text.rstrip()) - 1 or e.msg.startswith("Unterminated")
        what = "the file ends" if ends else "the JSON breaks"
        raise ReplayError(
            f"{source}: {after}: {what} inside this step ({e.msg}, line {e.lineno}; "
            f"{len(found)} complete steps before it)"
        ) from None
    if not isinstance(obj, dict) or not isinstance(obj.get("state"), list):
        raise ReplayError(f"{source}: not a replay: no 'state' list of per-step states")
    agents = obj.get("agents", ["?"] * 4)
    if not isinstance(agents, list) or len(agents) != 4:
        raise ReplayError(f"{source}: agents: expected 4 agent names, got {agents!r}")
    config = obj.get("config", "?")
    result = obj.get("result")
    result_id = None
    if result is not None:
        if not result_ok(result):
            raise ReplayError(f"{source}: result: expected {{'id': 0..3, 'name': ...}}, got {result!r}")
        result_id = int(result["id"])
    winners = obj.get("winners", (result or {}).get("winners", []))
    if not isinstance(winners, list) or not all(type(w) is int and 0 <= w <= 3 for w in winners):
        raise ReplayError(f"{source}: winners: expected agent ids, got {winners!r}")

    raw = obj["state"]
    if not raw:
        raise ReplayError(f"{source}: step 0: the state list is empty")
    counts = [_step_count(step, i, source) for i, step in enumerate(raw)]
    order = np.argsort(counts, kind="stable")  # the reference joins files in directory order
    first = counts[order[0]]
    states, actions = [], []
    for k, i in enumerate(order):
        step, count = raw[i], counts[i]
        where = f"{source}: step {count}"
        if count != first + k:
            prev = counts[order[k - 1]]
            raise ReplayError(f"{where}: " + ("appears twice" if count == prev else f"step {prev + 1} is missing"))
        missing = [key for key in STEP_KEYS if key not in step]
        if missing:
            raise ReplayError(f"{where}: lacks {missing[0]!r}")
        if "board_size" in step and _decoded(step, "board_size", where) not in (11, "11"):
            raise ReplayError(f"{where}.board_size: {step['board_size']!r}, the engine plays 11x11 boards")
        state = {key: _decoded(step, key, where) for key in STEP_KEYS}
        try:
            states.append(state_json.from_json(state, max_blast=MAX_BLAST_ANY, where=f"{where}: state"))
        except ValueError as e:
            raise ReplayError(str(e)) from None
        if k > 0:
            if ACTION_KEY not in step:
                raise ReplayError(f"{where}: lacks {ACTION_KEY!r} (the actions that led to it)")
            actions.append(_action_list(_decoded(step, ACTION_KEY, where), where))
    game = {"source": "reference game_state.json"}
    if "finished_at" in obj:
        game["finished_at"] = obj["finished_at"]
    header = make_header([str(a) for a in agents], result_id, winners, steps=len(actions), config=str(config),
                         game=game)  # fmt: skip
    return Replay(header, states, np.array(actions, dtype=np.int64).reshape(-1, 4), None, source)


def to_reference(replay: Replay, finished_at: str | None = None) -> dict:
    """The replay as the reference's game_state.json object (values JSON-encoded, as the reference writes them)."""
    steps = []
    for k in range(replay.steps + 1):
        state = replay.state(k)
        for b in state["bombs"]:
            b.pop("uid", None)
        info = {
            "board_size": 11,
            "step_count": state["step_count"],
            "board": state["board"],
            "agents": [{key: agent[key] for key in AGENT_ORDER} for agent in state["agents"]],
            "bombs": state["bombs"],
            "flames": state["flames"],
            "items": state["items"],
            ACTION_KEY: [] if k == 0 else [int(a) for a in replay.actions[k - 1]],
        }
        steps.append({key: json.dumps(value) for key, value in info.items()})
    out: dict[str, Any] = {
        "agents": replay.agents,
        "config": replay.header.get("config") or TEAM_CONFIG,
        "finished_at": finished_at or replay.header.get("game", {}).get("finished_at") or datetime.now().isoformat(),
        "state": steps,
    }
    if replay.result is not None:
        out["result"] = {"id": replay.result, "name": RESULT_NAMES[replay.result]}
        if replay.result != RESULT_TIE:
            out["winners"] = replay.winners
    return out


def save_reference(replay: Replay, path: str | Path, finished_at: str | None = None) -> Path:
    """Write the reference's game_state.json for this replay (sorted keys, indent 4, as the reference does)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(to_reference(replay, finished_at), sort_keys=True, indent=4))
    return path


def reference_from_transitions(lines: Iterable[dict], agents: list[str] | None = None) -> dict:
    """The game_state.json the reference would have written for one game of conformance transitions.

    `lines` are one game's lines in step order (`magnet.pommerman.conformance.iter_lines`);
    the step files are the recorded states before every step and after the last.
    """
    lines = list(lines)
    if not lines:
        raise ValueError("no transitions")
    ids = {line["game_id"] for line in lines}
    if len(ids) != 1:
        raise ValueError(f"transitions of one game expected, got games {sorted(ids)}")
    states = [line["state_before"] for line in lines] + [lines[-1]["state_after"]]
    steps = []
    for k, state in enumerate(states):
        info = {key: state[key] for key in STEP_KEYS}
        info["bombs"] = [{f: v for f, v in b.items() if f != "uid"} for b in state["bombs"]]
        info["board_size"] = 11
        info[ACTION_KEY] = [] if k == 0 else lines[k - 1]["actions"]
        steps.append({key: json.dumps(value) for key, value in info.items()})
    info = lines[-1]["info"]
    out: dict[str, Any] = {
        "agents": agents or [f"conformance::{lines[0].get('matchup', '?')}[{i}]" for i in range(4)],
        "config": TEAM_CONFIG,
        "finished_at": "1970-01-01T00:00:00",
        "result": {"id": info["result"], "name": RESULT_NAMES[info["result"]]},
        "state": steps,
    }
    if info["result"] == RESULT_WIN:
        out["winners"] = info["winners"]
    return out
