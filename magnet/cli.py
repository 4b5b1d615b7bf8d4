"""The `magnet-bench` command line."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the CLI imports its heavy parts lazily, so `magnet-bench agents` stays light
    from .suite import Suite

TOURNAMENTS_DIR = Path("results") / "tournaments"
DEFAULT_BATCH = 128  # = magnet.harness.tournament.DEFAULT_BATCH (not imported: `magnet-bench agents` stays light)
DEFAULT_ACT_TIMEOUT_S = 10.0  # = magnet.harness.tournament.DEFAULT_ACT_TIMEOUT_S, likewise


def _act_timeout(parser: argparse.ArgumentParser) -> None:
    """The --act-timeout option of the commands that play tournaments."""
    parser.add_argument(
        "--act-timeout", type=float, default=DEFAULT_ACT_TIMEOUT_S, metavar="SECONDS",
        help=f"an agent whose batched act (or reset) call runs longer loses the games of its batch "
        f"(default {DEFAULT_ACT_TIMEOUT_S:g}; 0: no limit)",
    )  # fmt: skip


def _stall_timeout(parser: argparse.ArgumentParser) -> None:
    """The --stall-timeout option of the commands that run local worker processes."""
    from .workers import DEFAULT_STALL_S, STALL_FACTOR

    parser.add_argument(
        "--stall-timeout", type=float, default=DEFAULT_STALL_S, metavar="SECONDS",
        help=f"a worker stuck in one call of an agent (build, reset, act) for longer than this, or {STALL_FACTOR:g} "
        f"times the slowest call so far if longer, is stopped and the command fails, naming it; what is recorded "
        f"is kept (default {DEFAULT_STALL_S:g}; 0: not watched)",
    )  # fmt: skip


def _timeout_value(seconds: float) -> float | None:
    """--act-timeout 0 turns the limit off."""
    return None if seconds == 0 else seconds


def _pct(rate: float | None, ci: list[float] | None) -> str:
    if rate is None:
        return f"{'-':>6} {'':>15}"
    return f"{100 * rate:6.1f} [{100 * ci[0]:5.1f}, {100 * ci[1]:5.1f}]"


def _num(value: float | None, digits: int, scale: float = 1.0) -> str:
    return "-" if value is None else f"{scale * value:.{digits}f}"


def _diagnostics_table(rows: list[tuple[str, dict]]) -> list[str]:
    """How team A played, per row: bombs laid, deaths and own-bomb deaths per agent, kills per game, both
    agents alive at the end (with the Wilson 95% interval) and the mix of actions chosen."""
    head = f"{'team A seats':<13}{'bombs/agent':>12}{'deaths %':>10}{'own-bomb %':>12}{'kills/game':>12}  "
    head += f"{'both alive %  [95% CI]':>22}  actions % stop/up/down/left/right/bomb"
    lines = ["", "How team A played (per agent-game, kills per game)", head, "-" * len(head)]
    for label, s in rows:
        hist = s.get("action_hist")
        mix = "-" if hist is None else "/".join(f"{100 * x:.0f}" for x in hist)
        lines.append(
            f"{label:<13}{_num(s.get('bombs_per_agent'), 2):>12}{_num(s.get('deaths_per_agent'), 1, 100):>10}"
            f"{_num(s.get('own_bomb_deaths'), 1, 100):>12}{_num(s.get('opponent_kills'), 2):>12}  "
            f"{_pct(s.get('both_alive_rate'), s.get('both_alive_ci')):>22}  {mix}"
        )
    return lines


def tournament_table(summary: dict, team_a: str, team_b: str, seed: int) -> str:
    """Team A's win / tie / loss % with Wilson 95% intervals and mean length, overall and per seat assignment,
    then how team A played (`_diagnostics_table`)."""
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
    lines += _diagnostics_table(rows)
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


def _record_count(text: str | None, games: int, parser: argparse.ArgumentParser) -> int | None:
    """--record N or all -> how many games to record (None: none)."""
    if text is None:
        return None
    if text == "all":
        return games
    if not text.isdigit():
        parser.error(f"--record takes a number of games or 'all', got {text!r}")
    return int(text)


def _tournament(args: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    from .harness.backends import BackendError, UnitError
    from .harness.store import StoreError
    from .harness.tournament import default_name, parse_team, tournament
    from .workers import StallError, WorkerStartError

    try:
        team_a, team_b = parse_team(args.team_a), parse_team(args.team_b)
    except ValueError as e:
        parser.error(str(e))  # exit 2, before anything runs
    if args.ray_address is not None and args.backend != "ray":
        parser.error("--ray-address is for --backend ray")
    out = Path(args.out) if args.out else TOURNAMENTS_DIR / default_name(team_a, team_b, args.seed)
    command = shlex.join(["magnet-bench", *argv])
    try:
        result = tournament(
            team_a, team_b, args.games, args.seed, workers=args.workers, batch_size=args.batch, seats=args.seats,
            out=out, resume=args.resume, progress=not args.no_progress and not args.json, command=command,
            record=_record_count(args.record, args.games, parser), backend=args.backend, ray_address=args.ray_address,
            act_timeout_s=_timeout_value(args.act_timeout), stall_s=_timeout_value(args.stall_timeout),
        )  # fmt: skip
    except (StoreError, BackendError, UnitError, StallError, WorkerStartError) as e:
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


RUNS_DIR = Path("results") / "runs"


def _train(args: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    from .harness.checkpoint import CheckpointError
    from .harness.settings import from_arguments
    from .harness.store import WriteError
    from .harness.training import train
    from .workers import limit_threads

    try:
        settings = from_arguments(args)
    except ValueError as e:
        parser.error(str(e))
    if args.threads < 1:
        parser.error(f"--threads must be at least 1, got {args.threads}")
    limit_threads(args.threads)
    out = Path(args.out) if args.out else RUNS_DIR / f"{settings.agent}-{settings.profile}-seed{settings.seed}"
    try:
        result = train(settings, out=out, device=args.device, resume=args.resume, progress=not args.no_progress,
                       command=shlex.join(["magnet-bench", *argv]))  # fmt: skip
    except (CheckpointError, WriteError) as e:
        print(f"magnet-bench train: error: {e}", file=sys.stderr)
        return 1
    except ValueError as e:
        parser.error(str(e))
    except KeyboardInterrupt:
        print(f"\ninterrupted; rerun with --resume to continue from the last checkpoint in {out}", file=sys.stderr)
        return 130
    print(_train_summary(settings, result))
    print(f"run: {out} (curve.csv, episodes.parquet, checkpoints/, manifest.json)")
    return 0


def _train_summary(settings, result) -> str:
    """The run's last evaluation in one line (a line more per eval_also team, and the curriculum's stages)."""
    from .harness.settings import column_slug

    last = result.curve.iloc[-1]
    win = _pct(last["win_rate"], [last["win_lo"], last["win_hi"]])
    s = settings
    against = s.evaluation_team
    changed = f", set {', '.join(f'{k}={v}' for k, v in s.overrides.items())}" if s.overrides else ""
    lines = [f"{s.agent} ({s.profile} profile{changed}, seed {s.seed}): {int(last['episodes'])} episodes; greedy vs "
             f"{against} over {int(last['games'])} games: win % {win.strip()}"]  # fmt: skip
    for team in s.eval_also:
        prefix = column_slug(team)
        also = _pct(last[f"{prefix}_win_rate"], [last[f"{prefix}_win_lo"], last[f"{prefix}_win_hi"]])
        lines.append(f"  the same games vs {team}: win % {also.strip()}")
    if s.pool is not None:  # how many training games each entry of the pool played (the snapshots as self)
        played = result.episodes["opponent"].str.partition("@")[0].value_counts()
        lines.append(f"pool {', '.join(s.pool)}: trained against "
                     + ", ".join(f"{name} in {int(n):,} games" for name, n in played.items()))  # fmt: skip
    if s.curriculum:
        reached = list(dict.fromkeys(result.episodes["opponent"]))
        lines.append(f"curriculum {' > '.join(s.curriculum)} (promotion above {100 * s.promote_at:g}% wins): trained "
                     f"against {' > '.join(reached)}")  # fmt: skip
    return "\n".join(lines)


def _evaluate(args: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    from .harness.checkpoint import CheckpointError, list_checkpoints, load_checkpoint
    from .harness.store import StoreError
    from .harness.tournament import TeamSpec, parse_team, tournament
    from .workers import StallError, WorkerStartError

    path = Path(args.checkpoint)
    if path.is_dir():
        found = list_checkpoints(path / "checkpoints") or list_checkpoints(path)
        if not found:
            print(f"magnet-bench evaluate: error: {path}: no checkpoint in this folder", file=sys.stderr)
            return 1
        path = found[-1]
    try:
        agent = load_checkpoint(path)["settings"]["agent"]
    except CheckpointError as e:
        print(f"magnet-bench evaluate: error: {e}", file=sys.stderr)
        return 1
    team_a = TeamSpec("checkpoint", (("path", str(path)),))
    team_b = parse_team(args.opponent)
    out = Path(args.out) if args.out else path.parent.parent / "evaluations" / f"{path.stem}-vs-{args.opponent}"
    try:
        result = tournament(
            team_a, team_b, args.games, args.seed, workers=args.workers, batch_size=args.batch, out=out,
            resume=args.resume, progress=not args.no_progress, command=shlex.join(["magnet-bench", *argv]),
            act_timeout_s=_timeout_value(args.act_timeout), stall_s=_timeout_value(args.stall_timeout),
        )  # fmt: skip
    except (StoreError, CheckpointError, StallError, WorkerStartError) as e:
        print(f"magnet-bench evaluate: error: {e}", file=sys.stderr)
        return 1
    print(tournament_table(result.summary, f"{agent} ({path.name})", str(team_b), args.seed))
    print(f"records: {result.path / 'games.parquet'}")
    return 0


def _load_suite_for(command: str, path: str, scale: str) -> Suite | None:
    """The suite at `path` with its budget at `scale` checked, or None after naming the problem on stderr."""
    from .suite import SuiteError, load_suite

    try:
        suite = load_suite(path)
        suite.budget(scale)
    except SuiteError as e:
        print(f"magnet-bench {command}: error: {e}", file=sys.stderr)
        return None
    return suite


def _suite(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .harness.backends import BackendError, UnitError
    from .runner import run_suite

    suite = _load_suite_for("suite", args.suite, args.scale)
    if suite is None:
        return 2
    try:
        out = run_suite(suite, args.scale, workers=args.workers, backend=args.backend, ray_address=args.ray_address,
                        progress=not args.no_progress, stall_s=_timeout_value(args.stall_timeout))  # fmt: skip
    except (BackendError, UnitError) as e:
        print(f"magnet-bench suite: error: {e}; finished units are on disk: rerun the same command to continue",
              file=sys.stderr)  # fmt: skip
        return 1
    except KeyboardInterrupt:
        print("\ninterrupted; finished units are on disk: rerun the same command to continue", file=sys.stderr)
        return 130
    for product, paths in out["written"].items():
        print(f"{product}: {', '.join(paths) if paths else 'not produced by this release'}")
    if out["missing"]:
        print(f"units without results: {', '.join(out['missing'])}", file=sys.stderr)
        return 1
    if args.check:
        from .report.regression import compare

        bad, good = compare(suite, args.scale)
        for line in good:
            print(f"  ok  {line}")
        for line in bad:
            print(f"  REGRESSION  {line}")
        if bad:
            print(f"{len(bad)} regression(s) against results/reference/{args.scale}/{suite.name}.json", file=sys.stderr)
            return 1
        print(f"no regression ({len(good)} checks)")
    if args.update_reference:
        from .report.regression import update_reference

        print(f"reference written: {update_reference(suite, args.scale)}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from .report.paper import write_report

    print(write_report(args.scale))
    return 0


def _start_workers_early(argv: list[str]) -> None:
    """Start the worker processes' fork server before this process loads the harness, so both load at once
    (about 3 s each on a 2-core VM), for the commands that play on local workers."""
    if not argv or argv[0] not in ("tournament", "evaluate", "suite", "leaderboard"):
        return
    if any(a in ("--workers=1", "--backend=ray") for a in argv) or any(
        a == "--workers" and b == "1" or a == "--backend" and b == "ray" for a, b in zip(argv, argv[1:], strict=False)
    ):
        return
    from .workers import start_server

    start_server(torch=argv[0] != "tournament")  # evaluations and suites play learners


def _add_tournament(sub) -> argparse.ArgumentParser:
    tour = sub.add_parser(
        "tournament",
        help="play a fixed-seed tournament between two teams",
        description="Team A against team B; a team is an agent name, or name:key=value,... for its config.",
    )
    tour.add_argument("team_a", metavar="A", help="team A (win/tie/loss are counted for it)")
    tour.add_argument("team_b", metavar="B", help="team B")
    tour.add_argument("--games", type=int, default=1000, help="number of games (default 1000)")
    tour.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    tour.add_argument(
        "--workers", type=int, default=None,
        help="worker processes (default: every core); with --backend ray, Ray tasks at a time (default: every CPU)",
    )  # fmt: skip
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
    tour.add_argument("--record", metavar="N", default=None,
                      help="keep replays of the first N games (or 'all') in <out>/replays/")  # fmt: skip
    tour.add_argument(
        "--backend", choices=("local", "ray"), default="local",
        help="local worker processes (default), or Ray tasks of blocks of games (pip install 'magnet-bench[ray]')",
    )  # fmt: skip
    tour.add_argument(
        "--ray-address", default=None, metavar="ADDRESS",
        help="the Ray cluster to join, e.g. HEAD_IP:6379 or auto (default: start a local Ray instance)",
    )  # fmt: skip
    _act_timeout(tour)
    _stall_timeout(tour)
    return tour


def _add_train(sub) -> argparse.ArgumentParser:
    from .harness.settings import add_arguments

    tr = sub.add_parser("train", help="train a learner against the heuristic team, with evaluation and checkpoints")
    add_arguments(tr)  # one flag per field of the run's settings (magnet.harness.settings.TrainSettings)
    tr.add_argument("--out", default=None, help=f"run folder (default {RUNS_DIR}/<agent>-<profile>-seed<seed>)")
    tr.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto", help="torch device (default auto)")
    tr.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as each unit of a suite: the "
                    "same run then gives the same numbers from either command)")  # fmt: skip
    tr.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    return tr


def _add_evaluate(sub) -> argparse.ArgumentParser:
    ev = sub.add_parser("evaluate", help="play a saved learner (greedy) against a fixed team")
    ev.add_argument("checkpoint", help="a checkpoint file, or a run folder (its newest checkpoint)")
    ev.add_argument("--games", type=int, default=1000, help="number of games (default 1000)")
    ev.add_argument("--seed", type=int, default=0, help="root seed of the games (default 0)")
    ev.add_argument("--opponent", default="heuristic", help="the other team (default heuristic)")
    ev.add_argument("--workers", type=int, default=None, help="worker processes (default: every core)")
    ev.add_argument("--batch", type=int, default=64, help="games per batch in each worker (default 64)")
    ev.add_argument("--out", default=None, help="results folder (default <run>/evaluations/<checkpoint>-vs-<opponent>)")
    ev.add_argument("--resume", action="store_true", help="finish an interrupted evaluation in --out")
    _act_timeout(ev)
    _stall_timeout(ev)
    ev.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ev


def _add_suite(sub) -> argparse.ArgumentParser:
    su = sub.add_parser("suite", help="run a suite (suites/NAME.toml) at a scale: train what is missing, then report")
    su.add_argument("suite", help="a suite name under suites/ or a path to a suite file")
    su.add_argument("--scale", choices=("smoke", "cpu", "paper"), default="cpu", help="budgets (default cpu)")
    su.add_argument("--workers", type=int, default=None, help="units run at once (default: every core)")
    su.add_argument("--backend", choices=("local", "ray"), default="local", help="where units run (default local)")
    su.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: start a local one)")
    su.add_argument("--check", action="store_true", help="compare with results/reference/<scale>/<suite>.json")
    su.add_argument("--update-reference", action="store_true", help="rewrite the reference from this run")
    su.add_argument("--no-progress", action="store_true", help="no progress bar")
    _stall_timeout(su)
    return su


def _add_report(sub) -> argparse.ArgumentParser:
    rep = sub.add_parser("report", help="write results/<scale>/REPORT.md from every suite run at that scale")
    rep.add_argument("--scale", choices=("smoke", "cpu", "paper"), default="cpu")
    return rep


# -- the leaderboard: a round robin of teams, its matrix, ratings and heat map (docs/leaderboard.md) ---------------

LEADERBOARD_RESULTS = Path("results")  # the leaderboard writes <results>/<scale>/


def _add_leaderboard(sub) -> argparse.ArgumentParser:
    board = sub.add_parser(
        "leaderboard",
        help="a round robin among teams: the win/tie/loss matrix, a rating per team, a heat map",
        description="Every pair of the given teams plays a fixed-seed tournament (half the games on each seat "
        "assignment); pairs already played are read, not replayed, so adding a team plays only its new pairs. "
        "Writes results/<scale>/leaderboard.md, .csv, -pairs.csv and .png.",
    )  # fmt: skip
    board.add_argument("agents", nargs="*", metavar="AGENT",
                       help="team specs (name or name:key=value,...); default: the reference levels, filtered and "
                       "not, and the kept learned agents whose checkpoints are on disk")  # fmt: skip
    board.add_argument("--add", action="append", default=[], metavar="AGENT",
                       help="a team to play besides the AGENTs (or the default teams); repeat for more: only its "
                       "new pairs are played")  # fmt: skip
    board.add_argument("--scale", choices=("smoke", "cpu", "paper"), default="cpu",
                       help="results/<scale>/ and games per pair: smoke 20, cpu 200 (default), paper 1000")  # fmt: skip
    board.add_argument("--games", type=int, default=None, help="games per pair, even (default: the scale's)")
    board.add_argument("--seed", type=int, default=0, help="root seed of every pair's games (default 0)")
    board.add_argument(
        "--workers", type=int, default=None,
        help="worker processes (default: every core); with --backend ray, Ray tasks at a time (default: every CPU)",
    )  # fmt: skip
    board.add_argument("--batch", type=int, default=DEFAULT_BATCH,
                       help=f"games per batch in each worker (default {DEFAULT_BATCH})")  # fmt: skip
    board.add_argument("--backend", choices=("local", "ray"), default="local",
                       help="local worker processes (default), or Ray tasks (the [ray] extra)")  # fmt: skip
    board.add_argument("--ray-address", default=None, metavar="ADDRESS",
                       help="the Ray cluster to join (default: start a local Ray instance)")  # fmt: skip
    board.add_argument("--results", default=str(LEADERBOARD_RESULTS),
                       help=f"the results folder (default {LEADERBOARD_RESULTS}); the pairs' games go to "
                       "<results>/<scale>/leaderboard/pairs/")  # fmt: skip
    board.add_argument("--max-new-games", type=int, default=None, metavar="N",
                       help="play at most N games in this call (a long leaderboard in several sittings)")  # fmt: skip
    board.add_argument("--no-progress", action="store_true", help="no progress bar")
    _act_timeout(board)
    _stall_timeout(board)
    return board


def _leaderboard(args: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    from .harness.backends import BackendError, UnitError
    from .harness.checkpoint import CheckpointError
    from .harness.leaderboard import play_leaderboard, team_label
    from .harness.store import StoreError
    from .report.leaderboard import GAMES_PER_PAIR, default_teams, write_leaderboard
    from .workers import StallError, WorkerStartError

    if args.ray_address is not None and args.backend != "ray":
        parser.error("--ray-address is for --backend ray")
    teams, notes = (list(args.agents), []) if args.agents else default_teams()
    teams += args.add
    for note in notes:
        print(note.replace("`", ""), file=sys.stderr)
    games = GAMES_PER_PAIR[args.scale] if args.games is None else args.games
    out = Path(args.results) / args.scale
    try:
        result = play_leaderboard(
            teams, games, out / "leaderboard", args.seed, workers=args.workers, batch_size=args.batch,
            backend=args.backend, ray_address=args.ray_address, progress=not args.no_progress,
            command=shlex.join(["magnet-bench", *argv]), max_new_games=args.max_new_games,
            act_timeout_s=_timeout_value(args.act_timeout), stall_s=_timeout_value(args.stall_timeout),
        )  # fmt: skip
    except (StoreError, BackendError, UnitError, StallError, WorkerStartError, CheckpointError) as e:
        print(f"magnet-bench leaderboard: error: {e}", file=sys.stderr)
        return 1
    except ValueError as e:
        parser.error(str(e))  # a bad team or option, before any game is played
    except KeyboardInterrupt:
        print("\ninterrupted; the finished games are recorded: rerun the same command to play the rest",
              file=sys.stderr)  # fmt: skip
        return 130
    labels = [team_label(t) for t in result.teams]
    paths = write_leaderboard(result.frame(), labels, out, args.scale, games, args.seed, notes)
    print(f"{result.played} games played now, {len(result.pairs)} pairs of {games} games"
          + ("" if result.complete else " (not complete: rerun the same command to play the rest)"))  # fmt: skip
    print(f"written: {', '.join(str(p) for p in paths)}")
    return 0


def _add_small(sub) -> None:
    conf = sub.add_parser("conformance", help="check the engine against recorded reference transitions")
    conf.add_argument("paths", nargs="+")
    bench = sub.add_parser("bench", help="speed benchmarks (writes results/bench/)")
    bench.add_argument("names", nargs="*")
    bench.add_argument("--quick", action="store_true")
    sub.add_parser("agents", help="list the registered agents")


def _conformance(args: argparse.Namespace) -> int:
    from .pommerman.conformance import main as conformance_main

    return conformance_main(args.paths)


def _bench(args: argparse.Namespace) -> int:
    from .bench.__main__ import main as bench_main

    return bench_main(args.names + (["--quick"] if args.quick else []))


# -- the marl-eval export: a suite's stored runs rewritten as marl-eval's JSON (docs/suites.md#the-marl-eval-export) --


def _add_export(sub) -> argparse.ArgumentParser:
    ex = sub.add_parser("export", help="rewrite a suite's marl-eval JSON from its stored runs (nothing is trained)",
                        description="Writes results/<scale>/<suite>/marl-eval.json, marl-eval's raw-data layout, "
                        "from the runs stored at that scale; a suite run writes it too.")  # fmt: skip
    ex.add_argument("suite", help="a suite name under suites/ or a path to a suite file")
    ex.add_argument("--scale", choices=("smoke", "cpu", "paper"), default="cpu", help="budgets (default cpu)")
    return ex


def _export(args: argparse.Namespace) -> int:
    from .report.export import ExportError, MarlEvalFormatError, write_marl_eval

    suite = _load_suite_for("export", args.suite, args.scale)
    if suite is None:
        return 2
    try:
        export = write_marl_eval(suite, args.scale)
    except (ExportError, MarlEvalFormatError) as e:
        print(f"magnet-bench export: error: {e}", file=sys.stderr)
        return 1
    if export is None:
        why = "trains nothing" if not suite.train else f"has no stored run at scale {args.scale!r} yet"
        print(f"magnet-bench export: error: suite {suite.name!r} {why}: nothing to export", file=sys.stderr)
        return 1
    for note in export.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"marl-eval: {export.path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _start_workers_early(argv)
    parser = argparse.ArgumentParser(prog="magnet-bench", description="Pommerman MARL reproducibility benchmark")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_small(sub)
    parsers = {"tournament": _add_tournament(sub), "train": _add_train(sub), "evaluate": _add_evaluate(sub),
               "suite": _add_suite(sub), "report": _add_report(sub)}  # fmt: skip
    from .replay.cli import add_commands as add_replay_commands

    commands = {**add_replay_commands(sub), "conformance": _conformance, "bench": _bench, "agents": _agents,
                "report": _report}  # fmt: skip
    with_parser = {"tournament": _tournament, "train": _train, "evaluate": _evaluate}
    _add_export(sub)
    commands["export"] = _export
    parsers["leaderboard"], with_parser["leaderboard"] = _add_leaderboard(sub), _leaderboard
    args = parser.parse_args(argv)
    if args.command in with_parser:
        return with_parser[args.command](args, parsers[args.command], argv)
    if args.command == "suite":
        return _suite(args, parsers["suite"])
    return commands[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
