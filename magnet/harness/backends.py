"""Where units run: local worker processes or Ray tasks, with the same results either way.

A unit is one independent piece of work: a block of a tournament's games, a
training run of agent x seed, an evaluation of a checkpoint. `run_units`
calls each unit's `target(**kwargs)` on a backend and hands every return value
back to the driver as it arrives (`on_result`), so the driver alone writes the
shared records; a unit that writes its own outputs (a training run and its
checkpoints) writes them atomically and resumes from them when run again.

- `local`: each unit in its own worker process (`workers.context`), at most `workers` at a time, watched
  for a stuck agent call (`workers.Watchdog`).
- `ray`: each unit a Ray task on an existing cluster (`ray_address`) or on a
  local Ray instance started here; units asking for GPUs get them when the
  cluster has any.

Either way a worker that dies mid-unit (killed, out of memory, its node lost)
has the unit run again, up to `retries` times; nothing it did reaches the
driver, so no result is lost or counted twice. A unit that raises fails the
run at once (a deterministic error would only repeat). Every attempt's
stdout and stderr, C-level output included, go to `log_dir/<key>.log`: written
as they happen where the worker shares the driver's machine, and shipped back
with the result from another node. A unit gets `cpus` threads for torch and
OpenMP on both backends, so numeric results do not depend on where it ran.

A unit's paths are read where it runs: on a cluster of several machines a
unit that writes files (a training run) needs its folder on a filesystem
every node mounts at the same path; a tournament's blocks write nothing.
Starting a unit costs tens of milliseconds (a fork here, a task there), so a
unit should be seconds of work or more.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import socket
import sys
import tempfile
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import wait as wait_any
from pathlib import Path
from typing import Any

from ..workers import (
    DEFAULT_STALL_S,
    Heartbeat,
    Watchdog,
    attach,
    available_cores,
    begin,
    context,
    limit_threads,
)

BACKENDS = ("local", "ray")
RETRIES = 3  # further attempts for a unit whose worker died


@dataclass(frozen=True)
class Unit:
    """One unit of work: `target(**kwargs)`, its resources and its share of the progress bar.

    `target` is a module-level function: it travels to the worker by reference (its module and name), and the
    worker imports it only once it has the driver's environment and its share of threads."""

    key: str  # unique within a run; names the log file (may contain "/" for subfolders)
    target: Callable[..., Any]
    kwargs: dict = field(default_factory=dict)
    gpus: float = 0.0  # GPUs asked for (Ray: granted when the cluster has them)
    cpus: int = 1  # CPUs it holds, and its torch/OpenMP threads
    work: int = 1  # how much it advances the progress bar (games of a block; 1 for a training run)


class BackendError(Exception):
    """The backend cannot run (Ray missing or unreachable, a bad option)."""


class UnitError(Exception):
    """A unit failed: it raised, or its worker died more often than the retries allow."""

    def __init__(self, key: str, message: str, log: Path | None = None) -> None:
        where = f" (log: {log})" if log is not None else ""
        super().__init__(f"unit {key!r}: {message}{where}")
        self.key = key


def reference(unit: Unit) -> bytes:
    """The unit's function as a worker loads it (`pickle.loads`, in `execute`): by reference, so its module is
    imported there, after `limit_threads` (a module that loads torch takes its thread count then)."""
    if not callable(unit.target):
        raise ValueError(f"unit {unit.key!r}: target {unit.target!r} is not a function")
    try:
        return pickle.dumps(unit.target)
    except Exception as e:  # noqa: BLE001 - any failure to pickle means a worker cannot have it
        why = f"{type(e).__name__}: {e}"
        raise ValueError(f"unit {unit.key!r}: target {unit.target!r} cannot be sent to a worker process ({why}); "
                         "use a function defined at the top of a module") from e  # fmt: skip


def job(unit: Unit) -> tuple[str, bytes, dict, int]:
    """What a worker is sent of a unit: `execute`'s first arguments (key, function by reference, kwargs, cpus)."""
    return unit.key, reference(unit), unit.kwargs, unit.cpus


