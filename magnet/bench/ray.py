"""Ray backend speed: tournament games/s on Ray against local workers, and the cost of one unit on each backend.

Tournament: heuristic against heuristic, `tournament()` end to end with
nothing written, on `local` with 2 worker processes and on a local Ray
instance with 2 CPUs (blocks of `commit_every` games, one Ray task each). Ray
is timed twice: the first tournament after the instance starts (its worker
processes import the project and load the compiled code) and then with warm
workers, as on a running cluster; the instance's start-up is given apart.
Overhead per unit: empty units (`backends.noop`) through `run_units`, one at a
time (the round trip of one unit) and 2 at a time (units/s).

`python -m magnet.bench.ray [--quick]` prints the table and writes results/bench/ray.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..harness.backends import Unit, import_ray, noop, run_units
from ..harness.tournament import DEFAULT_BATCH, tournament
from ..provenance import provenance
from .tournament import parallel_control

TARGETS = {"ray_over_local": 0.8}


def _tournament_rate(games: int, backend: str, block: int | None = None) -> dict:
    start = time.perf_counter()
    result = tournament("heuristic", "heuristic", games, seed=2, workers=2, batch_size=DEFAULT_BATCH,
                        commit_every=block, backend=backend, progress=False)  # fmt: skip
    elapsed = time.perf_counter() - start
    return {"games_per_s": games / elapsed, "seconds": elapsed, "games": games, "wins": result.summary["wins"]}


def _unit_overhead(backend: str, n: int, workers: int) -> dict:
    units = [Unit(f"noop-{i}", noop) for i in range(n)]
    start = time.perf_counter()
    run_units(units, backend, workers=workers, progress=False)
    elapsed = time.perf_counter() - start
    return {"units": n, "workers": workers, "seconds": elapsed, "ms_per_unit": 1000 * elapsed / n}


def run(quick: bool = False) -> dict:
    import torch

    torch.set_num_threads(1)
    ray = import_ray()
    games = 256 if quick else 1000
    repeats = 1 if quick else 2
    tournament("heuristic", "heuristic", 4, seed=2, workers=1, progress=False)  # load compiled code here
    local_runs = [_tournament_rate(games, "local") for _ in range(repeats)]
    local_units = {"one_at_a_time": _unit_overhead("local", 20, 1), "two_at_a_time": _unit_overhead("local", 40, 2)}

    start = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    ray_start = time.perf_counter() - start
    try:
        cold = _tournament_rate(games, "ray")  # the default block: two batches
        warm = {
            str(block): max((_tournament_rate(games, "ray", block) for _ in range(repeats)),
                            key=lambda r: r["games_per_s"])
            for block in (DEFAULT_BATCH, 2 * DEFAULT_BATCH, 4 * DEFAULT_BATCH)
        }  # fmt: skip
        ray_units = {"one_at_a_time": _unit_overhead("ray", 100, 1), "two_at_a_time": _unit_overhead("ray", 400, 2)}
        local_runs.append(_tournament_rate(games, "local"))  # again, beside Ray's idle daemons
    finally:
        ray.shutdown()
    local = max(local_runs, key=lambda r: r["games_per_s"])  # the best local run: the ratio errs against Ray
    best = max(warm.values(), key=lambda r: r["games_per_s"])
    return {
        "games": games,
        "batch": DEFAULT_BATCH,
        "ray_version": ray.__version__,
        "local_2_workers": local,
        "local_2_workers_runs": [r["games_per_s"] for r in local_runs],
        "ray_start_seconds": ray_start,
        "ray_2_cpus_first": cold,
        "ray_2_cpus_warm_by_block": warm,
        "ray_over_local": warm[str(2 * DEFAULT_BATCH)]["games_per_s"] / local["games_per_s"],  # the default block
        "ray_over_local_best_block": best["games_per_s"] / local["games_per_s"],
        "ray_first_over_local": cold["games_per_s"] / local["games_per_s"],
        "unit_overhead": {"local": local_units, "ray": ray_units},
        "control_speedup_2_processes": parallel_control(),
        "targets": TARGETS,
    }


def table(f: dict) -> str:
    rows = [
        (f"local, 2 workers, B={f['batch']}", f"{f['local_2_workers']['games_per_s']:,.0f} games/s", ""),
        (f"ray, 2 CPUs, first run (workers start), blocks of {2 * f['batch']}",
         f"{f['ray_2_cpus_first']['games_per_s']:,.0f} games/s", f"{f['ray_first_over_local']:.2f}x local"),
    ]  # fmt: skip
    for block, r in f["ray_2_cpus_warm_by_block"].items():
        ratio = r["games_per_s"] / f["local_2_workers"]["games_per_s"]
        rows.append((f"ray, 2 CPUs, warm workers, blocks of {block}", f"{r['games_per_s']:,.0f} games/s",
                     f"{ratio:.2f}x local (target >= {f['targets']['ray_over_local']})"))  # fmt: skip
    rows.append(("ray: start a local instance", f"{f['ray_start_seconds']:.1f} s", ""))
    for backend, runs in f["unit_overhead"].items():
        one, two = runs["one_at_a_time"], runs["two_at_a_time"]
        rows.append((f"{backend}: one empty unit, round trip", f"{one['ms_per_unit']:.1f} ms", ""))
        rows.append((f"{backend}: empty units, 2 at a time", f"{1000 / two['ms_per_unit']:,.0f} units/s", ""))
    rows.append(("control: 2 processes / 1, pure Python", f"{f['control_speedup_2_processes']:.2f}",
                 "(below 2: the machine lends less than 2 free cores now)"))  # fmt: skip
    width = max(len(r[0]) for r in rows)
    lines = [f"Ray backend, heuristic vs heuristic, {f['games']} games (Ray {f['ray_version']})", "-" * (width + 50)]
    lines += [f"{name:<{width}}  {value:>16}  {note}" for name, value, note in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m magnet.bench.ray", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench", help="folder for the JSON results")
    parser.add_argument("--quick", action="store_true", help="shorter timings (for a smoke check)")
    args = parser.parse_args(argv)
    figures = run(quick=args.quick)
    print(table(figures))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "ray.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"benchmark": "ray", **provenance(), "figures": figures}, indent=2) + "\n")
    tmp.replace(path)
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
