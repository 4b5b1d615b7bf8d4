"""The heuristic agent (the reference SimpleAgent) against the reference's own decisions and games.

* the 10,408 recorded decisions (conformance README item 5): every deterministic
  one matched, random ones within the recorded support, and our frequencies
  homogeneous with the recorded ones;
* the recorded SSSS/SRSR/RSRS games replayed draw for draw from their seeds:
  our agents, drawing from the engine's per-game stream, pick the recorded
  action of every Simple seat at every step, and the games end as recorded;
* memory and batching: reset clears only the named slots, a game's actions do
  not depend on the rest of the batch, wrong batch sizes are refused;
* the checker's command line.
"""

from __future__ import annotations

import functools
import gzip
import heapq
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFORMANCE_DIR

from baselines.heuristic import T_PASS, HeuristicAgent, is_stuck, new_scratch
from baselines.heuristic_check import check_decisions, frequency_test, load_decisions, our_counts
from magnet.pommerman import BatchedPommerman, GameStreams
from magnet.pommerman.constants import NO_WINNER, RESULT_NAMES

REPO_ROOT = Path(__file__).resolve().parent.parent
DECISIONS = CONFORMANCE_DIR / "simple_agent_decisions.jsonl.gz"
GAMES = CONFORMANCE_DIR / "games.jsonl"
NUM_DECISIONS = 10_408
NUM_DETERMINISTIC = 5_998
SHOW = 10  # problems quoted in a failure message


@functools.cache
def decisions():
    return load_decisions([DECISIONS])


# -- recorded decisions ---------------------------------------------------------


def test_decisions_match_the_reference():
    """All 5,998 deterministic decisions give the recorded action; at most 0.5% of the
    4,410 random ones fall outside the recorded 64-sample support (the README's
    independent implementation had 5, each a 3-8% branch a 64-sample estimate misses)."""
    dec = decisions()
    assert len(dec) == NUM_DECISIONS
    assert int(dec.deterministic.sum()) == NUM_DETERMINISTIC
    result = check_decisions(dec)
    print(result.summary())
    assert result.det_total == NUM_DETERMINISTIC
    assert result.det_matched == result.det_total, result.summary()
    assert result.rnd_total == NUM_DECISIONS - NUM_DETERMINISTIC
    assert result.rnd_total - result.rnd_in_support <= 0.005 * result.rnd_total, result.summary()
    assert result.ok


def test_decision_samples_are_reproducible_and_independent_of_the_subset():
    """A decision's sample streams are keyed by its index in the file, not by its place in a subset."""
    dec = decisions()
    rows = np.flatnonzero(~dec.deterministic)[:50]
    all_counts, _ = our_counts(dec, 8)
    sub_counts, _ = our_counts(dec, 8, rows)
    np.testing.assert_array_equal(sub_counts, all_counts[rows])
    again, _ = our_counts(dec, 8, rows)
    np.testing.assert_array_equal(again, sub_counts)
    other, _ = our_counts(dec, 8, rows, salt=12345)
    assert (other != sub_counts).any()  # other streams, other samples


def test_random_decision_frequencies_match_the_reference():
    """Pearson chi-square test of homogeneity, per random decision a 2 x K table (our
    128 samples vs the reference's 64, over the K actions either side took), the
    statistics and degrees of freedom summed over the 4,410 decisions and compared with
    chi2(sum dof): we require p > 0.001. (Pearson, not G: with 64-sample rows most
    expected counts are tiny and G's mean drifts above its dof, which a sum over
    thousands of tables turns into a false rejection; our own samples against our own
    give p well inside (0.001, 1) with Pearson.) Also the mean L1 distance between the
    frequency vectors stays at noise level (the README: 0.156 for two 64-sample estimates;
    128 against 64 samples is a little less noisy)."""
    dec = decisions()
    f = frequency_test(dec, 128)
    print(f"chi-square {f.statistic:.1f} on {f.dof} dof, p = {f.p_value:.4g}, mean L1 {f.mean_l1:.3f}")
    assert f.decisions == NUM_DECISIONS - NUM_DETERMINISTIC
    assert (f.ours.sum(axis=1) == 128).all() and (f.theirs.sum(axis=1) == 64).all()
    assert f.p_value > 0.001, (f.statistic, f.dof, f.p_value)
    assert f.mean_l1 < 0.2


