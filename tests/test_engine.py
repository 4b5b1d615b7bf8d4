"""BatchedPommerman beyond the recorded transitions.

Determinism and independence of games within a batch, auto-reset, input
validation (actions and set_state), the get_state/set_state round trip, full
observability (PommeTeam-v0 settings), the memory footprint of the state, and
the observation arrays against `conformance.observation_dict` and an
independent reading of docs/PROTOCOL.md#observations.
"""

from __future__ import annotations

import copy
import gzip
import json

import numpy as np
import pytest
from conftest import CONFORMANCE_DIR, canonical_state, state_differences

from magnet.pommerman import BatchedPommerman, game_seed
from magnet.pommerman.conformance import observation_dict
from magnet.pommerman.constants import (
    AGENT0,
    AGENT_DUMMY,
    BOMB,
    EXTRA_BOMB,
    FLAMES,
    FOG,
    INCR_RANGE,
    PASSAGE,
    RESULT_INCOMPLETE,
    RIGID,
    WOOD,
)

STARTS = ((1, 1), (9, 1), (9, 9), (1, 9))
OBS_MAPS = ("board", "bomb_blast_strength", "bomb_life", "bomb_moving_direction", "flame_life")


def random_actions(key: int, steps: int) -> np.ndarray:
    """A game's own action stream: int[steps, 4] in 0..5 from a Generator seeded by `key`."""
    return np.random.default_rng([key, 2024]).integers(0, 6, size=(steps, 4))


def play(env: BatchedPommerman, actions: np.ndarray, watch: list[int]) -> dict[int, list]:
    """Step env with actions int[T, B, 4]; per watched slot, its trajectory of
    (state after the step, rewards, done, result, winner, length)."""
    out: dict[int, list] = {slot: [("reset", env.get_state(slot))] for slot in watch}
    for a in actions:
        res = env.step(a)
        for slot in watch:
            out[slot].append(
                (
                    env.get_state(slot),
                    res.rewards[slot].tolist(),
                    bool(res.done[slot]),
                    int(res.result[slot]),
                    int(res.winner[slot]),
                    int(res.length[slot]),
                )
            )
    return out


def empty_state(**agent_overrides) -> dict:
    """A state on an empty board with the four agents on their start cells."""
    board = [[PASSAGE] * 11 for _ in range(11)]
    agents = []
    for i, (r, c) in enumerate(STARTS):
        board[r][c] = AGENT0 + i
        agents.append(
            {"agent_id": i, "position": [r, c], "is_alive": True, "ammo": 1, "blast_strength": 2, "can_kick": False}
        )
    for key, value in agent_overrides.items():
        agents[0][key] = value
    return {"step_count": 0, "board": board, "agents": agents, "bombs": [], "flames": [], "items": []}


def recorded_states(path, limit: int | None = None) -> list[dict]:
    """state_before and state_after of the lines of a conformance file."""
    out = []
    with gzip.open(path, "rt") as fh:
        for k, text in enumerate(fh):
            if limit is not None and k >= limit:
                break
            line = json.loads(text)
            out += [line["state_before"], line["state_after"]]
    return out


# -- determinism and independence --------------------------------------------------

T = 250  # steps; RandomAgent games last ~20 steps, so every slot plays several games


def test_game_independent_of_batch_size_and_slot():
    """A game's trajectory (states, rewards, outcomes, and the boards auto-reset deals
    after it) depends only on its seed and actions, not on B or on its slot."""
    targets = [game_seed(99, k) for k in range(3)]
    target_actions = [random_actions(k, T) for k in range(3)]

    solo = []
    for seed, acts in zip(targets, target_actions, strict=True):
        env = BatchedPommerman(1, seeds=[seed])
        env.reset()
        solo.append(play(env, acts[:, None, :], [0])[0])

    for placement, filler_root in (((0, 37, 63), 1), ((63, 0, 20), 2)):
        B = 64
        seeds = [game_seed(filler_root, j) for j in range(B)]
        actions = np.stack([random_actions(1000 * filler_root + j, T) for j in range(B)], axis=1)
        for k, slot in enumerate(placement):
            seeds[slot] = targets[k]
            actions[:, slot] = target_actions[k]
        env = BatchedPommerman(B, seeds=seeds)
        env.reset()
        batched = play(env, actions, list(placement))
        for k, slot in enumerate(placement):
            assert batched[slot] == solo[k], f"target {k} in slot {slot} of {B} differs from B=1"

    for k, trajectory in enumerate(solo):
        ends = [t for t, step in enumerate(trajectory[1:]) if step[2]]
        assert len(ends) >= 2, f"target {k} ended only {len(ends)} games in {T} steps"
        # After an end the slot holds a fresh game, not the old one.
        first_end = ends[0] + 1
        new_game = trajectory[first_end][0]
        assert new_game["step_count"] == 0
        assert new_game["board"] != trajectory[0][1]["board"]


