"""Replays: recording harness games, the file format, the reference's game_state.json, checking, GIFs.

Reference replays are built from the conformance data (games the reference
played, state by state), written the way the reference writes game_state.json.
"""

from __future__ import annotations

import functools
import gzip
import json
import random
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFORMANCE_DIR, canonical_state

from baselines.heuristic import HeuristicAgent
from magnet.agents import make
from magnet.agents.random import RandomAgent
from magnet.harness.play import play_games
from magnet.harness.tournament import tournament_games
from magnet.pommerman.conformance import iter_lines
from magnet.pommerman.constants import RESULT_TIE, RESULT_WIN
from magnet.replay import check_replay, load, save
from magnet.replay.record import GRAPH_COLUMNS, Recorder, ReplayError, dumps, parse
from magnet.replay.reference import parse_reference, reference_from_transitions, to_reference

ROOT = Path(__file__).resolve().parents[1]


class GraphAgent(RandomAgent):
    """Random actions plus synthetic relevance graphs, one per team and step (GS+ layout), through take_graphs().

    Weights: 100 / (1 + Manhattan distance) from the row's agent to every cell,
    50 / (1 + distance) to the agents; types from the lower seat's view. Asked for both seats at once, like a
    team controller (its draws from the game streams still depend on nothing but the game).
    """

    uses_game_stream = False

    def __init__(self) -> None:
        self.made: list[dict] = []
        self.log: dict[tuple[int, int], list[np.ndarray]] = {}  # (slot, call) -> weights, for the tests

    def act(self, obs, seats, acting, streams):
        out = super().act(obs, seats, acting, streams)
        games = np.flatnonzero(acting.any(axis=1))
        if games.size:
            n = games.size
            rows = np.sort(seats[games], axis=1)
            columns = np.concatenate([rows, np.where(rows % 2 == 0, [1, 3], [0, 2])], axis=1)
            view = rows[:, 0]
            board = obs.board[games, view].reshape(n, -1)
            types = np.full((n, GRAPH_COLUMNS), -1, dtype=np.int8)
            types[:, :2], types[:, 2:4] = 0, 1
            types[:, 4:][board == 2] = 6
            types[:, 4:][obs.bomb_life[games, view].reshape(n, -1) > 0] = 2
            pos = obs.position[games].astype(np.float64)
            cells = np.stack(np.divmod(np.arange(121), 11), axis=1)
            weights = np.zeros((n, 2, GRAPH_COLUMNS), dtype=np.float32)
            for r in range(2):
                me = pos[np.arange(n), rows[:, r]]
                weights[:, r, 4:] = 100.0 / (1.0 + np.abs(cells[None] - me[:, None]).sum(-1))
                for j in range(4):
                    weights[:, r, j] = 50.0 / (1.0 + np.abs(pos[np.arange(n), columns[:, j]] - me).sum(-1))
                weights[:, r, r] = 0.0
            self.made.append({"games": games, "rows": rows, "columns": columns, "weights": weights, "types": types})
        return out

    def take_graphs(self):
        made, self.made = self.made, []
        return made


@functools.lru_cache(maxsize=4)
def _file_lines(name: str) -> tuple[dict, ...]:
    return tuple(iter_lines(CONFORMANCE_DIR / name))


class RowGraphAgent(GraphAgent):
    """The same graphs handed over as MAGnet does (`magnet.model.acting`): one record per slot and game, rows with
    their own columns and types. `shared=False` is GS- (row j's column 0 is its own agent, types from its own
    view); `take_graphs` here never forgets, so the recorder must pick each step's graphs by their step count."""

    def __init__(self, shared: bool) -> None:
        super().__init__()
        self.shared, self.records, self.recording = shared, {}, False

    def record_graphs(self, on: bool = True) -> None:
        self.recording = on

    def act(self, obs, seats, acting, streams):
        out = super().act(obs, seats, acting, streams)
        for block in self.made:
            for i, g in enumerate(block["games"].tolist()):
                rows = block["rows"][i].tolist()
                if self.shared:
                    columns = np.repeat(block["columns"][i][None], 2, axis=0)
                    types = np.repeat(block["types"][i][None], 2, axis=0)
                else:
                    columns = np.array([[r, (r + 2) % 4, *sorted({0, 1, 2, 3} - {r, (r + 2) % 4})] for r in rows])
                    types = np.repeat(block["types"][i][None], 2, axis=0)
                    types[1, 4:] = np.where(types[1, 4:] == 6, -1, types[1, 4:])  # the second row sees no wood
                rec = self.records.setdefault(g, {"slot": g, "episode": None, "game": 0, "seats": rows,
                                                  "columns": columns.astype(np.int8), "step": [], "weights": [],
                                                  "types": []})  # fmt: skip
                rec["step"].append(int(obs.step_count[g]))
                rec["weights"].append(block["weights"][i])
                rec["types"].append(types)
        self.made = []
        return out

    def reset(self, games):
        for g in np.atleast_1d(games).tolist():
            self.records.pop(g, None)

    def take_graphs(self):
        assert self.recording, "the recorder switches recording on first"
        return [dict(r, step=np.array(r["step"]), weights=np.stack(r["weights"]), types=np.stack(r["types"]))
                for r in self.records.values() if r["step"]]  # fmt: skip


