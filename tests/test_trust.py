"""Trust: files from elsewhere (checkpoints, replays, suites, conformance transitions) never run code when read, and
damaged or hostile ones fail with the project's own error naming the file, never a stray traceback or a hang."""

from __future__ import annotations

import copy
import gzip
import html
import io
import json
import os
import pathlib
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from magnet.agents import make
from magnet.harness.checkpoint import (
    FORMAT,
    CheckpointError,
    checkpoint_path,
    convert_old_checkpoint,
    from_plain,
    load_checkpoint,
    to_plain,
)
from magnet.harness.learners import load_learner
from magnet.harness.play import GameSpec, play_games
from magnet.harness.seeding import TOURNAMENT, game_seeds
from magnet.harness.training import TrainSettings, train
from magnet.pommerman.conformance import check_lines, iter_lines
from magnet.replay import Recorder, load, save, save_reference
from magnet.replay.html import render_page
from magnet.suite import SUITES_DIR, load_suite

DATA = Path(__file__).parent / "data" / "conformance"
MARKUP = "<script>alert(1)</script>"
DQN = dict(episodes=4, batch_games=2, eval_every=2, eval_games=2, opponent="random", seed=3,
           overrides={"learning_starts": 20, "batch_size": 8, "round_length": 2})  # fmt: skip


# -- checkpoints -------------------------------------------------------------------


class RunsCode:
    """Unpickling this calls `call(*args)`: what a hostile checkpoint would do."""

    def __init__(self, call: Callable, *args: Any) -> None:
        self.call, self.args = call, args

    def __reduce__(self):
        return self.call, self.args


def hostile_checkpoint(folder: Path, payload: Any) -> Path:
    """A file under a real checkpoint name whose learner state runs `payload` when unpickled."""
    path = checkpoint_path(folder, 2)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "settings": {"agent": "dqn"}, "config": {}, "episodes_done": 2,
                "learner": {"q": payload}}, path)  # fmt: skip
    return path


@pytest.mark.parametrize("how", ["path-touch", "os-system"])
def test_a_checkpoint_that_runs_code_is_refused_by_every_reader(tmp_path, how):
    marker = tmp_path / "ran"
    if how == "path-touch":
        payload, needs = RunsCode(pathlib.Path.touch, marker), "getattr"  # Path.touch pickles as getattr(Path, ..)
    else:
        payload, needs = RunsCode(os.system, f"touch {marker}"), "system"
    run = tmp_path / "run"
    path = hostile_checkpoint(run / "checkpoints", payload)
    readers = {
        "load_learner": lambda: load_learner(path),
        "checkpoint agent": lambda: make("checkpoint", path=str(path)),
        "checkpoint agent (run folder)": lambda: make("checkpoint", path=str(run)),
        "resume": lambda: train(TrainSettings("dqn", **DQN), out=run, resume=True),
    }
    for name, read in readers.items():
        with pytest.raises(CheckpointError, match="refused") as e:
            read()
        assert str(path) in str(e.value) and needs in str(e.value), name
        assert "weights_only=False" not in str(e.value)  # torch's advice to load it unsafely is not passed on
        assert not marker.exists(), name
    torch.load(path, weights_only=False)  # the file really is hostile: an unsafe load runs it
    assert marker.exists()


def test_an_old_format_checkpoint_is_named_as_such_and_converts(tmp_path):
    path = checkpoint_path(tmp_path, 4)
    state = {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "n": np.int64(7)}
    torch.save({"format": "magnet-bench-checkpoint/1", "settings": {}, "config": {}, "episodes_done": 4,
                "learner": state}, path)  # fmt: skip
    with pytest.raises(CheckpointError, match="older magnet-bench.*retrain, or convert") as e:
        load_checkpoint(path)
    assert str(path) in str(e.value) and "numpy" in str(e.value)
    convert_old_checkpoint(path)
    learner = load_checkpoint(path)["learner"]
    assert learner["w"].dtype == np.float32 and np.array_equal(learner["w"], state["w"])
    assert type(learner["n"]) is np.int64 and learner["n"] == 7


def test_numpy_values_round_trip_exactly_through_a_weights_only_load():
    values = {
        "f32": np.linspace(-1, 1, 12, dtype=np.float32).reshape(3, 4),
        "strided": np.arange(20, dtype=np.int16)[::3],
        "bool": np.array([[True, False], [False, True]]),
        "empty": np.zeros((0, 5), dtype=np.uint8),
        "zero-d": np.array(2.5),
        "scalars": [np.float64(0.1), np.int64(-3), np.bool_(True), np.float32(1 / 3)],
        "tuple": (1, "a", None), "set": {1, 2}, "big": 2**100, "tensor": torch.arange(3),
        "generator": np.random.default_rng(5).bit_generator.state,
    }  # fmt: skip
    buffer = io.BytesIO()
    torch.save(to_plain(values), buffer)
    back = from_plain(torch.load(io.BytesIO(buffer.getvalue()), weights_only=True))
    for key in ("f32", "strided", "bool", "empty", "zero-d"):
        assert back[key].dtype == values[key].dtype and back[key].shape == values[key].shape
        assert np.array_equal(back[key], values[key])
    assert [type(v) for v in back["scalars"]] == [type(v) for v in values["scalars"]]
    assert back["scalars"] == values["scalars"]
    assert back["tuple"] == values["tuple"] and back["set"] == {1, 2} and back["big"] == 2**100
    assert torch.equal(back["tensor"], values["tensor"]) and back["generator"] == values["generator"]
    with pytest.raises(TypeError, match=r"checkpoint\['x'\]\[1\]: a pathlib.*PosixPath cannot be saved"):
        to_plain({"x": [1, Path("a")]})


