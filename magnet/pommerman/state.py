"""One game's state to and from the conformance JSON format.

The format is the one of `tests/data/conformance/README.md` (board, agents, the
bomb list in engine order, flames, hidden items, step count). Loading checks the
state is one the engine can step — every error names the field and the value —
because a position set up wrongly would otherwise play on silently.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .constants import (
    A_ALIVE,
    A_AMMO,
    A_BLAST,
    A_COL,
    A_KICK,
    A_ROW,
    AGENT0,
    AGENT_DUMMY,
    AGENT_FIELDS,
    B_BLAST,
    B_BOMBER,
    B_COL,
    B_DIR,
    B_LIFE,
    B_ROW,
    BOARD_SIZE,
    BOMB,
    BOMB_FIELDS,
    EXTRA_BOMB,
    F_COL,
    F_LIFE,
    F_ROW,
    FLAME_FIELDS,
    FLAMES,
    FOG,
    KICK,
    MAX_AMMO,
    MAX_STEPS,
    RIGID,
    WOOD,
)

STATE_FIELDS = ("step_count", "board", "agents", "bombs", "flames", "items")
AGENT_KEYS = ("agent_id", "position", "is_alive", "ammo", "blast_strength", "can_kick")
BOMB_KEYS = ("position", "bomber_id", "life", "blast_strength", "moving_direction")
OPTIONAL_BOMB_KEYS = ("uid",)  # the recorder's serial number; not engine state
FLAME_KEYS = ("position", "life")


@dataclass
class StateArrays:
    board: np.ndarray  # int8[11, 11]
    items: np.ndarray  # int8[11, 11]
    flames: np.ndarray  # int8[n, FLAME_FIELDS] in list order
    agents: np.ndarray  # int8[4, AGENT_FIELDS]
    bombs: np.ndarray  # int8[n, BOMB_FIELDS] in list order
    step_count: int


def _int(value: Any, where: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{where}: expected an integer in {lo}..{hi}, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{where}: {value} is not in {lo}..{hi}")
    return int(value)


def _bool(value: Any, where: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{where}: expected true or false, got {value!r}")
    return bool(value)


def _cell(value: Any, where: str) -> tuple[int, int]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{where}: expected [row, col], got {value!r}")
    return _int(value[0], where + "[0]", 0, BOARD_SIZE - 1), _int(value[1], where + "[1]", 0, BOARD_SIZE - 1)


def _keys(obj: Any, required: tuple[str, ...], where: str, optional: tuple[str, ...] = ()) -> None:
    if not isinstance(obj, dict):
        raise ValueError(f"{where}: expected an object, got {type(obj).__name__}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise ValueError(f"{where}: missing field {missing[0]!r}")
    extra = [k for k in obj if k not in required and k not in optional]
    if extra:
        raise ValueError(f"{where}: unknown field {extra[0]!r}")


def _list(obj: Any, where: str) -> list:
    if not isinstance(obj, list):
        raise ValueError(f"{where}: expected a list, got {type(obj).__name__}")
    return obj


def _board(rows: Any, where: str) -> np.ndarray:
    """An 11x11 grid of board codes (never fog or the dummy agent)."""
    if (
        not isinstance(rows, list)
        or len(rows) != BOARD_SIZE
        or any(not isinstance(r, list) or len(r) != BOARD_SIZE for r in rows)
    ):
        raise ValueError(f"{where}: expected {BOARD_SIZE} rows of {BOARD_SIZE} cells")
    grid = np.array(rows, dtype=object)
    in_range = np.vectorize(  # a number like 2**70 fits no int64: checked before the conversion
        lambda v: isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 0 <= v <= AGENT0 + 3, otypes=[bool]
    )
    if grid.shape != (BOARD_SIZE, BOARD_SIZE) or not in_range(grid).all():
        for r in range(BOARD_SIZE):
            for c in range(BOARD_SIZE):
                _int(rows[r][c], f"{where}[{r}][{c}]", 0, AGENT0 + 3)
    board = grid.astype(np.int64)
    bad = (board < 0) | (board > AGENT0 + 3) | (board == FOG) | (board == AGENT_DUMMY)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        v = board[r, c]
        reason = "never appears on a game board" if v in (FOG, AGENT_DUMMY) else f"is not in 0..{AGENT0 + 3}"
        raise ValueError(f"{where}[{r}][{c}]: code {v} {reason}")
    return board.astype(np.int8)


def from_json(state: Any, max_blast: int = 10, where: str = "state") -> StateArrays:
    """Validate a JSON state and pack it into arrays."""
    _keys(state, STATE_FIELDS, where)
    step_count = _int(state["step_count"], f"{where}.step_count", 0, MAX_STEPS)
    board = _board(state["board"], f"{where}.board")
    agents = _agents(state["agents"], board, max_blast, where)
    bombs = _bombs(state["bombs"], board, where)
    flames = _flames(state["flames"], board, where)
    items = _items(state["items"], board, where)
    return StateArrays(board, items, flames, agents, bombs, step_count)


def _agents(value: Any, board: np.ndarray, max_blast: int, where: str) -> np.ndarray:
    """The four agents, in id order; the engine reads an agent both from its row and from the board, so the living
    agents and the board's agent codes must agree."""
    agent_list = _list(value, f"{where}.agents")
    if len(agent_list) != 4:
        raise ValueError(f"{where}.agents: expected 4 agents, got {len(agent_list)}")
    agents = np.zeros((4, AGENT_FIELDS), dtype=np.int8)
    occupied: dict[tuple[int, int], int] = {}
    for i, a in enumerate(agent_list):
        w = f"{where}.agents[{i}]"
        _keys(a, AGENT_KEYS, w)
        if _int(a["agent_id"], f"{w}.agent_id", 0, 3) != i:
            raise ValueError(f"{w}.agent_id: agents must be listed in id order, found id {a['agent_id']} at {i}")
        r, c = _cell(a["position"], f"{w}.position")
        alive = _bool(a["is_alive"], f"{w}.is_alive")
        agents[i, A_ROW], agents[i, A_COL], agents[i, A_ALIVE] = r, c, alive
        agents[i, A_AMMO] = _int(a["ammo"], f"{w}.ammo", 0, MAX_AMMO)
        agents[i, A_BLAST] = _int(a["blast_strength"], f"{w}.blast_strength", 1, max_blast)
        agents[i, A_KICK] = _bool(a["can_kick"], f"{w}.can_kick")
        if alive:
            if (r, c) in occupied:
                raise ValueError(f"{w}.position: agents {occupied[(r, c)]} and {i} are both alive on ({r}, {c})")
            occupied[(r, c)] = i
            if board[r, c] != AGENT0 + i:
                raise ValueError(f"{w}: alive at ({r}, {c}) but the board shows {board[r, c]} there, not {AGENT0 + i}")
    for r, c in np.argwhere(board >= AGENT0):
        i = int(board[r, c]) - AGENT0
        if not agents[i, A_ALIVE] or (agents[i, A_ROW], agents[i, A_COL]) != (r, c):
            raise ValueError(f"{where}.board[{r}][{c}]: shows agent {i}, which is not alive there")
    return agents