def reference_is_stuck(board: np.ndarray, me: tuple, start: tuple, strength: int, enemies: tuple) -> bool:
    """Rule A's dead-end test exactly as docs/PROTOCOL.md#heuristic words it: best-first by (Manhattan distance, cell),
    cells marked seen when popped, on the board copy with `me` marked as a bomb."""
    copy = board.copy()
    copy[me] = 3

    def passable(v: int) -> bool:
        return v not in enemies and (v == 0 or 6 <= v <= 8 or 10 <= v <= 13)

    heap, seen = [(0, start)], set()
    while heap:
        d, (r, c) = heapq.heappop(heap)
        seen.add((r, c))
        if r != start[0] and c != start[1]:
            return False
        if d > strength:
            return False
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if (nr, nc) in seen or not (0 <= nr < 11 and 0 <= nc < 11) or not passable(int(copy[nr, nc])):
                continue
            heapq.heappush(heap, (abs(nr - start[0]) + abs(nc - start[1]), (nr, nc)))
    return True


def test_dead_end_search_equals_the_specified_best_first_search():
    """`is_stuck` replaces the reference's priority-queue search by a plain BFS (the answer does not
    depend on the pop order); random boards, every start cell next to `me`, strengths 1-10."""
    rng = np.random.default_rng(7)
    values = np.array([0, 0, 0, 0, 1, 2, 3, 4, 6, 7, 8, 10, 11, 12, 13])
    scratch, small, flags = new_scratch()
    checked = stuck = 0
    for _ in range(3000):
        board = rng.choice(values, size=(11, 11)).astype(np.int8)
        me = (int(rng.integers(11)), int(rng.integers(11)))
        enemies = (11, 13, 9) if rng.random() < 0.5 else (10, 12, 9)
        board[me] = 10 if enemies[0] == 11 else 11
        for v in range(16):
            small[T_PASS + v] = v not in enemies and (v == 0 or 6 <= v <= 8 or 10 <= v <= 13)
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            start = (me[0] + dr, me[1] + dc)
            if not (0 <= start[0] < 11 and 0 <= start[1] < 11) or not small[T_PASS + board[start]]:
                continue
            strength = int(rng.integers(1, 11))
            want = reference_is_stuck(board, me, start, strength, enemies)
            got = is_stuck(
                start[0] * 11 + start[1], strength, me[0] * 11 + me[1], board.reshape(121), small, flags[1], scratch[2]
            )
            assert got == want, (board.tolist(), me, start, strength, enemies)
            checked += 1
            stuck += want
    assert checked > 3000 and 0.1 < stuck / checked < 0.9  # both answers well represented


# -- draw-for-draw replays -------------------------------------------------------------

_HEAD = re.compile(r'\{"game_id":"([^"]+)","seed":(-?\d+),"matchup":"([^"]+)","step":(\d+),')
_ACTIONS = re.compile(r'"actions":\[(\d),(\d),(\d),(\d)\]')


@functools.cache
def recorded_games(matchup: str) -> tuple[list[dict], list[np.ndarray]]:
    """games.jsonl's games of one matchup and, per game, its recorded actions int64[steps, 4].

    The lines are large (states and observations); only the head and the actions
    are needed, so they are found with two regular expressions, falling back to a
    full parse for a line written differently.
    """
    with GAMES.open() as fh:
        games = [g for g in (json.loads(t) for t in fh if t.strip()) if g["matchup"] == matchup]
    index = {g["game_id"]: i for i, g in enumerate(games)}
    actions: list[list[list[int]]] = [[] for _ in games]
    for name in sorted({g["file"] for g in games}):
        with gzip.open(CONFORMANCE_DIR / name, "rt") as fh:
            for text in fh:
                if not text.strip():
                    continue
                head, act = _HEAD.match(text), _ACTIONS.search(text)
                if head and act:
                    game_id, step, a = head.group(1), int(head.group(4)), [int(x) for x in act.groups()]
                else:
                    line = json.loads(text)
                    game_id, step, a = line["game_id"], line["step"], line["actions"]
                i = index[game_id]
                assert step == len(actions[i]), f"{game_id}: step {step} out of order"
                actions[i].append(a)
    for g, a in zip(games, actions, strict=True):
        assert len(a) == g["num_steps"], g["game_id"]
    return games, [np.array(a, dtype=np.int64) for a in actions]


