"""Play one seat of a game from the terminal against agents of your choice.

The board is the engine's `ansi` view (`render_ansi`), redrawn every step. The
game waits for a key each step (or, with `tick`, plays Stop when none comes in
time): arrow keys move, space lays a bomb, `.` or `s` stops, `q` quits. Once
your agent is dead the others play the game out. The other seats are agents
from the registry; the two opponents share one agent object when they are
given the same name (so a team controller plays both), and agents that draw
from the game's stream are asked one seat at a time in seat order, as in
tournaments. `record` saves the game as a replay (`magnet-bench replay`).
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import numpy as np

from ..pommerman import BatchedPommerman
from ..pommerman.constants import ACTION_NAMES, DOWN, LAY_BOMB, LEFT, RESULT_TIE, RESULT_WIN, RIGHT, STOP, UP
from ..pommerman.render import render_ansi
from .record import GameLog, make_header, save, split_graphs

KEYS = {
    b"\x1b[A": UP, b"\x1bOA": UP, b"\x1b[B": DOWN, b"\x1bOB": DOWN,
    b"\x1b[C": RIGHT, b"\x1bOC": RIGHT, b"\x1b[D": LEFT, b"\x1bOD": LEFT,
    b" ": LAY_BOMB, b".": STOP, b"s": STOP,
}  # fmt: skip
QUIT_KEYS = (b"q", b"Q", b"\x03", b"\x04")
HELP = "keys: arrows move, space bomb, . stop, q quit"
CLEAR = "\x1b[H\x1b[2J"
AUTO_STEP_S = 0.05  # pace of the game once the player is dead


class _Keys:
    """Key presses from a file descriptor, one token at a time (escape sequences kept whole)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = b""

    def _fill(self, timeout: float | None) -> bool:
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return False
        chunk = os.read(self.fd, 64)
        if not chunk:
            raise EOFError
        self.buf += chunk
        return True

    def next(self, timeout: float | None) -> bytes | None:
        """The next key, or None when `timeout` (seconds; None = wait) passes first."""
        if not self.buf and not self._fill(timeout):
            return None
        if self.buf[:1] == b"\x1b":
            while len(self.buf) < 3 and self._fill(0.05):
                pass
            if self.buf[1:2] in (b"[", b"O") and len(self.buf) >= 3:
                key, self.buf = self.buf[:3], self.buf[3:]
                return key
        key, self.buf = self.buf[:1], self.buf[1:]
        return key


@contextlib.contextmanager
def _cbreak(fd: int):
    """Keys arrive one by one, unechoed; the terminal is restored on the way out."""
    if not os.isatty(fd):
        yield
        return
    import termios
    import tty

    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _build(seat: int, specs: Sequence[str]):
    """Per seat (None for the player): (agent, its seats int64[1, k]); one object per distinct opponent spec."""
    from ..agents.registry import parse_team

    if len(specs) == 1:
        specs = list(specs) * 3
    if len(specs) != 3:
        raise ValueError(f"give one agent for all three other seats, or three (in seat order); got {len(specs)}")
    teams = [parse_team(s) for s in specs]
    others = [s for s in range(4) if s != seat]
    by_seat: list = [None] * 4
    shared: dict = {}
    for s, team in zip(others, teams, strict=True):
        key = (team, s % 2)
        if s % 2 != seat % 2 and key in shared:
            agent = shared[key]
        else:
            agent = team.build()
            shared[key] = agent
        by_seat[s] = agent
    out: list = [None] * 4
    for s in others:
        seats = [t for t in others if by_seat[t] is by_seat[s]]
        out[s] = (by_seat[s], np.array([seats], dtype=np.int64))
    names = [str(teams[others.index(s)]) if s != seat else "human" for s in range(4)]
    return out, names


def _screen(env: BatchedPommerman, seat: int, names: Sequence[str], note: str) -> str:
    state = env.get_state(0)
    head = f"Pommerman: you are agent {seat} (team {seat % 2}, with agent {(seat + 2) % 4}); step {state['step_count']}"
    others = ", ".join(f"{i}: {names[i]}" for i in range(4) if i != seat)
    return "\n".join([CLEAR + head, render_ansi(env.board[0], state["agents"]), f"agents {others}", note, HELP, ""])


def play(
    seat: int = 0,
    agents: Sequence[str] = ("heuristic",),
    seed: int = 0,
    *,
    tick: float = 0.0,
    record: str | Path | None = None,
    infile: IO | int | None = None,
    outfile: IO | None = None,
) -> dict:
    """Play one game; returns {"result": "win"/"loss"/"tie"/"quit", "steps": n, "replay": path or None}.

    `seed` deals the board as `random.seed(seed)` deals the reference's (so a
    reference game seed gives that game's board).
    """
    if seat not in (0, 1, 2, 3):
        raise ValueError(f"seat must be 0..3, got {seat}")
    if tick < 0:
        raise ValueError(f"tick must be >= 0 seconds, got {tick}")
    by_seat, names = _build(seat, agents)
    out = outfile or sys.stdout
    fd = infile if isinstance(infile, int) else (infile or sys.stdin).fileno()
    game = _Game(_start(seed, by_seat), seat, by_seat, names, _Keys(fd), out, tick)
    with _cbreak(fd):
        outcome = game.run()
    path = None if record is None else _save(game.log, names, seat, seed, outcome, record)
    steps = len(game.log.actions)
    out.write(("quit" if outcome == "quit" else f"result: {outcome}") + f" after {steps} steps\n")
    if path is not None:
        out.write(f"replay: {path}\n")
    out.flush()
    return {"result": outcome, "steps": steps, "replay": None if path is None else str(path)}