def log_path(log_dir: Path | None, key: str) -> Path | None:
    return None if log_dir is None else Path(log_dir) / f"{key}.log"


def _check_units(units: list[Unit]) -> None:
    seen: set[str] = set()
    for unit in units:
        parts = unit.key.split("/")
        if not unit.key or unit.key.startswith("/") or any(p in ("", ".", "..") for p in parts):
            raise ValueError(f"unit key {unit.key!r} is not a plain relative name")
        if unit.key in seen:
            raise ValueError(f"unit key {unit.key!r} appears twice")
        seen.add(unit.key)
        if int(unit.cpus) < 1 or unit.gpus < 0:
            raise ValueError(f"unit {unit.key!r}: cpus must be >= 1 and gpus >= 0")
        reference(unit)  # a target no worker can load fails here, before anything runs


# -- what a worker does with one unit ---------------------------------------------


@contextlib.contextmanager
def _captured(path: Path | None) -> Iterator[dict]:
    """Send fds 1 and 2 and sys.stdout/stderr to `path`, appending, or to a temporary file read back after.

    Both levels: C code writes to the fds, and Python's streams may not be the fds (a test runner's capture).
    """
    out: dict[str, Any] = {"text": None}
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        target = open(path, "ab")  # noqa: SIM115 - closed below
    else:
        target = tempfile.TemporaryFile()  # noqa: SIM115
    streams = sys.stdout, sys.stderr
    for stream in streams:
        with contextlib.suppress(Exception):
            stream.flush()
    saved = os.dup(1), os.dup(2)
    text = open(target.fileno(), "w", buffering=1, encoding="utf-8", errors="replace", closefd=False)  # noqa: SIM115
    try:
        os.dup2(target.fileno(), 1)
        os.dup2(target.fileno(), 2)
        sys.stdout = sys.stderr = text
        yield out
    finally:
        text.flush()
        sys.stdout, sys.stderr = streams
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        text.close()
        if path is None:
            target.seek(0)
            out["text"] = target.read().decode(errors="replace")
        target.close()


def execute(key: str, target: bytes, kwargs: dict, cpus: int, log: str | None, backend: str) -> dict:
    """Run one unit here with its output captured; its value, or the error it raised, as a dict (never raises).

    `target` is the unit's function by reference (`reference`)."""
    limit_threads(int(cpus))
    result: dict[str, Any] = {"ok": False, "value": None, "error": None}
    with _captured(Path(log) if log is not None else None) as out:
        started = time.perf_counter()
        stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        print(f"== {key}: started {stamp} on {backend}, host {socket.gethostname()}, pid {os.getpid()} ==", flush=True)
        try:
            result["value"] = pickle.loads(target)(**kwargs)
            result["ok"] = True
            print(f"== {key}: done in {time.perf_counter() - started:.1f} s ==", flush=True)
        except Exception as e:  # noqa: BLE001 - reported to the driver, which fails the unit
            traceback.print_exc()
            result["error"] = f"{type(e).__name__}: {e}"
            print(f"== {key}: failed after {time.perf_counter() - started:.1f} s ==", flush=True)
    result["log"] = out["text"]
    return result


def noop(seconds: float = 0.0) -> float:
    """A unit that does nothing (for `seconds`): measures the backends' overhead per unit."""
    if seconds:
        time.sleep(seconds)
    return seconds


# -- the driver ----------------------------------------------------------------------


