"""The relevance graph (docs/PROTOCOL.md#relevance-graph) and its generating network (docs/PROTOCOL.md#graph-network).

W_t has R x 125 entries: R rows for the agents the graph serves (2 with a
shared graph, 1 with an individual one) and a fixed set of 125 columns, four
agents in team-relative order and the 121 board cells (`CELL0 + row*11 + col`).
Only the weights change from step to step; which vertices take part in a step
is read from the observations (`vertex_inputs`). A learner holds its graphs as
[B, 2, 125]: GS+ the team's two rows, GS- row j = learner j's own graph.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ..pommerman.constants import BOMB, EXTRA_BOMB, FOG, INCR_RANGE, KICK, WOOD
from .encoder import M_BOARD, M_BOMB_BLAST, M_BOMB_LIFE, S_ALIVE, S_COL, S_ROW, TOKEN_FEATURES, ConvEnc

NUM_AGENT_COLS = 4
CELL0 = NUM_AGENT_COLS  # column of board cell (r, c) is CELL0 + r * 11 + c
NUM_COLS = NUM_AGENT_COLS + 121

# Vertex types b(v) (docs/PROTOCOL.md#relevance-graph); INACTIVE marks a vertex without a type at this step.
T_ALLY, T_ENEMY, T_BOMB, T_KICK, T_RANGE, T_EXTRA, T_WOOD = range(7)
NUM_TYPES = 7
INACTIVE = -1
TYPE_NAMES = ("ally", "enemy", "bomb", "kick", "range", "extra_bomb", "wood")
# Edge types c(e).
E_AGENT_AGENT, E_AGENT_OBJECT = 0, 1

# Vertex feature vector O_v (13 values).
F_TYPE = slice(0, NUM_TYPES)
F_ROW, F_COL, F_BOMB_LIFE, F_BOMB_BLAST, F_ACTIVE, F_ATTACHED = range(NUM_TYPES, NUM_TYPES + 6)
NUM_VERTEX_FEATURES = NUM_TYPES + 6

EVENT_SCALE = 100.0  # W is in the units of the heuristic targets; decision inputs and message weights use W / 100

_CELL_ROW = (np.arange(121) // 11).astype(np.float32)
_CELL_COL = (np.arange(121) % 11).astype(np.float32)


def enemy_seats(seats: np.ndarray) -> np.ndarray:
    """int64[B, 2]: the enemies of the team on seats[:, 0] (and seats[:, 0] + 2), in increasing id."""
    odd = np.asarray(seats)[:, 0] % 2
    return np.stack([1 - odd, 3 - odd], axis=1).astype(np.int64)


def column_seats(seats: np.ndarray, shared: bool) -> np.ndarray:
    """The seat shown by agent columns 0..3 of each learner's graph: int64[B, 2, 4] (row j = learner j).

    GS+: both learners use the team's columns (the two team agents in increasing id, then the enemies);
    GS-: column 0 is the learner itself, 1 its teammate, 2 and 3 the enemies."""
    seats = np.asarray(seats, dtype=np.int64)
    enemies = enemy_seats(seats)
    out = np.empty((seats.shape[0], 2, 4), np.int64)
    for j in range(2):
        out[:, j, 0:2] = seats if shared else seats[:, [j, 1 - j]]
        out[:, j, 2:4] = enemies
    return out


def self_mask(shared: bool) -> np.ndarray:
    """bool[2, 125]: each row's own agent column (fixed at 0, outside every loss)."""
    mask = np.zeros((2, NUM_COLS), np.bool_)
    mask[0, 0] = True
    mask[1, 1 if shared else 0] = True
    return mask


def initial_graph(rng: np.random.Generator, n: int, shared: bool) -> np.ndarray:
    """W_{-1}: float32[n, 2, 125] uniform in [0, 1) + 1e-4, self entries 0 (the authors' `__restart__`)."""
    w = (rng.random((n, 2, NUM_COLS)) + 1e-4).astype(np.float32)
    w[:, self_mask(shared)] = 0
    return w