def replay(matchup: str) -> tuple[list[dict], list[str]]:
    """Play the matchup's recorded games from their seeds with our agents on the Simple seats.

    Each step, seats 0..3 act one at a time (the reference's env.act order); Random
    seats take their recorded action (the reference drew them from numpy, not from
    the game's stream). Returns the games and the problems: per game, the first
    step where our action differs (the game is not compared after it), and any game
    that ends differently.
    """
    games, recorded = recorded_games(matchup)
    B = len(games)
    policies = games[0]["policies"]
    assert all(g["policies"] == policies for g in games)
    env = BatchedPommerman(B, seeds=[g["seed"] for g in games], auto_reset=False)
    obs = env.reset()
    # One agent object per Simple seat, as the reference had.
    agents = {s: HeuristicAgent(B) for s in range(4) if policies[s] == "simple"}
    num_steps = np.array([g["num_steps"] for g in games])
    diverged = np.zeros(B, dtype=bool)
    problems: list[str] = []
    ended: dict[int, tuple[int, int, int, list[int]]] = {}
    for t in range(int(num_steps.max())):
        running = ~env.finished
        want = np.array([r[t] if t < len(r) else np.zeros(4, np.int64) for r in recorded])
        actions = want.copy()
        for s in range(4):
            if s in agents:
                acting = (running & (obs.alive[:, s] != 0))[:, None]
                actions[:, s] = agents[s].act(obs, np.full((B, 1), s), acting, env.streams)[:, 0]
        for g in np.flatnonzero(running & ~diverged & (actions != want).any(axis=1)):
            seat = int(np.flatnonzero(actions[g] != want[g])[0])
            problems.append(
                f"{games[g]['game_id']} (seed {games[g]['seed']}) first diverges at step {t}, seat {seat}: "
                f"ours {actions[g].tolist()}, recorded {want[g].tolist()}"
            )
            diverged[g] = True
        res = env.step(actions)
        for g in np.flatnonzero(res.done):
            ended[int(g)] = (int(res.length[g]), int(res.result[g]), int(res.winner[g]), res.rewards[g].tolist())
        if env.finished.all():
            break
    for g, game in enumerate(games):
        if diverged[g]:
            continue
        if g not in ended:
            problems.append(f"{game['game_id']}: did not end (recorded {game['num_steps']} steps)")
            continue
        length, result, winner, rewards = ended[g]
        winners = None if winner == NO_WINNER else [winner, winner + 2]
        got = (length, RESULT_NAMES[result], winners, rewards)
        want_end = (game["num_steps"], game["result"], game["winners"], game["final_rewards"])
        if got != want_end:
            problems.append(f"{game['game_id']}: ended as {got}, recorded {want_end}")
    return games, problems


@pytest.mark.parametrize(("matchup", "num_games"), [("SSSS", 110), ("SRSR", 45), ("RSRS", 15)])
def test_reference_games_replay_draw_for_draw(matchup, num_games):
    """Every step of every recorded game of the matchup: our Simple seats' actions are the
    recorded ones (so every draw from the game's stream lines up with the reference's
    `random`), and the games end at the recorded step with the recorded result."""
    games, problems = replay(matchup)
    assert len(games) == num_games
    assert not problems, f"{len(problems)} problems:\n" + "\n".join(problems[:SHOW])


# -- memory, batching, bad input ----------------------------------------------------------


def play(env: BatchedPommerman, agent: HeuristicAgent, steps: int) -> list[np.ndarray]:
    """Up to `steps` steps of the batch with `agent` on every seat (seat by seat); the actions of each step."""
    obs = env.observations
    history = []
    B = env.num_games
    for _ in range(steps):
        if env.finished.all():
            break
        running = ~env.finished
        actions = np.zeros((B, 4), dtype=np.int64)
        for s in range(4):
            acting = (running & (obs.alive[:, s] != 0))[:, None]
            actions[:, s] = agent.act(obs, np.full((B, 1), s), acting, env.streams)[:, 0]
        history.append(actions)
        env.step(actions)
    return history


