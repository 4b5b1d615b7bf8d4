"""The forward model (docs/PROTOCOL.md#step-order), compiled, for a batch of games.

`step_batch` advances every unfinished game of a batch by one step in a single
call; `_step_game` is one game's ten phases, written to follow the rules text
line by line (occupancy counters that never decrease, the two conflict passes,
kicks recorded one-to-one), because bit-exactness lives in those details.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .board import BOARD_TREE_SIZE, generate_board
from .constants import (
    A_ALIVE,
    A_AMMO,
    A_BLAST,
    A_COL,
    A_KICK,
    A_ROW,
    AGENT0,
    B_BLAST,
    B_BOMBER,
    B_COL,
    B_DIR,
    B_LIFE,
    B_ROW,
    BOARD_SIZE,
    BOMB,
    BOMB_FIELDS,
    BOMB_LIFE,
    EV_DIED_IN_BLAST,
    EV_DIED_IN_FLAMES,
    EV_KICKED_BOMB,
    EV_LAID_BOMB,
    EV_PICKED_EXTRA_BOMB,
    EV_PICKED_INCR_RANGE,
    EV_PICKED_KICK,
    EXTRA_BOMB,
    F_COL,
    F_LIFE,
    F_ROW,
    FLAME_LIFE,
    FLAMES,
    INCR_RANGE,
    KICK,
    LAY_BOMB,
    MAX_AMMO,
    MAX_STEPS,
    NO_WINNER,
    NUM_ACTIONS,
    NUM_CELLS,
    NUM_EVENTS,
    PASSAGE,
    RESULT_INCOMPLETE,
    RESULT_TIE,
    RESULT_WIN,
    RIGID,
    START_AMMO,
    START_BLAST,
    START_POSITIONS,
    WOOD,
)
from .observe import clear_bombs_and_flames, observe_game

_DR = np.array([0, -1, 1, 0, 0], dtype=np.int64)  # by action / direction 0..4
_DC = np.array([0, 0, 0, -1, 1], dtype=np.int64)
_START = np.array(START_POSITIONS, dtype=np.int8)


@njit(cache=True, inline="always")
def _is_powerup(v):
    return v == EXTRA_BOMB or v == INCR_RANGE or v == KICK


@njit(cache=True, inline="always")
def _clear_events(g, events, killed_by):
    for a in range(4):
        for e in range(NUM_EVENTS):
            events[g, a, e] = 0
        killed_by[g, a] = 0


@njit(cache=True, inline="always")
def _edge_key(cur, des):
    """A move's edge: its lower cell and its axis, the same for both directions."""
    return 2 * min(cur, des) + (1 if abs(des - cur) == 1 else 0)


@njit(cache=True, inline="always")
def _find_claim(scr, n_claims, key):
    for q in range(n_claims):
        if scr[S_CLAIM_KEY, q] == key:
            return q
    return -1


S_ALIVE = 0
S_A_DES = 1
S_KICK_OF = 2
S_B_DES = 3
S_KICKED_BY = 4
S_SCHED_B = 5
S_SCHED_B_TO = 6
S_SCHED_A = 7
S_CLAIM_KEY = 8
S_CLAIM_IDX = 9
S_MARKED = 10
S_BLAST_BY = 11  # per cell marked by this step's explosions: bit s set when a bomb of agent s blew flames there
SCRATCH_ROWS = 12


