"""Tournament speed: heuristic-vs-heuristic game-steps/s on one core, and games/s with 1 and 2 workers.

Game-steps/s is the harness's own loop (`play_games`: 4 heuristic seats called
seat by seat, the engine, observations and the per-game records) on one
batch in one process. Games/s is `tournament()` end to end (worker start-up
included, after the process's first pool: `magnet.bench.workers` times that one), heuristic against heuristic,
nothing written.
"""

from __future__ import annotations

import time

from ..agents import make
from ..harness.play import play_games
from ..harness.tournament import DEFAULT_BATCH, tournament, tournament_games
from . import reference_measured_on, reference_note

# The reference's 4 SimpleAgents with its forward model, measured on REFERENCE_MACHINE. pomcpp's own
# SimpleAgents are not listed: no figure of them on a known machine is at hand.
REFERENCE = {"reference, 4 SimpleAgents (Python)": 162}
TARGETS = {"heuristic_steps_per_s": 100_000, "heuristic_steps_per_s_aim": 400_000, "speedup_2_workers": 1.8}


def heuristic_steps(batch: int, games: int) -> dict:
    """Game-steps/s of `games` heuristic-vs-heuristic games on one batch (one core)."""
    specs = tournament_games(seed=1, games=games)
    play_games(make("heuristic"), make("heuristic"), specs[: min(batch, 8)], batch)  # load compiled code
    start = time.perf_counter()
    records = play_games(make("heuristic"), make("heuristic"), specs, batch)
    elapsed = time.perf_counter() - start
    steps = sum(r["length"] for r in records)
    return {"game_steps_per_s": steps / elapsed, "games": games, "mean_length": steps / games, "seconds": elapsed}


def tournament_rate(workers: int, games: int, batch: int) -> dict:
    """Games/s of a tournament on `workers` processes, once this process has started its workers' fork server
    (its one-time start is the `workers` benchmark's first-pool figure)."""
    tournament("heuristic", "heuristic", 4, seed=2, workers=workers, batch_size=2, progress=False)  # warm
    start = time.perf_counter()
    result = tournament("heuristic", "heuristic", games, seed=2, workers=workers, batch_size=batch, progress=False)
    elapsed = time.perf_counter() - start
    return {"games_per_s": games / elapsed, "games": games, "seconds": elapsed, "wins": result.summary["wins"]}


def _spin(n: int) -> int:
    total = 0
    for i in range(n):
        total += i
    return total


def parallel_control(n: int = 5_000_000) -> float:
    """This machine's own 2-process speedup on a pure-Python loop: what 2 workers can hope for right now.

    On a shared host the second core is not always there; the control says so.
    """
    from ..workers import context

    start = time.perf_counter()
    _spin(n)
    one = time.perf_counter() - start
    with context().Pool(2) as pool:
        start = time.perf_counter()
        pool.map(_spin, [n, n])
        two = time.perf_counter() - start
    return 2 * one / two


def run(quick: bool = False) -> dict:
    games = 128 if quick else 1000
    steps = {str(b): heuristic_steps(b, max(games, 2 * b)) for b in (64, 256)}
    rates = {str(w): tournament_rate(w, games, DEFAULT_BATCH) for w in (1, 2)}
    return {
        "heuristic_steps": steps,
        "tournament": rates,
        "speedup_2_workers": rates["2"]["games_per_s"] / rates["1"]["games_per_s"],
        "control_speedup_2_processes": parallel_control(),
        "reference_steps_per_s": REFERENCE,
        "reference_measured_on": reference_measured_on(),
        "targets": TARGETS,
    }


def table(f: dict) -> str:
    t = f["targets"]
    rows = [
        (f"heuristic x4, B={b} (game-steps/s, one core)", e["game_steps_per_s"],
         f">= {t['heuristic_steps_per_s']:,} (aim {t['heuristic_steps_per_s_aim']:,})")
        for b, e in f["heuristic_steps"].items()
    ]  # fmt: skip
    rows += [
        (f"tournament, {w} worker{'s' if w != '1' else ''}, B={DEFAULT_BATCH} (games/s)", e["games_per_s"], "")
        for w, e in f["tournament"].items()
    ]
    rows += [(name, value, "") for name, value in f["reference_steps_per_s"].items()]
    width = max(len(r[0]) for r in rows)
    lines = ["Tournament speed, heuristic vs heuristic", "-" * (width + 40)]
    lines += [f"{name:<{width}}  {value:>12,.0f}  {target}" for name, value, target in rows]
    lines.append(f"{'2 workers / 1 worker':<{width}}  {f['speedup_2_workers']:>12.2f}  >= {t['speedup_2_workers']}")
    control = f"{'control: 2 processes / 1, pure Python':<{width}}  {f['control_speedup_2_processes']:>12.2f}"
    lines.append(control + "  (below 2: the machine lends less than 2 free cores now)")
    mean_len = f["heuristic_steps"]["64"]["mean_length"]
    lines.append(f"(heuristic games last {mean_len:.0f} steps on average)")
    lines.append(reference_note())
    return "\n".join(lines)
