"""The diagnostics of a game record and a summary: actions chosen, own-bomb deaths, kills, both alive.

The engine's `killed_by` (whose bombs' flames covered an agent that died in a
blast) is checked against the recorded reference transitions and on positions
built by hand; the records of real games (random team vs heuristic) are checked
for consistency and for independence of the batch size; stored records from
before the diagnostics still load and summarize.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import CONFORMANCE_DIR
from test_engine import empty_state

from magnet.agents import registry
from magnet.harness.play import play_games, tally_events
from magnet.harness.store import BASE_SCHEMA, TournamentStore
from magnet.harness.tournament import tournament_games
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.conformance import iter_lines
from magnet.pommerman.constants import (
    AGENT0,
    BOMB,
    EV_DIED_IN_BLAST,
    EV_DIED_IN_FLAMES,
    EV_LAID_BOMB,
    FLAMES,
    NUM_ACTIONS,
    PASSAGE,
)
from magnet.stats import summarize, wilson

FILES = ["transitions-KICK-00.jsonl.gz", "transitions-SSSS-01.jsonl.gz", "transitions-STRESS-00.jsonl.gz",
         "scenarios.jsonl.gz"]  # fmt: skip


def bits(mask: int) -> set[int]:
    return {s for s in range(4) if (int(mask) >> s) & 1}


@pytest.mark.parametrize("name", FILES)
def test_killed_by_against_the_recorded_transitions(name):
    """Only a blast death is credited, always to someone, only to agents whose bomb exploded in that step; when
    one bomb exploded, to its layer alone (the reference recorded which bombs are gone, by serial number)."""
    lines = list(iter_lines(CONFORMANCE_DIR / name))
    env = BatchedPommerman(len(lines), auto_reset=False)
    for g, line in enumerate(lines):
        env.set_state(g, line["state_before"])
    res = env.step(np.array([line["actions"] for line in lines]))
    checked = single = 0
    for g, line in enumerate(lines):
        before, after = line["state_before"], line["state_after"]
        after_uids = {b["uid"] for b in after["bombs"]}
        gone = [b for b in before["bombs"] if b["uid"] not in after_uids]
        laid = int(res.events[g, :, EV_LAID_BOMB].sum())
        laid_gone = laid - len(after_uids - {b["uid"] for b in before["bombs"]})  # laid and blown up at once
        layers = {b["bomber_id"] for b in gone} | {a for a in range(4) if res.events[g, a, EV_LAID_BOMB]}
        for a in range(4):
            by = int(res.killed_by[g, a])
            if not res.events[g, a, EV_DIED_IN_BLAST]:
                assert by == 0, (line["game_id"], line["step"], a)
                continue
            checked += 1
            assert by != 0 and bits(by) <= layers, (line["game_id"], line["step"], a, by, layers)
            if len(gone) == 1 and laid_gone == 0:
                single += 1
                assert bits(by) == {gone[0]["bomber_id"]}, (line["game_id"], line["step"], a, by)
    assert checked > 0 and single > 0


def position(agents: dict[int, tuple[int, int]], bombs: list[tuple[int, int, int, int]]) -> dict:
    """An empty board with the agents on the given cells (the others at their start) and bombs
    (row, col, bomber, life), each of blast strength 2."""
    state = empty_state()
    for a, (r, c) in agents.items():
        old = state["agents"][a]["position"]
        state["board"][old[0]][old[1]] = PASSAGE
        state["agents"][a]["position"] = [r, c]
    for a, agent in enumerate(state["agents"]):
        state["board"][agent["position"][0]][agent["position"][1]] = AGENT0 + a
    for r, c, bomber, life in bombs:
        state["bombs"].append({"position": [r, c], "bomber_id": bomber, "life": life, "blast_strength": 2,
                               "moving_direction": None})  # fmt: skip
        if state["board"][r][c] == PASSAGE:
            state["board"][r][c] = BOMB
        state["agents"][bomber]["ammo"] = 0
    return state


def one_step(state: dict, actions=(0, 0, 0, 0)) -> dict:
    """Step the position once, all agents' actions given, and tally it as the game loop does (A on 0 and 2)."""
    env = BatchedPommerman(1, auto_reset=False)
    env.set_state(0, state)
    may_act = env.observations.alive[:, :] == 1
    acts = np.array([actions], dtype=np.int64)
    res = env.step(acts)
    bombs, kicks, powerups, cause, kills = (np.zeros((1, 4), dtype=np.int64) for _ in range(5))
    death_step = np.full((1, 4), -1, dtype=np.int64)
    chosen = np.zeros((1, 4, NUM_ACTIONS), dtype=np.int64)
    own = np.zeros((1, 4), dtype=np.bool_)
    owner = np.array([[0, 1, 0, 1]], dtype=np.int64)
    tally_events(res.events, res.killed_by, np.ones(1, np.bool_), may_act, acts, owner, env.step_count, bombs, kicks,
           powerups, death_step, cause, chosen, own, kills)  # fmt: skip
    return {"res": res, "own": own[0].tolist(), "kills": kills[0].tolist(), "death_step": death_step[0],
            "acts": chosen[0]}  # fmt: skip


