"""The action filter on hand-built positions, against the engine's own outcome, and in real games."""

from __future__ import annotations

import numpy as np
import pytest

from magnet.agents import make
from magnet.agents.action_filter import FilteredAgent, mask_logits, replace_unsafe, safe_actions
from magnet.harness.play import SEATS, play_games
from magnet.harness.training import evaluate_agent, evaluation_games
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import (
    A_ALIVE,
    A_COL,
    A_KICK,
    A_ROW,
    AGENT0,
    BOMB,
    DOWN,
    FLAMES,
    LAY_BOMB,
    LEFT,
    RIGHT,
    RIGID,
    STOP,
    UP,
    WOOD,
)
from magnet.stats import two_proportions

CODES = {".": 0, "#": RIGID, "w": WOOD, "b": BOMB, "f": FLAMES}
OPEN = ["." * 11] * 11


def position(rows, bombs=(), flames=(), **me) -> BatchedPommerman:
    """A one-game batch in the state drawn by `rows` ('.' passage, '#' rigid, 'w' wood, 'b' bomb, 'f' flames,
    '0'-'3' agents); bombs are (row, col, life, strength) laid by agent 0, flames (row, col, life); `me`
    overrides agent 0's fields (ammo, blast_strength, can_kick)."""
    board, agents = [], {}
    for r, line in enumerate(rows):
        board.append([])
        for c, ch in enumerate(line):
            if ch.isdigit():
                agents[int(ch)] = (r, c)
                board[r].append(AGENT0 + int(ch))
            else:
                board[r].append(CODES[ch])
    state = {
        "step_count": 100,
        "board": board,
        "agents": [
            {
                "agent_id": i,
                "position": list(agents[i]),
                "is_alive": True,
                "ammo": 1,
                "blast_strength": 2,
                "can_kick": False,
            }
            | (me if i == 0 else {})
            for i in range(4)
        ],  # fmt: skip
        "bombs": [
            {"position": [r, c], "bomber_id": 0, "life": life, "blast_strength": s, "moving_direction": None}
            for r, c, life, s in bombs
        ],  # fmt: skip
        "flames": [{"position": [r, c], "life": life} for r, c, life in flames],
        "items": [],
    }
    env = BatchedPommerman(1, auto_reset=False)
    env.set_state(0, state)
    return env


def safe0(env: BatchedPommerman) -> np.ndarray:
    """Agent 0's safe actions (bool[6])."""
    return safe_actions(env.observations, np.zeros((env.num_games, 1), dtype=np.int64))[0, 0]


class EngineSearch:
    """Whether the engine lets agent `agent` of a game survive `horizon` steps after a first action, trying every
    later move while the others stand still (the filter's assumption): one breadth-first search over the
    engine's own states, merging states with the agent on the same cell with the same kick."""

    def __init__(self, capacity: int = 5 * 2 * 121) -> None:
        self.a = BatchedPommerman(capacity, auto_reset=False)
        self.b = BatchedPommerman(capacity, auto_reset=False)

    def survives(self, src: BatchedPommerman, g: int, agent: int, first: int, horizon: int = 13) -> bool | None:
        """True / False; None where the game ended with the agent alive (no verdict)."""
        n, actions = 1, [first]
        self.a.copy_games(src, [g], [0])
        for _ in range(horizon):
            m = n * len(actions)
            self.b.copy_games(self.a, np.repeat(np.arange(n), len(actions)), np.arange(m))
            act = np.zeros((self.b.num_games, 4), dtype=np.int64)
            act[:m, agent] = np.tile(actions, n)
            res = self.b.step(act, games=np.arange(m))
            alive = self.b.agents[:m, agent, A_ALIVE] == 1
            if (alive & res.done[:m]).any():
                return None
            keys = {}
            for i in np.flatnonzero(alive):
                row = self.b.agents[i, agent]
                keys.setdefault((int(row[A_ROW]), int(row[A_COL]), int(row[A_KICK])), int(i))
            if not keys:
                return False
            n = len(keys)
            self.a.copy_games(self.b, list(keys.values()), np.arange(n))
            actions = [STOP, UP, DOWN, LEFT, RIGHT]
        return True


@pytest.fixture(scope="module")
def search() -> EngineSearch:
    return EngineSearch()


def check_with_engine(env: BatchedPommerman, safe: np.ndarray, search: EngineSearch) -> None:
    """Every removed action kills agent 0 in the engine; every kept one is survivable there."""
    for a in range(6):
        assert search.survives(env, 0, 0, a) == bool(safe[a]), f"action {a}"


