"""Pictures of a Pommerman board: text for terminals and logs, RGB for videos and figures.

Both work from an 11x11 board of item codes (docs/PROTOCOL.md#codes) — a game's true board, an
agent's fogged observation or a board stored in a replay — so anything in the
project can draw one without an env. Drawing is plain numpy (one tile per code,
tiled by fancy indexing), fast enough to render every step of a game.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from .constants import (
    AGENT0,
    AGENT_DUMMY,
    BOARD_SIZE,
    BOMB,
    EXTRA_BOMB,
    FLAMES,
    FOG,
    INCR_RANGE,
    KICK,
    PASSAGE,
    RIGID,
    WOOD,
)

NUM_CODES = AGENT0 + 4

# One character per code; agents are their ids.
ANSI_CHARS = {
    PASSAGE: ".",
    RIGID: "#",
    WOOD: "+",
    BOMB: "@",
    FLAMES: "*",
    FOG: "?",
    EXTRA_BOMB: "b",
    INCR_RANGE: "r",
    KICK: "k",
    AGENT_DUMMY: "d",
    AGENT0: "0",
    AGENT0 + 1: "1",
    AGENT0 + 2: "2",
    AGENT0 + 3: "3",
}
ANSI_LEGEND = ". passage  # rigid  + wood  @ bomb  * flames  ? fog  b extra bomb  r range  k kick  0-3 agents"
_CHAR_TABLE = np.array([ANSI_CHARS[c] for c in range(NUM_CODES)])

# Colours (RGB). Team 0 (agents 0, 2) in blues, team 1 (agents 1, 3) in reds.
COLOURS = {
    "passage": (226, 222, 206),
    "grid": (200, 196, 180),
    "rigid": (66, 66, 76),
    "wood": (158, 108, 58),
    "wood_edge": (112, 74, 36),
    "bomb": (18, 18, 18),
    "bomb_shine": (235, 235, 235),
    "flames": (228, 74, 18),
    "flames_core": (255, 206, 48),
    "fog": (132, 134, 146),
    "fog_dots": (172, 174, 186),
    "extra_bomb": (46, 168, 72),
    "incr_range": (150, 62, 204),
    "kick": (0, 150, 160),
    "dummy": (110, 110, 110),
    "agent0": (36, 84, 222),
    "agent1": (208, 36, 36),
    "agent2": (86, 186, 255),
    "agent3": (246, 120, 186),
    "outline": (20, 20, 30),
}


def _board_array(board: Any) -> np.ndarray:
    """The board as an int array, checked: a wrong code would index a wrong tile silently."""
    b = np.asarray(board)
    if b.shape != (BOARD_SIZE, BOARD_SIZE):
        raise ValueError(f"board must have shape ({BOARD_SIZE}, {BOARD_SIZE}), got {b.shape}")
    if b.size and not np.issubdtype(b.dtype, np.integer):
        raise ValueError(f"board must hold integer item codes, got dtype {b.dtype}")
    if b.min() < 0 or b.max() >= NUM_CODES:
        bad = b[(b < 0) | (b >= NUM_CODES)][0]
        raise ValueError(f"board holds {bad}, not an item code 0..{NUM_CODES - 1}")
    return b


def render_ansi(board: Any, agents: Sequence[Mapping[str, Any]] | None = None, legend: bool = True) -> str:
    """The board as 11 lines of 11 characters, then the legend and one status line per agent.

    `agents` takes the agent entries of a state in the conformance JSON format
    (`BatchedPommerman.get_state(i)["agents"]`: `is_alive`, `ammo`,
    `blast_strength`, `can_kick`), since those are what replays store.
    """
    b = _board_array(board)
    lines = ["".join(row) for row in _CHAR_TABLE[b]]
    if legend:
        lines.append(ANSI_LEGEND)
    for i, a in enumerate(agents or ()):
        if not a.get("is_alive", True):
            lines.append(f"{i} (team {i % 2}): dead")
        else:
            kick = "yes" if a.get("can_kick") else "no"
            lines.append(
                f"{i} (team {i % 2}): ammo {a.get('ammo', '?')}, blast {a.get('blast_strength', '?')}, kick {kick}"
            )
    return "\n".join(lines)


def _masks(px: int) -> dict[str, np.ndarray]:
    """Boolean shapes on a px x px cell, from pixel-centre coordinates in cell units (-0.5..0.5)."""
    t = (np.arange(px) + 0.5) / px - 0.5
    y, x = np.meshgrid(t, t, indexing="ij")
    r = np.hypot(x, y)
    edge = np.zeros((px, px), dtype=bool)
    if px >= 6:
        edge[-1, :] = edge[:, -1] = True
    return {
        "edge": edge,
        "stipple": (np.add.outer(np.arange(px), np.arange(px)) % 4 == 0) & ((np.arange(px) % 2 == 0)[:, None]),
        "disc": r <= 0.36,
        "ring": (r <= 0.44) & (r > 0.34),
        "body": r <= 0.34,
        "shine": np.hypot(x + 0.13, y + 0.13) <= 0.07,
        "diamond": np.abs(x) + np.abs(y) <= 0.28,
        "square": (np.abs(x) <= 0.24) & (np.abs(y) <= 0.24),
        "plus": ((np.abs(x) <= 0.09) & (np.abs(y) <= 0.3)) | ((np.abs(y) <= 0.09) & (np.abs(x) <= 0.3)),
        "triangle": (y <= 0.26) & (y >= -0.3) & (np.abs(x) <= (y + 0.3) * 0.55),
        "cross": ((np.abs(x - y) <= 0.08) | (np.abs(x + y) <= 0.08)) & (r <= 0.4),
    }


@lru_cache(maxsize=8)
def _tiles(px: int) -> np.ndarray:
    """uint8[14, px, px, 3]: the picture of every code at this cell size (built once per size)."""
    m = _masks(px)
    c = {k: np.array(v, dtype=np.uint8) for k, v in COLOURS.items()}
    tiles = np.empty((NUM_CODES, px, px, 3), dtype=np.uint8)
    tiles[:] = c["passage"]
    tiles[:, m["edge"]] = c["grid"]

    def on_floor(code: int, *layers: tuple[str, str]) -> None:
        for mask, colour in layers:
            tiles[code][m[mask]] = c[colour]

    tiles[RIGID] = c["rigid"]
    tiles[WOOD] = c["wood"]
    tiles[WOOD][m["edge"]] = c["wood_edge"]
    tiles[WOOD][px // 2 - (1 if px >= 8 else 0) : px // 2, :] = c["wood_edge"]  # a plank seam
    on_floor(BOMB, ("disc", "bomb"), ("shine", "bomb_shine"))
    tiles[FLAMES] = c["flames"]
    tiles[FLAMES][m["diamond"]] = c["flames_core"]
    tiles[FOG] = c["fog"]
    tiles[FOG][m["stipple"]] = c["fog_dots"]  # dotted, so fog never reads as a wall
    on_floor(EXTRA_BOMB, ("square", "extra_bomb"))
    on_floor(INCR_RANGE, ("plus", "incr_range"))
    on_floor(KICK, ("triangle", "kick"))
    on_floor(AGENT_DUMMY, ("cross", "dummy"))
    for i in range(4):
        on_floor(AGENT0 + i, ("ring", "outline"), ("body", f"agent{i}"))
    tiles.flags.writeable = False
    return tiles


def render_rgb(board: Any, cell_px: int = 12) -> np.ndarray:
    """The board as a fresh uint8[11 * cell_px, 11 * cell_px, 3] image.

    Walls, fog and flames fill their cell; a bomb is a black disc on the floor,
    power-ups are small coloured shapes (square, plus, triangle) and agents are
    outlined discs, one colour each (team 0 blue, team 1 red).
    """
    if not isinstance(cell_px, (int, np.integer)) or isinstance(cell_px, bool) or cell_px < 2:
        raise ValueError(f"cell_px must be an integer of at least 2, got {cell_px!r}")
    b = _board_array(board)
    px = int(cell_px)
    n = BOARD_SIZE
    return _tiles(px)[b].transpose(0, 2, 1, 3, 4).reshape(n * px, n * px, 3)
