"""The one batched game loop: two teams, many games, one `BatchedPommerman`, one record per game.

Tournaments and evaluations play through `play_games`, training rounds
through the same `GameLoop` with their learners plugged in
(`magnet.harness.rounds`). Games are played on a batch of slots without
auto-reset; a slot whose game ends is dealt the next game of the list
(`reset_games` with that game's seed, then `reset` of both agents). The
engine keeps per-game state and both agents keep per-slot state, and agents
that draw from the game's own stream are called one seat at a time in seat
order 0..3 (see `magnet.agents.base`), so every game's record depends only on
its seed and seat assignment: never on the batch size, the slot it ran in or
the order slots were refilled.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable, Iterable, Sized
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numba import njit

from ..agents import Agent
from ..pommerman import BatchedPommerman
from ..pommerman.constants import (
    EV_DIED_IN_BLAST,
    EV_DIED_IN_FLAMES,
    EV_KICKED_BOMB,
    EV_LAID_BOMB,
    EV_PICKED_EXTRA_BOMB,
    EV_PICKED_INCR_RANGE,
    EV_PICKED_KICK,
    NO_WINNER,
    NUM_ACTIONS,
    RESULT_WIN,
)
from ..workers import watched
from .tasks import check_task, end_at_limit, start_games

SEATS = {"02": (0, 2), "13": (1, 3)}
TEAMS = ("A", "B")
CAUSES = {1: "died_in_blast", 2: "died_in_flames"}


@dataclass(frozen=True)
class GameSpec:
    """One game to play: its index in the tournament, its seed, team A's seats ("02" or "13"), and the root seed
    its seed was drawn from (the record's `root_seed`; None for a game given by its seed alone)."""

    index: int
    seed: int
    seats_a: str
    root: int | None = None


class _AgentError(Exception):
    """An agent raised, ran past its time limit, or returned something that is not a valid action array."""

    def __init__(self, team: int, text: str) -> None:
        super().__init__(text)
        self.team = team
        self.text = text


class _Overtime(BaseException):
    """The alarm of a `TimeLimit` went off. A BaseException, so an agent's own `except Exception` lets it through."""


T = TypeVar("T")


class TimeLimit:
    """A time limit on each call of an agent, for the length of a `with` block (a game loop).

    `with TimeLimit(seconds) as limit: limit("act", agent.act, ...)` returns the call's value, or raises a
    TimeoutError naming the call when it runs past `seconds` (None: no limit). In the main thread a SIGALRM
    timer interrupts the call: Python code, sleeps and numpy or torch calls stop as soon as control is back in
    the interpreter (a long C or numba call is stopped only when it returns). The alarm repeats every
    `seconds`, so an agent that catches one is stopped again, and a call that returns after the alarm still
    counts as too slow. The handler is installed once for the block (installing one costs more than a call
    of the heuristic); afterwards the previous handler is put back and a timer someone else had set resumes
    with the time it had left. No thread or process is started. In another thread (signals reach only the
    main one) a call cannot be interrupted: it is timed, and refused when it returns late.
    """

    def __init__(self, seconds: float | None) -> None:
        self.seconds = seconds
        main = threading.current_thread() is threading.main_thread()
        self._alarm = seconds is not None and main and hasattr(signal, "setitimer")
        self._inside = self._armed = self._fired = False

    def __enter__(self) -> TimeLimit:
        if self._alarm:
            self._entered = time.perf_counter()
            self._previous = signal.signal(signal.SIGALRM, self._on_alarm)
            self._outer = signal.setitimer(signal.ITIMER_REAL, 0)  # another timer waits until the block ends
        self._inside = True
        return self

    def __exit__(self, *exc) -> None:
        self._inside = False
        if self._alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, signal.SIG_DFL if self._previous is None else self._previous)
            delay, interval = self._outer
            if delay > 0:
                signal.setitimer(signal.ITIMER_REAL, max(delay - (time.perf_counter() - self._entered), 1e-6), interval)

    def _on_alarm(self, signum, frame) -> None:
        self._fired = True
        if self._armed:
            raise _Overtime

    def __call__(self, what: str, fn: Callable[..., T], *args) -> T:
        if self.seconds is None:
            return fn(*args)
        if not self._inside:
            raise RuntimeError("a TimeLimit is used inside its `with` block")
        if not self._alarm:
            start = time.perf_counter()
            result = fn(*args)
            if time.perf_counter() - start > self.seconds:
                raise TimeoutError(f"{what} ran past its {self.seconds:g} s time limit")
            return result
        self._fired, self._armed, result = False, True, None
        try:
            signal.setitimer(signal.ITIMER_REAL, self.seconds, self.seconds)
            result = fn(*args)
        except _Overtime:
            pass
        except KeyboardInterrupt:
            raise
        except BaseException:
            if not self._fired:
                raise  # the agent's own error; one raised after the alarm counts as the alarm
        finally:
            while True:  # the alarm may go off once more before it is disarmed: then disarm again
                try:
                    self._armed = False
                    signal.setitimer(signal.ITIMER_REAL, 0)
                    break
                except _Overtime:
                    continue
        if self._fired:
            raise TimeoutError(f"{what} ran past its {self.seconds:g} s time limit")
        return result