def test_standing_on_its_own_bomb_is_an_own_bomb_death():
    out = one_step(position({}, [(1, 1, 0, 1)]))  # agent 0 on its bomb, about to explode, and stays
    assert out["res"].events[0, 0, EV_DIED_IN_BLAST] == 1 and bits(out["res"].killed_by[0, 0]) == {0}
    assert out["own"] == [True, False, False, False] and out["kills"] == [0, 0, 0, 0]
    assert out["death_step"].tolist() == [1, -1, -1, -1]
    assert out["acts"][:, 0].tolist() == [1, 1, 1, 1]  # each seat chose Stop once


def test_a_bomb_that_kills_an_adjacent_opponent_is_a_kill():
    out = one_step(position({1: (1, 5)}, [(1, 4, 0, 1)]))  # agent 1 beside agent 0's bomb
    assert out["res"].events[0, 1, EV_DIED_IN_BLAST] == 1 and bits(out["res"].killed_by[0, 1]) == {0}
    assert out["res"].killed_by[0].tolist()[::2] == [0, 0]  # the layer, far away, lives
    assert out["kills"] == [1, 0, 0, 0] and out["own"] == [False] * 4


def test_a_chain_credits_every_bomb_whose_flames_reach_the_cell():
    """Agent 0's bomb sets off agent 2's: agent 3 on agent 2's bomb is covered by both, agent 1 only by agent 2's;
    agent 2 standing in flames of agent 0's bomb alone dies by a teammate (no kill, no own-bomb death)."""
    out = one_step(position({1: (0, 5), 2: (1, 3), 3: (1, 5)}, [(1, 4, 0, 1), (1, 5, 2, 9)]))
    by = [bits(m) for m in out["res"].killed_by[0]]
    assert by == [set(), {2}, {0}, {0, 2}]
    assert out["kills"] == [1, 0, 2, 0] and out["own"] == [False] * 4


def test_walking_into_old_flames_is_credited_to_nobody():
    state = position({}, [])
    state["board"][1][2] = FLAMES  # flames of an earlier explosion, one step left
    state["flames"].append({"position": [1, 2], "life": 1})
    out = one_step(state, actions=(4, 0, 0, 0))  # agent 0 walks right into them
    assert out["res"].events[0, 0, EV_DIED_IN_FLAMES] == 1 and out["res"].killed_by[0, 0] == 0
    assert out["own"] == [False] * 4 and out["death_step"][0] == 1 and out["acts"][0, 4] == 1


GAMES = 12


def random_vs_heuristic(batch: int) -> pd.DataFrame:
    games = tournament_games(5, GAMES)
    return pd.DataFrame(play_games(registry.make("random"), registry.make("heuristic"), games, batch))


@pytest.fixture(scope="module")
def records() -> pd.DataFrame:
    return random_vs_heuristic(8)