@njit(cache=True)
def _step_game(
    g, board, items, flames, nflames, agents, bombs, nbombs, actions, max_blast, events, killed_by, occ_a, occ_b,
    blast, scr,
):  # fmt: skip
    """One step of game g (phases 1-10), in place; events[g] (int8[4, NUM_EVENTS]) says what each agent did,
    killed_by[g] (int8[4]) whose bombs killed an agent that died in this step's blast (see `step_batch`).

    Everything is indexed from the batch arrays directly (no per-game views,
    which would cost reference counting on the hot path). occ_a, occ_b
    (int16[121]), blast (bool[121], all False between calls) and scr
    (int64[SCRATCH_ROWS, 121]) are scratch.
    """
    n = BOARD_SIZE
    nb = nbombs[g]
    nf = nflames[g]
    _clear_events(g, events, killed_by)

    # Phase 1: flames age; a dying flame reveals its hidden item, survivors repaint.
    w = 0
    for f in range(nf):
        r = flames[g, f, F_ROW]
        c = flames[g, f, F_COL]
        if flames[g, f, F_LIFE] == 0:
            it = items[g, r, c]
            if it:
                items[g, r, c] = 0
                board[g, r, c] = it
            else:
                board[g, r, c] = PASSAGE
        else:
            flames[g, w, F_ROW] = r
            flames[g, w, F_COL] = c
            flames[g, w, F_LIFE] = flames[g, f, F_LIFE] - 1
            w += 1
    nf = w
    for f in range(nf):
        board[g, flames[g, f, F_ROW], flames[g, f, F_COL]] = FLAMES

    # Phase 2: agents' intentions and bomb laying.
    n_alive = 0
    for a in range(4):
        if agents[g, a, A_ALIVE]:
            scr[S_ALIVE, n_alive] = a
            n_alive += 1
    for k in range(n_alive):
        a = scr[S_ALIVE, k]
        r = np.int64(agents[g, a, A_ROW])
        c = np.int64(agents[g, a, A_COL])
        scr[S_A_DES, k] = r * n + c
        board[g, r, c] = PASSAGE
        act = actions[g, a]
        if act == LAY_BOMB:
            occupied = False
            for j in range(nb):
                if bombs[g, j, B_ROW] == r and bombs[g, j, B_COL] == c:
                    occupied = True
                    break
            if not occupied and agents[g, a, A_AMMO] > 0:
                agents[g, a, A_AMMO] -= 1
                events[g, a, EV_LAID_BOMB] = 1
                bombs[g, nb, B_ROW] = r
                bombs[g, nb, B_COL] = c
                bombs[g, nb, B_BOMBER] = a
                bombs[g, nb, B_LIFE] = BOMB_LIFE
                bombs[g, nb, B_BLAST] = agents[g, a, A_BLAST]
                bombs[g, nb, B_DIR] = 0
                nb += 1
        elif act >= 1 and act <= 4:
            nr = r + _DR[act]
            nc = c + _DC[act]
            if 0 <= nr < n and 0 <= nc < n and board[g, nr, nc] != RIGID and board[g, nr, nc] != WOOD:
                scr[S_A_DES, k] = nr * n + nc

    # Phase 3: bombs' intentions.
    for j in range(nb):
        r = np.int64(bombs[g, j, B_ROW])
        c = np.int64(bombs[g, j, B_COL])
        scr[S_B_DES, j] = r * n + c
        board[g, r, c] = PASSAGE
        d = bombs[g, j, B_DIR]
        if d:
            nr = r + _DR[d]
            nc = c + _DC[d]
            if 0 <= nr < n and 0 <= nc < n:
                v = board[g, nr, nc]
                if v != RIGID and v != WOOD and not _is_powerup(v):
                    scr[S_B_DES, j] = nr * n + nc

    # Phase 4: swaps. An edge is keyed by its lower cell and its axis.
    n_claims = 0
    for k in range(n_alive):
        a = scr[S_ALIVE, k]
        cur = agents[g, a, A_ROW] * n + agents[g, a, A_COL]
        des = scr[S_A_DES, k]
        if des != cur:
            key = _edge_key(cur, des)
            found = _find_claim(scr, n_claims, key)
            if found >= 0:
                scr[S_A_DES, k] = cur
                other = scr[S_ALIVE, scr[S_CLAIM_IDX, found]]
                scr[S_A_DES, scr[S_CLAIM_IDX, found]] = agents[g, other, A_ROW] * n + agents[g, other, A_COL]
            else:
                scr[S_CLAIM_KEY, n_claims] = key
                scr[S_CLAIM_IDX, n_claims] = k  # agents are 0..3, bombs 4 + j
                n_claims += 1
    for j in range(nb):
        cur = bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]
        des = scr[S_B_DES, j]
        if des != cur:
            key = _edge_key(cur, des)
            found = _find_claim(scr, n_claims, key)
            if found >= 0:
                scr[S_B_DES, j] = cur
                if scr[S_CLAIM_IDX, found] >= 4:
                    other = scr[S_CLAIM_IDX, found] - 4
                    scr[S_B_DES, other] = bombs[g, other, B_ROW] * n + bombs[g, other, B_COL]
            else:
                scr[S_CLAIM_KEY, n_claims] = key
                scr[S_CLAIM_IDX, n_claims] = 4 + j
                n_claims += 1

    # Phase 5: first conflict pass over monotone occupancy counters.
    for i in range(NUM_CELLS):  # (loops, not slices: a slice is a view, and views cost reference counting)
        occ_a[i] = 0
        occ_b[i] = 0
    for k in range(n_alive):
        occ_a[scr[S_A_DES, k]] += 1
    for j in range(nb):
        occ_b[scr[S_B_DES, j]] += 1
    change = True
    while change:
        change = False
        for k in range(n_alive):
            a = scr[S_ALIVE, k]
            cur = agents[g, a, A_ROW] * n + agents[g, a, A_COL]
            des = scr[S_A_DES, k]
            if des != cur and (occ_a[des] > 1 or occ_b[des] > 1):
                scr[S_A_DES, k] = cur
                occ_a[cur] += 1
                change = True
        for j in range(nb):
            cur = bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]
            des = scr[S_B_DES, j]
            if des != cur and (occ_b[des] > 1 or occ_a[des] > 1):
                scr[S_B_DES, j] = cur
                occ_b[cur] += 1
                change = True

    # Phase 6: agents meeting bombs, kicks.
    for k in range(n_alive):
        scr[S_KICK_OF, k] = -1
    n_sched_b = 0
    n_sched_a = 0
    for j in range(nb):
        scr[S_KICKED_BY, j] = -1
    for j in range(nb):
        d_cell = scr[S_B_DES, j]
        if occ_a[d_cell] == 0:
            continue
        k = -1
        for q in range(n_alive):
            if scr[S_A_DES, q] == d_cell:
                k = q
                break
        if k < 0:
            continue
        a = scr[S_ALIVE, k]
        a_cur = agents[g, a, A_ROW] * n + agents[g, a, A_COL]
        b_cur = bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]
        if d_cell == a_cur:
            if d_cell != b_cur:
                scr[S_SCHED_B, n_sched_b] = j
                scr[S_SCHED_B_TO, n_sched_b] = b_cur
                n_sched_b += 1
            continue
        kicked = False
        if agents[g, a, A_KICK]:
            direction = actions[g, a]
            tr = d_cell // n + _DR[direction]
            tc = d_cell % n + _DC[direction]
            if 0 <= tr < n and 0 <= tc < n:
                t_cell = tr * n + tc
                v = board[g, tr, tc]
                if occ_a[t_cell] == 0 and occ_b[t_cell] == 0 and not _is_powerup(v) and v != RIGID and v != WOOD:
                    occ_b[d_cell] = 0
                    scr[S_SCHED_B, n_sched_b] = j
                    scr[S_SCHED_B_TO, n_sched_b] = t_cell
                    n_sched_b += 1
                    scr[S_KICKED_BY, j] = k
                    scr[S_KICK_OF, k] = j
                    bombs[g, j, B_DIR] = direction
                    kicked = True
        if not kicked:
            scr[S_SCHED_B, n_sched_b] = j
            scr[S_SCHED_B_TO, n_sched_b] = b_cur
            n_sched_b += 1
            scr[S_SCHED_A, n_sched_a] = k
            n_sched_a += 1
    for q in range(n_sched_b):
        scr[S_B_DES, scr[S_SCHED_B, q]] = scr[S_SCHED_B_TO, q]
        occ_b[scr[S_SCHED_B_TO, q]] += 1
    for q in range(n_sched_a):
        k = scr[S_SCHED_A, q]
        a = scr[S_ALIVE, k]
        cur = agents[g, a, A_ROW] * n + agents[g, a, A_COL]
        scr[S_A_DES, k] = cur
        occ_a[cur] += 1

    # Phase 7: second, stricter conflict pass, only if something was scheduled.
    change = n_sched_b + n_sched_a > 0
    while change:
        change = False
        for k in range(n_alive):
            a = scr[S_ALIVE, k]
            cur = agents[g, a, A_ROW] * n + agents[g, a, A_COL]
            des = scr[S_A_DES, k]
            if des != cur and (occ_a[des] > 1 or occ_b[des] != 0):
                j = scr[S_KICK_OF, k]
                if j >= 0:
                    b_cur = bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]
                    scr[S_B_DES, j] = b_cur
                    occ_b[b_cur] += 1
                    scr[S_KICKED_BY, j] = -1
                    scr[S_KICK_OF, k] = -1
                scr[S_A_DES, k] = cur
                occ_a[cur] += 1
                change = True
        for j in range(nb):
            cur = bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]
            des = scr[S_B_DES, j]
            if des == cur and scr[S_KICKED_BY, j] < 0:
                continue
            if occ_b[des] > 1 or occ_a[des] != 0:
                scr[S_B_DES, j] = cur
                occ_b[cur] += 1
                k = scr[S_KICKED_BY, j]
                if k >= 0:
                    a = scr[S_ALIVE, k]
                    a_cur = agents[g, a, A_ROW] * n + agents[g, a, A_COL]
                    scr[S_A_DES, k] = a_cur
                    occ_a[a_cur] += 1
                    scr[S_KICK_OF, k] = -1
                    scr[S_KICKED_BY, j] = -1
                change = True

    # Phase 8: apply movements; agents pick up power-ups they step on.
    for j in range(nb):
        cur = bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]
        if scr[S_B_DES, j] == cur and scr[S_KICKED_BY, j] < 0:
            bombs[g, j, B_DIR] = 0
        else:
            bombs[g, j, B_ROW] = scr[S_B_DES, j] // n
            bombs[g, j, B_COL] = scr[S_B_DES, j] % n
    for k in range(n_alive):
        a = scr[S_ALIVE, k]
        cur = agents[g, a, A_ROW] * n + agents[g, a, A_COL]
        des = scr[S_A_DES, k]
        if des != cur:
            r = des // n
            c = des % n
            agents[g, a, A_ROW] = r
            agents[g, a, A_COL] = c
            v = board[g, r, c]
            if v == EXTRA_BOMB:
                agents[g, a, A_AMMO] = min(agents[g, a, A_AMMO] + 1, MAX_AMMO)
                events[g, a, EV_PICKED_EXTRA_BOMB] = 1
            elif v == INCR_RANGE:
                agents[g, a, A_BLAST] = min(agents[g, a, A_BLAST] + 1, max_blast)
                events[g, a, EV_PICKED_INCR_RANGE] = 1
            elif v == KICK:
                agents[g, a, A_KICK] = 1
                events[g, a, EV_PICKED_KICK] = 1
            if scr[S_KICK_OF, k] >= 0:
                events[g, a, EV_KICKED_BOMB] = 1

    # Phase 9: explosions and chains; the board is not updated during the chain.
    any_exploded = False
    for j in range(nb):
        bombs[g, j, B_LIFE] -= 1
        if bombs[g, j, B_LIFE] == 0:
            any_exploded = True
        elif board[g, bombs[g, j, B_ROW], bombs[g, j, B_COL]] == FLAMES:
            bombs[g, j, B_LIFE] = 0
            any_exploded = True
    n_marked = 0
    while any_exploded:
        any_exploded = False
        w = 0
        for j in range(nb):
            if bombs[g, j, B_LIFE] != 0:
                if w != j:
                    for field in range(BOMB_FIELDS):
                        bombs[g, w, field] = bombs[g, j, field]
                w += 1
                continue
            bomber = bombs[g, j, B_BOMBER]
            agents[g, bomber, A_AMMO] = min(agents[g, bomber, A_AMMO] + 1, MAX_AMMO)
            by = np.int64(1) << bomber
            r = np.int64(bombs[g, j, B_ROW])
            c = np.int64(bombs[g, j, B_COL])
            cell = r * n + c
            if not blast[cell]:
                blast[cell] = True
                scr[S_MARKED, n_marked] = cell
                n_marked += 1
                scr[S_BLAST_BY, cell] = by
            else:
                scr[S_BLAST_BY, cell] |= by
            reach = np.int64(bombs[g, j, B_BLAST])
            for d in range(1, 5):
                for i in range(1, reach):
                    rr = r + i * _DR[d]
                    cc = c + i * _DC[d]
                    if rr < 0 or rr >= n or cc < 0 or cc >= n:
                        break
                    v = board[g, rr, cc]
                    if v == RIGID:
                        break
                    cell = rr * n + cc
                    if not blast[cell]:
                        blast[cell] = True
                        scr[S_MARKED, n_marked] = cell
                        n_marked += 1
                        scr[S_BLAST_BY, cell] = by
                    else:
                        scr[S_BLAST_BY, cell] |= by
                    if v == WOOD:
                        break
        nb = w
        for j in range(nb):
            if blast[bombs[g, j, B_ROW] * n + bombs[g, j, B_COL]]:
                bombs[g, j, B_LIFE] = 0
                any_exploded = True

    # Phase 10: redraw bombs, then new flames (row-major) and all flames, then
    # agents; an agent on flames dies.
    for j in range(nb):
        board[g, bombs[g, j, B_ROW], bombs[g, j, B_COL]] = BOMB
    for i in range(1, n_marked):  # insertion sort: a handful of cells
        cell = scr[S_MARKED, i]
        k = i - 1
        while k >= 0 and scr[S_MARKED, k] > cell:
            scr[S_MARKED, k + 1] = scr[S_MARKED, k]
            k -= 1
        scr[S_MARKED, k + 1] = cell
    for i in range(n_marked):
        cell = scr[S_MARKED, i]
        flames[g, nf, F_ROW] = cell // n
        flames[g, nf, F_COL] = cell % n
        flames[g, nf, F_LIFE] = FLAME_LIFE
        nf += 1
    for f in range(nf):
        board[g, flames[g, f, F_ROW], flames[g, f, F_COL]] = FLAMES
    for k in range(n_alive):
        a = scr[S_ALIVE, k]
        r = agents[g, a, A_ROW]
        c = agents[g, a, A_COL]
        if board[g, r, c] == FLAMES:
            agents[g, a, A_ALIVE] = 0
            cell = r * n + c
            if blast[cell]:
                events[g, a, EV_DIED_IN_BLAST] = 1
                killed_by[g, a] = scr[S_BLAST_BY, cell]
            else:
                events[g, a, EV_DIED_IN_FLAMES] = 1
        else:
            board[g, r, c] = AGENT0 + a
    for i in range(n_marked):
        blast[scr[S_MARKED, i]] = False
    nbombs[g] = nb
    nflames[g] = nf