@pytest.mark.parametrize("shared", [True, False])
def test_graphs_handed_over_per_game_as_magnet_does(tmp_path, shared):
    recorder = Recorder(tmp_path, Recorder.first(None))
    agent = RowGraphAgent(shared)
    play_games(make("heuristic"), agent, tournament_games(5, 2), 2, recorder=recorder)
    for path in recorder.written:
        replay = load(path)
        seats = [s for s in range(4) if replay.agents[s] == "B"]
        for graphs in replay.graphs:
            if shared:
                assert [g["rows"] for g in graphs] == [seats] and graphs[0]["weights"].shape == (2, GRAPH_COLUMNS)
            else:
                assert [g["rows"] for g in graphs] == [[s] for s in seats]
                for g in graphs:
                    assert g["columns"][0] == g["rows"][0] and g["weights"].shape == (1, GRAPH_COLUMNS)
                assert not (graphs[1]["types"] == 6).any()
        assert check_replay(replay).ok


@pytest.mark.skipif("magnet" not in __import__("magnet.agents", fromlist=["names"]).names(), reason="no MAGnet")
def test_a_magnet_team_records_its_relevance_graphs(tmp_path):
    import torch

    torch.set_num_threads(1)
    player = make("magnet", profile="cpu", seed=0).greedy_agent()
    recorder = Recorder(tmp_path, Recorder.first(1))
    records = play_games(player, make("heuristic"), tournament_games(0, 1), 1, recorder=recorder)
    replay = load(recorder.written[0])
    assert replay.steps == records[0]["length"] and check_replay(replay).ok
    for graphs in replay.graphs:  # GS-: every step a graph per team agent, each its own row (column 0 = itself)
        assert [g["rows"] for g in graphs] == [[0], [2]]
        assert all(g["columns"][0] == g["rows"][0] and g["weights"].shape == (1, GRAPH_COLUMNS) for g in graphs)


def _transitions(game_id: str) -> list[dict]:
    info = next(g for g in map(json.loads, open(CONFORMANCE_DIR / "games.jsonl")) if g["game_id"] == game_id)
    return [dict(line) for line in _file_lines(info["file"]) if line["game_id"] == game_id]


def _game_ids(**match) -> list[str]:
    games = [json.loads(line) for line in open(CONFORMANCE_DIR / "games.jsonl")]
    return [g["game_id"] for g in games if all(g[k] == v for k, v in match.items())]


def _write_reference(path: Path, game_id: str, shuffle: bool = False) -> tuple[Path, list[dict]]:
    lines = _transitions(game_id)
    obj = reference_from_transitions(lines, agents=["test::agents.SimpleAgent"] * 4)
    if shuffle:  # the reference joins its step files in directory order
        random.Random(0).shuffle(obj["state"])
    path.write_text(json.dumps(obj, sort_keys=True, indent=4))
    return path, lines


def _record(tmp_path: Path, games: int, keep: int, batch: int, folder: str = "replays") -> tuple[list, list, Recorder]:
    recorder = Recorder(tmp_path / folder, Recorder.first(keep))
    agent = GraphAgent()
    records = play_games(agent, make("heuristic"), tournament_games(7, games), batch,
                         team_names=("graphs", "heuristic"), recorder=recorder)  # fmt: skip
    return records, sorted(recorder.written), recorder