def _call(
    agent: Agent, team: int, obs, seats: np.ndarray, acting: np.ndarray, streams, limit: TimeLimit, who: str = "?"
) -> np.ndarray:
    """The agent's actions int[B, k]; an exception, a call past its `limit` or a malformed array becomes an
    _AgentError naming the team.

    Only integer arrays are actions: floats are refused even when whole (a NaN cast to an integer is garbage,
    and a float that happens to be whole today is a bug tomorrow). Action values are checked once per step for
    the whole batch (`_check_values`).
    """
    try:
        with watched("act", who):
            out = np.asarray(limit("act", agent.act, obs, seats, acting, streams))
        if out.shape != seats.shape or out.dtype.kind not in "iu":
            nan = " (some NaN)" if out.dtype.kind in "fc" and np.isnan(out).any() else ""
            raise ValueError(
                f"act returned {out.dtype}{list(out.shape)}{nan}, expected an integer array of shape {seats.shape}"
            )
    except Exception as e:  # noqa: BLE001 - any fault of an agent is that agent's loss
        raise _AgentError(team, f"{type(e).__name__}: {e}") from e
    return out


def _check_values(actions: np.ndarray, owner: np.ndarray) -> None:
    """Actions outside 0..5 are the fault of the team that chose them."""
    bad = (actions < 0) | (actions >= NUM_ACTIONS)
    if bad.any():
        g, s = np.argwhere(bad)[0]
        raise _AgentError(int(owner[g, s]), f"ValueError: act returned action {int(actions[g, s])} for seat {s}")


@njit(cache=True)
def seat_acting(may_act, owner, seat, team, acting) -> bool:
    """acting[g, seat // 2] = may_act[g, seat] where `team` holds `seat` (bool[B, 2], zeroed first); any set?

    With `scatter_actions`, the batched loop's way of calling an agent one seat at a time (agents that draw
    from the game's stream); the training loop and the benchmarks call agents the same way."""
    j = seat // 2
    found = False
    for g in range(may_act.shape[0]):
        acting[g, 0] = False
        acting[g, 1] = False
        if may_act[g, seat] and owner[g, seat] == team:
            acting[g, j] = True
            found = True
    return found


@njit(cache=True)
def scatter_actions(actions, out, acting, seats) -> None:
    """actions[g, seats[g, j]] = out[g, j] wherever acting[g, j]: an agent's answers into the four seats."""
    for g in range(acting.shape[0]):
        for j in range(acting.shape[1]):
            if acting[g, j]:
                actions[g, seats[g, j]] = out[g, j]


@njit(cache=True)
def died(e) -> bool:
    """A seat's step events (int8[NUM_EVENTS]) say it died in this step, in a blast or on older flames."""
    return e[EV_DIED_IN_BLAST] > 0 or e[EV_DIED_IN_FLAMES] > 0


@njit(cache=True)
def kill_credit(killed_by, owner, g, s) -> int:
    """The seats credited with the death of seat s in game g at this step, as bits (bit k: seat k): every opponent
    of s whose bomb's flames covered its cell (`StepResult.killed_by`; a chain credits every bomb in it). Its own
    bomb, a teammate's and flames of an earlier step credit nobody."""
    by = killed_by[g, s]
    credit = 0
    for k in range(4):
        if (by >> k) & 1 and owner[g, k] != owner[g, s]:
            credit |= 1 << k
    return credit


