"""The reference SimpleAgent (the "default Pommerman AI"), re-implemented exactly, batched and compiled.

The decision procedure is docs/PROTOCOL.md#heuristic: a depth-10 BFS with
random predecessor tie-breaks, then rules A-G, with the agent's two pieces of
memory (`recent` cells of rule G, `prev_dir` of rule C). Every random draw
comes from the game's own stream in the reference's order (docs/PROTOCOL.md#heuristic-draws), so four of
these agents in a game seeded with a reference seed replay the reference game
draw for draw.

One compiled function, `decide`, makes one decision from plain arrays; the
batched `act` kernel and the conformance checker (`baselines.heuristic_check`)
both call it, so what the checker validates is what the agent plays. Its speed
is a benchmark, `python -m magnet.bench heuristic`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from magnet.agents.base import Agent
from magnet.pommerman import GameStreams, Observations
from magnet.pommerman.constants import (
    AGENT0,
    AGENT_DUMMY,
    BOARD_SIZE,
    DOWN,
    EXTRA_BOMB,
    FLAMES,
    FOG,
    INCR_RANGE,
    KICK,
    LAY_BOMB,
    LEFT,
    MT_N,
    NUM_CELLS,
    RIGHT,
    RIGID,
    STOP,
    UP,
    WOOD,
)
from magnet.pommerman.rng import next_below, next_float, skip_outputs

DEPTH = 10  # the reference's BFS depth
RECENT = 6  # cells rule G remembers
NO_DIR = 0  # prev_dir before rule C ever fired
N = BOARD_SIZE
OFF = NUM_CELLS  # the cell index _STEP gives for a step off the board (a sentinel slot in the work arrays)


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cell tables, so the hot loops never divide: row, column, the cell each action leads to, BFS candidates."""
    rr, cc = np.divmod(np.arange(NUM_CELLS), N)
    step = np.full((NUM_CELLS, 5), OFF, dtype=np.int64)  # by action Stop, Up, Down, Left, Right
    for a, (dr, dc) in enumerate(((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))):
        ok = (rr + dr >= 0) & (rr + dr < N) & (cc + dc >= 0) & (cc + dc < N)
        step[ok, a] = ((rr + dr) * N + cc + dc)[ok]
    # The reference's candidate cells around `me`: rows max(0, r - 10) .. min(11, r + 10) - 1 (half-open, so
    # row 0 never sees row 10), same for columns, and Manhattan distance <= 10.
    dr = rr[None, :] - rr[:, None]
    dc = cc[None, :] - cc[:, None]
    in_range = (dr < DEPTH) & (dc < DEPTH) & (np.abs(dr) + np.abs(dc) <= DEPTH)
    return rr.astype(np.int64), cc.astype(np.int64), step, in_range


_ROW, _COL, _STEP, _IN_RANGE = _tables()
# Rule G's starting list: Stop, Left, Right, Up, Down.
_WANDER = np.array([STOP, LEFT, RIGHT, UP, DOWN], dtype=np.int64)
# Rule A when standing on a bomb: Right, Left, Up, Down, in this insertion order.
_ON_BOMB = np.array([RIGHT, LEFT, UP, DOWN], dtype=np.int64)
# Layout of the small per-decision table (int64[SMALL]).
T_PASS = 0  # [16]: board value -> passable for this agent
T_ENEMY = 16  # [16]: board value -> enemy
T_THREAT = 32  # [5]: direction -> largest threatening blast strength (0 = none)
SMALL = 40
# Predecessors are only followed from targets within 3 (rules C, D, F), so only ties at distance <= 3 need
# their coin's value; deeper ties only need their draws consumed.
USED_PREV = 3
SCRATCH = 5  # rows of the int64 work space: dist, prev, queue, bomb cells, bomb strengths


# -- the decision ------------------------------------------------------------


@njit(cache=True, inline="always")
def _on_bomb_line(cell, nbombs, bomb_cell, bomb_str):
    """The "bomb line" filter: the cell shares a row or column with a bomb within its strength (walls ignored)."""
    r = _ROW[cell]
    c = _COL[cell]
    for b in range(nbombs):
        br = _ROW[bomb_cell[b]]
        bc = _COL[bomb_cell[b]]
        s = bomb_str[b]
        if (r == br and abs(bc - c) <= s) or (c == bc and abs(br - r) <= s):
            return True
    return False


