"""Speed benchmarks (`make bench`): measured figures, never timed tests.

Each benchmark module has a `run() -> dict` that returns its figures and a
`table(result) -> str`; `python -m magnet.bench [NAME...]` runs them, prints the
tables and writes `results/bench/<name>.json` with the machine and versions.
"""

from __future__ import annotations

import time
from collections.abc import Callable

BENCHMARKS = (
    *("engine", "heuristic", "tournament", "workers", "training", "ppo_compare", "mctsnet", "magnet", "profile"),
    "stacking",
)
# Run only when named (`make bench-gpu`): measures nothing without a CUDA device.
ON_REQUEST = ("gpu",)

# Where the reference implementations' figures come from. They are printed beside this machine's figures and
# never divided by them: a ratio means something only between figures of one machine.
REFERENCE_MACHINE = "the project's 2-core x86-64 cloud VM (Intel Xeon), one core, team-competition settings"
REFERENCE_MEASURED = "2026-12"


def reference_measured_on() -> str:
    """Where and when the reference rows were measured, as a benchmark's figures record it."""
    return f"{REFERENCE_MACHINE}, {REFERENCE_MEASURED}"


def reference_note() -> str:
    """The line under a table with reference rows: where and when they were measured."""
    return f"(reference rows: measured on {reference_measured_on()}; shown beside, never divided by)"


def rate(fn: Callable[[], int], min_seconds: float = 1.0, repeats: int = 3) -> float:
    """Best-of-`repeats` throughput of fn (which returns the units it did), units/s."""
    best = 0.0
    for _ in range(repeats):
        units = 0
        start = time.perf_counter()
        while True:
            units += fn()
            elapsed = time.perf_counter() - start
            if elapsed >= min_seconds:
                break
        best = max(best, units / elapsed)
    return best