def test_recorded_games_replay_through_the_engine_with_their_graphs(tmp_path):
    records, written, _ = _record(tmp_path, games=5, keep=3, batch=2)
    assert [p.name for p in written] == [f"game-00000{i}.jsonl.gz" for i in range(3)]
    for path, rec in zip(written, records, strict=False):
        replay = load(path)
        assert replay.steps == rec["length"] > 0 and len(replay.states) == rec["length"] + 1
        assert replay.header["game"]["game_seed"] == rec["game_seed"] and replay.header["error"] is None
        a_seats = (0, 2) if rec["seats_a"] == "02" else (1, 3)
        assert replay.agents == ["graphs" if s in a_seats else "heuristic" for s in range(4)]
        winners = sorted(a_seats if rec["winner"] == "A" else set(range(4)) - set(a_seats)) if rec["winner"] else []
        assert replay.result == (RESULT_WIN if rec["result"] == "win" else RESULT_TIE) and replay.winners == winners
        for s in range(4):  # the first death the harness tallied is where the replay's agent stops being alive
            alive = [bool(st.agents[s, 2]) for st in replay.states]
            died = alive.index(False) if False in alive else -1  # the step count after the fatal step
            assert died == rec[f"death_step_{s}"]
        report = check_replay(replay)
        assert report.ok and report.seed_checked and report.steps == rec["length"], report.summary()
        # One graph of the team per step, rows = team A's seats, weights as the agent made them (4 digits).
        assert replay.graphs is not None and all(len(g) == 1 for g in replay.graphs)
        for k, (graph,) in enumerate(replay.graphs):
            assert graph["rows"] == list(a_seats) and graph["weights"].shape == (2, GRAPH_COLUMNS)
            me = replay.states[k].agents[a_seats[0], :2].astype(float)
            cell = np.abs(np.stack(np.divmod(np.arange(121), 11), 1) - me).sum(1)
            np.testing.assert_allclose(graph["weights"][0, 4:], 100 / (1 + cell), rtol=1e-3)
            assert (graph["types"][:2] == 0).all() and (graph["types"][2:4] == 1).all()


def test_a_game_records_the_same_bytes_whatever_the_batch(tmp_path):
    _, one, _ = _record(tmp_path, games=4, keep=4, batch=1, folder="b1")
    _, three, _ = _record(tmp_path, games=4, keep=4, batch=3, folder="b3")
    assert [p.read_bytes() for p in one] == [p.read_bytes() for p in three]


def test_a_forfeited_game_is_recorded_up_to_the_fault(tmp_path):
    class Faulty(RandomAgent):
        def act(self, obs, seats, acting, streams):
            if obs.step_count.max() >= 5:
                raise RuntimeError("boom")
            return super().act(obs, seats, acting, streams)

    recorder = Recorder(tmp_path, Recorder.first(None))
    records = play_games(Faulty(), RandomAgent(), tournament_games(0, 1), 1, recorder=recorder)
    replay = load(recorder.written[0])
    assert "boom" in replay.header["error"] and replay.steps == records[0]["length"] == 5
    assert replay.winners == [1, 3] and check_replay(replay).ok


def test_an_800_step_game_takes_well_under_a_megabyte_with_or_without_graphs():
    game = "shared-SSSS-006"  # a tie at the 800-step limit
    assert _game_ids(game_id=game, num_steps=800)
    replay = parse_reference(json.dumps(reference_from_transitions(_transitions(game))), True, "800")
    assert replay.steps == 800
    plain = dumps(replay)
    assert len(plain) < 100_000
    rng = np.random.default_rng(0)  # worst case: two rows of incompressible weights, types changing every step
    replay.graphs = [
        [{"rows": [0, 2], "columns": [0, 2, 1, 3], "weights": rng.uniform(0, 100, (2, GRAPH_COLUMNS)),
          "types": rng.integers(-1, 7, GRAPH_COLUMNS).astype(np.int8)}]
        for _ in range(800)
    ]  # fmt: skip
    with_graphs = dumps(replay)
    assert len(with_graphs) < 800_000
    back = parse(gzip.decompress(with_graphs).decode(), "x")
    for a, b in zip(back.graphs, replay.graphs, strict=True):
        np.testing.assert_allclose(a[0]["weights"], b[0]["weights"], rtol=1e-3)
        assert (a[0]["types"] == b[0]["types"]).all()
    assert [canonical_state(back.state(k)) for k in range(801)] == [canonical_state(replay.state(k)) for k in
                                                                      range(801)]  # fmt: skip