@njit(cache=True, inline="always")
def _nearest(board, dist, queue, reached, radius, t0, t1, t2, ntypes):
    """Nearest cell of the types within radius, as the reference picks it; -1 if none.

    The reference scans the types in order and each type's cells row-major, taking
    every cell with d <= radius and d <= the best so far: the last candidate among
    those at the smallest distance wins. The BFS queue holds every reached cell in
    nondecreasing distance, so the first match fixes that distance and the winner is
    the match at that distance with the largest (type index, cell).
    """
    best = -1
    bestkey = -1
    bestd = -1
    for i in range(reached):
        cell = queue[i]
        d = dist[cell]
        if d > radius or (bestd >= 0 and d > bestd):
            break
        v = board[cell]
        if v == t0:
            k = 0
        elif v == t1 and ntypes > 1:
            k = 1
        elif v == t2 and ntypes > 2:
            k = 2
        else:
            continue
        key = k * NUM_CELLS + cell
        if key > bestkey:
            best = cell
            bestkey = key
            bestd = d
    return best


@njit(cache=True, inline="always")
def _direction_towards(cell, me, prev):
    """Follow prev back from cell to the step next to me; the action that takes that step."""
    while prev[cell] != me:
        cell = prev[cell]
    if _ROW[me] == _ROW[cell]:
        return RIGHT if _COL[me] < _COL[cell] else LEFT
    return DOWN if _ROW[me] < _ROW[cell] else UP


@njit(cache=True, inline="always")
def _bombing_is_safe(board, dist, queue, reached, row, col, ammo, blast):
    """The reference's _maybe_bomb: ammo and a reachable passage out of the blast's row/column or range.

    Only the answer matters, not which passage, so scanning the reached cells is exact.
    (The reference would raise on a view without any passage; here that is simply False.)
    """
    if ammo < 1:
        return False
    for i in range(reached):
        cell = queue[i]
        if board[cell] != 0:
            continue
        if dist[cell] > blast or (_ROW[cell] != row and _COL[cell] != col):
            return True
    return False


@njit(cache=True, inline="always")
def is_stuck(start, strength, me, board, small, seen, queue):
    """Rule A's dead-end test from the next cell `start` on the board with me marked as a bomb.

    The reference's best-first search stops (not stuck) at the first popped cell off
    start's row and column or farther than `strength`; otherwise it exhausts the
    passable component. So the answer is: no cell of that component is off the cross
    or beyond strength, whatever the pop order; a plain BFS decides it.
    """
    nr = _ROW[start]
    nc = _COL[start]
    for i in range(NUM_CELLS + 1):
        seen[i] = False
    seen[start] = True
    queue[0] = start
    head = 0
    tail = 1
    while head < tail:
        cell = queue[head]
        head += 1
        pr = _ROW[cell]
        pc = _COL[cell]
        if pr != nr and pc != nc:
            return False
        if abs(pr - nr) + abs(pc - nc) > strength:
            return False
        for a in range(1, 5):
            q = _STEP[cell, a]
            if q == OFF or seen[q] or q == me:  # me is a bomb on the copy: not passable
                continue
            if not small[T_PASS + board[q]]:
                continue
            seen[q] = True
            queue[tail] = q
            tail += 1
    return True


@njit(cache=True)
def new_scratch():
    """Work space for `decide`, reusable for any number of decisions (one slot more than the board: OFF)."""
    return (
        np.zeros((SCRATCH, NUM_CELLS + 1), dtype=np.int64),
        np.zeros(SMALL, dtype=np.int64),
        np.zeros((2, NUM_CELLS + 1), dtype=np.bool_),
    )


