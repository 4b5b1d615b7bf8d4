"""Fixed-seed tournaments between two teams, spread over worker processes and batched inside each.

Game i of a tournament with root seed `seed` is seeded with
`SeedSequence(seed, spawn_key=(TOURNAMENT, pairing, i))`. The pairing is 0 by
default for every match-up: with one root seed every pair of teams plays the
same boards (common random numbers, which makes comparisons between match-ups
paired and sharper); a suite that wants unrelated boards per match-up passes
its own `pairing` number. Nothing else (worker, batch, slot, clock) enters a
game, so the records are identical for any number of workers and any batch
size; tests check it.

Teams are given as registry names with optional config (`TeamSpec`, parsed by
`parse_team` from `name` or `name:key=value,...`), which pickle, and each
worker builds its own agents.

Two backends play the games. `local` (the default): worker processes on this
machine share one queue of games, each keeping one batch full. `ray`: the
games are cut into blocks of `commit_every` games, each block a Ray task
(`play_block`, through `magnet.harness.backends.run_units`) that returns its
records; this process commits each block to the store as it arrives, so a
task retried after its worker died is never recorded twice. Either way the
records are the same, and a folder written by one backend resumes on the other.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..agents.registry import TeamSpec, adopt, parse_team, portable_registrations, team_agent_names
from ..pommerman import BatchedPommerman
from ..provenance import provenance
from ..stats import summarize
from ..workers import (
    DEFAULT_STALL_S,
    Heartbeat,
    StallError,
    Stuck,
    Watchdog,
    WorkerStartError,
    attach,
    available_cores,
    begin,
    context,
    start_server,
    watched,
)
from .backends import BACKENDS, Unit, import_ray, run_units
from .play import GameSpec, TimeLimit, play_games, warm_up
from .seeding import TOURNAMENT, tournament_seed_text, tournament_seeds
from .store import FORMAT, TournamentStore, records_frame

SEAT_MODES = ("alternate", "02", "13")
DEFAULT_BATCH = 128
DEFAULT_ACT_TIMEOUT_S = 10.0  # per batched call of act or reset: generous, so only a hung agent meets it
MAX_ROOT_SEED = 2**63 - 1


# -- the games of a tournament ---------------------------------------------------


def seats_of(index: int, seats: str) -> str:
    """Team A's seats in game `index`: {0,2} on even games and {1,3} on odd ones when alternating."""
    if seats == "alternate":
        return "02" if index % 2 == 0 else "13"
    if seats in ("02", "13"):
        return seats
    raise ValueError(f"seats must be one of {SEAT_MODES}, got {seats!r}")


def tournament_games(seed: int, games: int, seats: str = "alternate", pairing: int = 0) -> list[GameSpec]:
    """Every game of the tournament: index, seed (root, TOURNAMENT, pairing, index), team A's seats and the root."""
    seeds = tournament_seeds(seed, pairing, games)
    return [GameSpec(i, s, seats_of(i, seats), int(seed)) for i, s in enumerate(seeds)]


def default_name(team_a: TeamSpec, team_b: TeamSpec, seed: int) -> str:
    """The store folder's default name: teams and seed, safe as a file name."""
    raw = f"{team_a}-vs-{team_b}-seed{seed}"
    return "".join(c if c.isalnum() or c in "-_.=" else "_" for c in raw)


# -- worker side -------------------------------------------------------------------


@dataclass
class _Shared:
    """What every worker shares: the games still to play, the next one to hand out, the count finished, a stop
    flag (the watchdog's: hand out no more games) and the next free heartbeat."""

    games: list[GameSpec]
    next: Any  # multiprocessing Value("q"): index into games of the next game to hand out
    finished: Any  # multiprocessing Value("q"): games finished (progress)
    stop: Any = None  # multiprocessing Value("b"): set, no game is handed out any more
    heartbeats: list[Heartbeat] | None = None  # one per worker, claimed in turn through `claimed`
    claimed: Any = None  # multiprocessing Value("q"): heartbeats claimed so far

    def __iter__(self):
        while True:
            if self.stop is not None and self.stop.value:
                return
            with self.next.get_lock():
                i = self.next.value
                if i >= len(self.games):
                    return
                self.next.value = i + 1
            yield self.games[i]


_shared: _Shared | None = None  # set in each worker (and in-process for one worker)


def _init_worker(shared: _Shared, registrations: dict, threads: int, environ: dict[str, str]) -> None:
    """Worker start (`workers.begin`: the parent's environment, its share of the cores, end with the parent), the
    shared queue, the parent's registered agents and this worker's heartbeat."""
    global _shared
    begin(environ, threads)
    _shared = shared
    adopt(registrations)
    if shared.heartbeats is not None:
        with shared.claimed.get_lock():
            mine = shared.claimed.value
            shared.claimed.value = mine + 1
        attach(shared.heartbeats[mine])