@njit(cache=True)
def game_outcome(g, agents, step_count, rewards):
    """Done, result and winning team of game g after a step (docs/PROTOCOL.md#end-and-rewards); fills rewards[g]."""
    mask = 0
    for a in range(4):
        if agents[g, a, A_ALIVE]:
            mask |= 1 << a
    n_alive = (mask & 1) + ((mask >> 1) & 1) + ((mask >> 2) & 1) + ((mask >> 3) & 1)
    team0_wins = mask == 0b0101 or mask == 0b0001 or mask == 0b0100
    team1_wins = mask == 0b1010 or mask == 0b0010 or mask == 0b1000
    done = step_count >= MAX_STEPS or n_alive <= 1 or mask == 0b0101 or mask == 0b1010
    if team0_wins or team1_wins:
        sign = 1 if team0_wins else -1
        for a in range(4):
            rewards[g, a] = sign if a % 2 == 0 else -sign
        return True, RESULT_WIN, 0 if team0_wins else 1
    if step_count >= MAX_STEPS or mask == 0:
        for a in range(4):
            rewards[g, a] = -1
        return True, RESULT_TIE, NO_WINNER
    for a in range(4):
        rewards[g, a] = 0
    return done, RESULT_INCOMPLETE, NO_WINNER


@njit(cache=True)
def reset_game(g, board, items, nflames, agents, nbombs, step_count, mt, pos, tree):
    """Deal a fresh game into slot g from its stream (docs/PROTOCOL.md#board-generation)."""
    generate_board(board, items, mt, pos, g, tree)
    nflames[g] = 0
    nbombs[g] = 0
    step_count[g] = 0
    for a in range(4):
        agents[g, a, A_ROW] = _START[a, 0]
        agents[g, a, A_COL] = _START[a, 1]
        agents[g, a, A_ALIVE] = 1
        agents[g, a, A_AMMO] = START_AMMO
        agents[g, a, A_BLAST] = START_BLAST
        agents[g, a, A_KICK] = 0