def test_root_seed_gives_each_slot_its_spawned_seed():
    """BatchedPommerman(B, seed=root) deals slot i the game of seed game_seed(root, i), for any B."""
    big = BatchedPommerman(64, seed=5)
    big.reset()
    small = BatchedPommerman(1, seed=5)
    small.reset()
    assert small.get_state(0) == big.get_state(0)
    for i in (1, 17, 63):
        one = BatchedPommerman(1, seeds=[game_seed(5, i)])
        one.reset()
        assert one.get_state(0) == big.get_state(i)
    assert big.get_state(1)["board"] != big.get_state(2)["board"]
    other = BatchedPommerman(1, seed=6)
    other.reset()
    assert other.get_state(0)["board"] != big.get_state(0)["board"]


def test_auto_reset_matches_manual_reset_from_the_same_stream():
    """With auto_reset a finished game's next board comes from its own stream: the same
    game as waiting (auto_reset=False) and calling reset_games on the slot."""
    seed = game_seed(7, 0)
    acts = random_actions(3, T)
    auto = BatchedPommerman(1, seeds=[seed], auto_reset=True)
    auto.reset()
    manual = BatchedPommerman(1, seeds=[seed], auto_reset=False)
    manual.reset()
    resets = 0
    for a in acts:
        ra = auto.step(a[None])
        rm = manual.step(a[None])
        assert ra.rewards.tolist() == rm.rewards.tolist() and ra.done[0] == rm.done[0]
        if rm.done[0]:
            assert manual.finished[0]
            frozen = manual.get_state(0)
            with pytest.raises(RuntimeError, match="finished"):
                manual.step(a[None])
            assert manual.get_state(0) == frozen
            assert auto.observations.step_count[0] == 0  # the observations show the new game
            manual.reset_games([0])
            assert manual.get_state(0) != frozen
            resets += 1
        assert auto.get_state(0) == manual.get_state(0)
    assert resets >= 2


def test_same_seed_same_run():
    """Two runs of a batch with the same seed and actions are identical, array for array."""
    B = 16
    actions = np.stack([random_actions(j, T) for j in range(B)], axis=1)
    runs = []
    for _ in range(2):
        env = BatchedPommerman(B, seed=11)
        env.reset()
        results = [env.step(a) for a in actions]
        arrays = {k: v.copy() for k, v in vars(env).items() if isinstance(v, np.ndarray)}
        runs.append((results, arrays))
    (res0, arr0), (res1, arr1) = runs
    assert arr0.keys() == arr1.keys() and {"board", "items", "agents", "bombs", "mt"} <= arr0.keys()
    for k in arr0:
        assert np.array_equal(arr0[k], arr1[k]), k
    for a, b in zip(res0, res1, strict=True):
        for field in ("rewards", "done", "result", "winner", "length"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert sum(int(r.done.sum()) for r in res0) > B  # games ended and were re-dealt


# -- bad input ---------------------------------------------------------------------


@pytest.fixture
def env4():
    env = BatchedPommerman(4, seed=1)
    env.reset()
    return env


def test_actions_wrong_shape(env4):
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 4\), got \(4, 3\)"):
        env4.step(np.zeros((4, 3), dtype=np.int64))
    with pytest.raises(ValueError, match=r"shape \(4, 4\), got \(16,\)"):
        env4.step(np.zeros(16, dtype=np.int64))


def test_actions_float_dtype(env4):
    with pytest.raises(ValueError, match="dtype float64"):
        env4.step(np.zeros((4, 4), dtype=np.float64))


def test_actions_bool_dtype_rejected_and_integer_inputs_accepted(env4):
    with pytest.raises(ValueError, match="dtype bool"):
        env4.step(np.zeros((4, 4), dtype=np.bool_))
    twin = BatchedPommerman(4, seed=1)
    twin.reset()
    actions = random_actions(0, 1)[0]
    a = env4.step(np.tile(actions.astype(np.int8), (4, 1)))
    b = twin.step([actions.tolist()] * 4)  # nested Python lists of ints
    assert np.array_equal(a.rewards, b.rewards)
    assert [env4.get_state(g) for g in range(4)] == [twin.get_state(g) for g in range(4)]


