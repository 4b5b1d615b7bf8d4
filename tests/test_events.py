"""The engine's per-step events against what the recorded reference transitions show.

Each event is derived here from `state_before`, `actions` and `state_after`
alone (the definitions of the conformance README's event tally), never from the
engine's own rules, over every transition of a KICK file and of the scenarios.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFORMANCE_DIR

from magnet.pommerman import BatchedPommerman
from magnet.pommerman.conformance import iter_lines
from magnet.pommerman.constants import (
    EV_DIED_IN_BLAST,
    EV_DIED_IN_FLAMES,
    EV_KICKED_BOMB,
    EV_LAID_BOMB,
    EV_PICKED_EXTRA_BOMB,
    EV_PICKED_INCR_RANGE,
    EV_PICKED_KICK,
    EXTRA_BOMB,
    INCR_RANGE,
    KICK,
    NUM_EVENTS,
)

FILES = ["transitions-KICK-00.jsonl.gz", "transitions-SSSS-01.jsonl.gz", "scenarios.jsonl.gz"]
STEP = {1: (-1, 0), 2: (1, 0), 3: (0, -1), 4: (0, 1)}
PICKUP_EVENT = {EXTRA_BOMB: EV_PICKED_EXTRA_BOMB, INCR_RANGE: EV_PICKED_INCR_RANGE, KICK: EV_PICKED_KICK}


def expected_events(line: dict) -> np.ndarray:
    before, after, actions = line["state_before"], line["state_after"], line["actions"]
    events = np.zeros((4, NUM_EVENTS), dtype=np.int8)
    bomb_cells = {tuple(b["position"]): b["moving_direction"] for b in before["bombs"]}
    new_bombs = {b["uid"] for b in after["bombs"]} - {b["uid"] for b in before["bombs"]}
    items = {tuple(p): v for p, v in before["items"]}
    dying_flames = {tuple(f["position"]) for f in before["flames"] if f["life"] == 0}
    young_flames = {tuple(f["position"]) for f in after["flames"] if f["life"] == 2}
    for a, (ab, aa) in enumerate(zip(before["agents"], after["agents"], strict=True)):
        if not ab["is_alive"]:
            continue
        for b in after["bombs"]:
            if b["uid"] in new_bombs and b["bomber_id"] == a:
                events[a, EV_LAID_BOMB] = 1
        if actions[a] == 5 and ab["ammo"] > 0 and tuple(ab["position"]) not in bomb_cells:
            events[a, EV_LAID_BOMB] = 1  # laid, even if a chain blew it up in the same step
        moved_to = tuple(aa["position"])
        if moved_to != tuple(ab["position"]):
            if moved_to in bomb_cells and bomb_cells[moved_to] != actions[a]:
                events[a, EV_KICKED_BOMB] = 1  # (following a bomb rolling away is no kick)
            for b in before["bombs"]:  # a bomb rolling into the cell the agent enters, sent back or sideways
                heading = b["moving_direction"]
                if heading and tuple(np.add(b["position"], STEP[heading])) == moved_to:
                    turned = [x for x in after["bombs"] if x["uid"] == b["uid"] and x["moving_direction"] == actions[a]]
                    events[a, EV_KICKED_BOMB] |= bool(turned)
            code = before["board"][moved_to[0]][moved_to[1]]
            if moved_to in dying_flames and moved_to in items:
                code = items[moved_to]
            if code in PICKUP_EVENT:
                events[a, PICKUP_EVENT[code]] = 1
        if not aa["is_alive"]:
            events[a, EV_DIED_IN_BLAST if moved_to in young_flames else EV_DIED_IN_FLAMES] = 1
    return events


@pytest.mark.parametrize("name", FILES)
def test_events_match_the_recorded_transitions(name):
    lines = list(iter_lines(CONFORMANCE_DIR / name))
    env = BatchedPommerman(len(lines), auto_reset=False)
    for g, line in enumerate(lines):
        env.set_state(g, line["state_before"])
    result = env.step(np.array([line["actions"] for line in lines]))
    seen = np.zeros(NUM_EVENTS, dtype=int)
    for g, line in enumerate(lines):
        want = expected_events(line)
        assert np.array_equal(result.events[g], want), (line["game_id"], line["step"], result.events[g], want)
        seen += want.sum(axis=0)
    assert (seen[[EV_LAID_BOMB, EV_DIED_IN_BLAST]] > 0).all(), seen  # the file exercises the events
    if name.startswith("transitions-KICK"):
        assert (seen > 0).all(), seen


def test_finished_games_report_no_events():
    env = BatchedPommerman(2, seed=0, auto_reset=False)
    env.reset()
    env.finished[1] = True
    result = env.step(np.full((2, 4), 5))
    assert result.events[0, :, EV_LAID_BOMB].all()
    assert not result.events[1].any()