def _work(
    team_a: TeamSpec,
    team_b: TeamSpec,
    batch_size: int,
    names: tuple[str, str],
    store_path: str | None,
    commit_every: int,
    record: tuple[str, int] | None = None,
    act_timeout_s: float | None = None,
    tick: Callable[[int], Any] | None = None,
) -> list[dict]:
    """One worker: take games from the shared queue into one batch until none are left.

    Finished games are committed to the store in blocks of `commit_every` (and
    the rest at the end), so an interruption loses at most the uncommitted ones.
    `record` = (folder, n): replays of games with index < n go to that folder.
    """
    shared = _shared
    store = TournamentStore(store_path) if store_path is not None else None
    block: list[dict] = []

    def on_game(record: dict) -> None:
        with shared.finished.get_lock():
            shared.finished.value += 1
        if tick is not None:  # in-process: move the progress bar directly
            tick(1)
        if store is not None:
            block.append(record)
            if len(block) >= commit_every:
                store.commit(block)
                block.clear()

    recorder = None
    if record is not None:
        from ..replay.record import Recorder

        recorder = Recorder(record[0], Recorder.first(record[1]))
    agents = []
    for team, name in zip((team_a, team_b), names, strict=True):
        with watched("build", name):
            agents.append(team.build())
    records = play_games(
        agents[0], agents[1], shared, batch_size, team_names=names, on_game=on_game, recorder=recorder,
        act_timeout_s=act_timeout_s,
    )  # fmt: skip
    if store is not None and block:
        store.commit(block)
    return records


def play_block(
    team_a: dict,
    team_b: dict,
    games: list[list[int | str]],
    batch_size: int,
    names: list[str],
    act_timeout_s: float | None = None,
) -> list[dict]:
    """One block of games on one batch (a unit of the ray backend): [index, seed, seats_a, root] per game -> records."""
    specs = [GameSpec(int(i), int(s), str(a), int(r)) for i, s, a, r in games]
    agent_a, agent_b = parse_team(team_a).build(), parse_team(team_b).build()
    return play_games(agent_a, agent_b, specs, int(batch_size), team_names=(names[0], names[1]),
                      act_timeout_s=act_timeout_s)  # fmt: skip


# -- the tournament ------------------------------------------------------------------


@dataclass
class TournamentResult:
    """What a tournament returns: every record (a DataFrame sorted by game), the summary, the store folder."""

    records: pd.DataFrame
    summary: dict
    path: Path | None
    played: int  # games played by this call (the others were already recorded)