def copy_streams(streams: GameStreams) -> GameStreams:
    return GameStreams(streams.mt.copy(), streams.pos.copy())


def test_reset_clears_memory_of_the_named_slots_only():
    env = BatchedPommerman(6, seed=3, auto_reset=False)
    env.reset()
    agent = HeuristicAgent()
    play(env, agent, 100)
    assert (agent.nrecent > 0).sum() > 12 and (agent.prev_dir > 0).sum() > 12  # memory in use
    recent, nrecent, prev_dir = agent.recent.copy(), agent.nrecent.copy(), agent.prev_dir.copy()
    agent.reset(np.array([1, 4]))
    kept = np.array([0, 2, 3, 5])
    np.testing.assert_array_equal(agent.recent[kept], recent[kept])
    np.testing.assert_array_equal(agent.nrecent[kept], nrecent[kept])
    np.testing.assert_array_equal(agent.prev_dir[kept], prev_dir[kept])
    assert not agent.nrecent[[1, 4]].any() and not agent.prev_dir[[1, 4]].any()
    mask = np.zeros(6, dtype=bool)
    mask[2] = True
    agent.reset(mask)
    assert not agent.nrecent[2].any() and agent.nrecent[[0, 3, 5]].tolist() == nrecent[[0, 3, 5]].tolist()
    with pytest.raises(ValueError, match="out of range"):
        agent.reset([6])


def test_reset_agent_acts_like_a_fresh_one():
    """After reset, a slot's decisions equal those of a new agent from the same position and stream."""
    env = BatchedPommerman(8, seed=5, auto_reset=False)
    env.reset()
    used = HeuristicAgent()
    play(env, used, 25)
    used.reset(np.arange(8))
    fresh = HeuristicAgent(8)
    B = env.num_games
    running = ~env.finished
    for s in range(4):
        acting = (running & (env.observations.alive[:, s] != 0))[:, None]
        a = copy_streams(env.streams)
        b = copy_streams(env.streams)
        seats = np.full((B, 1), s)
        np.testing.assert_array_equal(
            used.act(env.observations, seats, acting, a), fresh.act(env.observations, seats, acting, b)
        )
        np.testing.assert_array_equal(a.pos, b.pos)


def test_game_does_not_depend_on_its_batch():
    """One game alone, and at slot 5 of 16 among other games: identical actions at every step."""
    seed = 424242
    alone = BatchedPommerman(1, seeds=[seed], auto_reset=False)
    alone.reset()
    solo = play(alone, HeuristicAgent(), 800)
    seeds = [1000 + i for i in range(16)]
    seeds[5] = seed
    batch = BatchedPommerman(16, seeds=seeds, auto_reset=False)
    batch.reset()
    many = play(batch, HeuristicAgent(), 800)
    assert alone.finished.all() and len(solo) > 10
    for t, actions in enumerate(solo):
        np.testing.assert_array_equal(many[t][5], actions[0], err_msg=f"step {t}")
    np.testing.assert_array_equal(batch.mt[5], alone.mt[0])
    assert batch.mt_pos[5] == alone.mt_pos[0]


def test_non_acting_seats_get_stop_and_draw_nothing():
    env = BatchedPommerman(4, seed=9)
    obs = env.reset()
    agent = HeuristicAgent()
    before = copy_streams(env.streams)
    out = agent.act(obs, np.tile(np.arange(4), (4, 1)), np.zeros((4, 4), dtype=bool), env.streams)
    assert out.shape == (4, 4) and out.dtype == np.int64 and not out.any()
    np.testing.assert_array_equal(env.streams.pos, before.pos)
    np.testing.assert_array_equal(env.streams.mt, before.mt)
    # Only game 2 acts: only its stream moves.
    acting = np.zeros((4, 1), dtype=bool)
    acting[2] = True
    for _ in range(5):
        agent.act(obs, np.zeros((4, 1), dtype=np.int64), acting, env.streams)
    moved = (env.streams.pos != before.pos) | (env.streams.mt != before.mt).any(axis=1)
    assert moved.tolist() == [False, False, True, False]


