"""The heuristic events and the graph loss of Eq. 5 (docs/PROTOCOL.md#graph-loss).

Events are read from two consecutive observations of the row agent itself:
its own cell and every bomb whose blast can reach it (at most 3 cells away)
lie inside its 9x9 view, so nothing else is needed. The authors' rules are
kept with their detection bugs fixed: the power-up lies on the cell the agent
arrives on (not the one it left), a rise in ammo is not a pick-up (one's own
exploding bomb gives ammo back), every bomb counts (not only one's own), and
the blast follows the engine's geometry (blocked by rigid walls, stopping on
wood). A death in lingering flames is no kill.

Which bombs exploded between t-1 and t is judged from the maps: a bomb of
life 1 always explodes; any other bomb exploded when its cell (for a moving
bomb: the next cell in its direction, unless the board blocks it) holds a
fresh flame at t and no bomb one life older stands within two cells of where
it was (a kicked or rolling bomb that got away).
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit

from ..pommerman.constants import EXTRA_BOMB, INCR_RANGE, KICK, RIGID, WOOD
from .encoder import M_BOARD, M_BOMB_BLAST, M_BOMB_DIR, M_BOMB_LIFE, M_FLAME, S_ALIVE, S_COL, S_ROW
from .graph import CELL0, NUM_COLS, self_mask

NO_EVENT, EVENT_KILL, EVENT_POWERUP = 0, 1, 2
FRESH_FLAME = 3  # flame_life shows life + 1: a flame made at this step reads 3


@njit(cache=True)
def _covers(board, qr, qc, strength, r, c) -> bool:
    """Does a blast of `strength` from (qr, qc) reach (r, c)? Walls from `board` (the map before the step)."""
    if qr == r and qc == c:
        return True
    if qr != r and qc != c:
        return False
    dist = abs(qr - r) + abs(qc - c)
    if dist > strength - 1:
        return False
    dr = 0 if qr == r else (1 if r > qr else -1)
    dc = 0 if qc == c else (1 if c > qc else -1)
    for k in range(1, dist):
        b = board[qr + k * dr, qc + k * dc]
        if b == RIGID or b == WOOD:
            return False
    return True


@njit(cache=True)
def _events(prev_maps, prev_scal, cur_maps, cur_scal, kill_code, powerup_code, out) -> None:
    """out[n, cell] for N row agents: maps int8[N, 5, 11, 11], scalars int8[N, 6] at t-1 and t."""
    drow = (0, -1, 1, 0, 0)
    dcol = (0, 0, 0, -1, 1)
    for n in range(prev_maps.shape[0]):
        if prev_scal[n, S_ALIVE] == 0:
            continue
        board0 = prev_maps[n, M_BOARD]
        r, c = cur_scal[n, S_ROW], cur_scal[n, S_COL]
        item = board0[r, c]
        if item == EXTRA_BOMB or item == INCR_RANGE or item == KICK:
            out[n, r * 11 + c] = powerup_code
        if cur_scal[n, S_ALIVE] != 0 or cur_maps[n, M_FLAME, r, c] != FRESH_FLAME:
            continue  # alive, or died in lingering flames
        life0, life1, flame1 = prev_maps[n, M_BOMB_LIFE], cur_maps[n, M_BOMB_LIFE], cur_maps[n, M_FLAME]
        for pr in range(11):
            for pc in range(11):
                life = life0[pr, pc]
                if life <= 0:
                    continue
                qr, qc = pr, pc
                d = prev_maps[n, M_BOMB_DIR, pr, pc]
                if d != 0:
                    tr, tc = pr + drow[d], pc + dcol[d]
                    if 0 <= tr < 11 and 0 <= tc < 11:
                        b = board0[tr, tc]
                        if b != RIGID and b != WOOD and b != EXTRA_BOMB and b != INCR_RANGE and b != KICK:
                            qr, qc = tr, tc
                exploded = life == 1
                if not exploded and flame1[qr, qc] == FRESH_FLAME:
                    exploded = True
                    for xr in range(max(0, pr - 2), min(11, pr + 3)):
                        for xc in range(max(0, pc - 2), min(11, pc + 3)):
                            if abs(xr - pr) + abs(xc - pc) <= 2 and life1[xr, xc] == life - 1:
                                exploded = False
                if exploded and _covers(board0, qr, qc, prev_maps[n, M_BOMB_BLAST, pr, pc], r, c):
                    out[n, pr * 11 + pc] = kill_code


def detect_events(prev_maps: np.ndarray, prev_scalars: np.ndarray, maps: np.ndarray, scalars: np.ndarray) -> np.ndarray:
    """Event codes int8[..., 125] of row agents from their frames at t-1 and t (EVENT_KILL, EVENT_POWERUP).

    The code sits in the column of the cell the event names (CELL0 + row*11 + col); agent columns stay 0."""
    lead = prev_scalars.shape[:-1]
    n = int(np.prod(lead, dtype=np.int64))
    out = np.zeros((n, NUM_COLS), np.int8)
    _events(
        np.ascontiguousarray(prev_maps.reshape(n, 5, 11, 11)),
        np.ascontiguousarray(prev_scalars.reshape(n, -1)),
        np.ascontiguousarray(maps.reshape(n, 5, 11, 11)),
        np.ascontiguousarray(scalars.reshape(n, -1)),
        EVENT_KILL,
        EVENT_POWERUP,
        out[:, CELL0:],
    )
    return out.reshape(*lead, NUM_COLS)


def graph_loss(
    w: torch.Tensor,
    w_prev: torch.Tensor,
    events: torch.Tensor,
    rows: torch.Tensor,
    self_cols: torch.Tensor,
    kill_target: float,
    powerup_target: float,
) -> tuple[torch.Tensor, dict]:
    """Eq. 5 per sample, L_t = ||W_t - W_{t-1}||^2 + sum over events (w_t(xi) - s(xi))^2, averaged over samples.

    w, w_prev float[N, R, 125]; events int8 codes [N, R, 125]; rows bool[N, R] (the rows a sample has: an agent
    alive at t-1); self_cols long[R] (each row's own column, excluded). W_{t-1} is a constant. Returns the
    batch loss and the per-row figures (sums over rows divided by the number of rows)."""
    keep = torch.ones_like(w)
    keep[:, torch.arange(w.shape[1], device=w.device), self_cols] = 0
    keep = keep * rows[:, :, None].to(w.dtype)
    smooth = ((w - w_prev.detach()) ** 2 * keep).sum(dim=(1, 2))
    target = torch.where(events == EVENT_KILL, kill_target, powerup_target).to(w.dtype)
    on = (events != NO_EVENT).to(w.dtype) * keep
    event = ((w - target) ** 2 * on).sum(dim=(1, 2))
    loss = (smooth + event).mean()
    n_rows = rows.sum().clamp_min(1)
    smooth, event = smooth.detach(), event.detach()
    stats = {
        "graph_loss_per_row": float((smooth + event).sum() / n_rows),
        "graph_smooth_per_row": float(smooth.sum() / n_rows),
        "graph_event_per_row": float(event.sum() / n_rows),
        "graph_events": int((events != NO_EVENT).logical_and(rows[:, :, None]).sum()),
    }
    return loss, stats


def graph_loss_sums(
    w: np.ndarray,
    w_prev: np.ndarray,
    events: np.ndarray,
    rows: np.ndarray,
    shared: bool,
    kill_target: float,
    powerup_target: float,
) -> dict[str, float]:
    """Eq. 5 of graphs as produced while acting (numpy, no gradient), summed: {"smooth", "event", "rows", "events"}.

    w, w_prev float[N, 2, 125] in the learner layout; events int8[N, 2, 125]; rows bool[N, 2] (agent alive at
    t-1). Sums, so that blocks of steps add up; divide by "rows" for the loss per graph row."""
    keep = ~self_mask(shared)[None] & rows[:, :, None]
    on = (events != NO_EVENT) & keep
    target = np.where(events == EVENT_KILL, kill_target, powerup_target)
    return {
        "smooth": float((((w - w_prev) ** 2) * keep).sum()),
        "event": float((((w - target) ** 2) * on).sum()),
        "rows": int(rows.sum()),
        "events": int(on.sum()),
    }


# -- hand-built positions (tests, examples) ------------------------------------------------------


def hand_built_state(
    agents: dict[int, dict] | None = None,
    cells: dict[tuple[int, int], int] | None = None,
    bombs: list[dict] | None = None,
    flames: list[dict] | None = None,
    step_count: int = 10,
) -> dict:
    """A conformance-format state on an open board: the four agents on their start cells (ammo 1, blast 2),
    then `agents` {id: fields to change, e.g. {"position": [5, 5]}}, `cells` {(r, c): board code},
    `bombs` [{"position": [r, c], "bomber_id": i, "life": l, "blast_strength": s}, ...] and
    `flames` [{"position": [r, c], "life": l}, ...] (their cells are drawn as bombs and flames)."""
    starts = ((1, 1), (9, 1), (9, 9), (1, 9))
    board = [[0] * 11 for _ in range(11)]
    state_agents = []
    for i, (r, c) in enumerate(starts):
        a = {"agent_id": i, "position": [r, c], "is_alive": True, "ammo": 1, "blast_strength": 2, "can_kick": False}
        a.update((agents or {}).get(i, {}))
        state_agents.append(a)
    for (r, c), code in (cells or {}).items():
        board[r][c] = code
    state_bombs = []
    for b in bombs or []:
        bomb = {"bomber_id": 0, "life": 5, "blast_strength": 2, "moving_direction": None, **b}
        board[bomb["position"][0]][bomb["position"][1]] = 3
        state_bombs.append(bomb)
    for f in flames or []:
        board[f["position"][0]][f["position"][1]] = 4
    for a in state_agents:
        if a["is_alive"]:
            board[a["position"][0]][a["position"][1]] = 10 + a["agent_id"]
    return {
        "step_count": step_count,
        "board": board,
        "agents": state_agents,
        "bombs": state_bombs,
        "flames": list(flames or []),
        "items": [],
    }


def frames_around_step(state: dict, actions: list[int], seats: list[int]):
    """Play one step of `state` with `actions` (one per agent); the frames of `seats` before and after, and
    the engine's events of the step: ((maps, scalars) before, (maps, scalars) after, events int8[4, 7])."""
    from ..pommerman import BatchedPommerman
    from .encoder import frames_from_obs

    env = BatchedPommerman(1, auto_reset=False)
    env.set_state(0, state)
    s = np.array([seats])
    before = frames_from_obs(env.observations, s)
    result = env.step(np.array([actions]))
    after = frames_from_obs(env.observations, s)
    return before, after, result.events[0]