def tournament(
    team_a: str | TeamSpec,
    team_b: str | TeamSpec,
    games: int,
    seed: int,
    workers: int | None = None,
    batch_size: int = DEFAULT_BATCH,
    seats: str = "alternate",
    out: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    *,
    pairing: int = 0,
    commit_every: int | None = None,
    max_new_games: int | None = None,
    command: str | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    record: int | None = None,
    act_timeout_s: float | None = DEFAULT_ACT_TIMEOUT_S,
    stall_s: float | None = DEFAULT_STALL_S,
) -> TournamentResult:
    """Play `games` games of team A against team B from root seed `seed` and summarise them for team A.

    `workers` processes (default: every core) each keep one batch of `batch_size` games full from a shared queue of
    the games to play. With `out` the records go to that results folder in blocks of `commit_every` finished games
    per worker (default: max(batch_size, 100)), and `resume=True` plays only the games not yet recorded there;
    without `out` nothing is written. `max_new_games` plays at most that many of the missing games in this call (a
    long tournament in several sittings). `record=n` keeps replays of games 0..n-1 (those this call plays) in
    `out`/replays/, one `game-<index>.jsonl.gz` each (`magnet.replay`; local backend only).

    `backend="ray"` plays blocks of `commit_every` games (default: two batches, at least 100) as Ray tasks, at most
    `workers` at a time (default: every CPU of the cluster), on the cluster at `ray_address` or on a local Ray
    instance; each task's output goes to `out/logs/`.

    An agent that misbehaves (raises, returns invalid actions, or runs past `act_timeout_s` seconds in one batched
    call of `act` or `reset`; None: no limit) loses the games in progress in its batch, with the reason in their
    `error` column (`play_games`); the tournament goes on. The limit is written in the manifest's run entry.

    A local pool's worker stuck in one call of an agent (build, reset or act) past the watchdog's limit (the larger
    of `stall_s` and 10 times the slowest call so far; None: not watched), where the call's own limit cannot reach
    it (blocked in compiled code or a lock), is stopped with the rest of the pool once the others have finished and
    recorded their games in play: a StallError names the worker, agent and phase, and says what is recorded
    (`resume=True` plays the rest).
    """
    team_a, team_b = parse_team(team_a), parse_team(team_b)
    games, seed, pairing = int(games), int(seed), int(pairing)
    act_timeout_s, workers = _checked(games, seed, seats, batch_size, backend, act_timeout_s, ray_address, stall_s,
                                      workers, resume, out, record)  # fmt: skip
    _prepare(team_a, team_b, backend, workers)
    names = (str(team_a), str(team_b))
    specs = tournament_games(seed, games, seats, pairing)
    store, recorded = None, records_frame([])
    if out is not None:
        store = TournamentStore(out)
        run = _run_entry(command, backend, workers, int(batch_size), act_timeout_s, stall_s, record)
        manifest = _manifest(team_a, team_b, games, seed, seats, pairing, run)
        recorded = _open_store(store, manifest, run, resume, specs, seed)
    missing, done = _missing(specs, recorded, max_new_games)
    if not commit_every:  # a Ray task's block: two batches, so its batch stays full for half of it
        commit_every = max(int(batch_size) * (2 if backend == "ray" else 1), 100)

    bar = _progress_bar(games, done, progress, f"{names[0]} vs {names[1]}")
    try:
        replays = (str(Path(out) / "replays"), int(record)) if record else None  # record: local backend only
        new = _play(missing, team_a, team_b, int(batch_size), names, workers, store, int(commit_every), bar, backend,
                    ray_address, act_timeout_s, stall_s, replays, specs, seed)  # fmt: skip
        records = store.load(specs, seed) if store is not None else records_frame(new)  # on disk is what counts
        summary = summarize(records)
        if store is not None and len(records) == games:
            store.write_summary(summary)
    finally:
        bar.close()
        if store is not None:
            store.unlock()
    return TournamentResult(records, summary, store.path if store else None, len(new))


def _checked(
    games: int, seed: int, seats: str, batch_size: int, backend: str, act_timeout_s: float | None,
    ray_address: str | None, stall_s: float | None, workers: int | None, resume: bool, out: str | Path | None,
    record: int | None,
) -> tuple[float | None, int | None]:  # fmt: skip
    """The per-call limit (a float, as the manifest records it) and the number of workers (every core by default
    on the local backend), after refusing what cannot run, before anything is built or written."""
    if games < 0:
        raise ValueError(f"games must be >= 0, got {games}")
    if not 0 <= seed <= MAX_ROOT_SEED:
        raise ValueError(f"seed must be in 0..2**63-1, got {seed}")
    if seats not in SEAT_MODES:
        raise ValueError(f"seats must be one of {SEAT_MODES}, got {seats!r}")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be at least 1, got {batch_size}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if act_timeout_s is not None:
        act_timeout_s = float(act_timeout_s)
        if not 0 < act_timeout_s < math.inf:
            raise ValueError(f"act_timeout_s must be a positive number of seconds or None, got {act_timeout_s}")
    if ray_address is not None and backend != "ray":
        raise ValueError("ray_address is for the ray backend")
    if stall_s is not None and not 0 < float(stall_s) < math.inf:
        raise ValueError(f"stall_s must be a positive number of seconds or None, got {stall_s}")
    if workers is None and backend == "local":
        workers = available_cores()
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    workers = None if workers is None else int(workers)
    if resume and out is None:
        raise ValueError("resume needs the results folder (out)")
    if record is not None and (out is None or int(record) < 0 or backend != "local"):
        raise ValueError("record needs the local backend, the results folder (out) and a number of games >= 0")
    return act_timeout_s, workers


def _prepare(team_a: TeamSpec, team_b: TeamSpec, backend: str, workers: int | None) -> None:
    """Fail early on what would otherwise fail inside a worker or a Ray task, and start the workers' fork server
    while this process sets up."""
    if backend == "ray":
        import_ray()  # a BackendError now, before anything is written, when Ray is not installed
    for team in (team_a, team_b):  # a bad config fails here, before anything runs or is written
        try:
            team.build()
        except TypeError as e:
            raise ValueError(f"team {team}: cannot build the agent ({e})") from e
    if backend == "local" and workers > 1:
        start_server()  # the workers' fork server loads its modules while this process sets up (torch if they need it)


