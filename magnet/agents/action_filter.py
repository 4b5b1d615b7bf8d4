"""The action filter: drop the actions that lead to certain death, for any agent (off unless asked for).

`safe_actions(obs, seats)` reads each agent's own observation (board, bombs'
life and strength, flames; nothing hidden by fog) and returns bool[B, k, 6]:
False for an action after which the agent dies whatever it does next, under
this model of the next steps:

* **Nobody else interferes.** Other agents lay no bombs and kick nothing; the
  cells they stand on count as free later (they may walk away), and a move
  into an agent's cell now counts as safe when either arriving there or
  staying put (the move may bounce) is survivable.
* **Bombs stay where they are** unless the agent kicks one. Its own kicks
  are not modelled but taken optimistically: for an agent that can kick, any
  path that reaches a move into a standing bomb counts as survivable. For an
  agent that sees a moving bomb the model is not trusted at all: only moves
  into flames still burning at the next step are removed (nothing saves those).
* **What the agent cannot see is harmless**: fog is passable, never burns and
  stops a blast's reach in the model (it may hide a wall).

Within the model the filter follows the game exactly (docs/PROTOCOL.md#step-order): a flame
seen with `flame_life` f still burns f - 1 more steps; a bomb of life l
explodes l steps on, earlier if a blast reaches it (chains explode in the same
step); a blast covers the bomb's cell and strength - 1 cells each way,
stopping before rigid walls and on wood (quirk Q1), passes a wood cell an
earlier explosion destroyed, and burns its cells for three steps; walls,
wood and bombs block moves (a blocked move, or one off the board, is Stop;
quirk Q12), a bomb's cell frees the step after it explodes, destroyed wood
likewise. An action is unsafe when a search over (cell, step) finds no path
of moves that stays off burning cells until every known flame and blast is
over (at most 12 steps: a new bomb's 10 plus its flames' 2). Bomb is judged
with the new bomb added (strength = the agent's, life 10); Bomb without
ammo, or on a bomb, is Stop (quirk Q17). If every action of an agent is
unsafe the filter removes none (it never leaves an agent without a choice),
and dead agents keep all six.

`FilteredAgent(agent)` plays any agent through the filter; `mask_logits`
lets a learner mask its own logits with the same answer. The registered
agent `filtered` wraps one by name (`filtered:agent=random`), so the
wrapper's name is in every tournament record.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from ..pommerman import BatchedPommerman, GameStreams, Observations
from ..pommerman.constants import (
    BOARD_SIZE,
    BOMB_LIFE,
    FLAME_LIFE,
    FOG,
    LAY_BOMB,
    NUM_ACTIONS,
    NUM_CELLS,
    RIGID,
    WOOD,
)
from . import registry
from .base import Agent

N = BOARD_SIZE
OFF = NUM_CELLS  # the cell a step off the board leads to
NEVER = 127  # free_after of a cell nothing in the model frees
HORIZON = BOMB_LIFE + FLAME_LIFE  # the last step a known danger can burn: a new bomb's flames
#: the order a removed action is replaced in: the first safe one wins (Stop, Up, Down, Left, Right, Bomb)
FALLBACK_ORDER = (0, 1, 2, 3, 4, 5)


def _step_table() -> np.ndarray:
    """int64[121, 5]: the cell each of Stop, Up, Down, Left, Right leads to (OFF past the edge)."""
    rr, cc = np.divmod(np.arange(NUM_CELLS), N)
    step = np.full((NUM_CELLS, 5), OFF, dtype=np.int64)
    for a, (dr, dc) in enumerate(((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))):
        ok = (rr + dr >= 0) & (rr + dr < N) & (cc + dc >= 0) & (cc + dc < N)
        step[ok, a] = ((rr + dr) * N + cc + dc)[ok]
    return step


_STEP = _step_table()


@njit(cache=True)
def _danger(board, flame_life, bomb_cell, bomb_life, bomb_str, nb, bomb_at, deadly, free_after, queue):
    """Fill deadly[c] (bit t: the cell burns at the end of step t) and free_after[c] (a move may enter c at
    step t only if t > free_after[c]) for one agent's view with nb bombs; returns the last burning step."""
    for c in range(NUM_CELLS):
        v = board[c]
        free_after[c] = NEVER if (v == RIGID or v == WOOD) else 0
        deadly[c] = 0
        for t in range(1, flame_life[c]):  # flame_life is life + 1: burns life more steps
            deadly[c] |= np.int64(1) << t
        bomb_at[c] = -1
    for b in range(nb):
        bomb_at[bomb_cell[b]] = b
        free_after[bomb_cell[b]] = NEVER
    done = np.zeros(nb, dtype=np.bool_)
    burn = np.int64(7)  # three steps of flames
    for t in range(1, BOMB_LIFE + 1):
        n_queue = 0
        for b in range(nb):
            if not done[b] and bomb_life[b] == t:
                done[b] = True
                queue[n_queue] = b
                n_queue += 1
        head = 0
        while head < n_queue:  # the chain of this step: bombs in a blast explode with it
            b = queue[head]
            head += 1
            cell = bomb_cell[b]
            free_after[cell] = t
            deadly[cell] |= burn << t
            for d in range(1, 5):
                cur = cell
                for _ in range(1, bomb_str[b]):
                    cur = _STEP[cur, d]
                    if cur == OFF:
                        break
                    v = board[cur]
                    if v == RIGID or v == FOG:
                        break
                    wood = v == WOOD and free_after[cur] >= t  # destroyed by an earlier step: open now
                    deadly[cur] |= burn << t
                    j = bomb_at[cur]
                    if j >= 0 and not done[j]:
                        done[j] = True
                        queue[n_queue] = j
                        n_queue += 1
                    if wood:
                        if free_after[cur] == NEVER:
                            free_after[cur] = t
                        break
    burning = np.int64(0)  # bit t: some cell burns at the end of step t
    for c in range(NUM_CELLS):
        burning |= deadly[c]
    last = 0
    for t in range(1, HORIZON + 1):
        if (burning >> t) & 1:
            last = t
    return last


