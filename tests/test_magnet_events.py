"""MAGnet's heuristic events (docs/PROTOCOL.md#graph-loss): each rule fires on hand-built positions, and only there."""

from __future__ import annotations

import numpy as np
import pytest

from magnet.model.encoder import S_AMMO, frames_from_obs
from magnet.model.events import (
    EVENT_KILL,
    EVENT_POWERUP,
    NO_EVENT,
    detect_events,
    frames_around_step,
    hand_built_state,
)
from magnet.model.graph import CELL0
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import (
    EV_DIED_IN_BLAST,
    EV_DIED_IN_FLAMES,
    EV_PICKED_EXTRA_BOMB,
    EV_PICKED_INCR_RANGE,
    EV_PICKED_KICK,
    EXTRA_BOMB,
    INCR_RANGE,
    KICK,
    RIGHT,
    RIGID,
    STOP,
    WOOD,
)


def col(r: int, c: int) -> int:
    return CELL0 + r * 11 + c


def events_of(state: dict, actions: list[int], seats=(0, 2)):
    before, after, engine = frames_around_step(state, actions, list(seats))
    return detect_events(before[0], before[1], after[0], after[1])[0], engine, before, after


def fired(ev_row: np.ndarray) -> dict[int, int]:
    return {int(k): int(ev_row[k]) for k in np.flatnonzero(ev_row)}


def test_kill_by_a_chain_explosion():
    """Bomb A (life 1) sets off bomb B, whose blast kills agent 0; A's own blast does not reach it."""
    state = hand_built_state(
        agents={0: {"position": [5, 5]}},
        bombs=[
            {"position": [3, 5], "life": 1, "blast_strength": 2, "bomber_id": 1},  # A
            {"position": [4, 5], "life": 5, "blast_strength": 2, "bomber_id": 2},  # B
        ],
    )
    ev, engine, _, after = events_of(state, [STOP] * 4)
    assert engine[0, EV_DIED_IN_BLAST] == 1
    assert fired(ev[0]) == {col(4, 5): EVENT_KILL}
    assert not ev[1].any()  # agent 2, far away and alive


def test_kill_and_self_kill_by_a_bomb_of_any_owner():
    state = hand_built_state(
        agents={0: {"position": [5, 5], "ammo": 0}},
        bombs=[{"position": [5, 5], "life": 1, "bomber_id": 0}, {"position": [5, 6], "life": 1, "bomber_id": 3}],
    )
    ev, engine, _, _ = events_of(state, [STOP] * 4)
    assert engine[0, EV_DIED_IN_BLAST] == 1
    assert fired(ev[0]) == {col(5, 5): EVENT_KILL, col(5, 6): EVENT_KILL}


def test_walls_block_the_blast():
    """Bomb X next to the agent kills it; bomb Y of strength 4 explodes too, but a wooden wall (and on the
    other side a rigid wall) stands between it and the agent."""
    state = hand_built_state(
        agents={0: {"position": [5, 5]}},
        cells={(5, 3): WOOD, (7, 5): RIGID},
        bombs=[
            {"position": [4, 5], "life": 1, "blast_strength": 2},  # X
            {"position": [5, 2], "life": 1, "blast_strength": 4},  # Y, behind wood
            {"position": [8, 5], "life": 1, "blast_strength": 4},  # Z, behind a rigid wall
        ],
    )
    ev, engine, _, _ = events_of(state, [STOP] * 4)
    assert engine[0, EV_DIED_IN_BLAST] == 1
    assert fired(ev[0]) == {col(4, 5): EVENT_KILL}


def test_death_in_lingering_flames_is_no_event():
    """Agent 0 walks into a flame that is still burning and dies; a bomb explodes at the same step nearby,
    but a rigid wall keeps its blast off the agent's cell, and another bomb stays put."""
    state = hand_built_state(
        agents={0: {"position": [5, 5]}},
        cells={(5, 7): RIGID},
        flames=[{"position": [5, 6], "life": 1}],
        bombs=[
            {"position": [5, 8], "life": 1, "blast_strength": 4},
            {"position": [3, 5], "life": 6, "blast_strength": 3},
        ],
    )
    ev, engine, _, after = events_of(state, [RIGHT, STOP, STOP, STOP])
    assert engine[0, EV_DIED_IN_FLAMES] == 1 and engine[0, EV_DIED_IN_BLAST] == 0
    assert not ev.any()