@njit(cache=True)
def step_kills(events, killed_by, owner) -> np.ndarray:
    """bool[B, 4, 4]: kills[g, k, v] when seat k's bomb killed its opponent v in this step of game g (`kill_credit`;
    `owner[g, seat]` is the seat's team). A finished game has no events, so no kills."""
    kills = np.zeros((events.shape[0], 4, 4), dtype=np.bool_)
    for g in range(events.shape[0]):
        for v in range(4):
            if died(events[g, v]):
                credit = kill_credit(killed_by, owner, g, v)
                for k in range(4):
                    kills[g, k, v] = (credit >> k) & 1 == 1
    return kills


@njit(cache=True)
def tally_events(
    events, killed_by, running, may_act, actions, owner, step_count, bombs, kicks, powerups, death_step, death_cause,
    acts, own_bomb_death, kills,
) -> None:  # fmt: skip
    """Add one step of the running games to the per-slot counts: the action of each seat that acted (alive
    before the step), its events; note each first death and its cause, and credit a blast death to the bombs
    whose flames covered the cell (`StepResult.killed_by`): to the dead seat itself when its own bomb is among
    them, as a kill to every opponent whose bomb is (`kill_credit`)."""
    for g in range(events.shape[0]):
        if not running[g]:
            continue
        for s in range(4):
            if may_act[g, s]:
                acts[g, s, actions[g, s]] += 1
            e = events[g, s]
            bombs[g, s] += e[EV_LAID_BOMB]
            kicks[g, s] += e[EV_KICKED_BOMB]
            powerups[g, s] += e[EV_PICKED_EXTRA_BOMB] + e[EV_PICKED_INCR_RANGE] + e[EV_PICKED_KICK]
            if death_step[g, s] < 0 and died(e):
                death_step[g, s] = step_count[g]
                death_cause[g, s] = 1 if e[EV_DIED_IN_BLAST] > 0 else 2
                own_bomb_death[g, s] = (killed_by[g, s] >> s) & 1 == 1
                credit = kill_credit(killed_by, owner, g, s)
                for k in range(4):
                    kills[g, k] += (credit >> k) & 1


def warm_up() -> None:
    """Load (or compile) the loop's kernels and the engine's step now: before forking workers, so they inherit them."""
    B = 1
    may_act = np.zeros((B, 4), dtype=np.bool_)
    owner = np.zeros((B, 4), dtype=np.int64)
    acting = np.zeros((B, 2), dtype=np.bool_)
    seats = np.zeros((B, 2), dtype=np.int64)
    counts = [np.zeros((B, 4), dtype=np.int64) for _ in range(5)]
    seat_acting(may_act, owner, 0, 0, acting)
    scatter_actions(np.zeros((B, 4), dtype=np.int64), seats, acting, seats)
    env = BatchedPommerman(B, auto_reset=False, seeds=[0])
    env.reset()
    actions = np.zeros((B, 4), dtype=np.int64)
    res = env.step(actions)
    acts, own_bomb_death = np.zeros((B, 4, NUM_ACTIONS), dtype=np.int64), np.zeros((B, 4), dtype=np.bool_)
    tally_events(res.events, res.killed_by, ~env.finished, may_act, actions, owner, env.step_count, *counts, acts,
                 own_bomb_death, counts[0].copy())  # fmt: skip
    step_kills(res.events, res.killed_by, owner)


_UNTIMED = contextlib.nullcontext()


def untimed(phase: str) -> contextlib.AbstractContextManager:
    """The clock of a loop nobody times."""
    return _UNTIMED


