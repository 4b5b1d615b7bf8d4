"""What a worker process starts with: the fork server imports this once and forks every worker from it.

It loads the game loop's and the engine's compiled kernels (from numba's cache when the parent has filled it)
and the heuristic, so each worker begins with them instead of loading them itself. It starts no thread pool.
"""

import baselines.heuristic  # noqa: F401

from . import backends, tournament  # noqa: F401 - imported for the workers that fork from here
from .play import warm_up

warm_up()