def run_units(
    units: list[Unit],
    backend: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    log_dir: Path | None = None,
    *,
    on_result: Callable[[str, Any], None] | None = None,
    retries: int = RETRIES,
    bar: Any = None,
    desc: str = "units",
    stall_s: float | None = DEFAULT_STALL_S,
) -> dict[str, Any]:
    """Run every unit on `backend`; {key: return value} in the order of `units`.

    `workers` caps the units in flight (default: every core here, or every CPU
    of the Ray cluster). `on_result(key, value)` runs in this process as each
    unit finishes (commit its records there). `bar` is an existing tqdm bar to
    advance by each unit's `work` instead of a new one. `stall_s`: the local backend's watchdog floor
    (`workers.Watchdog`; None: not watched).
    """
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
    if ray_address is not None and backend != "ray":
        raise BackendError("ray_address is for the ray backend")
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    units = list(units)
    _check_units(units)
    if log_dir is not None:
        log_dir = Path(log_dir).resolve()  # workers may not share this process's working directory
        log_dir.mkdir(parents=True, exist_ok=True)
    own_bar = bar is None
    if own_bar:
        from tqdm import tqdm

        bar = tqdm(
            total=sum(u.work for u in units), unit=desc.rstrip("s") or "unit", desc=desc, disable=not progress,
            smoothing=0.05, mininterval=0.5, dynamic_ncols=True, file=sys.stderr,
        )  # fmt: skip
    values: dict[str, Any] = {}

    def finished(unit: Unit, result: dict) -> None:
        path = log_path(log_dir, unit.key)
        if result.get("log") and path is not None:  # from another node: the driver writes it
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "a") as f:
                f.write(result["log"])
        if not result["ok"]:
            raise UnitError(unit.key, f"raised {result['error']}", path)
        values[unit.key] = result["value"]
        if on_result is not None:
            on_result(unit.key, result["value"])
        bar.update(unit.work)

    try:
        if units:
            if backend == "local":
                _run_local(units, workers, ray_address, log_dir, int(retries), finished, stall_s)
            else:
                _run_ray(units, workers, ray_address, log_dir, int(retries), finished)
    finally:
        if own_bar:
            bar.close()
    return {u.key: values[u.key] for u in units}


# -- local processes ------------------------------------------------------------------


def _local_child(conn, work: tuple, log: str | None, heartbeat: Heartbeat, registrations: dict, environ: dict) -> None:
    """A worker (`workers.begin`: the driver's environment, end with it), the driver's agents, its heartbeat; run
    the unit (`job`), send back what came of it."""
    begin(environ)
    from ..agents.registry import adopt

    adopt(registrations)
    attach(heartbeat)
    result = execute(*work, log, "local")
    result["log"] = None  # same machine: already in the log file
    conn.send(result)
    conn.close()


def _run_local(units, workers, ray_address, log_dir, retries, finished, stall_s=DEFAULT_STALL_S) -> None:
    """Each unit in a worker process of its own, at most `workers` at once. A unit whose worker is stuck in one
    agent call (`workers.Watchdog`, floor `stall_s`) is stopped at once; the running units finish, no new one
    starts, and a UnitError names the stuck unit, agent and phase."""
    from ..agents.registry import portable_registrations

    workers = min(int(workers) if workers is not None else available_cores(), len(units))
    ctx = context(torch=True)  # units are mostly training runs
    registrations = portable_registrations()
    queue = deque((unit, 0) for unit in units)  # (unit, attempts so far)
    running: dict[Any, tuple[Unit, int, Any, Heartbeat]] = {}  # receiving end -> (unit, attempt, process, beat)
    watchdog = Watchdog([], stall_s)
    stalled: list[tuple[str, str]] = []  # (unit key, what the watchdog found)
    try:
        while queue or running:
            while queue and not stalled and len(running) < workers:
                unit, attempt = queue.popleft()
                log = log_path(log_dir, unit.key)
                receive, send = ctx.Pipe(duplex=False)
                heartbeat = Heartbeat(ctx)
                where = None if log is None else str(log)
                process = ctx.Process(
                    target=_local_child, args=(send, job(unit), where, heartbeat, registrations, dict(os.environ))
                )
                process.start()
                send.close()
                running[receive] = (unit, attempt, process, heartbeat)
                watchdog.heartbeats.append(heartbeat)
            if not running:
                break
            ready = wait_any(list(running), timeout=0.5)
            stuck = watchdog.check()
            if stuck is not None:
                receive = next(r for r, entry in running.items() if entry[3].pid == stuck.pid)
                unit, _, process, heartbeat = running.pop(receive)
                process.kill()
                process.join()
                receive.close()
                watchdog.ended(heartbeat)
                text = str(stuck).replace(f"worker {stuck.worker} ", "its worker ", 1)
                stalled.append((unit.key, text))
                print(f"magnet-bench: unit {unit.key!r}: {text}; stopped it. The {len(running)} running units "
                      "finish, no new one starts (rerun the command to continue)", file=sys.stderr)  # fmt: skip
                continue
            for receive in ready:
                unit, attempt, process, heartbeat = running.pop(receive)
                try:
                    result = receive.recv()
                except EOFError:  # the worker died before it sent anything
                    result = None
                receive.close()
                process.join()
                watchdog.ended(heartbeat)
                if result is None:
                    if attempt >= retries:
                        raise UnitError(
                            unit.key, f"its worker died {attempt + 1} times (exit code {process.exitcode})",
                            log_path(log_dir, unit.key),
                        )  # fmt: skip
                    queue.appendleft((unit, attempt + 1))
                    continue
                finished(unit, result)
        if stalled:
            key, text = stalled[0]
            more = "".join(f"; unit {k!r}: {t}" for k, t in stalled[1:])
            raise UnitError(key, f"{text}{more}; stopped (rerun to continue)", log_path(log_dir, key))
    finally:
        for receive, (_, _, process, _) in running.items():
            with contextlib.suppress(Exception):
                process.kill()
                process.join(timeout=5)
            receive.close()