class GameLoop:
    """Games dealt into the slots of `env` as slots free, two teams, one record per game (`run`).

    Each team's seats are played by its actor (`actors[t]`; None: `before_agents` fills them); `members[t]` are
    the team's agents to bind to the env and reset when a game is dealt (default: the actor). Actors with their
    own generators act first, team 0 then 1, for all their seats at once; then actors on the game streams, one
    seat at a time in seat order. With `forfeit` an agent's fault (an exception, an invalid action array, a call
    past `limit`) loses the games in progress, as tournaments rule; without, it raises as itself, as training
    wants. Subclasses plug in around each step: `before_agents` runs before the actors, `after_step` after the
    engine stepped, before the ended games are recorded and their slots dealt again. `clock(phase)` is entered
    around the actors ("agents") and the engine ("engine").
    """

    def __init__(
        self,
        env: BatchedPommerman,
        actors: tuple[Agent | None, Agent | None],
        games: Iterable[GameSpec],
        *,
        members: tuple[tuple[Agent, ...], tuple[Agent, ...]] | None = None,
        names: tuple[str, str] = ("A", "B"),
        task: str = "standard",
        forfeit: bool = True,
        limit: TimeLimit | None = None,
        recorder=None,
        on_game: Callable[[dict], None] | None = None,
        clock: Callable[[str], contextlib.AbstractContextManager] = untimed,
    ) -> None:
        self.env, self.actors, self.queue, self.names, self.task = env, actors, iter(games), names, task
        self.members = members or tuple((a,) for a in actors)
        self.forfeit, self.recorder, self.on_game, self.clock = forfeit, recorder, on_game, clock
        self.limit = limit or TimeLimit(None)
        self.B = B = env.num_games
        self.free = [t for t in (0, 1) if actors[t] is not None and not actors[t].uses_game_stream]
        self.stream = [t for t in (0, 1) if actors[t] is not None and actors[t].uses_game_stream]
        self.slot_spec: list[GameSpec | None] = [None] * B
        self.game = np.full(B, -1, dtype=np.int64)  # the index of the game last dealt into each slot, kept after it
        self.team_seats = np.zeros((2, B, 2), dtype=np.int64)  # team_seats[t, slot] = that team's two seats
        self.team_seats[0], self.team_seats[1] = SEATS["02"], SEATS["13"]  # a valid pair in slots no game reaches
        self.owner = np.zeros((B, 4), dtype=np.int64)  # owner[slot, seat] = team 0 (A) or 1 (B)
        self.owner[:, [1, 3]] = 1
        self.death_step = np.full((B, 4), -1, dtype=np.int64)
        self.death_cause, self.bombs, self.kicks, self.powerups, self.kills = (
            np.zeros((B, 4), dtype=np.int64) for _ in range(5)
        )
        self.acts = np.zeros((B, 4, NUM_ACTIONS), dtype=np.int64)  # acts[slot, seat, a]: times the seat chose a
        self.own_bomb_death = np.zeros((B, 4), dtype=np.bool_)
        self.records: list[dict] = []
        for team in self.members:  # model-based agents (MCTSNet) search on copies of the true state
            for agent in team:
                agent.bind_env(env)

    def before_agents(self, obs, acted: tuple[np.ndarray, np.ndarray], actions: np.ndarray) -> None:
        """A step's first calls, before the actors (a training round's learners); `acted[t]` is bool[B, 2]."""

    def after_step(self, res, running: np.ndarray, acted: tuple[np.ndarray, np.ndarray], actions: np.ndarray) -> None:
        """Right after the engine stepped the `running` games with `actions` (a training round's learning)."""

    def run(self, max_steps: int | None = None) -> list[dict]:
        """Play every game (or `max_steps` steps of the batch, games left in flight); the records, sorted by game."""
        if self.recorder is not None:
            self.recorder.start(self.env, self.actors)
        played, limit = 0, np.inf if max_steps is None else int(max_steps)
        with self.limit:  # every call of an agent, from here to the last game, is timed
            self.fill(range(self.B))
            while played < limit and not self.env.finished.all():
                played += 1
                self.step()
        self.records.sort(key=lambda r: r["game"])
        return self.records

    def deal(self, slots: Iterable[int]) -> np.ndarray:
        """The next games into these slots (as many as are left); the slots dealt."""
        take, specs = [], []
        for slot in slots:
            spec = next(self.queue, None)
            if spec is None:
                break
            if spec.seats_a not in SEATS:
                raise ValueError(f"game {spec.index}: team A's seats must be '02' or '13', got {spec.seats_a!r}")
            a, b = SEATS[spec.seats_a], SEATS["13" if spec.seats_a == "02" else "02"]
            self.slot_spec[slot] = spec
            self.game[slot] = spec.index
            self.team_seats[0, slot], self.team_seats[1, slot] = a, b
            self.owner[slot, list(a)], self.owner[slot, list(b)] = 0, 1
            take.append(slot)
            specs.append(spec)
        idx = np.array(take, dtype=np.int64)
        if take:
            self.death_step[idx] = -1
            for counts in (self.death_cause, self.bombs, self.kicks, self.powerups, self.kills, self.acts):
                counts[idx] = 0
            self.own_bomb_death[idx] = False
            start_games(self.env, idx, [spec.seed for spec in specs], self.task)
            if self.recorder is not None:
                self.recorder.dealt(take, specs)
        return idx

    def fill(self, slots: Iterable[int]) -> None:
        """Deal the next games into free slots and reset the teams' agents there; a failing reset forfeits them."""
        idx = self.deal(slots)
        while idx.size:
            try:
                self._reset(idx)
                return
            except _AgentError as err:
                self._forfeit(err, idx, np.zeros(idx.size, dtype=np.int64))
                idx = self.deal(idx)

    def _reset(self, idx: np.ndarray) -> None:
        for t, team in enumerate(self.members):
            for agent in team:
                try:
                    with watched("reset", self.names[t]):
                        self.limit("reset", agent.reset, idx)
                except Exception as e:  # noqa: BLE001 - any fault of an agent is that agent's loss
                    if not self.forfeit:
                        raise
                    raise _AgentError(t, f"{type(e).__name__} in reset: {e}") from e

    def _forfeit(self, err: _AgentError, slots: np.ndarray, lengths: np.ndarray) -> None:
        """The competition's rule: the faulty team loses these games, which end here."""
        for slot, length in zip(slots, lengths, strict=True):
            self.finish(slot, RESULT_WIN, 1 - err.team, int(length), err.text, err.team)
        self.env.end_games(slots)

    def step(self) -> None:
        """One step of every running game: agents act, the engine steps, ended games are recorded and replaced."""
        env, seats = self.env, self.team_seats
        obs = env.observations
        running = ~env.finished
        may_act = running[:, None] & (obs.alive == 1)  # [B, 4]
        acted = (np.take_along_axis(may_act, seats[0], axis=1), np.take_along_axis(may_act, seats[1], axis=1))
        actions = np.zeros((self.B, 4), dtype=np.int64)
        try:
            self.before_agents(obs, acted, actions)
            with self.clock("agents"):
                self._agents_act(obs, may_act, acted, actions)
            if self.forfeit:
                _check_values(actions, self.owner)
        except _AgentError as err:  # the faulty team loses every game in progress
            faulty = np.flatnonzero(running)
            self._forfeit(err, faulty, env.step_count[faulty])
            self.fill(faulty)
            return
        with self.clock("engine"):
            res = env.step(actions)
            end_at_limit(self.task, env, res, running)
        if self.recorder is not None:
            self.recorder.stepped(actions, running)
        tally_events(res.events, res.killed_by, running, may_act, actions, self.owner, env.step_count, self.bombs,
                     self.kicks, self.powerups, self.death_step, self.death_cause, self.acts, self.own_bomb_death,
                     self.kills)  # fmt: skip
        self.after_step(res, running, acted, actions)
        ended = np.flatnonzero(res.done)
        if ended.size:
            for slot in ended:
                w = int(res.winner[slot])  # the engine's team: 0 = seats 0/2, 1 = seats 1/3
                winner = None if w == NO_WINNER else int(self.owner[slot, w])
                self.finish(slot, int(res.result[slot]), winner, res.length[slot])
            self.fill(ended)

    def _agents_act(self, obs, may_act: np.ndarray, acted: tuple[np.ndarray, np.ndarray], actions: np.ndarray) -> None:
        for t in self.free:  # agents with their own generators: all their seats at once
            if acted[t].any():
                scatter_actions(actions, self._ask(t, obs, self.team_seats[t], acted[t]), acted[t], self.team_seats[t])
        for s in range(4):  # agents on the games' streams: one seat at a time, in seat order
            for t in self.stream:
                acting = np.empty((self.B, 2), dtype=np.bool_)
                if seat_acting(may_act, self.owner, s, t, acting):
                    scatter_actions(actions, self._ask(t, obs, self.team_seats[t], acting), acting, self.team_seats[t])

    def _ask(self, t: int, obs, seats: np.ndarray, acting: np.ndarray) -> np.ndarray:
        """Team t's actor's actions int64[B, 2]: checked and timed when faults forfeit, as they come otherwise."""
        agent = self.actors[t]
        if self.forfeit:
            out = _call(agent, t, obs, seats, acting, self.env.streams, self.limit, self.names[t])
            return out.astype(np.int64, copy=False)
        with watched("act", self.names[t]):
            return np.asarray(agent.act(obs, seats, acting, self.env.streams), dtype=np.int64)

    def finish(self, slot: int, result: int, winner: int | None, length: int, error=None, error_team=None) -> None:
        """Record the game of `slot`; winner and error_team are team 0 (A), 1 (B) or None."""
        record = _record(self, slot, result, winner, length, error, error_team)
        self.records.append(record)
        self.slot_spec[slot] = None
        if self.recorder is not None:
            self.recorder.finished(slot, record)
        if self.on_game is not None:
            self.on_game(record)