ROW = (1 << N) - 1  # the bits of one board row in a row mask (bit c: column c)


@njit(cache=True)
def _row_masks(deadly, free_after, bomb_at, last, burn, block, kick_into, always_block, always_kick):
    """For each step t of 1..`last`, row masks (int64[HORIZON + 1, 11], bit c of row r: cell r * 11 + c) of the
    cells burning at the end of step t (`burn`), of those a move cannot enter at t (`block`: free_after >= t) and
    of the standing bombs a move into kicks (`kick_into`), from `_danger`'s per-cell answer."""
    for r in range(N):
        always_block[r] = 0
        always_kick[r] = 0
        for t in range(last + 1):
            burn[t, r] = 0
            block[t, r] = 0
            kick_into[t, r] = 0
    for c in range(NUM_CELLS):
        r = c // N
        bit = np.int64(1) << (c % N)
        d = deadly[c]
        if d != 0:
            for t in range(1, last + 1):
                if (d >> t) & 1:
                    burn[t, r] |= bit
        f = free_after[c]
        bomb = bomb_at[c] >= 0
        if f >= last:  # walls, and bombs still standing at the last step
            always_block[r] |= bit
            if bomb:
                always_kick[r] |= bit
        else:
            for t in range(1, f + 1):
                block[t, r] |= bit
                if bomb:
                    kick_into[t, r] |= bit
    for t in range(1, last + 1):
        for r in range(N):
            block[t, r] |= always_block[r]
            kick_into[t, r] |= always_kick[r]


@njit(cache=True)
def _survives(start, burn, block, kick_into, kick, last, cur, nxt):
    """Whether some path of moves from `start` at the end of step 1 stays off burning cells through step `last`
    (with `kick`, or reaches a kick: a move into a standing bomb). The cells a path can be on at step t are a row
    mask: each step they spread to their neighbours not blocked, and stay, except where the step burns."""
    r0 = start // N
    bit0 = np.int64(1) << (start % N)
    if burn[1, r0] & bit0:
        return False
    for r in range(N):
        cur[r] = 0
    cur[r0] = bit0
    for t in range(2, last + 1):
        alive = np.int64(0)
        for r in range(N):
            row = cur[r]
            near = ((row << 1) | (row >> 1)) & ROW
            if r > 0:
                near |= cur[r - 1]
            if r < N - 1:
                near |= cur[r + 1]
            if kick and near & kick_into[t, r]:
                return True
            nxt[r] = (row | (near & ~block[t, r])) & ~burn[t, r]
            alive |= nxt[r]
        if alive == 0:
            return False
        for r in range(N):
            cur[r] = nxt[r]
    return True