def test_a_bomb_that_rolled_away_did_not_explode():
    """Bomb A kills agent 0 and its blast covers the cell bomb B rolled out of; B (now one cell on) lives."""
    state = hand_built_state(
        agents={0: {"position": [5, 5]}},
        bombs=[
            {"position": [5, 4], "life": 1, "blast_strength": 2},  # A
            {"position": [4, 4], "life": 3, "blast_strength": 2, "moving_direction": RIGHT},  # B -> (4, 5)
        ],
    )
    ev, engine, _, after = events_of(state, [STOP] * 4)
    assert engine[0, EV_DIED_IN_BLAST] == 1
    assert after[0][0, 0, 2, 4, 5] == 2  # B survived at (4, 5) with one life less
    assert fired(ev[0]) == {col(5, 4): EVENT_KILL}


PICKUPS = [(EXTRA_BOMB, EV_PICKED_EXTRA_BOMB), (INCR_RANGE, EV_PICKED_INCR_RANGE), (KICK, EV_PICKED_KICK)]


@pytest.mark.parametrize(("item", "engine_event"), PICKUPS)
def test_power_up_pick_up_names_the_cell_arrived_on(item, engine_event):
    state = hand_built_state(agents={0: {"position": [5, 5]}}, cells={(5, 6): item, (6, 5): item})
    ev, engine, _, _ = events_of(state, [RIGHT, STOP, STOP, STOP])
    assert engine[0, engine_event] == 1
    assert fired(ev[0]) == {col(5, 6): EVENT_POWERUP}  # not the cell left, not the untouched item


def test_returned_ammo_is_no_pick_up():
    """Agent 0's own bomb explodes away from it: its ammo comes back, which is not an extra-bomb pick-up."""
    state = hand_built_state(agents={0: {"position": [5, 5], "ammo": 0}}, bombs=[{"position": [5, 8], "life": 1}])
    ev, engine, before, after = events_of(state, [STOP] * 4)
    assert after[1][0, 0, S_AMMO] == before[1][0, 0, S_AMMO] + 1
    assert not ev.any()


def test_dead_agents_have_no_events():
    state = hand_built_state(agents={0: {"position": [5, 5], "is_alive": False}}, cells={(5, 6): EXTRA_BOMB})
    ev, *_ = events_of(state, [RIGHT, STOP, STOP, STOP])
    assert not ev.any()


def test_events_agree_with_the_engine_over_random_games():
    """Over random play: a kill event fires exactly when the agent died inside a blast of that step (the
    engine's own account), and a power-up event exactly when the engine counts a pick-up (except an item
    revealed by a dying flame at the same step, which the previous observation cannot show)."""
    B, steps = 32, 120
    env = BatchedPommerman(B, seed=7)
    env.reset()
    rng = np.random.default_rng(3)
    seats = np.tile(np.arange(4), (B, 1))
    kills = pickups = 0
    for _ in range(steps):
        before = frames_from_obs(env.observations, seats)
        flame_cells = env.observations.board == 4
        res = env.step(rng.integers(0, 6, size=(B, 4)))
        after = frames_from_obs(env.observations, seats)
        ev = detect_events(before[0], before[1], after[0], after[1])
        alive_before = before[1][..., 5] == 1
        died_in_blast = (res.events[..., EV_DIED_IN_BLAST] == 1) & alive_before & ~res.done[:, None]
        has_kill = (ev == EVENT_KILL).any(axis=-1)
        assert np.array_equal(has_kill & ~res.done[:, None], died_in_blast)
        picked = res.events[..., EV_PICKED_EXTRA_BOMB : EV_PICKED_KICK + 1].any(axis=-1) & ~res.done[:, None]
        has_pickup = (ev == EVENT_POWERUP).any(axis=-1) & ~res.done[:, None]
        pos = after[1][..., :2].astype(int)
        g, s = np.indices((B, 4))
        revealed = flame_cells[g, s, pos[..., 0], pos[..., 1]]
        assert np.array_equal(has_pickup, picked & ~revealed)
        assert set(np.unique(ev)) <= {NO_EVENT, EVENT_KILL, EVENT_POWERUP}
        kills += int(died_in_blast.sum())
        pickups += int(has_pickup.sum())
    assert kills > 10 and pickups > 10  # the check saw both kinds