# -- fuzzing the readers of files from elsewhere --------------------------------------


REPLACEMENTS = [("a string", "x"), ("a list", []), ("an object", {"a": 1}), ("null", None), ("1e308", 1e308),
                ("2**70", 2**70), ("-1", -1), ("true", True), ("NaN", float("nan")), ("markup", MARKUP)]  # fmt: skip
DEEP = "[" * 100_000


def _paths(doc: Any, prefix: tuple = ()) -> Iterator[tuple]:
    yield prefix
    children = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in children:
        yield from _paths(value, (*prefix, key))


def _replaced(doc: Any, path: tuple, value: Any) -> Any:
    out = copy.deepcopy(doc)
    if not path:
        return value
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is _DROP:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


_DROP = object()


def json_mutations(doc: Any, limit: int, seed: int) -> Iterator[tuple[str, Any]]:
    """Up to `limit` places of `doc` (picked by `seed`), each with every replacement and removed."""
    paths = list(_paths(doc))
    rng = np.random.default_rng(seed)
    picked = [paths[i] for i in sorted(rng.choice(len(paths), size=min(limit, len(paths)), replace=False))]
    for path in picked:
        for name, value in [*REPLACEMENTS, *([("removed", _DROP)] if path else [])]:
            yield f"{list(path)} -> {name}", _replaced(doc, path, value)