@njit(cache=True)
def decide(board, bbs, row, col, ammo, blast, e0, e1, e2, recent, nrecent, prev_dir, mt, g, p, scratch, small, flags):
    """One SimpleAgent decision; returns (action, stream position, nrecent, prev_dir).

    board, bbs: the agent's observed board and bomb_blast_strength, flat int8[121]
    (row-major); e0..e2 the enemy codes; recent (int64[6], cell indices oldest
    first, nrecent used) is updated in place. Draws come from game g's stream `mt`
    starting at position p. scratch, small and flags (from `new_scratch`) are
    caller-owned work space, so a decision allocates nothing.
    """
    dist = scratch[0]
    prev = scratch[1]
    queue = scratch[2]
    bomb_cell = scratch[3]
    bomb_str = scratch[4]
    cand = flags[0]
    row = np.int64(row)
    col = np.int64(col)
    me = row * N + col

    # Passability (agent, power-up or passage, not an enemy) and enemies, by board value.
    for v in range(16):
        small[T_PASS + v] = 1 if (v == 0 or EXTRA_BOMB <= v <= KICK or AGENT0 <= v <= AGENT0 + 3) else 0
        small[T_ENEMY + v] = 0
    for e in (e0, e1, e2):
        small[T_PASS + e] = 0
        small[T_ENEMY + e] = 1

    # Visible bombs, row-major.
    nbombs = 0
    for cell in range(NUM_CELLS):
        if bbs[cell] > 0:
            bomb_cell[nbombs] = cell
            bomb_str[nbombs] = bbs[cell]
            nbombs += 1

    # 1. BFS over the candidate cells (in range, not fog/rigid/flames). dist = -1 marks an unreached
    # cell: a candidate the BFS never reaches fails every later test exactly like a non-candidate
    # (the reference's inf and "not in dist"). `cand` drops a cell once reached. Both fills vectorise.
    in_range = _IN_RANGE[me]
    for cell in range(NUM_CELLS):
        v = board[cell]
        cand[cell] = in_range[cell] & (v != FOG) & (v != RIGID) & (v != FLAMES)
        dist[cell] = -1
    cand[OFF] = False  # the off-board sentinel: never a candidate, never at a tie distance
    dist[OFF] = -1
    head = 0
    tail = 0
    skipped = 0
    if cand[me]:
        cand[me] = False
        dist[me] = 0
        prev[me] = -1
        queue[0] = me
        tail = 1
    while head < tail:
        cell = queue[head]
        head += 1
        if not small[T_PASS + board[cell]]:
            continue  # reached as an end point, never expanded
        val = dist[cell] + 1
        for a in range(1, 5):  # Up, Down, Left, Right
            q = _STEP[cell, a]
            if cand[q]:
                cand[q] = False
                dist[q] = val
                prev[q] = cell
                queue[tail] = q
                tail += 1
            elif dist[q] == val:  # FIFO order: a reached neighbour has dist <= val, so only ties remain
                if val <= USED_PREV:
                    x, p = next_float(mt, g, p)
                    prev[q] = cell if x < 0.5 else prev[q]  # a select: a coin-flip branch always mispredicts
                else:
                    skipped += 1
    reached = tail  # queue[:reached]: every reached cell, in nondecreasing distance
    # The deeper ties' coins decide predecessors nothing reads: consume their draws without computing them.
    # (FIFO pops the shallow layers first, so the deeper draws are the last ones of the BFS, as in the reference.)
    p = skip_outputs(mt, g, p, 2 * skipped)

    # Rule A: escape when a bomb threatens (path distance <= its strength).
    for k in range(5):
        small[T_THREAT + k] = 0
    thr_order = 0  # threatened directions in first-threatened order, 3 bits each
    thr_n = 0
    for b in range(nbombs):
        bc = bomb_cell[b]
        if dist[bc] < 0:
            continue  # not a candidate, or unreached (inf)
        s = bomb_str[b]
        if dist[bc] > s:
            continue
        br = _ROW[bc]
        bcol = _COL[bc]
        for k in range(4):
            if bc == me:
                direction = _ON_BOMB[k]
            elif k > 0:
                break
            elif row == br:
                direction = RIGHT if col < bcol else LEFT
            elif col == bcol:
                direction = DOWN if row < br else UP
            else:
                break
            if small[T_THREAT + direction] == 0:
                thr_order |= direction << (3 * thr_n)
                thr_n += 1
            if s > small[T_THREAT + direction]:
                small[T_THREAT + direction] = s
    if thr_n > 0:
        if thr_n == 4:
            action = STOP
            for k in range(4):
                direction = (thr_order >> (3 * k)) & 7
                q = _STEP[me, direction]
                if q == OFF or not small[T_PASS + board[q]]:
                    continue
                if not is_stuck(q, small[T_THREAT + direction], me, board, small, flags[1], queue):
                    action = direction
                    break
            _, p = next_below(mt, g, p, 1)  # random.choice of a one-element list still draws
            return action, p, nrecent, prev_dir
        safe = 0  # candidate list, 3 bits per action
        nsafe = 0
        disallowed = 0  # bit per direction
        for direction in range(1, 5):  # Up, Down, Left, Right
            q = _STEP[me, direction]
            if q == OFF:
                disallowed |= 1 << direction
                continue
            if small[T_THREAT + direction] > 0:
                continue
            if small[T_PASS + board[q]] or board[q] == FOG:
                safe |= direction << (3 * nsafe)
                nsafe += 1
        if nsafe == 0:
            for k in range(thr_n):
                direction = (thr_order >> (3 * k)) & 7
                if not (disallowed >> direction) & 1:
                    safe |= direction << (3 * nsafe)
                    nsafe += 1
        if nsafe == 0:
            safe = STOP
            nsafe = 1
        i, p = next_below(mt, g, p, nsafe)
        return (safe >> (3 * i)) & 7, p, nrecent, prev_dir

    # Rule B: an enemy at distance 1 and bombing is safe.
    for i in range(reached):
        q = queue[i]
        if dist[q] > 1:
            break
        if dist[q] == 1 and small[T_ENEMY + board[q]]:
            if _bombing_is_safe(board, dist, queue, reached, row, col, ammo, blast):
                return LAY_BOMB, p, nrecent, prev_dir
            break

    # Rule C: approach the nearest enemy within 3; a repeated direction only on a coin flip.
    target = _nearest(board, dist, queue, reached, 3, e0, e1, e2, 3)
    if target >= 0:
        direction = _direction_towards(target, me, prev)
        if direction != prev_dir:
            return direction, p, nrecent, direction
        x, p = next_float(mt, g, p)
        if x < 0.5:
            return direction, p, nrecent, prev_dir

    # Rule D: a power-up within 2.
    target = _nearest(board, dist, queue, reached, 2, EXTRA_BOMB, INCR_RANGE, KICK, 3)
    if target >= 0:
        return _direction_towards(target, me, prev), p, nrecent, prev_dir

    # Rule E: next to wood, bomb if safe, else wait.
    if _nearest(board, dist, queue, reached, 1, WOOD, WOOD, WOOD, 1) >= 0:
        if _bombing_is_safe(board, dist, queue, reached, row, col, ammo, blast):
            return LAY_BOMB, p, nrecent, prev_dir
        return STOP, p, nrecent, prev_dir

    # Rule F: walk to wood within 2 unless the next cell is on a bomb line.
    target = _nearest(board, dist, queue, reached, 2, WOOD, WOOD, WOOD, 1)
    if target >= 0:
        direction = _direction_towards(target, me, prev)
        if not _on_bomb_line(_STEP[me, direction], nbombs, bomb_cell, bomb_str):
            return direction, p, nrecent, prev_dir

    # Rule G: wander, avoiding bomb lines and the recently visited cells.
    valid = 0  # after steps 2-3, 3 bits per action
    nvalid = 0
    fresh = 0  # after step 4
    nfresh = 0
    for k in range(5):
        a = _WANDER[k]
        q = _STEP[me, a]
        if q == OFF or not small[T_PASS + board[q]]:
            continue
        if _on_bomb_line(q, nbombs, bomb_cell, bomb_str):
            continue
        valid |= a << (3 * nvalid)
        nvalid += 1
        visited = False
        for i in range(nrecent):
            if recent[i] == q:
                visited = True
        if not visited:
            fresh |= a << (3 * nfresh)
            nfresh += 1
    if nfresh == 0:
        fresh = valid
        nfresh = nvalid
    if nfresh > 1:  # drop Stop
        keep = 0
        nkeep = 0
        for i in range(nfresh):
            a = (fresh >> (3 * i)) & 7
            if a != STOP:
                keep |= a << (3 * nkeep)
                nkeep += 1
        fresh = keep
        nfresh = nkeep
    if nfresh == 0:
        fresh = STOP
        nfresh = 1
    if nrecent < RECENT:
        recent[nrecent] = me
        nrecent += 1
    else:
        for i in range(RECENT - 1):
            recent[i] = recent[i + 1]
        recent[RECENT - 1] = me
    i, p = next_below(mt, g, p, nfresh)
    return (fresh >> (3 * i)) & 7, p, nrecent, prev_dir