@pytest.mark.parametrize("value", [6, -1])
def test_actions_out_of_range_names_game_and_agent(env4, value):
    actions = np.zeros((4, 4), dtype=np.int64)
    actions[2, 3] = value
    before = [env4.get_state(g) for g in range(4)]
    with pytest.raises(ValueError, match=rf"game 2, agent 3: action {value} is not in 0\.\.5"):
        env4.step(actions)
    # Nothing was stepped.
    assert [env4.get_state(g) for g in range(4)] == before


def with_bomb(state: dict, r: int, c: int, **fields) -> dict:
    bomb = {"position": [r, c], "bomber_id": 0, "life": 5, "blast_strength": 2, "moving_direction": None}
    bomb.update(fields)
    state["bombs"].append(bomb)
    return state


def bad_states() -> list[tuple[str, dict, str]]:
    cases = []

    s = empty_state()
    s["agents"][1]["position"] = [1, 1]  # agents 0 and 1 both alive on (1, 1)
    s["board"][9][1] = PASSAGE
    cases.append(("two_agents_one_cell", s, r"agents 0 and 1 are both alive on \(1, 1\)"))

    s = empty_state()
    s["board"][5][5] = RIGID
    cases.append(("bomb_on_wall", with_bomb(s, 5, 5), r"bombs\[0\]\.position: bomb on a wall at \(5, 5\)"))

    s = empty_state()
    del s["flames"]
    cases.append(("missing_field", s, r"missing field 'flames'"))

    s = empty_state()
    del s["agents"][2]["ammo"]
    cases.append(("missing_agent_field", s, r"agents\[2\]: missing field 'ammo'"))

    s = empty_state()
    s["board"][9][9] = PASSAGE
    cases.append(("agent_not_drawn", s, r"agents\[2\]: alive at \(9, 9\) but the board shows 0"))

    s = empty_state()
    s["board"][4][6] = BOMB
    cases.append(("bomb_cell_without_bomb", s, r"board\[4\]\[6\]: shows a bomb that is not in the bomb list"))

    s = empty_state()
    s["flames"].append({"position": [3, 3], "life": 1})
    cases.append(("flame_on_non_flame_cell", s, r"flames\[0\]\.position: the board shows 0 at \(3, 3\), not flames"))

    s = empty_state()
    s["items"].append([[4, 4], EXTRA_BOMB])
    cases.append(("item_not_under_wood", s, r"items\[0\]: hidden item at \(4, 4\) is under 0, not wood or flames"))

    for value in (801, -1):
        s = empty_state()
        s["step_count"] = value
        cases.append((f"step_count_{value}", s, rf"step_count: {value} is not in 0\.\.800"))

    s = empty_state()
    s["weather"] = "sunny"
    cases.append(("unknown_field", s, r"unknown field 'weather'"))

    s = empty_state()
    s["agents"][0]["colour"] = "red"
    cases.append(("unknown_agent_field", s, r"agents\[0\]: unknown field 'colour'"))
    return cases


BAD_STATES = bad_states()


@pytest.mark.parametrize(("state", "message"), [c[1:] for c in BAD_STATES], ids=[c[0] for c in BAD_STATES])
def test_set_state_rejects(env4, state, message):
    before = env4.get_state(1)
    with pytest.raises(ValueError, match=message):
        env4.set_state(1, state)
    assert env4.get_state(1) == before  # a rejected state changes nothing


def test_bad_states_are_one_change_from_a_good_one(env4):
    """The base state of the cases above is accepted (so each rejection is due to its one defect)."""
    s = empty_state()
    s["board"][5][5] = WOOD
    s["items"].append([[5, 5], INCR_RANGE])
    s["board"][3][3] = FLAMES
    s["flames"].append({"position": [3, 3], "life": 1})
    env4.set_state(1, with_bomb(s, 1, 1))  # agent 0 standing on its bomb
    got = env4.get_state(1)
    assert got["bombs"][0]["position"] == [1, 1] and got["items"] == [[[5, 5], INCR_RANGE]]
    assert got["flames"] == [{"position": [3, 3], "life": 1}]


# -- get_state / set_state -----------------------------------------------------------