def vertex_inputs(
    maps: np.ndarray, scalars: np.ndarray, col_seats: np.ndarray, rows: int
) -> tuple[np.ndarray, np.ndarray]:
    """Types int8[G, 125] (INACTIVE where none) and features O_v float32[G, 125, 13] of G graphs.

    Each graph is read from V views (maps int8[G, V, 5, 11, 11], scalars int8[G, V, 6]): the first `rows`
    agent columns are the row agents and views 0..rows-1 are their own observations (GS+: both teammates;
    GS-: the agent alone). A cell takes its type from the first view in which it is not fog (teammates see
    the same board, so the views never disagree); an agent column is active when that agent is a living row
    agent or is seen on a board. Row agents carry the "own observation attached" flag."""
    G, V = maps.shape[:2]
    board = maps[:, :, M_BOARD].reshape(G, V, 121)
    life = maps[:, :, M_BOMB_LIFE].reshape(G, V, 121)
    blast = maps[:, :, M_BOMB_BLAST].reshape(G, V, 121)
    seen = board != FOG
    view = np.argmax(seen, axis=1)  # first view that sees the cell
    g = np.arange(G)[:, None]
    cells = np.arange(121)[None, :]
    b, lf, bl = board[g, view, cells], life[g, view, cells], blast[g, view, cells]
    visible = seen.any(axis=1)

    types = np.full((G, NUM_COLS), INACTIVE, np.int8)
    cell_types = types[:, CELL0:]
    for code, t in ((WOOD, T_WOOD), (EXTRA_BOMB, T_EXTRA), (INCR_RANGE, T_RANGE), (KICK, T_KICK), (BOMB, T_BOMB)):
        cell_types[b == code] = t
    cell_types[lf > 0] = T_BOMB  # a bomb under an agent is still a bomb
    cell_types[~visible] = INACTIVE

    feats = np.zeros((G, NUM_COLS, NUM_VERTEX_FEATURES), np.float32)
    bombs = cell_types == T_BOMB
    feats[:, CELL0:, F_ROW] = _CELL_ROW / 10
    feats[:, CELL0:, F_COL] = _CELL_COL / 10
    feats[:, CELL0:, F_BOMB_LIFE] = np.where(bombs, lf, 0) / 10
    feats[:, CELL0:, F_BOMB_BLAST] = np.where(bombs, bl, 0) / 10

    for c in range(NUM_AGENT_COLS):
        if c < rows:  # a row agent: its own frame says where it is and whether it lives
            active = scalars[:, c, S_ALIVE] == 1
            r, cc = scalars[:, c, S_ROW].astype(np.float32), scalars[:, c, S_COL].astype(np.float32)
            feats[:, c, F_ATTACHED] = 1
        else:  # another agent: active where some view shows it on the board
            found = board == (10 + col_seats[:, c])[:, None, None]  # [G, V, 121]
            hit = found.reshape(G, V * 121)
            active = hit.any(axis=1)
            cell = np.argmax(hit, axis=1) % 121
            r, cc = (cell // 11).astype(np.float32), (cell % 11).astype(np.float32)
        types[:, c] = np.where(active, T_ALLY if c < 2 else T_ENEMY, INACTIVE)
        feats[:, c, F_ROW] = np.where(active, r, 0) / 10
        feats[:, c, F_COL] = np.where(active, cc, 0) / 10

    active = types >= 0
    feats[:, :, F_TYPE] = (types[:, :, None] == np.arange(NUM_TYPES)) & active[:, :, None]
    feats[:, :, F_ACTIVE] = active
    feats[~active] = 0
    return types, feats


def sinusoidal_encoding(positions: int, width: int) -> torch.Tensor:
    """The Transformer's fixed positional encoding, float32[positions, width]."""
    pos = torch.arange(positions, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, width, 2, dtype=torch.float32) * (-math.log(10000.0) / width))
    pe = torch.zeros(positions, width)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)
    return pe


class MLPGGN(nn.Module):
    """SA-: concat(state tokens, vec(W_{t-1})) -> 1024 -> 512 -> 128 -> 128 (ReLU after each); out [N, 128]."""

    out_features = 128

    def __init__(self, rows: int) -> None:
        super().__init__()
        width = 3 * rows * TOKEN_FEATURES + rows * NUM_COLS
        self.net = nn.Sequential(
            *(m for a, b in ((width, 1024), (1024, 512), (512, 128), (128, 128)) for m in (nn.Linear(a, b), nn.ReLU()))
        )

    def forward(self, tokens: torch.Tensor, w_prev: torch.Tensor) -> torch.Tensor:
        """tokens [N, R, 3, 576] (t, t-1, t-2 per row agent), w_prev [N, R, 125] -> [N, 128]."""
        return self.net(torch.cat([tokens.flatten(1), w_prev.flatten(1)], dim=1))


