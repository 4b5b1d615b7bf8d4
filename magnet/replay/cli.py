"""`magnet-bench replay` and `magnet-bench play`: the parsers and their handlers.

`add_commands(subparsers)` adds both and returns {command: handler}; a handler
takes the parsed arguments and returns the exit status. Heavy imports wait for
the handler, so `magnet-bench --help` stays quick.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path


def add_commands(sub) -> dict[str, Callable[[argparse.Namespace], int]]:
    rp = sub.add_parser(
        "replay",
        help="check, convert, draw or watch a recorded game",
        description="A replay file: this project's (*.jsonl.gz, from `tournament --record` or `play --record`) "
        "or the reference playground's game_state.json. With no option, print what it holds.",
    )
    rp.add_argument("file", help="the replay file")
    rp.add_argument("--check", action="store_true", help="step it through the engine; exit 1 at the first difference")
    rp.add_argument("--gif", metavar="OUT", help="write an animated GIF")
    rp.add_argument("--html", metavar="OUT", help="write a self-contained HTML viewer")
    rp.add_argument("--reference-json", metavar="OUT", help="write it as the reference's game_state.json")
    rp.add_argument("--save", metavar="OUT", help="write it in this project's format (.jsonl.gz)")
    rp.add_argument("--step", type=int, metavar="K", help="print state K as text (the engine's ansi view)")
    rp.add_argument("--watch", action="store_true", help="play it in the terminal as text")
    rp.add_argument("--fps", type=float, default=8.0, help="frames per second for --gif and --watch (default 8)")
    rp.add_argument("--every", type=int, default=1, help="--gif: draw every n-th state (default 1)")
    rp.add_argument("--cell", type=int, default=None, help="pixels per cell (default 24 for GIF, 40 for HTML)")
    rp.add_argument("--show", type=int, default=10, help="--check: differences to print (default 10)")

    pl = sub.add_parser(
        "play",
        help="play one seat from the terminal against agents",
        description="You play one seat (arrow keys move, space lays a bomb, . stops, q quits); the other three "
        "seats are agents, given in seat order (one name: all three). The two opponents given the same "
        "name share one agent (a team controller plays both).",
    )
    pl.add_argument("agents", nargs="*", default=["heuristic"], metavar="AGENT",
                    help="agents for the other seats in seat order: 1 or 3 names, name:key=value for config "
                    "(default heuristic)")  # fmt: skip
    pl.add_argument("--seat", type=int, choices=(0, 1, 2, 3), default=0, help="your seat (default 0)")
    pl.add_argument("--seed", type=int, default=0, help="board seed, as random.seed(seed) in the reference (default 0)")
    pl.add_argument("--tick", type=float, default=0.0, help="seconds per step; no key in time = stop (default: wait)")
    pl.add_argument("--record", metavar="OUT", help="save the game as a replay (.jsonl.gz)")
    return {"replay": lambda args: _replay(args, rp), "play": lambda args: _play(args, pl)}


def _fail(command: str, message: str) -> int:
    print(f"magnet-bench {command}: error: {message}", file=sys.stderr)
    return 1


def _replay(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .check import check_replay
    from .reader import load
    from .record import ReplayError, save

    if args.fps <= 0 or args.every < 1 or (args.cell is not None and args.cell < 2):
        parser.error("--fps must be positive, --every at least 1 and --cell at least 2")
    try:
        replay = load(args.file)
    except ReplayError as e:
        return _fail("replay", str(e))
    status = 0
    acted = False
    if args.step is not None:
        acted = True
        if not 0 <= args.step <= replay.steps:
            parser.error(f"--step must be in 0..{replay.steps}")
        print(_ansi(replay, args.step))
    if args.check:
        acted = True
        try:
            report = check_replay(replay)
        except ValueError as e:
            return _fail("replay", str(e))
        print(report.summary(args.show))
        status = 0 if report.ok else 1
    outputs = [
        (args.gif, "GIF", lambda out: _gif(replay, out, args)),
        (args.html, "HTML viewer", lambda out: _html(replay, out, args)),
        (args.reference_json, "reference game_state.json", lambda out: _reference(replay, out)),
        (args.save, "replay", lambda out: save(replay, out)),
    ]
    for out, what, write in outputs:
        if out:
            acted = True
            print(f"{what}: {write(Path(out))}")
    if args.watch:
        acted = True
        _watch(replay, args.fps)
    if not acted:
        print(replay.describe())
    return status


def _ansi(replay, k: int) -> str:
    from ..pommerman.render import render_ansi

    state = replay.state(k)
    return f"step {k} / {replay.steps} (step_count {state['step_count']})\n" + render_ansi(
        replay.states[k].board, state["agents"]
    )


def _watch(replay, fps: float) -> None:
    import time

    try:
        for k in range(replay.steps + 1):
            sys.stdout.write("\x1b[H\x1b[2J" + _ansi(replay, k) + "\n")
            sys.stdout.flush()
            time.sleep(1 / fps)
    except KeyboardInterrupt:
        pass


def _gif(replay, out: Path, args) -> Path:
    from .gif import save_gif

    return save_gif(replay, out, fps=args.fps, cell_px=args.cell or 24, every=args.every)


def _html(replay, out: Path, args) -> Path:
    from .html import DEFAULT_CELL_PX, save_html

    return save_html(replay, out, cell_px=args.cell or DEFAULT_CELL_PX)


def _reference(replay, out: Path) -> Path:
    from .reference import save_reference

    return save_reference(replay, out)


def _play(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .play import play

    try:
        play(args.seat, args.agents, args.seed, tick=args.tick, record=args.record)
    except ValueError as e:
        parser.error(str(e))
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    return 0