# -- Ray ------------------------------------------------------------------------------


def import_ray():
    try:
        import ray
    except ImportError as e:
        raise BackendError("the ray backend needs Ray: pip install 'magnet-bench[ray]'") from e
    return ray


def _ray_task(key: str, target: bytes, kwargs: dict, cpus: int, log: str | None, driver_node: str) -> dict:
    """A Ray task: on the driver's node the log is written in place; elsewhere it travels back with the result."""
    import ray

    same_node = ray.get_runtime_context().get_node_id() == driver_node
    return execute(key, target, kwargs, cpus, log if same_node else None, "ray")


@contextlib.contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray, connected: the running session, the cluster at `address`, or a new local instance (shut down after)."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": "WARNING"}
    if address is None and not os.environ.get("RAY_ADDRESS"):  # a new instance: its size is ours to choose
        options["num_cpus"] = num_cpus
    try:
        ray.init(address=address, **options)
    except Exception as e:  # noqa: BLE001 - any failure to connect is the cluster's
        raise BackendError(f"cannot start or reach Ray{f' at {address}' if address else ''}: {e}") from e
    try:
        yield ray
    finally:
        ray.shutdown()


def gpu_request(gpus: float, node_gpus: list[float]) -> float:
    """The GPUs to ask Ray for: none on a cluster without any, at most what its largest node has (else it waits)."""
    most = max(node_gpus, default=0.0)
    return min(float(gpus), most) if most > 0 else 0.0


def _run_ray(units, workers, ray_address, log_dir, retries, finished) -> None:
    with ray_session(ray_address, workers) as ray:
        resources = ray.cluster_resources()
        node_gpus = [float(n.get("Resources", {}).get("GPU", 0.0)) for n in ray.nodes() if n.get("Alive")]
        limit = int(workers) if workers is not None else max(1, int(resources.get("CPU", 1)))
        remote = ray.remote(_ray_task)
        driver_node = ray.get_runtime_context().get_node_id()
        queue = deque(units)
        running: dict[Any, Unit] = {}
        try:
            while queue or running:
                while queue and len(running) < limit:
                    unit = queue.popleft()
                    log = log_path(log_dir, unit.key)
                    ref = remote.options(
                        name=unit.key, num_cpus=unit.cpus, num_gpus=gpu_request(unit.gpus, node_gpus),
                        max_retries=retries, retry_exceptions=False,
                    ).remote(*job(unit), None if log is None else str(log), driver_node)  # fmt: skip
                    running[ref] = unit
                ready, _ = ray.wait(list(running), num_returns=1)
                for ref in ready:
                    unit = running.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayError as e:  # the worker or its node died more often than retries
                        raise UnitError(unit.key, f"{type(e).__name__}: {e}", log_path(log_dir, unit.key)) from e
                    finished(unit, result)
        finally:
            for ref in running:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