@njit(cache=True)
def reset_batch(mask, board, items, nflames, agents, nbombs, step_count, mt, pos):
    """Deal fresh games into every slot with mask[g] set."""
    tree = np.empty(BOARD_TREE_SIZE, dtype=np.int16)
    for g in range(mask.shape[0]):
        if mask[g]:
            reset_game(g, board, items, nflames, agents, nbombs, step_count, mt, pos, tree)


@njit(cache=True)
def step_batch(
    actions, board, board_flat, items, flames, nflames, agents, bombs, nbombs, step_count, finished,
    max_blast, full_view, auto_reset, mt, pos, obs, rewards, done, result, winner, length, events, killed_by,
):  # fmt: skip
    """Step every unfinished game and refill its observations.

    Finished games are left as they are. Writes rewards, done (ended at this
    step), result, winner, length (steps played after this step), events
    (int8[B, 4, NUM_EVENTS], what each agent did in this step) and killed_by
    (int8[B, 4]) per game. killed_by[g, a] is set only in the step agent a
    dies in a blast (EV_DIED_IN_BLAST), else 0: bit s is set when a bomb laid
    by agent s exploded in that step and its flames covered a's cell. In a
    chain every exploding bomb whose flames reach the cell counts, whoever's
    bomb set it off; a kicked bomb stays its layer's; a death on flames of
    an earlier step (EV_DIED_IN_FLAMES) is credited to nobody.
    With auto_reset an ended game is dealt a new board from its own stream at
    once (its observations show the new game); otherwise it is marked finished.
    board_flat is board viewed as int8[B, 121]; obs must hold the
    observations of the current state (the maps are updated, not rebuilt).
    Returns the number of games stepped.
    """
    occ_a = np.empty(NUM_CELLS, dtype=np.int16)
    occ_b = np.empty(NUM_CELLS, dtype=np.int16)
    blast = np.zeros(NUM_CELLS, dtype=np.bool_)
    scr = np.empty((SCRATCH_ROWS, NUM_CELLS), dtype=np.int64)
    tree = np.empty(BOARD_TREE_SIZE, dtype=np.int16)
    stepped = 0
    for g in range(board.shape[0]):
        if finished[g]:  # frozen: no reward, no event, no new result
            for a in range(4):
                rewards[g, a] = 0
            _clear_events(g, events, killed_by)
            done[g] = False
            result[g] = RESULT_INCOMPLETE
            winner[g] = NO_WINNER
            length[g] = step_count[g]
            continue
        stepped += 1
        clear_bombs_and_flames(g, flames, nflames, bombs, nbombs, obs)
        _step_game(
            g, board, items, flames, nflames, agents, bombs, nbombs, actions, max_blast, events, killed_by, occ_a,
            occ_b, blast, scr,
        )  # fmt: skip
        step_count[g] += 1
        is_done, res, win = game_outcome(g, agents, step_count[g], rewards)
        done[g] = is_done
        result[g] = res
        winner[g] = win
        length[g] = step_count[g]
        if is_done:
            if auto_reset:
                reset_game(g, board, items, nflames, agents, nbombs, step_count, mt, pos, tree)
            else:
                finished[g] = True
        observe_game(g, board_flat, flames, nflames, agents, bombs, nbombs, full_view, obs, True)
    return stepped


@njit(cache=True)
def first_bad_action(actions):
    """Flat index of the first action outside 0..5 in int64[B, 4], or -1."""
    flat = actions.ravel()
    for i in range(flat.shape[0]):
        if flat[i] < 0 or flat[i] >= NUM_ACTIONS:
            return i
    return -1
