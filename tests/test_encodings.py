"""The observation encodings against a literal per-agent reading of docs/PROTOCOL.md#encodings."""

from __future__ import annotations

import numpy as np
import pytest

from magnet.agents.encodings import encode_e4, encode_flat, encode_magnet
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.conformance import observation_dict

F = np.float32
N_GAMES = 12
ALL_SEATS = np.tile(np.arange(4), (N_GAMES, 1))


def _states(n_steps: int, seed: int):
    """(env, previous actions int[B, 4]) after `n_steps` random steps of N_GAMES games."""
    env = BatchedPommerman(N_GAMES, seed=seed)
    env.reset()
    rng = np.random.default_rng(seed)
    prev = np.full((N_GAMES, 4), -1, dtype=np.int64)
    for _ in range(n_steps):
        prev = rng.integers(0, 6, size=(N_GAMES, 4))
        env.step(prev)
    return env, prev


@pytest.fixture(scope="module", params=[(0, 1), (3, 2), (25, 3), (60, 4), (150, 5)])
def state(request):
    return _states(*request.param)


# -- the literal reference, one agent at a time, straight from docs/PROTOCOL.md#encodings ---


def _rel(code: int, o: dict, agent: int) -> int:
    if code == 10 + agent:
        return 10
    if code == o["teammate"]:
        return 11
    if code in o["enemies"][:2]:
        return 12
    return code


def ref_magnet(o: dict, agent: int, prev: int) -> np.ndarray:
    x = np.zeros((25, 11, 11), F)
    for r in range(11):
        for c in range(11):
            b = int(o["board"][r, c])
            if b <= 8:
                x[b, r, c] = 1
            if b == o["teammate"]:
                x[10, r, c] = 1
            if b in o["enemies"][:2]:
                x[11, r, c] = 1
            x[12, r, c] = min(F(o["bomb_blast_strength"][r, c]) / F(10), F(1))
            x[13, r, c] = F(o["bomb_life"][r, c]) / F(10)
            x[14, r, c] = F(o["bomb_moving_direction"][r, c]) / F(4)
            x[15, r, c] = F(o["flame_life"][r, c]) / F(3)
            x[16, r, c] = min(F(o["ammo"]) / F(10), F(1))
            x[17, r, c] = min(F(o["blast_strength"]) / F(10), F(1))
            x[18, r, c] = F(o["can_kick"])
            if prev >= 0:
                x[19 + prev, r, c] = 1
    x[9][o["position"]] = 1
    return x


def ref_e4(o: dict, agent: int, prev: int) -> tuple[np.ndarray, np.ndarray]:
    x = np.zeros((4, 11, 11), F)
    for r in range(11):
        for c in range(11):
            x[0, r, c] = F(_rel(int(o["board"][r, c]), o, agent)) / F(12)
            x[1, r, c] = min(F(o["bomb_blast_strength"][r, c]) / F(10), F(1))
            x[2, r, c] = F(o["bomb_life"][r, c]) / F(10)
    x[3][o["position"]] = 1
    a = np.zeros(6, F)
    if prev >= 0:
        a[prev] = 1
    return x, a


def ref_flat(o: dict, agent: int) -> np.ndarray:
    v: list[F] = []
    v += [F(_rel(int(b), o, agent)) / F(12) for b in o["board"].flat]
    v += [F(b) / F(10) for b in o["bomb_blast_strength"].flat]
    v += [F(b) / F(10) for b in o["bomb_life"].flat]
    v += [F(p) / F(10) for p in o["position"]]
    v += [F(o["ammo"]) / F(10), F(o["blast_strength"]) / F(10), F(o["can_kick"])]
    v += [F(o["teammate"]) / F(13)]
    v += [F(e) / F(13) for e in o["enemies"]]
    return np.array(v, dtype=F)


# -- tests --------------------------------------------------------------------------------


def test_shapes_and_dtypes(state):
    env, prev = state
    obs = env.observations
    seats = np.array([[0, 2]] * N_GAMES)
    m = encode_magnet(obs, seats, prev[:, [0, 2]])
    e4, a = encode_e4(obs, seats, prev[:, [0, 2]])
    flat = encode_flat(obs, seats)
    assert m.shape == (N_GAMES, 2, 25, 11, 11) and m.dtype == np.float32
    assert e4.shape == (N_GAMES, 2, 4, 11, 11) and e4.dtype == np.float32
    assert a.shape == (N_GAMES, 2, 6) and a.dtype == np.float32
    assert flat.shape == (N_GAMES, 2, 372) and flat.dtype == np.float32
    for x in (m, e4, a, flat):
        assert x.min() >= 0 and x.max() <= 1


def test_match_literal_reference(state):
    env, prev = state
    obs = env.observations
    rng = np.random.default_rng(7)
    seats = np.concatenate([ALL_SEATS, rng.integers(0, 4, size=(N_GAMES, 2))], axis=1)  # all seats, plus repeats
    prev_k = np.take_along_axis(prev, seats, axis=1)
    m = encode_magnet(obs, seats, prev_k)
    e4, a = encode_e4(obs, seats, prev_k)
    flat = encode_flat(obs, seats)
    for g in range(N_GAMES):
        for j, s in enumerate(seats[g]):
            o = observation_dict(env, g, int(s))
            np.testing.assert_array_equal(m[g, j], ref_magnet(o, int(s), int(prev_k[g, j])))
            want_x, want_a = ref_e4(o, int(s), int(prev_k[g, j]))
            np.testing.assert_array_equal(e4[g, j], want_x)
            np.testing.assert_array_equal(a[g, j], want_a)
            np.testing.assert_array_equal(flat[g, j], ref_flat(o, int(s)))