def text_damage(text: str, seed: int) -> Iterator[tuple[str, str]]:
    """Truncations, flipped bytes and deep nesting of a text file."""
    rng = np.random.default_rng(seed)
    data = text.encode()
    for cut in sorted({1, len(data) // 2, len(data) - 2, *rng.integers(1, len(data), 5).tolist()}):
        yield f"truncated at byte {cut}", data[:cut].decode(errors="replace")
    for i in rng.integers(0, len(data), 8).tolist():
        flipped = bytearray(data)
        flipped[i] ^= 0xFF
        yield f"byte {i} flipped", bytes(flipped).decode(errors="replace")
    yield "100,000 levels of [", DEEP
    yield "an object holding 100,000 levels of [", '{"format": ' + DEEP


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang


def fuzz(read: Callable[[Path], Any], path: Path, inputs: Iterator[tuple[str, bytes]], errors: type) -> dict:
    """Write each input to `path` and read it: the reader either succeeds or raises `errors` naming the file; a
    stray exception or a read of more than 10 s is a failure. Counts of inputs that passed and that were refused."""
    counts, failures = {"read": 0, "refused": 0}, []
    old = signal.signal(signal.SIGALRM, _alarm)
    try:
        for label, data in inputs:
            path.write_bytes(data)
            signal.alarm(10)
            try:
                read(path)
                counts["read"] += 1
            except errors as e:
                counts["refused"] += 1
                if str(path) not in str(e):
                    failures.append(f"{label}: the error does not name the file: {e}")
            except Hang:
                failures.append(f"{label}: no answer within 10 s")
            except Exception as e:  # noqa: BLE001 - what the fuzzing is looking for
                failures.append(f"{label}: {type(e).__name__}: {str(e)[:200]}")
            finally:
                signal.alarm(0)
    finally:
        signal.signal(signal.SIGALRM, old)
    if os.environ.get("TRUST_COUNTS"):  # how many inputs each reader got, for the record
        print(f"\n{path.name}: {sum(counts.values())} inputs, {counts}, {len(failures)} escaped")
    assert not failures, f"{path.name}: {len(failures)} inputs escaped:\n" + "\n".join(failures[:20])
    return counts


@pytest.fixture(scope="module")
def replay_file(tmp_path_factory) -> Path:
    """A real recorded game, cut to its first 6 states (a short but complete replay), team names with markup."""
    folder = tmp_path_factory.mktemp("replays")
    recorder = Recorder(folder / "games", Recorder.first(1))
    games = [GameSpec(0, s, "02", 11) for s in game_seeds(11, TOURNAMENT, 0, range(1))]
    play_games(make("heuristic"), make("random"), games, 1, team_names=(MARKUP, "b&<i>"),
               recorder=recorder)  # fmt: skip
    replay = load(recorder.written[0])
    replay.states, replay.actions = replay.states[:6], replay.actions[:5]
    replay.graphs = None
    replay.header = dict(replay.header, error=f"agent {MARKUP} failed")
    return save(replay, folder / "short.jsonl.gz")


def _read_replay(path: Path) -> None:
    replay = load(path)
    replay.describe()
    render_page(replay)


def test_the_replay_reader_refuses_damaged_and_hostile_files(replay_file, tmp_path):
    from magnet.replay.record import ReplayError

    lines = gzip.decompress(replay_file.read_bytes()).decode().splitlines()
    header, steps = json.loads(lines[0]), [json.loads(line) for line in lines[1:]]

    def file(header: Any, steps: list) -> bytes:
        body = "\n".join(json.dumps(x) for x in [header, *steps]) + "\n"
        return gzip.compress(body.encode())

    def inputs() -> Iterator[tuple[str, bytes]]:
        for label, h in json_mutations(header, 30, seed=1):
            yield f"header {label}", file(h, steps)
        for k in (0, 3, 5):
            for label, s in json_mutations(steps[k], 20, seed=k):
                yield f"step {k} {label}", file(header, [*steps[:k], s, *steps[k + 1 :]])
        text = gzip.decompress(file(header, steps)).decode()
        for label, damaged in text_damage(text, seed=2):
            yield label, gzip.compress(damaged.encode())
        data = replay_file.read_bytes()
        for i in (3, 10, len(data) // 2, len(data) - 5):
            yield f"gzip byte {i} flipped", data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :]
            yield f"gzip cut at {i}", data[:i]

    counts = fuzz(_read_replay, tmp_path / "fuzzed.jsonl.gz", inputs(), ReplayError)
    assert counts["refused"] > 100 and counts["read"] > 0


def test_the_reference_replay_reader_refuses_damaged_and_hostile_files(replay_file, tmp_path):
    from magnet.replay.record import ReplayError

    doc = json.loads(save_reference(load(replay_file), tmp_path / "game_state.json").read_text())
    decoded = dict(doc, state=[{k: json.loads(v) for k, v in step.items()} for step in doc["state"]])

    def inputs() -> Iterator[tuple[str, bytes]]:
        for form, d in (("as written", doc), ("decoded", decoded)):
            for label, m in json_mutations(d, 30, seed=3):
                yield f"{form}: {label}", json.dumps(m).encode()
        for label, damaged in text_damage(json.dumps(doc), seed=4):
            yield label, damaged.encode()

    counts = fuzz(_read_replay, tmp_path / "game_state.json", inputs(), ReplayError)
    assert counts["refused"] > 100 and counts["read"] > 0


def test_the_suite_reader_refuses_damaged_and_hostile_files(tmp_path):
    from magnet.suite import SuiteError

    text = (SUITES_DIR / "smoke.toml").read_text()
    values = [i for i, line in enumerate(text.splitlines()) if " = " in line and not line.startswith("#")]
    swaps = ['"x"', "[]", "{a = 1}", "1e308", str(2**70), "-1", "true", "nan", json.dumps(MARKUP), "[" * 2000]

    def inputs() -> Iterator[tuple[str, bytes]]:
        lines = text.splitlines()
        for i in values:
            key = lines[i].split(" = ")[0]
            for swap in swaps:
                yield f"line {i + 1} {key} = {swap[:20]}", "\n".join([*lines[:i], f"{key} = {swap}",
                                                                     *lines[i + 1 :]]).encode()  # fmt: skip
        for label, damaged in text_damage(text, seed=5):
            yield label, damaged.encode()
        yield "a = [[[...]]] 100,000 levels", ("a = " + DEEP).encode()

    counts = fuzz(load_suite, tmp_path / "fuzzed.toml", inputs(), SuiteError)
    assert counts["refused"] > 50 and counts["read"] > 0


def test_the_conformance_reader_refuses_damaged_and_hostile_files(tmp_path):
    with gzip.open(DATA / "transitions-KICK-00.jsonl.gz", "rt") as f:
        line = json.loads(f.readline())

    def read(path: Path) -> None:
        check_lines(iter_lines(path))

    def inputs() -> Iterator[tuple[str, bytes]]:
        for label, m in json_mutations(line, 40, seed=6):
            yield label, (json.dumps(m) + "\n").encode()
        for label, damaged in text_damage(json.dumps(line), seed=7):
            yield label, damaged.encode()

    counts = fuzz(read, tmp_path / "fuzzed.jsonl", inputs(), ValueError)
    assert counts["refused"] > 100 and counts["read"] > 0


def test_the_html_viewer_escapes_every_string_it_shows(replay_file):
    page = render_page(load(replay_file))
    assert MARKUP not in page and "<i>" not in page and "b&<" not in page
    script = page.split('<script id="data"', 1)[-1] if '<script id="data"' in page else page
    assert "alert(1)" in script  # the names are there, as escaped JSON text the page shows with textContent
    assert html.escape(replay_file.name) in page