class SAGGN(nn.Module):
    """SA+: a Transformer (base widths, N layers) whose encoder reads the state tokens and whose decoder reads
    the rows of W_{t-1}; one 512-vector per graph row, out [N, R, 512]."""

    out_features = 512

    def __init__(self, rows: int, layers: int = 1, width: int = 512) -> None:
        super().__init__()
        self.token = nn.Linear(TOKEN_FEATURES, width)
        self.register_buffer("time_code", sinusoidal_encoding(3, width), persistent=False)
        self.agent = nn.Embedding(rows, width) if rows > 1 else None  # which team agent a token belongs to
        self.row = nn.Linear(NUM_COLS, width)
        self.row_code = nn.Embedding(rows, width)
        self.transformer = nn.Transformer(
            d_model=width,
            nhead=8,
            num_encoder_layers=layers,
            num_decoder_layers=layers,
            dim_feedforward=2048,
            dropout=0.1,
            batch_first=True,
        )

    def forward(self, tokens: torch.Tensor, w_prev: torch.Tensor) -> torch.Tensor:
        """tokens [N, R, 3, 576] (t, t-1, t-2 per row agent), w_prev [N, R, 125] -> [N, R, 512]."""
        N, R = tokens.shape[:2]
        src = self.token(tokens) + self.time_code.flip(0)  # token k is time t-k: time index 2 - k
        if self.agent is not None:
            src = src + self.agent.weight[:, None, :]
        tgt = self.row(w_prev) + self.row_code.weight
        return self.transformer(src.reshape(N, R * 3, -1), tgt)


class GraphNetwork(nn.Module):
    """One GGN with its own ConvEnc and output head: (planes of the rows' three frames, W_{t-1}) -> W_t.

    Output head: Linear -> 1024 -> ReLU -> Dropout(p_g) -> Linear; once on the MLP's 128 features for all
    R x 125 entries (SA-), or per row on the Transformer's 512-vectors (SA+). Self entries are set to 0.
    W_{t-1} enters divided by 100, as W does wherever it is an input: in the units of the targets it would
    dwarf the state tokens, and the graph is fed back into the network every step, so a large gain on it
    compounds over an episode."""

    def __init__(self, rows: int, self_attention: bool, sa_layers: int, dropout: float, self_cols: list[int]) -> None:
        super().__init__()
        self.rows = rows
        self.conv = ConvEnc()
        self.ggn = SAGGN(rows, sa_layers) if self_attention else MLPGGN(rows)
        out = NUM_COLS if self_attention else rows * NUM_COLS
        self.head = nn.Sequential(
            nn.Linear(self.ggn.out_features, 1024), nn.ReLU(), nn.Dropout(dropout), nn.Linear(1024, out)
        )
        keep = torch.ones(rows, NUM_COLS)
        keep[torch.arange(rows), torch.tensor(self_cols)] = 0
        self.register_buffer("keep", keep, persistent=False)
        self.register_buffer("self_cols", torch.tensor(self_cols), persistent=False)

    def forward(self, planes: torch.Tensor, w_prev: torch.Tensor) -> torch.Tensor:
        """planes [N, R, 3, 25, 11, 11] (frames t, t-1, t-2), w_prev [N, R, 125] -> W_t [N, R, 125]."""
        tokens = self.conv(planes)
        w = self.head(self.ggn(tokens, w_prev / EVENT_SCALE)).reshape(planes.shape[0], self.rows, NUM_COLS)
        return w * self.keep


class GraphStage(nn.Module):
    """The team's graph generation: GS+ one GraphNetwork for both rows; GS- one per learner (own parameters).

    Works on the learner layout [B, 2, ...] (row j = learner j); each network runs once for the whole batch."""

    def __init__(self, shared: bool, self_attention: bool, sa_layers: int, dropout: float) -> None:
        super().__init__()
        self.shared = shared
        if shared:
            self.nets = nn.ModuleList([GraphNetwork(2, self_attention, sa_layers, dropout, [0, 1])])
        else:
            self.nets = nn.ModuleList([GraphNetwork(1, self_attention, sa_layers, dropout, [0]) for _ in range(2)])

    def forward(self, planes: torch.Tensor, w_prev: torch.Tensor) -> torch.Tensor:
        """planes [B, 2, 3, 25, 11, 11], w_prev [B, 2, 125] -> W_t [B, 2, 125]."""
        if self.shared:
            return self.nets[0](planes, w_prev)
        return torch.cat([net(planes[:, j : j + 1], w_prev[:, j : j + 1]) for j, net in enumerate(self.nets)], dim=1)
