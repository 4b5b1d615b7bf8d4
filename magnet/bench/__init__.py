"""Speed benchmarks (`make bench`): measured figures, never timed tests.

Each benchmark module has a `run() -> dict` that returns its figures and a
`table(result) -> str`; `python -m magnet.bench [NAME...]` runs them, prints the
tables and writes `results/bench/<name>.json` with the machine and versions.
"""

from __future__ import annotations

import time
from collections.abc import Callable

BENCHMARKS = ("engine", "heuristic", "tournament", "training", "mctsnet", "magnet")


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