@njit(cache=True)
def _safe_batch(board, bbs, life, moving, flame_life, position, ammo, blast, can_kick, alive, games, seats, out):
    """out[i, j, a] for agent seats[i, j] of game games[i] (maps as int8[B, 4, 121]); see the module docstring."""
    n, k = seats.shape
    bomb_cell = np.empty(NUM_CELLS + 1, dtype=np.int64)
    bomb_life = np.empty(NUM_CELLS + 1, dtype=np.int64)
    bomb_str = np.empty(NUM_CELLS + 1, dtype=np.int64)
    bomb_at = np.empty(NUM_CELLS, dtype=np.int64)
    queue = np.empty(NUM_CELLS + 1, dtype=np.int64)
    deadly = np.empty(NUM_CELLS, dtype=np.int64)
    free_after = np.empty(NUM_CELLS, dtype=np.int64)
    burn = np.empty((HORIZON + 1, N), dtype=np.int64)
    block = np.empty((HORIZON + 1, N), dtype=np.int64)
    kick_into = np.empty((HORIZON + 1, N), dtype=np.int64)
    always_block = np.empty(N, dtype=np.int64)
    always_kick = np.empty(N, dtype=np.int64)
    cur = np.empty(N, dtype=np.int64)
    nxt = np.empty(N, dtype=np.int64)
    for i in range(n):
        g = games[i]
        for j in range(k):
            s = seats[i, j]
            for a in range(NUM_ACTIONS):
                out[i, j, a] = True
            if not alive[g, s]:
                continue
            me = np.int64(position[g, s, 0]) * N + position[g, s, 1]
            b_board = board[g, s]
            nb = 0
            trusted = True
            kick = can_kick[g, s] != 0
            for c in range(NUM_CELLS):
                if bbs[g, s, c] > 0:
                    bomb_cell[nb] = c
                    bomb_life[nb] = life[g, s, c]
                    bomb_str[nb] = bbs[g, s, c]
                    nb += 1
                    if moving[g, s, c] != 0:
                        trusted = False
            if not trusted:  # only moves into flames that still burn at the next step
                for a in range(1, 5):
                    q = _STEP[me, a]
                    if q != OFF and b_board[q] != RIGID and b_board[q] != WOOD and flame_life[g, s, q] >= 2:
                        out[i, j, a] = False
            else:
                last = _danger(b_board, flame_life[g, s], bomb_cell, bomb_life, bomb_str, nb, bomb_at, deadly,
                               free_after, queue)  # fmt: skip
                if last >= 1:
                    _row_masks(deadly, free_after, bomb_at, last, burn, block, kick_into, always_block, always_kick)
                stay = last < 1 or _survives(me, burn, block, kick_into, kick, last, cur, nxt)
                out[i, j, 0] = stay
                for a in range(1, 5):
                    q = _STEP[me, a]
                    if kick and q != OFF and bomb_at[q] >= 0:
                        out[i, j, a] = True  # a kick: not modelled
                    elif q == OFF or free_after[q] >= 1:
                        out[i, j, a] = stay  # a blocked move is Stop
                    else:
                        here = last < 1 or _survives(q, burn, block, kick_into, kick, last, cur, nxt)
                        occupied = b_board[q] >= 9  # an agent there: the move may bounce
                        out[i, j, a] = here or (occupied and stay)
                if ammo[g, s] >= 1 and life[g, s, me] == 0:
                    bomb_cell[nb] = me
                    bomb_life[nb] = BOMB_LIFE
                    bomb_str[nb] = blast[g, s]
                    last = _danger(b_board, flame_life[g, s], bomb_cell, bomb_life, bomb_str, nb + 1, bomb_at,
                                   deadly, free_after, queue)  # fmt: skip
                    _row_masks(deadly, free_after, bomb_at, last, burn, block, kick_into, always_block, always_kick)
                    out[i, j, LAY_BOMB] = _survives(me, burn, block, kick_into, kick, last, cur, nxt)
                else:
                    out[i, j, LAY_BOMB] = stay
            any_safe = False
            for a in range(NUM_ACTIONS):
                any_safe |= out[i, j, a]
            if not any_safe:  # never remove every action
                for a in range(NUM_ACTIONS):
                    out[i, j, a] = True


