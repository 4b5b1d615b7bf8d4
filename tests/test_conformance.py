"""The engine against the transitions recorded from the reference implementation.

Data: tests/data/conformance/ (the reference's recorded data; see its README,
"How tests should use it"). Three kinds of checks:

* every line of every transitions file and of the scenarios, replayed one by
  one with `conformance.check_lines` (state, rewards, done, info and all four
  observations), one test per file so pytest-xdist spreads them;
* the 290 recorded games replayed whole from their seeds in one batch: the
  reference seed deals the recorded step-0 board and hidden items (this is the
  one place the seed -> reference board property is tested; test_board.py
  tests the structure and distributions), and the recorded actions then
  reproduce every recorded state, the final rewards and the result;
* the `python -m magnet.pommerman.conformance` command line, as a subprocess.
"""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFORMANCE_DIR, state_differences

from magnet.pommerman import BatchedPommerman
from magnet.pommerman.conformance import check_lines, conformance_files, iter_lines
from magnet.pommerman.constants import NO_WINNER, RESULT_NAMES, RESULT_TIE, RESULT_WIN

REPO_ROOT = Path(__file__).resolve().parent.parent
TRANSITION_FILES = sorted(CONFORMANCE_DIR.glob("transitions-*.jsonl.gz"))
SCENARIOS = CONFORMANCE_DIR / "scenarios.jsonl.gz"
GAMES = CONFORMANCE_DIR / "games.jsonl"

# Totals stated in the data's README.
NUM_TRANSITION_FILES = 31
NUM_TRANSITIONS = 46_260
NUM_SCENARIO_LINES = 90
NUM_GAMES = 290

SHOW = 10  # mismatches quoted in a failure message


