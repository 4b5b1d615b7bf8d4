"""`magnet-bench play`: a person at a terminal, played through a pseudo-terminal (pty)."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import CONFORMANCE_DIR

from magnet.pommerman import BatchedPommerman
from magnet.pommerman.conformance import iter_lines
from magnet.pommerman.constants import DOWN, LAY_BOMB, RIGHT, STOP
from magnet.pommerman.render import render_ansi
from magnet.replay import check_replay, load

ROOT = Path(__file__).resolve().parents[1]
RIGHT_KEY, DOWN_KEY = b"\x1b[C", b"\x1b[B"


class Terminal:
    """`magnet-bench play ...` on the slave side of a pty; we type on the master side and read the screen."""

    def __init__(self, *args: str) -> None:
        self.master, slave = pty.openpty()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "magnet.cli", "play", *args], stdin=slave, stdout=slave, stderr=slave, cwd=ROOT,
            start_new_session=True,
        )  # fmt: skip
        os.close(slave)
        self.text = ""

    def read_until(self, needle: str, timeout: float = 90) -> str:
        """Everything shown from the last call on, up to and including the first `needle`."""
        deadline = time.monotonic() + timeout
        while needle not in self.text:
            left = deadline - time.monotonic()
            assert left > 0, f"{needle!r} never appeared; the screen shows:\n{self.text[-2000:]}"
            ready, _, _ = select.select([self.master], [], [], left)
            if ready:
                try:
                    chunk = os.read(self.master, 65536)
                except OSError:  # the program exited and closed the terminal
                    chunk = b""
                if not chunk:
                    assert needle in self.text, f"the program ended before {needle!r}:\n{self.text[-2000:]}"
                self.text += chunk.decode(errors="replace").replace("\r\n", "\n")
        shown, _, self.text = self.text.partition(needle)
        return shown + needle

    def type(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def close(self) -> int:
        try:
            return self.proc.wait(60)
        finally:
            os.close(self.master)


def test_a_person_plays_a_seat_with_arrow_keys_and_space(tmp_path):
    out = tmp_path / "mine.jsonl.gz"
    term = Terminal("random", "--seat", "0", "--seed", "10000", "--record", str(out))
    try:
        screen = term.read_until("keys: arrows move, space bomb, . stop, q quit")
        # The board of reference seed 10000 (the conformance game shared-SSSS-000), drawn by the engine's ansi view.
        env = BatchedPommerman(1, auto_reset=False, seeds=[10000])
        env.reset()
        assert render_ansi(env.board[0], env.get_state(0)["agents"]) in screen
        first = next(iter_lines(CONFORMANCE_DIR / "transitions-SSSS-00.jsonl.gz"))
        assert env.get_state(0)["board"] == first["state_before"]["board"]
        assert "you are agent 0 (team 0, with agent 2); step 0" in screen
        for key, name, step in ((RIGHT_KEY, "right", 1), (DOWN_KEY, "down", 2), (b" ", "bomb", 3), (b"x.", "stop", 4)):
            term.type(key)
            screen = term.read_until(f"you played {name}")
            assert f"step {step}\n" in screen
        term.type(b"q")
        tail = term.read_until("replay: ")
        assert "quit after 4 steps" in tail
    finally:
        status = term.close()
    assert status == 0
    replay = load(out)
    assert replay.actions[:, 0].tolist() == [RIGHT, DOWN, LAY_BOMB, STOP]
    assert replay.agents == ["human", "random", "random", "random"] and replay.result is None
    assert check_replay(replay).ok


def test_without_a_key_in_time_the_seat_stops_and_the_agents_play_on(tmp_path):
    out = tmp_path / "idle.jsonl.gz"
    term = Terminal("heuristic", "--seat", "1", "--seed", "3", "--tick", "0.05", "--record", str(out))
    try:
        term.read_until("step 6\n")
        term.type(b"q")
        term.read_until("replay: ")
    finally:
        status = term.close()
    assert status == 0
    replay = load(out)
    assert replay.steps >= 6 and (replay.actions[:, 1] == STOP).all()
    assert replay.agents == ["heuristic", "human", "heuristic", "heuristic"]
    assert replay.actions[:, [0, 2, 3]].any() and check_replay(replay).ok


def test_wrong_agent_lists_are_refused_before_the_game_starts(capsys):
    from magnet.cli import main

    for argv, message in ((["play", "random", "heuristic"], "three (in seat order); got 2"),
                          (["play", "nobody"], "unknown agent 'nobody'")):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2 and message in capsys.readouterr().err