def test_state_round_trip_on_recorded_states(env4):
    """Every recorded scenario state and a KICK game's states survive set_state -> get_state
    (up to bomb uids, flame order and item order, which are not engine state)."""
    states = recorded_states(CONFORMANCE_DIR / "scenarios.jsonl.gz")
    states += recorded_states(CONFORMANCE_DIR / "transitions-KICK-00.jsonl.gz", limit=300)
    assert any(len(s["bombs"]) >= 2 and any(b["moving_direction"] for b in s["bombs"]) for s in states)
    assert any(len({tuple(f["position"]) for f in s["flames"]}) < len(s["flames"]) for s in states)
    for k, state in enumerate(states):
        env4.set_state(3, copy.deepcopy(state))
        got = env4.get_state(3)
        assert not state_differences(got, state), (k, state_differences(got, state))
        assert [b.get("uid", None) for b in got["bombs"]] == [None] * len(got["bombs"])
        # And get_state's own output loads back exactly.
        env4.set_state(0, got)
        assert env4.get_state(0) == got
    assert not env4.finished[3]


def test_set_state_does_not_touch_other_games(env4):
    others = [env4.get_state(g) for g in (0, 2, 3)]
    state = recorded_states(CONFORMANCE_DIR / "scenarios.jsonl.gz", limit=1)[0]
    env4.set_state(1, state)
    assert [env4.get_state(g) for g in (0, 2, 3)] == others
    assert canonical_state(env4.get_state(1)) == canonical_state(state)


# -- full observability --------------------------------------------------------------


def incr_range_state(blast: int) -> dict:
    """Agent 0 at (1, 1) with the given blast strength, an IncrRange power-up at (1, 2),
    and a bomb of agent 1 far away at (9, 5)."""
    s = empty_state(blast_strength=blast)
    s["board"][1][2] = INCR_RANGE
    s["board"][9][5] = BOMB
    s["bombs"].append({"position": [9, 5], "bomber_id": 1, "life": 6, "blast_strength": 3, "moving_direction": None})
    s["agents"][1]["ammo"] = 0
    return s


@pytest.mark.parametrize(("full", "before", "after"), [(False, 4, 4), (True, 4, 5), (True, 9, 10), (True, 10, 10)])
def test_incr_range_cap(full, before, after):
    """IncrRange is capped at 4 with partial observability (quirk Q10) and at 10 with full."""
    env = BatchedPommerman(1, full_observability=full, auto_reset=False)
    env.set_state(0, incr_range_state(before))
    env.step(np.array([[4, 0, 0, 0]]))
    agent = env.get_state(0)["agents"][0]
    assert agent["position"] == [1, 2]
    assert agent["blast_strength"] == after


def test_partial_observability_rejects_blast_above_its_cap():
    env = BatchedPommerman(1, auto_reset=False)
    with pytest.raises(ValueError, match=r"agents\[0\]\.blast_strength: 5 is not in 1\.\.4"):
        env.set_state(0, incr_range_state(5))


@pytest.mark.parametrize("full", [False, True])
def test_fog(full):
    env = BatchedPommerman(1, full_observability=full, auto_reset=False)
    env.set_state(0, incr_range_state(2))
    obs = env.observations
    board = np.array(env.get_state(0)["board"])
    for a, (r, c) in enumerate(STARTS):
        seen = np.asarray(obs.board[0, a])
        if full:
            assert (seen == board).all()
        else:
            rows, cols = np.indices((11, 11))
            visible = (abs(rows - r) <= 4) & (abs(cols - c) <= 4)
            assert (seen[visible] == board[visible]).all()
            assert (seen[~visible] == FOG).all() and (~visible).any()
    # The far bomb at (9, 5) is in agent 0's maps only without fog.
    assert obs.bomb_life[0, 0, 9, 5] == (6 if full else 0)
    assert obs.bomb_blast_strength[0, 0, 9, 5] == (3 if full else 0)
    assert obs.bomb_life[0, 1, 9, 5] == 6  # agent 1 at (9, 1) sees it either way


# -- memory --------------------------------------------------------------------------


def test_state_memory_of_1024_games():
    env = BatchedPommerman(1024)
    env.reset()
    fields = ("board", "items", "flames", "agents", "bombs", "num_bombs", "step_count", "finished", "mt", "mt_pos")
    state_bytes = sum(getattr(env, name).nbytes for name in fields)
    assert state_bytes < 10 * 2**20, state_bytes
    # Every array the env holds, observation buffers and any other state included.
    arrays = [v for v in vars(env).values() if isinstance(v, np.ndarray)]
    assert sum(a.nbytes for a in arrays) < 10 * 2**20


