"""Every worker process the project starts is made here: started clean, watched, and told the user's agents.

A process forked after torch (or numba, or any OpenMP library) started its thread pool inherits locks held by
threads that do not exist in the child, and can block for ever in its first parallel call. So workers start
from a fork server (`forkserver`; `spawn` where there is none), which never ran the parent's threads: it
imports the game loop once (`PRELOAD`) and forks each worker from that clean state. Agents registered in the
parent with `register` travel with the worker's start (`registry.portable_registrations`).

Each worker reports what it is doing through a `Heartbeat` in shared memory: which agent call (build, reset,
act, update) of which agent, since when. A `Watchdog` in the parent reads them; a worker whose current call
has run longer than the larger of a floor and `STALL_FACTOR` times the slowest call any worker finished is
stuck: the caller stops it, keeps what is recorded and says which worker, agent and phase it was in.
docs/PROTOCOL.md#workers gives the measured cost of the start method.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Container, Iterator
from dataclasses import dataclass

# The modules each worker starts with, imported once in the fork server: the game loop with its compiled kernels
# loaded (`worker_start`), and torch with what a learner's first build imports where the workers will need it.
PRELOAD = ["magnet.harness.worker_start"]
TORCH_PRELOAD = ["magnet.harness.worker_start_torch"]
STALL_FACTOR = 10.0  # a call is stuck past this many times the slowest finished call (or the floor)
DEFAULT_STALL_S = 120.0  # the floor: no agent call the project knows takes this long when it is working
PHASES = ("between calls", "build", "reset", "act", "update")  # index 0 is not watched: the loop's own work
_WHO_BYTES = 120
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def start_method() -> str:
    """`forkserver` where the platform has it (Linux, macOS), else `spawn`: never `fork`."""
    return "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"


def context(torch: bool | None = None) -> mp.context.BaseContext:
    """The multiprocessing context every pool and worker process of the project is made from.

    The fork server starts with the first process made from it, importing `PRELOAD`, and `TORCH_PRELOAD` too
    when `torch` (None: when this process has imported what a learner's build does, so its agents need it);
    it then serves every later pool of this process as it is.
    """
    ctx = mp.get_context(start_method())
    if start_method() == "forkserver":
        torch = "torch._dynamo" in sys.modules if torch is None else torch
        extra = TORCH_PRELOAD if torch else []
        ctx.set_forkserver_preload(["__main__", *PRELOAD, *extra])  # __main__: a user's script registers agents
    return ctx


def start_server(torch: bool | None = None) -> None:
    """Start the fork server now (`context`), so that it imports its modules while the caller does other work."""
    if start_method() == "forkserver":
        context(torch)
        from multiprocessing import forkserver

        forkserver.ensure_running()


def available_cores() -> int:
    """The cores this process may run on (its affinity mask on Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def begin(environ: dict[str, str], threads: int | None = None) -> None:
    """What every worker does first: take the parent's environment as it is now (the fork server's is the one the
    parent had when the server started), its share of threads, Ctrl-C left to the parent, end with the parent."""
    os.environ.update(environ)
    for name in set(os.environ) - set(environ):
        del os.environ[name]
    if threads is not None:
        limit_threads(threads)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()


def limit_threads(cpus: int) -> None:
    """Give this process `cpus` threads for torch and OpenMP (set before torch is imported, and after)."""
    for var in THREAD_VARS:
        os.environ[var] = str(cpus)
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != cpus:
        torch.set_num_threads(cpus)


def die_with_parent() -> None:
    """In a worker: end when the process that asked for it ends.

    A worker's parent in the OS's sense is the fork server, which lives as long as any worker does (each holds
    its keep-alive pipe), so PR_SET_PDEATHSIG alone would keep both alive after the driver dies: a daemon thread
    waits on multiprocessing's sentinel of the driver and ends the process when it fires.
    """
    parent = mp.parent_process()
    if parent is not None and parent.sentinel is not None:
        threading.Thread(target=_exit_with, args=(parent.sentinel,), name="die-with-parent", daemon=True).start()
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _exit_with(sentinel: int) -> None:
    from multiprocessing.connection import wait

    wait([sentinel])
    os._exit(1)


# -- the heartbeat ---------------------------------------------------------------------


class Heartbeat:
    """One worker's report to the parent: phase (index into PHASES), since when (time.monotonic, the same
    clock in every process of the machine), the slowest call it finished, its pid, and who (the agent's name).

    Shared memory without a lock: one writer (the worker), and a torn read costs at most one late check.
    """

    def __init__(self, ctx: mp.context.BaseContext | None = None) -> None:
        ctx = ctx or context()
        self._numbers = ctx.RawArray("d", 4)  # phase, since, slowest, pid
        self._who = ctx.RawArray("c", _WHO_BYTES)
        self._numbers[1] = time.monotonic()

    def enter(self, phase: int, who: str) -> float:
        now = time.monotonic()
        encoded = who.encode(errors="replace")[: _WHO_BYTES - 1]
        if self._who.value != encoded:
            self._who.value = encoded
        self._numbers[1] = now
        self._numbers[0] = phase
        return now

    def leave(self, started: float) -> None:
        took = time.monotonic() - started
        self._numbers[0] = 0
        if took > self._numbers[2]:
            self._numbers[2] = took

    def claim(self) -> None:
        """Mark this heartbeat as the calling process's (its pid) and its state as fresh."""
        self._numbers[3] = os.getpid()
        self._numbers[0] = 0
        self._numbers[1] = time.monotonic()

    @property
    def pid(self) -> int:
        return int(self._numbers[3])

    def read(self) -> tuple[str, str, float, float]:
        """(phase name, who, seconds in this phase, slowest finished call)."""
        phase = int(self._numbers[0])
        return (
            PHASES[phase],
            self._who.value.decode(errors="replace"),
            time.monotonic() - self._numbers[1],
            float(self._numbers[2]),
        )


_heartbeat: Heartbeat | None = None  # this process's, when it is a watched worker


def attach(heartbeat: Heartbeat | None) -> None:
    """Make `heartbeat` the one this process reports to (in a worker, at its start)."""
    global _heartbeat
    _heartbeat = heartbeat
    if heartbeat is not None:
        heartbeat.claim()


@contextlib.contextmanager
def watched(phase: str, who: str) -> Iterator[None]:
    """Report a call of an agent (`phase` one of PHASES[1:]) for the watchdog; free outside a watched worker."""
    heartbeat = _heartbeat
    if heartbeat is None:
        yield
        return
    started = heartbeat.enter(PHASES.index(phase), who)
    try:
        yield
    finally:
        heartbeat.leave(started)


# -- the watchdog ----------------------------------------------------------------------


class WorkerStartError(RuntimeError):
    """A worker process ended before it could do any work."""

    def __init__(self, detail: str) -> None:
        super().__init__(
            f"a worker process ended abruptly ({detail}). Worker processes import the script that started "
            "them, to learn the agents it registers: a script that plays or trains when imported must keep that "
            'code under `if __name__ == "__main__":`. Otherwise see the worker\'s traceback above, or run with '
            "one worker (--workers 1)"
        )


class StallError(RuntimeError):
    """A worker made no progress past the watchdog's limit; it was stopped. The message says where it was."""


@dataclass
class Stuck:
    """What the watchdog found: which worker (its number and pid), in which phase of which agent, for how long."""

    worker: int
    pid: int
    phase: str
    who: str
    seconds: float
    limit: float

    def __str__(self) -> str:
        return (
            f"worker {self.worker} (pid {self.pid}) was stuck for {self.seconds:.0f} s in {self.phase} of "
            f"agent {self.who!r} (the limit: {self.limit:.0f} s, the larger of the stall floor and "
            f"{STALL_FACTOR:g} times the slowest call that finished)"
        )


class Watchdog:
    """Finds a stuck worker among `heartbeats`: one in a watched phase for longer than `limit()`.

    floor_s None: never fires (the watchdog is off).
    """

    def __init__(self, heartbeats: list[Heartbeat], floor_s: float | None = DEFAULT_STALL_S) -> None:
        if floor_s is not None and not floor_s > 0:
            raise ValueError(f"the stall floor must be a positive number of seconds or None, got {floor_s}")
        self.heartbeats = heartbeats
        self.floor_s = floor_s
        self._slowest_ended = 0.0

    def ended(self, heartbeat: Heartbeat) -> None:
        """A worker ended: its slowest call still counts, its heartbeat is no longer watched."""
        self._slowest_ended = max(self._slowest_ended, heartbeat.read()[3])
        self.heartbeats = [h for h in self.heartbeats if h is not heartbeat]

    def limit(self) -> float:
        slowest = max((h.read()[3] for h in self.heartbeats), default=self._slowest_ended)
        return max(float(self.floor_s), STALL_FACTOR * max(slowest, self._slowest_ended))

    def check(self, skip: Container[int] = ()) -> Stuck | None:
        """The worker stuck longest, if any, leaving out the pids in `skip` (found before)."""
        if self.floor_s is None:
            return None
        limit = self.limit()
        worst = None
        for i, heartbeat in enumerate(self.heartbeats):
            phase, who, seconds, _ = heartbeat.read()
            if phase == PHASES[0] or heartbeat.pid == 0 or seconds <= limit:
                continue
            if heartbeat.pid in skip:
                continue
            if worst is None or seconds > worst.seconds:
                worst = Stuck(i, heartbeat.pid, phase, who, seconds, limit)
        return worst