def _bombs(value: Any, board: np.ndarray, where: str) -> np.ndarray:
    """The bomb list, kept in order (the engine moves and explodes bombs in list order); a bomb the board does not
    show, or a bomb code without a bomb, would never explode as the state says."""
    bomb_list = _list(value, f"{where}.bombs")
    bombs = np.zeros((len(bomb_list), BOMB_FIELDS), dtype=np.int8)
    bomb_cells: set[tuple[int, int]] = set()
    for j, b in enumerate(bomb_list):
        w = f"{where}.bombs[{j}]"
        _keys(b, BOMB_KEYS, w, OPTIONAL_BOMB_KEYS)
        r, c = _cell(b["position"], f"{w}.position")
        if board[r, c] in (RIGID, WOOD):
            raise ValueError(f"{w}.position: bomb on a wall at ({r}, {c})")
        if board[r, c] != BOMB and board[r, c] < AGENT0:
            raise ValueError(f"{w}.position: the board shows {board[r, c]} at ({r}, {c}), not a bomb or an agent")
        if (r, c) in bomb_cells:
            raise ValueError(f"{w}.position: two bombs on ({r}, {c})")
        bomb_cells.add((r, c))
        direction = b["moving_direction"]
        bombs[j] = (
            r,
            c,
            _int(b["bomber_id"], f"{w}.bomber_id", 0, 3),
            _int(b["life"], f"{w}.life", 1, 10),
            _int(b["blast_strength"], f"{w}.blast_strength", 1, 127),
            0 if direction is None else _int(direction, f"{w}.moving_direction", 1, 4),
        )
    for r, c in np.argwhere(board == BOMB):
        if (int(r), int(c)) not in bomb_cells:
            raise ValueError(f"{where}.board[{r}][{c}]: shows a bomb that is not in the bomb list")
    return bombs