# -- observations ------------------------------------------------------------------


def expected_observation(state: dict, agent: int, full: bool) -> dict:
    """docs/PROTOCOL.md#observations applied to a conformance-format state, independently of the engine."""
    board = np.array(state["board"])
    r0, c0 = state["agents"][agent]["position"]
    rows, cols = np.indices((11, 11))
    visible = np.ones((11, 11), bool) if full else (abs(rows - r0) <= 4) & (abs(cols - c0) <= 4)
    maps = {k: np.zeros((11, 11), int) for k in OBS_MAPS}
    maps["board"] = np.where(visible, board, FOG)
    for b in state["bombs"]:
        r, c = b["position"]
        if visible[r, c]:
            maps["bomb_blast_strength"][r, c] = b["blast_strength"]
            maps["bomb_life"][r, c] = b["life"]
            maps["bomb_moving_direction"][r, c] = b["moving_direction"] or 0
    for f in state["flames"]:
        r, c = f["position"]
        if visible[r, c]:  # the youngest flame on a cell wins (quirk Q9)
            maps["flame_life"][r, c] = max(maps["flame_life"][r, c], f["life"] + 1)
    me = state["agents"][agent]
    return {
        **maps,
        "alive": [AGENT0 + a["agent_id"] for a in state["agents"] if a["is_alive"]],
        "position": tuple(me["position"]),
        "blast_strength": me["blast_strength"],
        "can_kick": me["can_kick"],
        "ammo": me["ammo"],
        "teammate": AGENT0 + (agent + 2) % 4,
        "enemies": [AGENT0 + a for a in range(4) if a % 2 != agent % 2] + [AGENT_DUMMY],
        "step_count": state["step_count"],
        "game_type": 2,
        "game_env": "pommerman.envs.v0:Pomme",
    }


@pytest.mark.parametrize("full", [False, True])
def test_observations_match_state(full):
    """observation_dict and the observation arrays agree with docs/PROTOCOL.md#observations applied to get_state,
    along random games (bombs, flames, deaths, auto-resets)."""
    B = 8
    env = BatchedPommerman(B, seed=21, full_observability=full)
    env.reset()
    actions = np.stack([random_actions(50 + j, 120) for j in range(B)], axis=1)
    seen_bombs = seen_flames = seen_dead = 0
    for t, a in enumerate(actions):
        if t % 3 == 0:
            for g in range(B):
                state = env.get_state(g)
                seen_bombs += len(state["bombs"])
                seen_flames += len(state["flames"])
                seen_dead += sum(not x["is_alive"] for x in state["agents"])
                for agent in range(4):
                    got = observation_dict(env, g, agent)
                    want = expected_observation(state, agent, full)
                    assert got.keys() == want.keys()
                    for key, value in want.items():
                        if key in OBS_MAPS:
                            assert np.array_equal(np.asarray(got[key]), value), (t, g, agent, key)
                            assert np.array_equal(np.asarray(getattr(env.observations, key)[g, agent]), value)
                        else:
                            assert got[key] == value, (t, g, agent, key)
                    obs = env.observations
                    assert tuple(int(v) for v in obs.position[g, agent]) == want["position"]
                    assert int(obs.ammo[g, agent]) == want["ammo"]
                    assert int(obs.blast_strength[g, agent]) == want["blast_strength"]
                    assert bool(obs.can_kick[g, agent]) == want["can_kick"]
                    assert bool(obs.alive[g, agent]) == state["agents"][agent]["is_alive"]
                    assert int(obs.step_count[g]) == want["step_count"]
        res = env.step(a)
        assert (res.result[~res.done] == RESULT_INCOMPLETE).all()
    assert seen_bombs and seen_flames and seen_dead  # the check saw more than empty boards


def test_stepped_observations_equal_a_full_recomputation():
    """The step kernel updates the maps in place; after every step (auto-resets included)
    they must equal the observations computed from scratch for the same state."""
    for full in (False, True):
        env = BatchedPommerman(64, seed=11, full_observability=full)
        env.reset()
        rng = np.random.default_rng(5)
        fresh = BatchedPommerman(64, seed=11, full_observability=full)
        for _ in range(120):
            env.step(rng.integers(0, 6, size=(64, 4)))
            for g in range(64):
                fresh.set_state(g, env.get_state(g))
            assert np.array_equal(env.observations.maps, fresh.observations.maps)