def test_stop_beside_a_bomb_about_to_explode_is_removed(search):
    """(a) A bomb of life 1 next to the agent covers its cell: Stop, Bomb and the blocked move into the bomb
    are removed, the moves out of the blast kept."""
    env = position(["1" + "." * 9 + "3", *OPEN[1:5], "....." + "0b....", *OPEN[6:10], "2" + "." * 10],
                   bombs=[(5, 6, 1, 2)])  # fmt: skip
    safe = safe0(env)
    assert safe.tolist() == [False, True, True, True, False, False]
    check_with_engine(env, safe, search)


def test_moves_into_burning_flames_are_removed(search):
    """(b) A flame that still burns next step kills; one that dies at the start of the step does not."""
    env = position(["1" + "." * 9 + "3", *OPEN[1:5], "....f0.....", *OPEN[6:10], "2" + "." * 10],
                   flames=[(5, 4, 2)])  # fmt: skip
    assert safe0(env)[LEFT] == False  # noqa: E712
    check_with_engine(env, safe0(env), search)
    env = position(["1" + "." * 9 + "3", *OPEN[1:4], ".....f.....", ".....0.....", *OPEN[6:10], "2" + "." * 10],
                   flames=[(4, 5, 0)])  # fmt: skip
    assert safe0(env).all()
    check_with_engine(env, safe0(env), search)


def test_bomb_in_a_dead_end_is_removed_and_kept_in_the_open(search):
    """(c) In a corridor shorter than the blast, laying a bomb is certain death; in the open it is not."""
    corridor = [
        "1.........3",
        "...........",
        "...........",
        "...#####...",
        "..##...0#..",
        "...#####...",
        *OPEN[6:10],
        "2..........",
    ]
    env = position(corridor, blast_strength=4)
    safe = safe0(env)
    assert not safe[LAY_BOMB] and safe[:5].all()
    check_with_engine(env, safe, search)
    env = position(corridor, blast_strength=2)  # reach 1: two steps down the corridor is out of it
    assert safe0(env).all()
    check_with_engine(env, safe0(env), search)
    env = position(["1" + "." * 9 + "3", *OPEN[1:5], ".....0.....", *OPEN[6:10], "2" + "." * 10], blast_strength=4)
    assert safe0(env).all()


def test_never_removes_every_action():
    """(d) Walled in on its bomb: every action dies, so the filter removes none."""
    env = position(["1" + "." * 9 + "3", *OPEN[1:4], ".....#.....", "....#0#....", ".....#.....", *OPEN[7:10],
                    "2" + "." * 10], bombs=[(5, 5, 3, 2)])  # fmt: skip
    assert safe0(env).all()
    assert EngineSearch().survives(env, 0, 0, STOP) is False


def test_chain_explosion(search):
    """(e) A long-lived bomb in the blast of one about to explode goes off with it: standing in the long-lived
    bomb's blast is certain death now, though its own timer says 9."""
    rows = ["1" + "." * 9 + "3", *OPEN[1:5], ".....0bb...", *OPEN[6:10], "2" + "." * 10]
    env = position(rows, bombs=[(5, 6, 9, 2), (5, 7, 1, 2)])
    safe = safe0(env)
    assert not safe[STOP] and safe[UP] and safe[DOWN] and safe[LEFT]
    check_with_engine(env, safe, search)
    env = position(rows, bombs=[(5, 6, 9, 2), (5, 7, 5, 2)])  # no bomb about to explode: all safe now
    assert safe0(env).all()


def test_kicks_are_taken_optimistically_and_moving_bombs_distrusted(search):
    """An agent that can kick may move a bomb away: a move into a bomb counts as survivable (here the engine
    kills it: the kicked bomb explodes next to it), the rest is judged as usual. With a moving bomb in view only
    moves into burning flames are removed."""
    rows = ["1" + "." * 9 + "3", *OPEN[1:5], "....f0b....", *OPEN[6:10], "2" + "." * 10]
    env = position(rows, bombs=[(5, 6, 1, 2)], flames=[(5, 4, 1)], can_kick=True)
    assert safe0(env).tolist() == [False, True, True, False, True, False]
    assert search.survives(env, 0, 0, RIGHT) is False
    state = env.get_state(0)
    state["bombs"][0]["moving_direction"] = UP
    env.set_state(0, state)
    assert safe0(env).tolist() == [True, True, True, False, True, True]