def count_lines(path: Path) -> int:
    """Non-blank lines of a (gzipped) JSON Lines file, counted without parsing."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as fh:
        return sum(1 for text in fh if text.strip())


def read_games() -> list[dict]:
    with GAMES.open() as fh:
        return [json.loads(text) for text in fh if text.strip()]


# -- data inventory -----------------------------------------------------------


def test_conformance_data_is_complete():
    """The vendored copy holds every file the README lists, with its totals."""
    assert len(TRANSITION_FILES) == NUM_TRANSITION_FILES, [p.name for p in TRANSITION_FILES]
    for name in ("README.md", "check_schema.py", "games.jsonl", "simple_agent_decisions.jsonl.gz"):
        assert (CONFORMANCE_DIR / name).is_file(), name
    games = read_games()
    assert len(games) == NUM_GAMES
    assert len({g["game_id"] for g in games}) == NUM_GAMES
    assert {g["file"] for g in games} == {p.name for p in TRANSITION_FILES}
    assert sum(g["num_steps"] for g in games) == NUM_TRANSITIONS
    assert count_lines(SCENARIOS) == NUM_SCENARIO_LINES
    # The folder expansion of the CLI finds exactly these files.
    assert conformance_files([CONFORMANCE_DIR]) == TRANSITION_FILES + [SCENARIOS]


# -- whole games from their seeds ---------------------------------------------------


def read_transitions_without_observations(path: Path):
    """The lines of a transitions file without their (bulky) observation fields.

    The replay below needs states, actions and outcomes only; the observations
    make up ~75% of every line and are checked by test_file_conforms. The
    recorder writes `obs_before` (and `obs_after`) after every other key, so
    the text before `,"obs_before":` closed with `}` is the rest of the object;
    a line that does not parse that way is parsed whole.
    """
    needed = ("game_id", "step", "state_before", "actions", "state_after", "rewards", "done", "info")
    with gzip.open(path, "rt") as fh:
        for text in fh:
            if not text.strip():
                continue
            cut = text.find(',"obs_before":')
            line = None
            if cut > 0:
                try:
                    line = json.loads(text[:cut] + "}")
                except json.JSONDecodeError:
                    line = None
            if line is None or any(k not in line for k in needed):
                line = json.loads(text)
            yield line


def test_state_differences_sees_engine_state_only():
    """The comparison used by the replay: blind to bomb uids, flame order and item order,
    but it reports a changed board cell, agent field, bomb order or flame life."""
    with gzip.open(CONFORMANCE_DIR / "transitions-KICK-00.jsonl.gz", "rt") as fh:
        states = [json.loads(text)["state_after"] for text in fh]
    state = next(s for s in states if len(s["bombs"]) >= 2 and len(s["flames"]) >= 2 and len(s["items"]) >= 2)
    same = json.loads(json.dumps(state))
    for b in same["bombs"]:
        b["uid"] += 1000
    same["flames"].reverse()
    same["items"].reverse()
    assert state_differences(same, state) == []

    def changed(edit) -> list[str]:
        other = json.loads(json.dumps(state))
        edit(other)
        return state_differences(other, state)

    board = state["board"]
    r, c = next((r, c) for r in range(11) for c in range(11) if board[r][c] == 0)
    assert changed(lambda s: s["board"][r].__setitem__(c, 2)) == [f"board[{r}][{c}]: engine 2, reference 0"]
    assert changed(lambda s: s["agents"][3].__setitem__("ammo", 7))[0].startswith("agents[3].ammo: engine 7")
    assert changed(lambda s: s["bombs"].reverse())[0].startswith("bombs: ")
    assert changed(lambda s: s["flames"][0].__setitem__("life", (s["flames"][0]["life"] + 1) % 3))[0].startswith(
        "flames: "
    )
    assert changed(lambda s: s["items"].pop())[0].startswith("items: ")
    assert changed(lambda s: s.__setitem__("step_count", s["step_count"] + 1))[0].startswith("step_count: ")


def load_recorded_games() -> tuple[list[dict], list[list[dict]]]:
    """games.jsonl and, per game, its transitions in step order (checked contiguous)."""
    games = read_games()
    index = {g["game_id"]: i for i, g in enumerate(games)}
    lines: list[list[dict]] = [[] for _ in games]
    for path in TRANSITION_FILES:
        for line in read_transitions_without_observations(path):
            i = index[line["game_id"]]
            assert games[i]["file"] == path.name, f"{line['game_id']} found in {path.name}"
            assert line["seed"] == games[i]["seed"], line["game_id"]
            assert line["step"] == len(lines[i]), f"{line['game_id']}: step {line['step']} out of order"
            lines[i].append(line)
    for g, recorded in zip(games, lines, strict=True):
        assert len(recorded) == g["num_steps"], g["game_id"]
    return games, lines


def test_games_replay_from_seeds():
    """All 290 games from seed + recorded actions, batched in one env.

    Step 0: the seed deals exactly the recorded board and hidden items (and the
    whole recorded initial state; STRESS/KICK/KICK2 games were given
    can_kick = true after reset, which is set here the same way). Then every
    step reproduces state_after, rewards, done and info, and the game's last
    step gives games.jsonl's final rewards, result, winners, length and
    timeout. Games that have ended stay frozen (no reward, no done, same
    state) while the longer games play on, whatever actions they are sent.
    """
    games, lines = load_recorded_games()
    B = len(games)
    env = BatchedPommerman(B, seeds=[g["seed"] for g in games], auto_reset=False)
    env.reset()
    problems: list[str] = []

    for i, g in enumerate(games):
        state = env.get_state(i)
        want = lines[i][0]["state_before"]
        if g["stress_can_kick_at_start"]:
            assert not any(a["can_kick"] for a in state["agents"])
            for a in state["agents"]:
                a["can_kick"] = True
            env.set_state(i, state)
            state = env.get_state(i)
        problems += [f"{g['game_id']} step 0 state_before: {d}" for d in state_differences(state, want)]
    assert not problems, "initial states differ:\n" + "\n".join(problems[:SHOW])

    num_steps = np.array([g["num_steps"] for g in games])
    frozen_actions = np.random.default_rng(0).integers(0, 6, size=(B, 4))
    final: dict[int, tuple] = {}
    for t in range(int(num_steps.max())):
        playing = np.flatnonzero(t < num_steps)
        actions = frozen_actions.copy()
        for i in playing:
            actions[i] = lines[i][t]["actions"]
        res = env.step(actions)
        ended = t >= num_steps
        assert not res.done[ended].any() and not res.rewards[ended].any(), f"step {t}: an ended game moved"
        for i in playing:
            line = lines[i][t]
            where = f"{line['game_id']} step {t}"
            problems += [f"{where} state_after: {d}" for d in state_differences(env.get_state(i), line["state_after"])]
            if res.rewards[i].tolist() != line["rewards"]:
                problems.append(f"{where} rewards: engine {res.rewards[i].tolist()}, reference {line['rewards']}")
            if bool(res.done[i]) != line["done"]:
                problems.append(f"{where} done: engine {bool(res.done[i])}, reference {line['done']}")
            if int(res.result[i]) != line["info"]["result"]:
                problems.append(f"{where} info.result: engine {int(res.result[i])}, reference {line['info']}")
            winners = [int(res.winner[i]), int(res.winner[i]) + 2] if res.winner[i] != NO_WINNER else None
            if winners != line["info"].get("winners"):
                problems.append(f"{where} info.winners: engine {winners}, reference {line['info']}")
            if res.done[i]:
                final[i] = (res.rewards[i].tolist(), int(res.result[i]), int(res.winner[i]), int(res.length[i]))
        if len(problems) >= SHOW:
            break
    assert not problems, "replay differs from the recording:\n" + "\n".join(problems[:SHOW])

    for i, g in enumerate(games):
        assert i in final, f"{g['game_id']}: never ended"
        rewards, result, winner, length = final[i]
        winners = None if winner == NO_WINNER else [winner, winner + 2]
        assert rewards == g["final_rewards"], g["game_id"]
        assert RESULT_NAMES[result] == g["result"], g["game_id"]
        assert winners == g["winners"], g["game_id"]
        assert (result == RESULT_WIN) == (winners is not None), g["game_id"]
        assert length == g["num_steps"], g["game_id"]
        assert (length == 800) == g["timeout"], g["game_id"]
        if g["timeout"]:
            assert result == RESULT_TIE, g["game_id"]
        # Frozen since its last step, however long the batch went on.
        assert not state_differences(env.get_state(i), lines[i][-1]["state_after"]), g["game_id"]
    assert {r for _, r, _, _ in final.values()} == {RESULT_WIN, RESULT_TIE}
    assert env.finished.all()
    with pytest.raises(RuntimeError, match="finished"):
        env.step(np.zeros((B, 4), dtype=np.int64))


# -- the command line ------------------------------------------------------------


def run_cli(*paths: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, "-m", "magnet.pommerman.conformance", *map(str, paths)],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def raw_lines(path: Path) -> list[str]:
    with gzip.open(path, "rt") as fh:
        return [text for text in fh if text.strip()]


@pytest.fixture(scope="module")
def small_file(tmp_path_factory) -> tuple[Path, list[str]]:
    """The first 40 transitions of a RandomAgent file (two games, one ending), plain JSON Lines."""
    lines = raw_lines(CONFORMANCE_DIR / "transitions-RRRR-00.jsonl.gz")[:40]
    assert any(json.loads(text)["done"] for text in lines)
    path = tmp_path_factory.mktemp("cli") / "small.jsonl"
    path.write_text("".join(lines))
    return path, lines


def test_cli_accepts_matching_file(small_file):
    path, lines = small_file
    proc = run_cli(path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"matched {len(lines)} of {len(lines)} transitions" in proc.stdout


def test_cli_reports_corrupted_board_cell_and_reward(tmp_path, small_file):
    _, lines = small_file
    parsed = [json.loads(text) for text in lines]
    k, m = 7, 23  # two lines to corrupt
    board = parsed[k]["state_after"]["board"]
    r, c = next((r, c) for r in range(11) for c in range(11) if board[r][c] == 0)
    board[r][c] = 2  # a wood wall the engine will not produce
    assert parsed[m]["rewards"] == [0, 0, 0, 0]
    parsed[m]["rewards"][1] = 1
    path = tmp_path / "corrupted.jsonl.gz"
    with gzip.open(path, "wt") as fh:
        fh.writelines(json.dumps(line) + "\n" for line in parsed)

    proc = run_cli(path)
    out = proc.stdout
    assert proc.returncode == 1, out + proc.stderr
    assert f"matched {len(lines) - 2} of {len(lines)} transitions" in out
    bad, bad_reward = parsed[k], parsed[m]
    assert f"{bad['game_id']} step {bad['step']}: state_after.board: board[{r}][{c}]: engine 0, reference 2" in out
    want_rewards = bad_reward["rewards"]
    true_rewards = json.loads(lines[m])["rewards"]
    where = f"{bad_reward['game_id']} step {bad_reward['step']}"
    assert f"{where}: rewards: engine {true_rewards}, reference {want_rewards}" in out


@pytest.mark.parametrize("kind", ["truncated_gzip", "not_gzip", "cut_line"])
def test_cli_rejects_unreadable_file(tmp_path, kind):
    source = CONFORMANCE_DIR / "transitions-SSSS-00.jsonl.gz"
    if kind == "truncated_gzip":
        path = tmp_path / "truncated.jsonl.gz"
        path.write_bytes(source.read_bytes()[:100_000])
        expected = "cannot be read"
    elif kind == "not_gzip":
        path = tmp_path / "garbage.jsonl.gz"
        path.write_bytes(b"this is not gzip data\n" * 10)
        expected = "cannot be read"
    else:
        path = tmp_path / "cut.jsonl"
        lines = raw_lines(source)[:4]
        path.write_text("".join(lines[:3]) + lines[3][:1000])
        expected = f"{path}:4: not valid JSON"
    proc = run_cli(path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert str(path) in proc.stderr
    assert expected in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("kind", ["not_an_object", "missing_fields", "invalid_state"])
def test_cli_rejects_malformed_line(tmp_path, kind):
    path = tmp_path / f"{kind}.jsonl"
    if kind == "not_an_object":
        path.write_text("[1, 2]\n")
    elif kind == "missing_fields":
        path.write_text('{"game_id": "x", "step": 0}\n')
    else:
        line = json.loads(raw_lines(CONFORMANCE_DIR / "transitions-RRRR-00.jsonl.gz")[0])
        line["state_before"]["agents"][0]["ammo"] = 99
        path.write_text(json.dumps(line) + "\n")
    proc = run_cli(path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"{path}:1" in proc.stderr


def test_check_lines_reports_each_corrupted_field():
    """check_lines is not blind: corrupting one field of one line each gives exactly those mismatches."""
    lines = list(iter_lines(SCENARIOS))
    edits = {
        3: ("obs_before[2].flame_life", lambda ln: ln["obs_before"][2]["flame_life"][0].__setitem__(0, 3)),
        10: ("state_after.agents[1].ammo", lambda ln: ln["state_after"]["agents"][1].__setitem__("ammo", 9)),
        20: ("done", lambda ln: ln.__setitem__("done", not ln["done"])),
        30: ("info.result", lambda ln: ln["info"].__setitem__("result", 1)),
        40: ("state_after.board", lambda ln: ln["state_after"]["board"][5].__setitem__(5, 1)),
    }
    for k, (_, edit) in edits.items():
        edit(lines[k])
    checked, mismatches = check_lines(lines)
    assert checked == len(lines)
    got = {(m.game_id, m.step, m.field) for m in mismatches}
    want = {(lines[k]["game_id"], lines[k]["step"], field) for k, (field, _) in edits.items()}
    assert got == want, sorted(got)


# -- every recorded line, file by file ------------------------------------------


# Largest files first, so that pytest-xdist's workers finish together.
CHECKED_FILES = sorted(TRANSITION_FILES + [SCENARIOS], key=lambda p: -p.stat().st_size)


@pytest.mark.parametrize("path", CHECKED_FILES, ids=lambda p: p.name)
def test_file_conforms(path: Path):
    """Every line of the file: state_after, rewards, done, info and observations match exactly."""
    expected = count_lines(path)
    assert expected > 0
    checked, mismatches = check_lines(iter_lines(path))
    assert checked == expected, f"{path.name}: checked {checked} of {expected} lines"
    bad_lines = sorted({(m.game_id, m.step) for m in mismatches})
    assert not mismatches, (
        f"{path.name}: {len(bad_lines)} of {checked} transitions differ ({len(mismatches)} fields); first:\n"
        + "\n".join(f"  {m}" for m in mismatches[:SHOW])
    )