def test_full_observability_games_play_out():
    """PommeTeam-v0 settings (no fog, blast strength up to 10): whole games, valid actions only."""
    env = BatchedPommerman(16, seed=11, full_observability=True, auto_reset=False)
    env.reset()
    history = play(env, HeuristicAgent(), 800)
    assert env.finished.all()
    actions = np.stack(history)
    assert actions.min() >= 0 and actions.max() <= 5 and (actions == 5).any()


def test_batch_size_must_match_the_memory():
    """Memory is per game slot: acting on a batch of another size is refused (resize starts over)."""
    env4 = BatchedPommerman(4, seed=1)
    env8 = BatchedPommerman(8, seed=1)
    obs4, obs8 = env4.reset(), env8.reset()
    seats4, seats8 = np.zeros((4, 1), dtype=np.int64), np.zeros((8, 1), dtype=np.int64)
    sized = HeuristicAgent(8)
    with pytest.raises(ValueError, match="sized for 8 games but the batch has 4"):
        sized.act(obs4, seats4, np.ones((4, 1), dtype=bool), env4.streams)
    lazy = HeuristicAgent()
    lazy.act(obs4, seats4, np.ones((4, 1), dtype=bool), env4.streams)
    assert lazy.num_games == 4
    with pytest.raises(ValueError, match="sized for 4 games but the batch has 8"):
        lazy.act(obs8, seats8, np.ones((8, 1), dtype=bool), env8.streams)
    lazy.resize(8)
    assert lazy.act(obs8, seats8, np.ones((8, 1), dtype=bool), env8.streams).shape == (8, 1)
    with pytest.raises(ValueError, match="shape"):
        lazy.act(obs8, seats8, np.ones((8, 2), dtype=bool), env8.streams)
    with pytest.raises(ValueError, match="0..3"):
        lazy.act(obs8, seats8 + 4, np.ones((8, 1), dtype=bool), env8.streams)
    with pytest.raises(ValueError, match="streams"):
        lazy.act(obs8, seats8, np.ones((8, 1), dtype=bool), env4.streams)
    with pytest.raises(ValueError, match="at least 1"):
        HeuristicAgent(0)


def test_agent_interface():
    agent = HeuristicAgent()
    assert agent.uses_game_stream is True
    assert agent.description == "the reference SimpleAgent (default Pommerman AI), exact re-implementation"


# -- command line ----------------------------------------------------------------------------


def run_cli(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "baselines.heuristic_check", *map(str, args)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_cli_checks_plain_and_gzipped_files(tmp_path):
    with gzip.open(DECISIONS, "rt") as fh:
        lines = [next(fh) for _ in range(300)]
    plain = tmp_path / "some.jsonl"
    plain.write_text("".join(lines))
    det = [json.loads(t) for t in lines]
    n_det = sum(max(d["action_counts"]) == d["samples"] for d in det)
    proc = run_cli(plain)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"deterministic: matched {n_det} of {n_det}" in proc.stdout
    assert re.search(rf"random: in support \d+ of {300 - n_det}\n", proc.stdout), proc.stdout

    # Move a deterministic decision's counts to an action the agent does not take: exit 1, reported.
    i = next(k for k, d in enumerate(det) if max(d["action_counts"]) == d["samples"])
    wrong = dict(det[i])
    a = int(np.argmax(wrong["action_counts"]))
    wrong["action_counts"] = [wrong["samples"] if k == (a + 1) % 6 else 0 for k in range(6)]
    bad = tmp_path / "bad.jsonl.gz"
    with gzip.open(bad, "wt") as fh:
        fh.write("".join(lines[:i]) + json.dumps(wrong) + "\n" + "".join(lines[i + 1 :]))
    proc = run_cli(bad)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert f"deterministic: matched {n_det - 1} of {n_det}" in proc.stdout
    assert f"deterministic mismatch ('{wrong['game_id']}', {wrong['step']}, {wrong['agent_id']})" in proc.stdout