def test_removed_actions_are_deaths_in_real_games(search):
    """On positions of real games (random players, who bomb a lot), every action the filter removes kills the
    agent in the engine whatever it does next while the others stand still."""
    env = BatchedPommerman(16, seed=7, auto_reset=False)
    env.reset()
    rng = np.random.default_rng(0)
    seats = np.tile(np.arange(4), (16, 1))
    checked = undecided = 0
    for _ in range(60):
        safe = safe_actions(env.observations, seats)
        alive = env.observations.alive == 1
        for g, s, a in zip(*np.nonzero(~safe & alive[:, :, None] & ~env.finished[:, None, None]), strict=True):
            if checked >= 40:
                break
            verdict = search.survives(env, int(g), int(s), int(a))
            undecided += verdict is None
            assert verdict is not True, f"game {g}, agent {s}, action {a}: survivable\n{env.get_state(int(g))}"
            checked += verdict is False
        if env.finished.all():
            break
        env.step(rng.integers(0, 6, size=(16, 4)))
    assert checked >= 20, (checked, undecided)


def test_wrapper_replaces_in_the_fixed_order_and_masks_logits():
    safe = np.array([[[False, False, True, True, False, True]]])
    assert replace_unsafe(np.array([[0]]), safe).tolist() == [[DOWN]]
    assert replace_unsafe(np.array([[5]]), safe).tolist() == [[LAY_BOMB]]
    masked = mask_logits(np.zeros((1, 1, 6)), safe)
    assert np.isneginf(masked[~safe]).all() and (masked[safe] == 0).all()
    torch = pytest.importorskip("torch")
    t = mask_logits(torch.zeros(1, 1, 6), safe)
    assert torch.isinf(t[0, 0, :2]).all() and torch.softmax(t, -1)[0, 0, 2].item() == pytest.approx(1 / 3)
    agent = make("filtered", agent="random")
    assert isinstance(agent, FilteredAgent) and agent.uses_game_stream


def test_filter_keeps_random_team_alive_in_escape():
    """(f) On the 400 escape games, the random team with the filter keeps both agents alive far more often."""
    plain = evaluate_agent(make("random"), make("static"), 400, task="escape")
    wrapped = evaluate_agent(make("filtered", agent="random"), make("static"), 400, task="escape")
    print("both alive: random", plain["both_alive"], "filtered", wrapped["both_alive"], "of 400")
    assert wrapped["both_alive_ci"][0] > plain["both_alive_ci"][1]


def test_filter_cuts_deaths_by_own_bomb():
    """(g) Against the heuristic team on the 200 evaluation games, the filtered heuristic loses an agent to its
    own bomb in fewer games (games as trials, two-proportion z-test)."""
    n = 200
    games = {}
    for name, agent in (("plain", make("heuristic")), ("filtered", make("filtered", agent="heuristic"))):
        records = play_games(agent, make("heuristic"), evaluation_games(0, n), batch_size=50)
        games[name] = sum(any(r[f"own_bomb_death_{s}"] for s in SEATS[r["seats_a"]]) for r in records)
    print("games with an own-bomb death of", n, ":", games)
    test = two_proportions(games["filtered"], n, games["plain"], n)
    assert test["difference"] < 0 and test["p"] < 0.01


def test_chosen_seats_get_the_whole_batch_answer():
    """The filter asked for some games' seats only (a learner's acting seats) answers as for the whole batch, on
    positions of real games with bombs and flames about; a row outside the batch is refused by name."""
    env = BatchedPommerman(16, seed=3, auto_reset=False)
    env.reset()
    rng = np.random.default_rng(1)
    seats = np.tile(np.arange(4), (16, 1))
    compared = 0
    for _ in range(40):
        whole = safe_actions(env.observations, seats)
        g, s = np.nonzero(rng.random((16, 4)) < 0.5)
        np.testing.assert_array_equal(safe_actions(env.observations, s[:, None], games=g)[:, 0], whole[g, s])
        compared += int((~whole[g, s]).any(-1).sum())  # seats where the filter removes something
        env.step(rng.integers(0, 6, size=(16, 4)))
    assert compared >= 20, compared
    with pytest.raises(ValueError, match="games must be int"):
        safe_actions(env.observations, np.zeros((1, 1), np.int64), games=np.array([16]))