@pytest.mark.parametrize("game_id", ["shared-SSSS-001", "shared-KICK-001", "shared-SSSS-009"])  # a win, kicks, a tie
def test_reference_game_state_json_imports_checks_and_exports(tmp_path, game_id):
    path, lines = _write_reference(tmp_path / "game_state.json", game_id, shuffle=True)
    replay = load(path)
    assert replay.steps == len(lines) and replay.agents == ["test::agents.SimpleAgent"] * 4
    assert [canonical_state(replay.state(k)) for k in range(replay.steps)] == [
        canonical_state(line["state_before"]) for line in lines
    ]
    assert replay.actions.tolist() == [line["actions"] for line in lines]
    assert replay.result == lines[-1]["info"]["result"] and replay.winners == lines[-1]["info"].get("winners", [])
    report = check_replay(replay)
    assert report.ok and not report.seed_checked, report.summary()

    # Through this project's format and back out: the reference's own layout, every value JSON-encoded.
    save(replay, tmp_path / "r.jsonl.gz")
    out = to_reference(load(tmp_path / "r.jsonl.gz"), finished_at="2019-01-01T00:00:00")
    original = json.loads(path.read_text())
    assert set(out) == set(original) and ("winners" in out) == (replay.result == RESULT_WIN)
    assert out["result"] == original["result"] and out["config"] == "PommeTeamCompetition-v0"
    by_step = sorted(original["state"], key=lambda s: int(s["step_count"]))
    for mine, theirs in zip(out["state"], by_step, strict=True):
        assert set(mine) == set(theirs) and all(isinstance(v, str) for v in mine.values())
        decoded = {k: json.loads(v) for k, v in mine.items()}
        want = {k: json.loads(v) for k, v in theirs.items()}
        assert decoded["intended_actions"] == want["intended_actions"] and decoded["board_size"] == 11
        assert canonical_state(decoded | {"items": decoded["items"]}) == canonical_state(want)
        assert list(decoded["agents"][0]) == ["agent_id", "is_alive", "position", "ammo", "blast_strength", "can_kick"]


def test_reference_files_with_decoded_values_and_nested_winners_load(tmp_path):
    lines = _transitions("shared-RRRR-000")
    obj = reference_from_transitions(lines)
    obj["state"] = [{k: json.loads(v) for k, v in s.items()} for s in obj["state"]]  # a viewer's decoded copy
    obj["result"]["winners"] = obj.pop("winners")
    path = tmp_path / "decoded.json"
    path.write_text(json.dumps(obj))
    replay = load(path)
    assert replay.winners == lines[-1]["info"]["winners"] and check_replay(replay).ok


def test_check_reports_the_first_step_where_engine_and_replay_disagree(tmp_path):
    path, lines = _write_reference(tmp_path / "g.json", "shared-SSSS-002")
    replay = load(path)
    k = next(i for i in range(40, replay.steps) if replay.actions[i, 0] in (1, 2, 3, 4)
             and not np.array_equal(replay.states[i].agents[0], replay.states[i + 1].agents[0]))  # fmt: skip
    replay.actions[k, 0] = 0  # agent 0 stays instead of moving
    report = check_replay(replay)
    assert not report.ok and report.first_bad_step == k
    assert any(d.field == "agents[0].position" for d in report.differences if d.step == k)
    assert f"step {k} (state {k} -> {k + 1})" in report.summary()

    replay = load(path)
    replay.header["winners"] = [1, 3] if replay.winners == [0, 2] else [0, 2]
    report = check_replay(replay)
    assert report.first_bad_step == replay.steps - 1 and report.differences[0].field == "winners"

    # A recorded game whose starting board is not the one its seed deals.
    records, written, _ = _record(tmp_path, games=1, keep=1, batch=1)
    replay = load(written[0])
    replay.header["game"]["game_seed"] += 1
    report = check_replay(replay)
    assert report.first_bad_step == -1 and "the starting board" in report.summary()


def _lines(path: Path) -> list[str]:
    return gzip.decompress(path.read_bytes()).decode().splitlines()


