"""Check the engine against transitions recorded from the reference game.

Usage: ``python -m magnet.pommerman.conformance PATH...`` (files in the
conformance JSON Lines format, plain or gzipped, or folders holding them).
Every line is set up from `state_before`, stepped with its `actions`, and
compared field by field with `state_after`, the rewards, done and info; the
observations of `state_before` (and of `state_after` where recorded) are
compared with `obs_before` / `obs_after`. Exit status 0 only if all match.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .batch import BatchedPommerman
from .constants import AGENT0, AGENT_DUMMY, GAME_ENV_NAME, GAME_TYPE_TEAM, RESULT_WIN

OBS_MAPS = ("board", "bomb_blast_strength", "bomb_life", "bomb_moving_direction", "flame_life")
LINE_FIELDS = ("game_id", "step", "state_before", "actions", "state_after", "rewards", "done", "info", "obs_before")
CHUNK = 2048  # lines stepped together in one batch


@dataclass
class Mismatch:
    game_id: str
    step: int
    field: str
    detail: str

    def __str__(self) -> str:
        return f"{self.game_id} step {self.step}: {self.field}: {self.detail}"


def observation_dict(env: BatchedPommerman, game: int, agent: int) -> dict:
    """Agent `agent`'s observation of game `game` as the reference's dict (numpy maps)."""
    o = env.observations
    alive = [AGENT0 + a for a in range(4) if o.alive[game, a]]
    enemies = [AGENT0 + a for a in range(4) if a % 2 != agent % 2] + [AGENT_DUMMY]
    return {
        "alive": alive,
        "board": o.board[game, agent],
        "bomb_blast_strength": o.bomb_blast_strength[game, agent],
        "bomb_life": o.bomb_life[game, agent],
        "bomb_moving_direction": o.bomb_moving_direction[game, agent],
        "flame_life": o.flame_life[game, agent],
        "game_type": GAME_TYPE_TEAM,
        "game_env": GAME_ENV_NAME,
        "position": (int(o.position[game, agent, 0]), int(o.position[game, agent, 1])),
        "blast_strength": int(o.blast_strength[game, agent]),
        "can_kick": bool(o.can_kick[game, agent]),
        "teammate": AGENT0 + (agent + 2) % 4,
        "ammo": int(o.ammo[game, agent]),
        "enemies": enemies,
        "step_count": int(o.step_count[game]),
    }


def iter_lines(path: str | Path) -> Iterator[dict]:
    """The transitions of a .jsonl or .jsonl.gz file, each with its "path:line" under `WHERE`.

    A line that is not JSON, not an object, or lacks a transition field is an
    error naming the file and line.
    """
    path = Path(path)
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt") as fh:
            for number, text in enumerate(fh, 1):
                if not text.strip():
                    continue
                where = f"{path}:{number}"
                try:
                    line = json.loads(text)
                except json.JSONDecodeError as exc:
                    raise ValueError(f"{where}: not valid JSON ({exc.msg})") from None
                except RecursionError:  # json recurses into nested lists and objects
                    raise ValueError(f"{where}: not valid JSON (nested too deeply)") from None
                _check_line(line, where)
                line[WHERE] = where
                yield line
    except (OSError, EOFError) as exc:
        raise ValueError(f"{path}: cannot be read ({exc})") from None


WHERE = "_where"  # key iter_lines adds to each transition: its "path:line"


def _check_line(line: object, where: str) -> None:
    if not isinstance(line, dict):
        raise ValueError(f"{where}: expected a transition object, got {type(line).__name__}")
    missing = [k for k in LINE_FIELDS if k not in line]
    if missing:
        raise ValueError(f"{where}: transition lacks field {missing[0]!r}")
    actions = line["actions"]
    if not isinstance(actions, list) or len(actions) != 4 or not all(type(a) is int and 0 <= a <= 5 for a in actions):
        raise ValueError(f"{where}: actions must be 4 integers 0..5, got {actions!r}")
    obs = line["obs_before"]
    if not isinstance(obs, list) or len(obs) != 4 or not all(isinstance(o, dict) for o in obs):
        raise ValueError(f"{where}: obs_before must be 4 observation objects")


def _grid_diff(field: str, got: np.ndarray, want: np.ndarray) -> list[str]:
    if got.shape == want.shape and np.array_equal(got, want):
        return []
    if got.shape != want.shape:
        return [f"{field}: engine shape {got.shape}, reference shape {want.shape}"]
    cells = np.argwhere(got != want)
    return [f"{field}[{r}][{c}]: engine {got[r, c]}, reference {want[r, c]}" for r, c in cells]


def _compare_state(got: dict, want: dict) -> list[tuple[str, str]]:
    diffs: list[tuple[str, str]] = []
    if got["board"] != want["board"]:
        for line in _grid_diff("board", np.array(got["board"]), np.array(want["board"])):
            diffs.append(("state_after.board", line))
    for i, (ga, wa) in enumerate(zip(got["agents"], want["agents"], strict=True)):
        for key in ("position", "is_alive", "ammo", "blast_strength", "can_kick"):
            if ga[key] != wa[key]:
                diffs.append((f"state_after.agents[{i}].{key}", f"engine {ga[key]}, reference {wa[key]}"))
    w_bombs = [{k: v for k, v in b.items() if k != "uid"} for b in want["bombs"]]
    if got["bombs"] != w_bombs:
        diffs.append(("state_after.bombs", f"engine {got['bombs']}, reference {w_bombs}"))
    g_flames = sorted((tuple(f["position"]), f["life"]) for f in got["flames"])
    w_flames = sorted((tuple(f["position"]), f["life"]) for f in want["flames"])
    if g_flames != w_flames:
        diffs.append(("state_after.flames", f"engine {g_flames}, reference {w_flames}"))
    g_items = {tuple(p): v for p, v in got["items"]}
    w_items = {tuple(p): v for p, v in want["items"]}
    if g_items != w_items:
        diffs.append(("state_after.items", f"engine {sorted(g_items.items())}, reference {sorted(w_items.items())}"))
    if got["step_count"] != want["step_count"]:
        diffs.append(("state_after.step_count", f"engine {got['step_count']}, reference {want['step_count']}"))
    return diffs


def _compare_obs(env: BatchedPommerman, game: int, recorded: list, field: str) -> list[tuple[str, str]]:
    diffs = []
    for agent, want in enumerate(recorded):
        got = observation_dict(env, game, agent)
        for key, value in want.items():
            if key in OBS_MAPS:
                for line in _grid_diff(f"{field}[{agent}].{key}", got[key], np.array(value)):
                    diffs.append((f"{field}[{agent}].{key}", line))
            elif key not in got:
                diffs.append((f"{field}[{agent}].{key}", "field not produced by the engine"))
            elif list(got[key]) != list(value) if isinstance(value, list) else got[key] != value:
                diffs.append((f"{field}[{agent}].{key}", f"engine {got[key]}, reference {value}"))
        for key in got:
            if key not in want:
                diffs.append((f"{field}[{agent}].{key}", "not in the recorded observation"))
    return diffs


def check_lines(lines: Iterable[dict]) -> tuple[int, list[Mismatch]]:
    """Replay recorded transitions; returns (lines checked, mismatches)."""
    total = 0
    mismatches: list[Mismatch] = []
    chunk: list[dict] = []
    for line in lines:
        chunk.append(line)
        if len(chunk) == CHUNK:
            mismatches += _check_chunk(chunk)
            total += len(chunk)
            chunk = []
    if chunk:
        mismatches += _check_chunk(chunk)
        total += len(chunk)
    return total, mismatches


def _check_chunk(lines: list[dict]) -> list[Mismatch]:
    env = BatchedPommerman(len(lines), auto_reset=False)
    out: list[Mismatch] = []
    for g, line in enumerate(lines):
        where = f"{line.get(WHERE, f'line {g + 1}')} ({line['game_id']} step {line['step']}): state_before"
        env.set_state(g, line["state_before"], where=where)
    for g, line in enumerate(lines):
        with _recorded(line):
            for field, detail in _compare_obs(env, g, line["obs_before"], "obs_before"):
                out.append(Mismatch(line["game_id"], line["step"], field, detail))
    result = env.step(np.array([line["actions"] for line in lines], dtype=np.int64))
    for g, line in enumerate(lines):
        with _recorded(line):
            diffs = _compare_state(env.get_state(g), line["state_after"])
            rewards = result.rewards[g].tolist()
            if rewards != line["rewards"]:
                diffs.append(("rewards", f"engine {rewards}, reference {line['rewards']}"))
            if bool(result.done[g]) != line["done"]:
                diffs.append(("done", f"engine {bool(result.done[g])}, reference {line['done']}"))
            info = line["info"]
            if int(result.result[g]) != info["result"]:
                diffs.append(("info.result", f"engine {int(result.result[g])}, reference {info['result']}"))
            if info["result"] == RESULT_WIN:
                team = int(result.winner[g])
                winners = [team, team + 2] if team >= 0 else []
                if winners != info["winners"]:
                    diffs.append(("info.winners", f"engine {winners}, reference {info['winners']}"))
            if "obs_after" in line:
                diffs += _compare_obs(env, g, line["obs_after"], "obs_after")
            out += [Mismatch(line["game_id"], line["step"], field, detail) for field, detail in diffs]
    return out


@contextmanager
def _recorded(line: dict) -> Iterator[None]:
    """A recorded value of the wrong shape or type (a damaged file) is an error naming its file and line."""
    try:
        yield
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as e:
        where = line.get(WHERE, "a transition")
        raise ValueError(f"{where}: a recorded value has the wrong shape or type ({type(e).__name__}: {e})") from None


def conformance_files(paths: Iterable[str | Path]) -> list[Path]:
    """Expand folders into their transition and scenario files."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("transitions-*.jsonl*")) + sorted(p.glob("scenarios.jsonl*"))
            if not found:
                raise ValueError(f"{p}: no transitions-*.jsonl[.gz] or scenarios.jsonl[.gz] files")
            files += found
        elif p.exists():
            files.append(p)
        else:
            raise ValueError(f"{p}: no such file or folder")
    return files


def main(argv: list[str] | None = None) -> int:
    prog = "python -m magnet.pommerman.conformance"
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", help="conformance files (.jsonl or .jsonl.gz) or folders")
    parser.add_argument("--show", type=int, default=10, help="how many mismatches to print (default 10)")
    args = parser.parse_args(argv)
    try:
        files = conformance_files(args.paths)
        total, mismatches = 0, []
        for path in files:
            n, bad = check_lines(iter_lines(path))
            total += n
            mismatches += bad
            print(f"{path}: {n - len({(m.game_id, m.step) for m in bad})} of {n} transitions match")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if total == 0:
        print("error: no transitions in " + ", ".join(map(str, files)), file=sys.stderr)
        return 2
    bad_lines = {(m.game_id, m.step) for m in mismatches}
    print(f"matched {total - len(bad_lines)} of {total} transitions")
    for m in mismatches[: args.show]:
        print(f"  {m}")
    if len(mismatches) > args.show:
        print(f"  ... and {len(mismatches) - args.show} more differing fields")
    return 0 if not mismatches else 1


if __name__ == "__main__":
    sys.exit(main())