def _record(loop: GameLoop, slot: int, result: int, winner: int | None, length: int, error, error_team) -> dict:
    spec = loop.slot_spec[slot]
    record = {
        "root_seed": None if spec.root is None else int(spec.root),
        "game": int(spec.index),
        "game_seed": int(spec.seed),
        "seats_a": spec.seats_a,
        "team_a": loop.names[0],
        "team_b": loop.names[1],
        "result": "win" if result == RESULT_WIN else "tie",
        "winner": None if winner is None else TEAMS[winner],
        "length": int(length),
    }
    for s in range(4):
        record[f"death_step_{s}"] = int(loop.death_step[slot, s])
        record[f"death_cause_{s}"] = CAUSES.get(int(loop.death_cause[slot, s]))
        record[f"bombs_{s}"] = int(loop.bombs[slot, s])
        record[f"kicks_{s}"] = int(loop.kicks[slot, s])
        record[f"powerups_{s}"] = int(loop.powerups[slot, s])
    record["error"] = error
    record["error_team"] = None if error_team is None else TEAMS[error_team]
    for s in range(4):  # the diagnostics (store.DIAGNOSTIC_COLUMNS)
        for a in range(NUM_ACTIONS):
            record[f"act{a}_{s}"] = int(loop.acts[slot, s, a])
        record[f"own_bomb_death_{s}"] = bool(loop.own_bomb_death[slot, s])
        record[f"kills_{s}"] = int(loop.kills[slot, s])
    return record


