"""What starting worker processes costs: a tournament's and a suite's pool, first in a process and later.

Workers start from a fork server (`magnet.workers`), never by forking the caller: the first pool of a process
starts the server, which imports the game loop (and torch's learner parts where they are needed) once; later
pools fork from it. Each figure is a fresh Python process, so the first pool's figure includes the server's
start. `fork` is timed beside for the heuristic only: forked workers of a torch agent can block for ever
(docs/PROTOCOL.md#workers), which is why it is not used.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

PROBE = textwrap.dedent(
    """
    import json, sys, time
    import magnet.workers as workers
    if sys.argv[1] == "fork":
        workers.start_method = lambda: "fork"
    from magnet.harness.backends import Unit, noop, run_units
    from magnet.harness.tournament import tournament

    def timed(fn):
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start

    if __name__ == "__main__":
        agent, games = sys.argv[2], int(sys.argv[3])
        tournament(agent, "heuristic", 2, 0, workers=1, progress=False)  # imports and compiled code, not timed
        play = lambda w: tournament(agent, "heuristic", games, 0, workers=w, batch_size=games // 2, progress=False)
        one = timed(lambda: play(1))
        first, later = timed(lambda: play(2)), timed(lambda: play(2))
        units = [Unit(f"u{i}", noop) for i in range(8)]
        suite_later = timed(lambda: run_units(units, workers=2, progress=False))
        print(json.dumps({"one_worker_s": one, "first_pool_s": first, "later_pool_s": later,
                          "eight_units_s": suite_later}))
    """
)


def measure(method: str, agent: str, games: int) -> dict:
    """One fresh process: the same games on one worker, then on a first and a later pool of two."""
    out = subprocess.run(
        [sys.executable, "-c", PROBE, method, agent, str(games)], capture_output=True, text=True, check=True,
        timeout=600,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False) -> dict:
    games = 8 if quick else 16
    rows = {
        "forkserver, heuristic": measure("forkserver", "heuristic", games),
        "fork, heuristic": measure("fork", "heuristic", games),
        "forkserver, ppo-best": measure("forkserver", "ppo-best", games),
    }
    return {"games": games, "rows": rows}


def table(figures: dict) -> str:
    head = f"{'start method, team A':<24}{'1 worker s':>11}{'first pool s':>13}{'later pool s':>13}{'8 units s':>10}"
    lines = [f"{figures['games']} games against the heuristic team; 8 empty suite units on 2 workers", head]
    lines.append("-" * len(head))
    for name, r in figures["rows"].items():
        lines.append(
            f"{name:<24}{r['one_worker_s']:>11.2f}{r['first_pool_s']:>13.2f}{r['later_pool_s']:>13.2f}"
            f"{r['eight_units_s']:>10.2f}"
        )
    return "\n".join(lines)