def test_game_records_are_consistent(records):
    assert len(records) == GAMES and records["error"].isna().all()
    for s in range(4):
        acted = records[[f"act{a}_{s}" for a in range(NUM_ACTIONS)]].sum(axis=1)
        died = records[f"death_step_{s}"] >= 0
        alive_steps = records[f"death_step_{s}"].where(died, records["length"])
        assert (acted == alive_steps).all(), s  # one chosen action per step alive
        own = records[f"own_bomb_death_{s}"]
        assert (records.loc[own, f"death_cause_{s}"] == "died_in_blast").all()
        assert (records.loc[own, f"bombs_{s}"] >= 1).all()
    for seats_a, (a, b) in (("02", ((0, 2), (1, 3))), ("13", ((1, 3), (0, 2)))):
        games = records[records["seats_a"] == seats_a]
        for mine, theirs in ((a, b), (b, a)):
            kills = sum(games[f"kills_{s}"] for s in mine)
            blast_deaths = sum((games[f"death_cause_{s}"] == "died_in_blast").astype(int) for s in theirs)
            assert (kills <= 2 * blast_deaths).all()  # a death is credited to at most both bombing opponents
            assert (kills[blast_deaths == 0] == 0).all()
    assert records[[f"own_bomb_death_{s}" for s in range(4)]].to_numpy().any()  # random agents blow themselves up


def test_records_do_not_depend_on_batch_size(records):
    pd.testing.assert_frame_equal(random_vs_heuristic(1), records)


def test_summary_diagnostics_are_team_a_figures(records):
    s = summarize(records)
    a_seats = [(0, 2) if x == "02" else (1, 3) for x in records["seats_a"]]
    per_agent = [(r, s_) for r, seats in zip(records.to_dict("records"), a_seats, strict=True) for s_ in seats]
    assert s["bombs_per_agent"] == pytest.approx(np.mean([r[f"bombs_{k}"] for r, k in per_agent]))
    assert s["deaths_per_agent"] == pytest.approx(np.mean([r[f"death_step_{k}"] >= 0 for r, k in per_agent]))
    assert s["own_bomb_deaths"] == pytest.approx(np.mean([r[f"own_bomb_death_{k}"] for r, k in per_agent]))
    assert s["opponent_kills"] == pytest.approx(sum(r[f"kills_{k}"] for r, k in per_agent) / GAMES)
    hist = np.array([[r[f"act{a}_{k}"] for a in range(NUM_ACTIONS)] for r, k in per_agent]).sum(axis=0)
    assert s["action_hist"] == pytest.approx((hist / hist.sum()).tolist()) and sum(s["action_hist"]) == pytest.approx(1)
    both = sum(r["death_step_" + str(k0)] < 0 and r["death_step_" + str(k1)] < 0
               for r, (k0, k1) in zip(records.to_dict("records"), a_seats, strict=True))  # fmt: skip
    assert s["both_alive"] == both and s["both_alive_rate"] == both / GAMES
    assert s["both_alive_ci"] == list(wilson(both, GAMES))
    assert s["by_seats"]["02"]["both_alive"] + s["by_seats"]["13"]["both_alive"] == both


def test_records_from_before_the_diagnostics_still_load_and_summarize(records, tmp_path):
    rows = records.astype(object).where(records.notna(), None).to_dict("records")
    old = pa.Table.from_pylist(rows, schema=BASE_SCHEMA)
    store = TournamentStore(tmp_path)
    store.games_path.mkdir(parents=True)
    pq.write_table(old, store.games_path / "part-000000000-n12.parquet")
    loaded = store.load()
    assert loaded["kills_0"].isna().all() and loaded["bombs_0"].equals(records["bombs_0"])
    s, new = summarize(loaded), summarize(records)
    for key in ("own_bomb_deaths", "opponent_kills", "action_hist"):
        assert s[key] is None and new[key] is not None
    for key in ("mean_length", "bombs_per_agent", "deaths_per_agent", "both_alive", "both_alive_ci"):
        assert s[key] == new[key]
    assert summarize([])["both_alive"] is None and summarize([])["own_bomb_deaths"] is None
    one_side = summarize(records[records["seats_a"] == "13"])["by_seats"]["02"]  # no games there
    assert one_side["games"] == 0 and one_side["both_alive"] is None and one_side["action_hist"] is None