@njit(cache=True, inline="always")
def _enemies(seat):
    """The two agents of the other team (ascending id) and AgentDummy, as in obs['enemies']."""
    a = (seat + 1) % 4
    b = (seat + 3) % 4
    if a > b:
        a, b = b, a
    return AGENT0 + a, AGENT0 + b, np.int64(AGENT_DUMMY)


@njit(cache=True)
def _act_batch(board, bbs, position, ammo, blast, seats, acting, mt, pos, recent, nrecent, prev_dir, out):
    """Every acting (game, seat) in game order, seats in order; each game's stream position stored once.

    board, bbs: the observations' maps as int8[B, 4, 121]. Returns -1, or the
    flat index of the first seat outside 0..3 (then nothing is drawn or decided).
    """
    B, k = seats.shape
    for g in range(B):
        for j in range(k):
            if seats[g, j] < 0 or seats[g, j] > 3:
                return g * k + j
    scratch, small, flags = new_scratch()
    for g in range(B):
        p = np.int64(pos[g])
        for j in range(k):
            out[g, j] = STOP
            if not acting[g, j]:
                continue
            s = seats[g, j]
            e0, e1, e2 = _enemies(s)
            a, p, n, d = decide(
                board[g, s], bbs[g, s], position[g, s, 0], position[g, s, 1], ammo[g, s], blast[g, s],
                e0, e1, e2, recent[g, s], nrecent[g, s], prev_dir[g, s], mt, g, p, scratch, small, flags,
            )  # fmt: skip
            out[g, j] = a
            nrecent[g, s] = n
            prev_dir[g, s] = d
        pos[g] = p
    return -1