def _run_entry(
    command: str | None, backend: str, workers: int | None, batch_size: int, act_timeout_s: float | None,
    stall_s: float | None, record: int | None,
) -> dict:  # fmt: skip
    """This call's entry in the manifest's runs: how the games were played, where and with what limits (a resume
    adds its own)."""
    run = {"command": command, "backend": backend, "workers": workers, "batch_size": batch_size,
           "act_timeout_s": act_timeout_s, "stall_s": stall_s, **provenance()}  # fmt: skip
    if record is not None:
        run["record"] = int(record)
    return run


def _manifest(team_a: TeamSpec, team_b: TeamSpec, games: int, seed: int, seats: str, pairing: int, run: dict) -> dict:
    """The results folder's manifest: the config a resume must match, the seeding rule and this call's run."""
    config = {
        "team_a": team_a.to_json(),
        "team_b": team_b.to_json(),
        "games": games,
        "seed": seed,
        "seats": seats,
        "pairing": pairing,
        "seed_purpose": TOURNAMENT,
    }
    return {
        "format": FORMAT,
        "config": config,
        "seeds": tournament_seed_text(seed, pairing),
        "runs": [run],
    }


def _open_store(
    store: TournamentStore, manifest: dict, run: dict, resume: bool, specs: list[GameSpec], seed: int
) -> pd.DataFrame:
    """Lock and open the results folder and read what it holds, checked against this tournament's games before a
    game is played; the lock stays held for the caller unless opening fails (a different tournament, a damaged
    file)."""
    store.lock()
    try:
        resuming = resume and store.manifest_path.exists()
        store.open(manifest, resume)
        recorded = store.load(specs, seed)  # checks every recorded file before anything is written
        store.remove_stale_temporaries()
        if resuming:
            store.add_run(run)
    except BaseException:
        store.unlock()
        raise
    return recorded


def _progress_bar(total: int, initial: int, enabled: bool, desc: str):
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, unit="game", desc=desc, disable=not enabled, smoothing=0.05,
        mininterval=0.5, dynamic_ncols=True, file=sys.stderr,
    )  # fmt: skip


def _missing(specs: list[GameSpec], recorded: pd.DataFrame, max_new_games: int | None) -> tuple[list[GameSpec], int]:
    """The games still to play in game order (at most `max_new_games` of them) and how many are recorded."""
    done = set(int(g) for g in recorded["game"])
    missing = [g for g in specs if g.index not in done]
    if max_new_games is not None:
        missing = missing[: max(0, int(max_new_games))]
    return missing, len(done)


def _play(
    missing, team_a, team_b, batch_size, names, workers, store, commit_every, bar, backend, ray_address,
    act_timeout_s, stall_s, replays, specs, seed,
) -> list[dict]:  # fmt: skip
    """Play the missing games on `backend`. A stall's message says what it left recorded, so the person knows
    whether a resume can finish the tournament."""
    if backend != "local":
        return _run_blocks(missing, team_a, team_b, batch_size, names, workers, store, commit_every, bar, backend,
                           ray_address, act_timeout_s)  # fmt: skip
    try:
        return _run(missing, team_a, team_b, batch_size, names, workers, store, commit_every, bar, replays,
                    act_timeout_s, stall_s)  # fmt: skip
    except StallError as e:
        if store is None:
            raise StallError(f"{e}; nothing was kept (no results folder)") from None
        kept = len(store.load(specs, seed))
        where = f"{kept} of {len(specs)} games are recorded in {store.path}: resume to play the rest"
        raise StallError(f"{e}; {where}") from None


def _run(
    missing, team_a, team_b, batch_size, names, workers, store, commit_every, bar, record=None, act_timeout_s=None,
    stall_s=DEFAULT_STALL_S,
) -> list:  # fmt: skip
    """Play the missing games in-process (one worker) or on a process pool sharing one queue of games."""
    global _shared
    if not missing:
        return []
    workers = min(workers, len(missing))
    batch = min(batch_size, math.ceil(len(missing) / workers))  # no empty slots when games are few
    ctx = context()
    heartbeats = [Heartbeat(ctx) for _ in range(workers)] if workers > 1 else None
    shared = _Shared(missing, ctx.Value("q", 0), ctx.Value("q", 0), ctx.Value("b", 0), heartbeats, ctx.Value("q", 0))
    args = (team_a, team_b, batch, names, None if store is None else str(store.path), commit_every, record,
            act_timeout_s)  # fmt: skip
    if workers == 1:
        _shared = shared
        try:
            return _work(*args, tick=bar.update)
        finally:
            _shared = None
    return _run_pool(ctx, shared, args, workers, team_a, team_b, act_timeout_s, stall_s, bar)