def _flames(value: Any, board: np.ndarray, where: str) -> np.ndarray:
    """The flame list: the engine keeps one entry per flame, so a cell may hold flames of different lives but
    never two of one life."""
    flame_list = _list(value, f"{where}.flames")
    flames = np.zeros((len(flame_list), FLAME_FIELDS), dtype=np.int8)
    flame_seen: set[tuple[int, int, int]] = set()
    for k, f in enumerate(flame_list):
        w = f"{where}.flames[{k}]"
        _keys(f, FLAME_KEYS, w)
        r, c = _cell(f["position"], f"{w}.position")
        life = _int(f["life"], f"{w}.life", 0, 2)
        if board[r, c] != FLAMES:
            raise ValueError(f"{w}.position: the board shows {board[r, c]} at ({r}, {c}), not flames")
        if (r, c, life) in flame_seen:
            raise ValueError(f"{w}: two flames of life {life} on ({r}, {c})")
        flame_seen.add((r, c, life))
        flames[k] = (r, c, life)
    flame_cells = {(r, c) for r, c, _ in flame_seen}
    for r, c in np.argwhere(board == FLAMES):
        if (int(r), int(c)) not in flame_cells:
            raise ValueError(f"{where}.board[{r}][{c}]: shows flames that are not in the flame list")
    return flames


def _items(value: Any, board: np.ndarray, where: str) -> np.ndarray:
    """Hidden items as a grid, one a cell, only under wood or flames: anywhere else the engine would never reveal
    them."""
    items = np.zeros((BOARD_SIZE, BOARD_SIZE), dtype=np.int8)
    for k, entry in enumerate(_list(value, f"{where}.items")):
        w = f"{where}.items[{k}]"
        if not isinstance(entry, (list, tuple)) or len(entry) != 2:
            raise ValueError(f"{w}: expected [[row, col], code], got {entry!r}")
        r, c = _cell(entry[0], f"{w}[0]")
        code = _int(entry[1], f"{w}[1]", EXTRA_BOMB, KICK)
        if board[r, c] not in (WOOD, FLAMES):
            raise ValueError(f"{w}: hidden item at ({r}, {c}) is under {board[r, c]}, not wood or flames")
        if items[r, c]:
            raise ValueError(f"{w}: two hidden items on ({r}, {c})")
        items[r, c] = code
    return items


def to_json(
    board: np.ndarray, items: np.ndarray, flames: np.ndarray, agents: np.ndarray, bombs: np.ndarray, step_count: int
) -> dict:
    """Arrays of one game (bomb and flame lists already cut to length) to a JSON state."""
    return {
        "step_count": int(step_count),
        "board": board.astype(int).tolist(),
        "agents": [
            {
                "agent_id": i,
                "position": [int(agents[i, A_ROW]), int(agents[i, A_COL])],
                "is_alive": bool(agents[i, A_ALIVE]),
                "ammo": int(agents[i, A_AMMO]),
                "blast_strength": int(agents[i, A_BLAST]),
                "can_kick": bool(agents[i, A_KICK]),
            }
            for i in range(4)
        ],
        "bombs": [
            {
                "position": [int(b[B_ROW]), int(b[B_COL])],
                "bomber_id": int(b[B_BOMBER]),
                "life": int(b[B_LIFE]),
                "blast_strength": int(b[B_BLAST]),
                "moving_direction": int(b[B_DIR]) or None,
            }
            for b in bombs
        ],
        "flames": [{"position": [int(f[F_ROW]), int(f[F_COL])], "life": int(f[F_LIFE])} for f in flames],
        "items": [[[int(r), int(c)], int(items[r, c])] for r, c in np.argwhere(items)],
    }