def _start(seed: int, by_seat: list) -> BatchedPommerman:
    """The dealt board, with every agent reset and those that draw graphs recording them for the replay."""
    env = BatchedPommerman(1, auto_reset=False, seeds=[int(seed)])
    env.reset()
    for agent, _ in filter(None, by_seat):
        agent.reset(np.array([0]))
        if hasattr(agent, "take_graphs") and hasattr(agent, "record_graphs"):
            agent.record_graphs(True)
    return env


class _Game:
    """One game at the terminal, a step at a time: the screen, the player's key, the agents' moves, the log."""

    def __init__(
        self, env: BatchedPommerman, seat: int, by_seat: list, names: Sequence[str], keys: _Keys, out: IO, tick: float
    ) -> None:
        self.env, self.seat, self.by_seat, self.names = env, seat, by_seat, names
        self.keys, self.out, self.tick = keys, out, tick
        self.log = GameLog.start(env, 0)
        self.note = "your move"

    def run(self) -> str:
        """Step until the game ends or the player quits (a closed input quits too); the outcome for the player.

        The cursor is hidden while the board is redrawn, and shown again however the game ends."""
        self.out.write("\x1b[?25l")
        try:
            while True:
                outcome = self._turn()
                if outcome is not None:
                    return outcome
        except EOFError:
            return "quit"
        finally:
            self.out.write("\x1b[?25h")
            self.out.flush()

    def _draw(self, text: str) -> None:
        self.out.write(_screen(self.env, self.seat, self.names, text))
        self.out.flush()

    def _turn(self) -> str | None:
        """One step; None while the game goes on."""
        alive = self.env.observations.alive[0]
        self._draw(self.note if alive[self.seat] else "you are out; the others play on (q quits)")
        mine, self.note = STOP, "your move"
        if alive[self.seat]:
            mine = self._key()
            if mine is None:
                return "quit"
        elif self.keys.next(AUTO_STEP_S) in QUIT_KEYS:
            return "quit"
        actions = np.zeros((1, 4), dtype=np.int64)
        actions[0, self.seat] = mine
        self._agents_act(actions, alive)
        graphs = self._graphs()
        res = self.env.step(actions)
        self.log.step(self.env, 0, actions[0], graphs)
        if not res.done[0]:
            return None
        result, team = int(res.result[0]), int(res.winner[0])
        outcome = "tie" if result != RESULT_WIN else ("win" if team == self.seat % 2 else "loss")
        words = {"win": "your team wins", "loss": "your team loses", "tie": "a tie"}[outcome]
        self._draw(f"game over after {int(res.length[0])} steps: {words}")
        return outcome

    def _key(self) -> int | None:
        """The player's action (Stop when no key comes in time), or None to quit; other keys are ignored."""
        while True:
            key = self.keys.next(self.tick if self.tick > 0 else None)
            if key is None or key in KEYS or key in QUIT_KEYS:
                break
        if key in QUIT_KEYS:
            return None
        mine = KEYS[key] if key is not None else STOP
        self.note = f"you played {ACTION_NAMES[mine]}" if key is not None else "no key in time: stop"
        return mine

    def _agents_act(self, actions: np.ndarray, alive: np.ndarray) -> None:
        """The living agents' actions into `actions`, asked in seat order as the reference asks its agents.

        A controller of two seats that does not draw from the game's stream is asked once for both; one that
        draws is asked a seat at a time, so its draws come in the reference's order."""
        obs = self.env.observations
        asked: set[int] = set()
        for s in range(4):
            if s == self.seat or not alive[s]:
                continue
            agent, seats = self.by_seat[s]
            if not agent.uses_game_stream and id(agent) in asked:
                continue
            asked.add(id(agent))
            acting = (seats == s) if agent.uses_game_stream else alive[seats].astype(bool)
            chosen = np.asarray(agent.act(obs, seats, acting, self.env.streams))
            for j, t in enumerate(seats[0]):
                if acting[0, j]:
                    actions[0, t] = int(chosen[0, j])

    def _graphs(self) -> list:
        """The graphs the agents drew for this step, for the replay (each agent once, however many seats)."""
        graphs = []
        for agent in {id(a): a for a, _ in filter(None, self.by_seat)}.values():
            if hasattr(agent, "take_graphs"):
                step = {0: int(self.env.step_count[0])}
                graphs += split_graphs(agent.take_graphs(), [0], step).get(0, [])
        return graphs


def _save(log: GameLog, names: Sequence[str], seat: int, seed: int, outcome: str, record: str | Path) -> Path:
    """The game as a replay; its header says which seat the person played and how the game ended (a quit game
    has no result)."""
    result = {"win": RESULT_WIN, "loss": RESULT_WIN, "tie": RESULT_TIE}.get(outcome)
    winners = []
    if outcome in ("win", "loss"):
        team = seat % 2 if outcome == "win" else 1 - seat % 2
        winners = [team, team + 2]
    header = make_header(names, result, winners, steps=len(log.actions), game={"game_seed": int(seed),
                         "human_seat": seat, "ended": outcome})  # fmt: skip
    return save(log.replay(header), record)