def test_flat_layout(state):
    env, _ = state
    obs = env.observations
    flat = encode_flat(obs, ALL_SEATS)
    for s in range(4):
        v = flat[:, s]
        rel = np.rint(v[:, :121] * 12).astype(int).reshape(-1, 11, 11)
        assert ((rel == 10).sum(axis=(1, 2)) == obs.alive[:, s]).all()  # self drawn only while alive
        assert not ((rel == 13).any())  # no absolute agent codes left
        np.testing.assert_array_equal(v[:, 121:242], obs.bomb_blast_strength[:, s].reshape(-1, 121) / F(10))
        np.testing.assert_array_equal(v[:, 242:363], obs.bomb_life[:, s].reshape(-1, 121) / F(10))
        np.testing.assert_array_equal(v[:, 363:365], obs.position[:, s] / F(10))
        enemies = sorted(10 + a for a in range(4) if a % 2 != s % 2) + [9]
        np.testing.assert_array_equal(v[:, 368], F(10 + (s + 2) % 4) / F(13))
        np.testing.assert_array_equal(v[:, 369:372], np.tile(np.array(enemies, F) / F(13), (N_GAMES, 1)))


def test_flat_relative_codes_fixed():
    # seat 1 (code 11) sees itself as 10, agent 3 (code 13) as its teammate 11, agents 0 and 2 as 12.
    env, _ = _states(0, 9)
    obs = env.observations
    flat = encode_flat(obs, np.ones((N_GAMES, 1), int))
    board = obs.board[:, 1].reshape(N_GAMES, -1)
    rel = np.rint(flat[:, 0, :121] * 12).astype(int)
    want = np.select([board == 11, board == 13, (board == 10) | (board == 12)], [10, 11, 12], board)
    np.testing.assert_array_equal(rel, want)


def test_magnet_position_and_action_planes(state):
    env, prev = state
    obs = env.observations
    m = encode_magnet(obs, ALL_SEATS, np.full((N_GAMES, 4), -1))
    assert (m[:, :, 9].sum(axis=(2, 3)) == 1).all()
    pos = obs.position.astype(int)
    g, s = np.meshgrid(np.arange(N_GAMES), np.arange(4), indexing="ij")
    assert (m[g, s, 9, pos[..., 0], pos[..., 1]] == 1).all()
    assert not m[:, :, 19:25].any()
    _, a = encode_e4(obs, ALL_SEATS, np.full((N_GAMES, 4), -1))
    assert not a.any()
    m = encode_magnet(obs, ALL_SEATS, prev)
    if prev.min() >= 0:
        assert (m[:, :, 19:25].sum(axis=2) == 1).all()
        np.testing.assert_array_equal(m[:, :, 19:25, 0, 0].argmax(axis=2), prev)


def test_magnet_agent_planes_at_start():
    env, _ = _states(0, 11)
    obs = env.observations
    m = encode_magnet(obs, ALL_SEATS, np.full((N_GAMES, 4), -1))
    for s in range(4):
        mate = 10 + (s + 2) % 4
        np.testing.assert_array_equal(m[:, s, 10], (obs.board[:, s] == mate).astype(F))
        enemy = np.isin(obs.board[:, s], [10 + a for a in range(4) if a % 2 != s % 2])
        np.testing.assert_array_equal(m[:, s, 11], enemy.astype(F))
        assert (m[:, s, 0:9].sum(axis=1) + (obs.board[:, s] >= 9)).max() == 1  # one-hot or agent cell


def test_match_literal_reference_with_kicked_bombs():
    """Recorded kick games: rolling bombs, so the direction plane is not all zeros."""
    from conftest import CONFORMANCE_DIR

    from magnet.pommerman.conformance import iter_lines

    lines = [ln for ln in iter_lines(CONFORMANCE_DIR / "transitions-KICK2-00.jsonl.gz")
             if any(b["moving_direction"] for b in ln["state_before"]["bombs"])][:N_GAMES]  # fmt: skip
    assert len(lines) == N_GAMES
    env = BatchedPommerman(N_GAMES, seed=0, auto_reset=False)
    for g, line in enumerate(lines):
        env.set_state(g, line["state_before"])
    prev = np.array([line["actions"] for line in lines])
    m = encode_magnet(env.observations, ALL_SEATS, prev)
    assert m[:, :, 14].any()
    for g in range(N_GAMES):
        for s in range(4):
            o = observation_dict(env, g, s)
            np.testing.assert_array_equal(m[g, s], ref_magnet(o, s, int(prev[g, s])))


def test_flat_of_chosen_rows_is_those_rows_of_the_whole_batch(state):
    """A learner encodes only its acting seats (`games`): the same bytes as the whole batch's at those seats."""
    env, _ = state
    obs = env.observations
    rng = np.random.default_rng(3)
    games = np.sort(rng.integers(0, N_GAMES, size=9))  # repeats and skipped games, as acting seats give
    seats = rng.integers(0, 4, size=(9, 1))
    whole = encode_flat(obs, ALL_SEATS)
    np.testing.assert_array_equal(encode_flat(obs, seats, games), whole[games[:, None], seats])
    with pytest.raises(ValueError, match="one row of the batch per row of seats"):
        encode_flat(obs, seats, games[:5])