def safe_actions(obs: Observations, seats: np.ndarray, games: np.ndarray | None = None) -> np.ndarray:
    """bool[n, k, 6]: which actions of agent seats[i, j] in game games[i] do not lead to certain death (see the
    module docstring); `games` int[n] rows of `obs`, every game (n = B) when None. A learner asks for its acting
    seats only, so a round's finished games cost nothing."""
    B = obs.board.shape[0]
    games = np.arange(B, dtype=np.int64) if games is None else np.ascontiguousarray(games, dtype=np.int64)
    seats = np.ascontiguousarray(seats, dtype=np.int64)
    n = len(games)
    if games.ndim != 1 or games.size and (games.min() < 0 or games.max() >= B):
        raise ValueError(f"games must be int[n] rows of the {B} games, got {games!r}")
    if seats.ndim != 2 or seats.shape[0] != n or seats.size and (seats.min() < 0 or seats.max() > 3):
        raise ValueError(f"seats must be int[{n}, k] in 0..3, got shape {seats.shape}")
    out = np.empty((*seats.shape, NUM_ACTIONS), dtype=np.bool_)

    def flat(m: np.ndarray) -> np.ndarray:
        return m.reshape(B, 4, NUM_CELLS)

    _safe_batch(
        flat(obs.board), flat(obs.bomb_blast_strength), flat(obs.bomb_life), flat(obs.bomb_moving_direction),
        flat(obs.flame_life), obs.position, obs.ammo, obs.blast_strength, obs.can_kick, obs.alive, games, seats, out,
    )  # fmt: skip
    return out


def mask_logits(logits: Any, safe: np.ndarray) -> Any:
    """`logits` (numpy or torch, [..., 6]) with the removed actions at -inf: a learner's own use of the filter.

    `safe` never removes every action, so a softmax over the result is defined."""
    if isinstance(logits, np.ndarray):
        return np.where(safe, logits, -np.inf)
    import torch

    return logits.masked_fill(~torch.as_tensor(safe, device=logits.device), float("-inf"))


def replace_unsafe(actions: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """actions int[B, k] with each removed action replaced by the first safe one of `FALLBACK_ORDER`."""
    actions = np.asarray(actions, dtype=np.int64)
    kept = np.take_along_axis(safe, actions[..., None], axis=2)[..., 0]
    first = np.argmax(safe[..., list(FALLBACK_ORDER)], axis=2)  # safe always has a True
    return np.where(kept, actions, np.asarray(FALLBACK_ORDER)[first])


class FilteredAgent(Agent):
    """Any agent played through the action filter: a removed action becomes the first safe one of
    Stop, Up, Down, Left, Right, Bomb (deterministic, and it draws nothing, so the wrapped agent's draws are
    unchanged). `bind_env` and every other attribute are the wrapped agent's."""

    def __init__(self, agent: Agent) -> None:
        self.agent = agent
        self.uses_game_stream = agent.uses_game_stream
        self.description = f"{type(agent).__name__} with the action filter"
        self.replaced = 0  # actions the filter changed so far

    def __getattr__(self, name: str) -> Any:
        if name == "agent":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.agent, name)

    def reset(self, games: np.ndarray) -> None:
        self.agent.reset(games)

    def bind_env(self, env: BatchedPommerman) -> None:
        self.agent.bind_env(env)  # declared on every agent, so `__getattr__` would not forward it

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        actions = np.asarray(self.agent.act(obs, seats, acting, streams), dtype=np.int64)
        out = actions.copy()
        g, j = np.nonzero(acting)  # only the acting seats are searched: finished games and the dead cost nothing
        if g.size:
            safe = safe_actions(obs, np.asarray(seats)[g, j][:, None], games=g)
            out[g, j] = replace_unsafe(actions[g, j][:, None], safe)[:, 0]
        self.replaced += int((out != actions).sum())
        return out


def filtered(agent: str, **config: Any) -> FilteredAgent:
    """The registered agent `agent` (built with `config`) played through the action filter."""
    return FilteredAgent(registry.make(agent, **config))


filtered.description = "any agent through the action filter (no action of certain death): filtered:agent=NAME,..."