def _run_pool(ctx, shared: _Shared, args: tuple, workers: int, team_a, team_b, act_timeout_s, stall_s, bar) -> list:
    """`workers` processes each run `_work(*args)` on the shared queue, watched.

    The watchdog (`workers.Watchdog`, floor `stall_s`; None: not watched) finds a stuck worker; then no more games
    are handed out, the others finish and commit the games in their batches, the pool is stopped and a StallError
    says where the stuck worker was.
    """
    base = bar.n
    registrations = portable_registrations(team_agent_names(team_a, team_b))
    _warm_up(team_a, team_b, act_timeout_s)  # fills numba's cache and checks the agents build, before the pool
    executor = ProcessPoolExecutor(
        workers,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(shared, registrations, max(1, available_cores() // workers), dict(os.environ)),
    )
    watchdog = Watchdog(shared.heartbeats, stall_s)
    new: list[dict] = []
    stuck: dict[int, Stuck] = {}  # pid -> what the watchdog found
    try:
        pending = {executor.submit(_work, *args) for _ in range(workers)}
        while len(pending) > len(stuck):  # once stuck workers are found, the others still finish their batches
            finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            for future in finished:
                new.extend(future.result())
            bar.update(base + shared.finished.value - bar.n)
            found = watchdog.check(skip=stuck)
            if found is not None:
                stuck[found.pid] = found
                shared.stop.value = 1  # no game is handed out any more
    except BrokenProcessPool as e:
        _terminate(executor)
        raise WorkerStartError(str(e)) from e
    except BaseException:
        _terminate(executor)
        raise
    if stuck:
        _terminate(executor)  # the stuck workers are killed here (the pool would kill the others with them)
        for pid in stuck:
            _kill(pid)
        what = "; ".join(str(s) for s in stuck.values())
        raise StallError(f"{what}. Stopped, after the other workers finished the games they had in play")
    executor.shutdown(wait=True)
    return new


def _kill(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def _run_blocks(
    missing, team_a, team_b, batch_size, names, workers, store, block, bar, backend, ray_address, act_timeout_s=None,
) -> list[dict]:  # fmt: skip
    """Play the missing games as units of `block` games on `backend`; commit each block here as it returns."""
    new: list[dict] = []

    def commit(key: str, records: list[dict]) -> None:
        if store is not None:
            store.commit(records)
        new.extend(records)

    units = [
        Unit(
            key=f"games-{chunk[0].index:09d}-n{len(chunk)}",
            target=play_block,
            kwargs={
                "team_a": team_a.to_json(),
                "team_b": team_b.to_json(),
                "games": [[g.index, g.seed, g.seats_a, g.root] for g in chunk],
                "batch_size": batch_size,
                "names": list(names),
                "act_timeout_s": act_timeout_s,
            },
            work=len(chunk),
        )
        for chunk in (missing[i : i + block] for i in range(0, len(missing), block))
    ]
    log_dir = store.path / "logs" if store is not None else None
    run_units(units, backend, workers, ray_address, log_dir=log_dir, on_result=commit, bar=bar)
    new.sort(key=lambda r: r["game"])
    return new


WARM_UP_ALLOWANCE = 30  # the warm-up's calls compile the agents' code: they get this many times the per-call limit


def _warm_up(team_a: TeamSpec, team_b: TeamSpec, act_timeout_s: float | None = None) -> None:
    """Load compiled code (the loop's, the engine's, each agent's first act) once, before the workers fork.

    Compiling is not the agent's fault and can take longer than a call's limit on a cold cache, so these calls
    get WARM_UP_ALLOWANCE times the limit (a hang here still ends). Agent faults are ignored here; the real
    games record them.
    """
    if act_timeout_s is not None:
        act_timeout_s = act_timeout_s * WARM_UP_ALLOWANCE
    warm_up()
    env = BatchedPommerman(1, auto_reset=False, seeds=[0])
    env.reset()
    acting = np.array([[True, False]])
    for team, seats in ((team_a, np.array([[0, 2]])), (team_b, np.array([[1, 3]]))):
        with contextlib.suppress(Exception), TimeLimit(act_timeout_s) as limit:
            agent = team.build()
            limit("reset", agent.reset, np.array([0]))
            limit("act", agent.act, env.observations, seats, acting, env.streams)


def _terminate(executor: ProcessPoolExecutor) -> None:
    """Stop a pool at once (Ctrl-C, a failing block): cancel what waits, kill what runs."""
    executor.shutdown(wait=False, cancel_futures=True)
    terminate = getattr(executor, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(executor, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            process.terminate()