# -- the agent ---------------------------------------------------------------


class HeuristicAgent(Agent):
    """The reference SimpleAgent for any seats of a batch, drawing from each game's own stream.

    Memory (rule G's last 6 cells, rule C's last direction) is kept per game slot
    and seat and starts empty every episode: `reset(games)` clears it. (The
    reference keeps it across episodes when agent objects are reused; the
    conformance games used fresh agents per game, which is what this does.) The
    memory is sized to the batch at construction (`num_games`) or on first use;
    acting on a batch of another size is an error (`resize` starts over), since
    silently re-sizing would lose or misattribute memory mid-episode.
    """

    description = "the reference SimpleAgent (default Pommerman AI), exact re-implementation"
    uses_game_stream = True

    def __init__(self, num_games: int | None = None) -> None:
        self.num_games: int | None = None
        if num_games is not None:
            self.resize(num_games)

    def resize(self, num_games: int) -> None:
        """Size the memory for batches of num_games and clear all of it."""
        if int(num_games) < 1:
            raise ValueError(f"num_games must be at least 1, got {num_games}")
        self.num_games = B = int(num_games)
        self.recent = np.zeros((B, 4, RECENT), dtype=np.int64)
        self.nrecent = np.zeros((B, 4), dtype=np.int64)
        self.prev_dir = np.zeros((B, 4), dtype=np.int64)

    def reset(self, games: np.ndarray) -> None:
        """Forget the memory of these game slots (indices or a bool mask), all seats."""
        if self.num_games is None:
            return  # nothing remembered yet
        idx = np.asarray(games)
        if idx.dtype == np.bool_:
            if idx.shape != (self.num_games,):
                raise ValueError(f"a game mask must have shape ({self.num_games},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        idx = np.atleast_1d(idx).astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_games):
            raise ValueError(f"game slots {idx.tolist()} out of range for memory of {self.num_games} games")
        self.recent[idx] = 0
        self.nrecent[idx] = 0
        self.prev_dir[idx] = NO_DIR

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        """Actions int64[B, k]; draws from streams.mt[g] in game order, seats in the given order."""
        B = obs.board.shape[0]
        if self.num_games is None:
            self.resize(B)
        elif B != self.num_games:
            raise ValueError(
                f"HeuristicAgent memory is sized for {self.num_games} games but the batch has {B}; "
                "use one agent per batch size, or call resize() to start over"
            )
        seats = np.ascontiguousarray(seats, dtype=np.int64)  # one compiled kernel for every caller
        acting = np.ascontiguousarray(acting, dtype=np.bool_)
        if seats.ndim != 2 or seats.shape[0] != B or acting.shape != seats.shape:
            raise ValueError(f"seats and acting must both have shape ({B}, k), got {seats.shape} and {acting.shape}")
        if streams.mt.shape != (B, MT_N) or streams.pos.shape != (B,):
            raise ValueError(f"streams must hold {B} games, got mt {streams.mt.shape}")
        out = np.empty(seats.shape, dtype=np.int64)
        board = obs.board.reshape(B, 4, NUM_CELLS)  # views: each 11x11 map is contiguous
        bbs = obs.bomb_blast_strength.reshape(B, 4, NUM_CELLS)
        bad = _act_batch(
            board, bbs, obs.position, obs.ammo, obs.blast_strength, seats, acting,
            streams.mt, streams.pos, self.recent, self.nrecent, self.prev_dir, out,
        )  # fmt: skip
        if bad >= 0:
            g, j = divmod(bad, seats.shape[1])
            raise ValueError(f"seats must be in 0..3, got {seats[g, j]} for game {g}")
        return out
