"""The benchmarks' clocks: wall and CPU seconds by part of a loop, and functions timed in place.

`Timers.part` is the clock the training harness's `TrainingRound.play` takes, so a benchmark times the
harness's own loop phase by phase instead of a copy of it; `patched` times functions called inside those
phases (a learner's encoding, its networks) without touching their code.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager


class Timers:
    """Wall and CPU seconds per part of the loop; functions called inside a part count as `<part>.<function>`."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = defaultdict(float)
        self.cpu: dict[str, float] = defaultdict(float)
        self.section = ""

    def clear(self) -> None:
        self.wall.clear()
        self.cpu.clear()

    @contextmanager
    def timing(self, key: str) -> Iterator[None]:
        w, c = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.wall[key] += time.perf_counter() - w
            self.cpu[key] += time.process_time() - c

    @contextmanager
    def part(self, name: str) -> Iterator[None]:
        """Time a part of the loop; wrapped functions called inside it count as `<name>.<function>`."""
        outer, self.section = self.section, name
        try:
            with self.timing(name):
                yield
        finally:
            self.section = outer

    def wrap(self, name: str, fn: Callable) -> Callable:
        """fn timed as `<current part>.<name>`."""

        def timed(*args, **kwargs):
            with self.timing(f"{self.section}.{name}"):
                return fn(*args, **kwargs)

        return timed


def timed_steps(rnd, first: int, seeds, steps: int, warm_steps: int, clock=None, on_start=None, sync=None
                ) -> tuple[int, float]:  # fmt: skip
    """Play a training round's first `warm_steps + steps` harness steps (`TrainingRound.play`, `clock` its phase
    clock); the learner team steps and wall seconds of the last `steps`. `on_start` runs when the clock starts;
    `sync`, before each reading of the clock, waits for an asynchronous device."""
    if warm_steps < 1:
        raise ValueError(f"warm_steps must be at least 1 (the clock starts after them), got {warm_steps}")
    played, team_steps, start = 0, 0, 0.0
    sync = sync or (lambda: None)

    def on_step(k: int) -> None:
        nonlocal played, team_steps, start
        played += 1
        if played == warm_steps:
            sync()
            if on_start is not None:
                on_start()
            start = time.perf_counter()
        elif played > warm_steps:
            team_steps += k

    rnd.play(first, len(seeds), seeds, on_step, clock=clock, batch_steps=warm_steps + steps)
    sync()
    return team_steps, time.perf_counter() - start


_MISSING = object()


@contextmanager
def patched(target, names: list[str], timers: Timers, label: str | None = None) -> Iterator[None]:
    """Time every call of `target`'s attributes `names` (a module's functions, a class's methods, an object's
    bound methods) while inside, as `Timers.wrap` does, each under its own name or under `label`; the attributes
    are restored on the way out."""
    own = vars(target)
    saved = {n: own.get(n, _MISSING) for n in names}
    try:
        for n in names:
            setattr(target, n, timers.wrap(label or n, getattr(target, n)))
        yield
    finally:
        for n, fn in saved.items():
            if fn is _MISSING:
                delattr(target, n)  # an object's method: its class's again
            else:
                setattr(target, n, fn)
