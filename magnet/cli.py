"""The `magnet-bench` command line."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

TOURNAMENTS_DIR = Path("results") / "tournaments"
DEFAULT_BATCH = 128  # = magnet.harness.tournament.DEFAULT_BATCH (not imported: `magnet-bench agents` stays light)


def _pct(rate: float | None, ci: list[float] | None) -> str:
    if rate is None:
        return f"{'-':>6} {'':>15}"
    return f"{100 * rate:6.1f} [{100 * ci[0]:5.1f}, {100 * ci[1]:5.1f}]"


def tournament_table(summary: dict, team_a: str, team_b: str, seed: int) -> str:
    """Team A's win / tie / loss % with Wilson 95% intervals and mean length, overall and per seat assignment."""
    head = f"{'team A seats':<13}{'games':>7}  {'win %  [95% CI]':>22}  {'tie %  [95% CI]':>22}  "
    head += f"{'loss %  [95% CI]':>22}  {'mean length':>11}"
    lines = [f"{team_a} (team A) vs {team_b} (team B), root seed {seed}", head, "-" * len(head)]
    rows = [("all", summary), ("0 and 2", summary["by_seats"]["02"]), ("1 and 3", summary["by_seats"]["13"])]
    for label, s in rows:
        length = "-" if s["mean_length"] is None else f"{s['mean_length']:.1f}"
        lines.append(
            f"{label:<13}{s['games']:>7}  {_pct(s['win_rate'], s['win_ci']):>22}  "
            f"{_pct(s['tie_rate'], s['tie_ci']):>22}  {_pct(s['loss_rate'], s['loss_ci']):>22}  {length:>11}"
        )
    if summary["errors"]:
        lines.append(f"{summary['errors']} games ended by an agent error (counted as that team's losses)")
    return "\n".join(lines)


def _agents(_args: argparse.Namespace) -> int:
    from .agents import describe, names

    known = names()
    width = max(len(n) for n in known)
    for name in known:
        print(f"{name:<{width}}  {describe(name)}")
    return 0


def _tournament(args: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    from .harness.store import StoreError
    from .harness.tournament import default_name, parse_team, tournament

    try:
        team_a, team_b = parse_team(args.team_a), parse_team(args.team_b)
    except ValueError as e:
        parser.error(str(e))  # exit 2, before anything runs
    out = Path(args.out) if args.out else TOURNAMENTS_DIR / default_name(team_a, team_b, args.seed)
    command = shlex.join(["magnet-bench", *argv])
    try:
        result = tournament(
            team_a, team_b, args.games, args.seed, workers=args.workers, batch_size=args.batch, seats=args.seats,
            out=out, resume=args.resume, progress=not args.no_progress and not args.json, command=command,
        )  # fmt: skip
    except StoreError as e:
        print(f"magnet-bench tournament: error: {e}", file=sys.stderr)
        return 1
    except ValueError as e:
        parser.error(str(e))
    except KeyboardInterrupt:
        print(
            f"\ninterrupted; the finished games are recorded in {out}. Rerun with --resume to play the rest.",
            file=sys.stderr,
        )
        return 130
    records = result.path / "games.parquet"
    if args.json:
        payload = {"team_a": str(team_a), "team_b": str(team_b), "seed": args.seed, **result.summary}
        payload["records"] = str(records)
        payload["played"] = result.played
        print(json.dumps(payload))
    else:
        print(tournament_table(result.summary, str(team_a), str(team_b), args.seed))
        print(f"records: {records} ({result.played} games played now; manifest: {result.path / 'manifest.json'})")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="magnet-bench", description="Pommerman MARL reproducibility benchmark")
    sub = parser.add_subparsers(dest="command", required=True)
    conf = sub.add_parser("conformance", help="check the engine against recorded reference transitions")
    conf.add_argument("paths", nargs="+")
    bench = sub.add_parser("bench", help="speed benchmarks (writes results/bench/)")
    bench.add_argument("names", nargs="*")
    bench.add_argument("--quick", action="store_true")
    sub.add_parser("agents", help="list the registered agents")
    tour = sub.add_parser(
        "tournament",
        help="play a fixed-seed tournament between two teams",
        description="Team A against team B; a team is an agent name, or name:key=value,... for its config.",
    )
    tour.add_argument("team_a", metavar="A", help="team A (win/tie/loss are counted for it)")
    tour.add_argument("team_b", metavar="B", help="team B")
    tour.add_argument("--games", type=int, default=1000, help="number of games (default 1000)")
    tour.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    tour.add_argument("--workers", type=int, default=None, help="worker processes (default: every core)")
    tour.add_argument(
        "--batch", type=int, default=DEFAULT_BATCH, help=f"games per batch in each worker (default {DEFAULT_BATCH})"
    )
    tour.add_argument(
        "--seats", choices=("alternate", "02", "13"), default="alternate",
        help="team A's seats: alternate {0,2}/{1,3} game by game (default), or always 02 or 13",
    )  # fmt: skip
    tour.add_argument("--out", default=None, help=f"results folder (default {TOURNAMENTS_DIR}/<teams>-seed<seed>)")
    tour.add_argument("--resume", action="store_true", help="finish an interrupted tournament in --out")
    tour.add_argument("--json", action="store_true", help="print the summary as one JSON object (no progress bar)")
    tour.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.command == "conformance":
        from .pommerman.conformance import main as conformance_main

        return conformance_main(args.paths)
    if args.command == "bench":
        from .bench.__main__ import main as bench_main

        return bench_main(args.names + (["--quick"] if args.quick else []))
    if args.command == "agents":
        return _agents(args)
    if args.command == "tournament":
        return _tournament(args, tour, argv)
    parser.error(f"unknown command {args.command}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