def test_bad_files_name_the_file_and_the_first_bad_step(tmp_path):
    _, written, _ = _record(tmp_path, games=1, keep=1, batch=1)
    good = written[0]
    steps = load(good).steps
    data = good.read_bytes()

    for size in (len(data) // 2, len(data) - 30, 40):
        cut = tmp_path / f"cut{size}.jsonl.gz"
        cut.write_bytes(data[:size])
        complete_lines = zlib.decompressobj(wbits=31).decompress(data[:size]).count(b"\n")
        with pytest.raises(ReplayError) as e:
            load(cut)
        assert str(e.value).startswith(f"{cut}: step {max(0, complete_lines - 1)}: the file ends"), str(e.value)
        assert "truncated" in str(e.value)

    lines = _lines(good)
    short = tmp_path / "short.jsonl.gz"
    short.write_bytes(gzip.compress("\n".join(lines[:-3]).encode() + b"\n"))
    with pytest.raises(ReplayError, match=rf"short\.jsonl\.gz: step {steps - 2}: the file ends here"):
        load(short)

    bad = json.loads(lines[6])
    bad["state"]["board"][0][0] = 42
    broken = tmp_path / "broken.jsonl.gz"
    broken.write_bytes(gzip.compress("\n".join(lines[:6] + [json.dumps(bad)] + lines[7:]).encode() + b"\n"))
    with pytest.raises(ReplayError, match=r"broken\.jsonl\.gz: step 5: state\.board\[0\]\[0\]"):
        load(broken)

    foreign = tmp_path / "picture.png"
    foreign.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(ReplayError, match=r"picture\.png: not a replay"):
        load(foreign)
    transition = next(iter_lines(CONFORMANCE_DIR / "transitions-RRRR-00.jsonl.gz"))
    transition.pop("_where")
    (tmp_path / "transitions.jsonl").write_text(json.dumps(transition) + "\n")
    with pytest.raises(ReplayError, match=r"transitions\.jsonl: not a replay"):
        load(tmp_path / "transitions.jsonl")

    path, _ = _write_reference(tmp_path / "ref.json", "shared-SSSS-001")
    text = path.read_text()
    cut_ref = tmp_path / "ref_cut.json"
    cut_ref.write_text(text[: len(text) // 2])
    with pytest.raises(ReplayError, match=r"ref_cut\.json: step \d+: the file ends inside this step"):
        load(cut_ref)
    obj = json.loads(text)
    del obj["state"][3]
    gap = tmp_path / "ref_gap.json"
    gap.write_text(json.dumps(obj))
    with pytest.raises(ReplayError, match=r"ref_gap\.json: step 4: step 3 is missing"):
        load(gap)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "magnet.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)  # fmt: skip


def test_command_line_records_checks_converts_and_reports_bad_files(tmp_path):
    out = tmp_path / "t"
    r = _cli("tournament", "random", "random", "--games", "4", "--seed", "2", "--workers", "1", "--out", str(out),
             "--record", "2", "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr
    files = sorted((out / "replays").iterdir())
    assert [f.name for f in files] == ["game-000000.jsonl.gz", "game-000001.jsonl.gz"]
    assert json.loads((out / "manifest.json").read_text())["runs"][0]["record"] == 2

    r = _cli("replay", str(files[0]), "--check", "--reference-json", str(tmp_path / "ref.json"), "--step", "0")
    assert r.returncode == 0 and "match the engine" in r.stdout and "step 0 / " in r.stdout, r.stdout + r.stderr
    exported = load(tmp_path / "ref.json")
    assert check_replay(exported).ok and exported.agents == ["random"] * 4
    assert "agent 0 (team 0): random" in load(files[1]).describe()

    tampered = json.loads((tmp_path / "ref.json").read_text())
    state = json.loads(tampered["state"][3]["agents"])
    state[1]["ammo"] += 1
    tampered["state"][3]["agents"] = json.dumps(state)
    (tmp_path / "bad.json").write_text(json.dumps(tampered))
    r = _cli("replay", str(tmp_path / "bad.json"), "--check")
    assert r.returncode == 1 and "disagree first at step 2 (state 2 -> 3)" in r.stdout and "agents[1].ammo" in r.stdout

    (tmp_path / "cut.json").write_text((tmp_path / "ref.json").read_text()[:5000])
    r = _cli("replay", str(tmp_path / "cut.json"), "--check")
    assert r.returncode == 1 and str(tmp_path / "cut.json") in r.stderr and "step " in r.stderr


def test_gif_has_a_frame_per_drawn_state(tmp_path):
    from PIL import Image

    from magnet.replay.gif import save_gif

    path, lines = _write_reference(tmp_path / "g.json", "shared-SSSS-000")
    replay = load(path)
    gif = save_gif(replay, tmp_path / "g.gif", fps=5, every=3, cell_px=12, dpi=60)
    with Image.open(gif) as im:
        assert im.n_frames == len(range(0, replay.steps + 1, 3)) + (replay.steps % 3 != 0)
        frames = []
        for i in range(im.n_frames):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB")))
    assert not np.array_equal(frames[0], frames[-1])


def test_heuristic_agent_records_no_graphs(tmp_path):
    recorder = Recorder(tmp_path, Recorder.first(1))
    play_games(HeuristicAgent(), RandomAgent(), tournament_games(3, 1), 1, recorder=recorder)
    assert load(recorder.written[0]).graphs is None