def play_games(
    agent_a: Agent,
    agent_b: Agent,
    games: Iterable[GameSpec],
    batch_size: int = 64,
    *,
    team_names: tuple[str, str] = ("A", "B"),
    on_game: Callable[[dict], None] | None = None,
    recorder=None,
    task: str = "standard",
    act_timeout_s: float | None = None,
) -> list[dict]:
    """Play `games` between team A (`agent_a`) and team B on one batch; one record per game, sorted by game.

    `games` is consumed lazily, one game each time a slot frees (so workers can
    share one queue of games). An agent that raises, returns invalid actions
    (a wrong shape, a float array, a value outside 0..5) or runs past
    `act_timeout_s` seconds in one call of `act` or `reset` (`TimeLimit`;
    None: no limit) loses every game then in the batch, with the error text in
    those records (the Pommerman competition's rule); those games end and the
    next games go on. Which games are "then in the batch" depends on the
    batch, so only a fault-free tournament is independent of batch size and
    workers.
    `on_game(record)` is called as each game ends (progress, incremental commits).
    `recorder` (a `magnet.replay.Recorder`) keeps replays of the games it selects.
    `task` (`magnet.harness.tasks`) sets how each game starts.
    """
    check_task(task)
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be at least 1, got {batch_size}")
    B = int(batch_size)
    if isinstance(games, Sized):
        B = min(B, len(games))
    if B == 0:
        return []
    env = BatchedPommerman(B, auto_reset=False)
    loop = GameLoop(env, (agent_a, agent_b), games, names=team_names, task=task, limit=TimeLimit(act_timeout_s),
                    recorder=recorder, on_game=on_game)  # fmt: skip
    return loop.run()
