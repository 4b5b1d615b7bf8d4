"""The results store of a tournament: `manifest.json` plus per-game records as parquet; the atomic writes every
results folder uses, and the mark that says which checkpoint a training run's tables show.

Layout of `results/tournaments/<name>/`:

- `manifest.json`: what ran (config, seeds, and per run the command, package
  versions, git commit and machine from `magnet.provenance`);
- `games.parquet/`: a parquet dataset (`pandas.read_parquet` reads the folder),
  one `part-<first game>-n<count>.parquet` per finished block of games;
- `summary.json`: the summary of the records, rewritten when a run completes.

A record (one row, `SCHEMA`): `root_seed`, `game` (index), `game_seed`,
`seats_a` ("02"/"13": team A's seats), `team_a`, `team_b` (team specs),
`result` ("win"/"tie"), `winner` ("A"/"B"/null), `length` (steps); per seat s
(0..3): `death_step_s` (-1 if alive at the end), `death_cause_s`
("died_in_blast"/"died_in_flames"/null), `bombs_s` (laid), `kicks_s` (bombs
kicked), `powerups_s` (picked); `error` and `error_team` when an agent fault
ended the game; then the diagnostics per seat s: `act0_s`..`act5_s` (how often
the seat chose each action, Stop..Bomb, while alive), `own_bomb_death_s` (died
in a blast its own bomb's flames reached) and `kills_s` (opponents killed by
blasts its bombs' flames reached). Parts written before the diagnostics
existed still load, with those columns null.

Every file is written under a hidden temporary name and renamed into place, and
each block is committed as it finishes, so an interrupted tournament keeps every
finished block and loses at most the blocks in progress. On resume the parts
are read and checked (schema, root seed, teams, game seeds, seats, no game
twice); a file that fails is named in the error and left untouched, and
nothing already recorded is ever overwritten. A write that fails (disk full,
file too large, no permission) removes its temporary, leaves the file it would
have replaced as it was, and raises a `WriteError` naming the file.

Fault injection (tests/test_kills.py): with `MAGNET_FAULT_AT=<point>:<n>` in
the environment, a process SIGKILLs itself the n-th time it reaches `point`:
`write`, `checkpoint` and `record` half way through writing a temporary file
(any file, a checkpoint, a block of records), `checkpoint-renamed` and
`record-linked` just after the new file took its name. Unset, nothing happens.
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .play import GameSpec

FORMAT = "magnet-bench tournament v1"
MANIFEST = "manifest.json"
GAMES = "games.parquet"
SUMMARY = "summary.json"

_STR, _INT = pa.string(), pa.int64()
BASE_SCHEMA = pa.schema(
    [
        ("root_seed", _INT),
        ("game", _INT),
        ("game_seed", pa.uint64()),
        ("seats_a", _STR),
        ("team_a", _STR),
        ("team_b", _STR),
        ("result", _STR),
        ("winner", _STR),
        ("length", _INT),
    ]
    + [
        (f"{k}_{s}", _STR if k == "death_cause" else _INT)
        for s in range(4)
        for k in ("death_step", "death_cause", "bombs", "kicks", "powerups")
    ]
    + [("error", _STR), ("error_team", _STR)]
)
DIAGNOSTIC_COLUMNS = [
    (f"{k}_{s}", pa.bool_() if k == "own_bomb_death" else _INT)
    for s in range(4)
    for k in (*(f"act{a}" for a in range(6)), "own_bomb_death", "kills")
]
SCHEMA = pa.schema([*BASE_SCHEMA, *(pa.field(name, kind) for name, kind in DIAGNOSTIC_COLUMNS)])


class StoreError(Exception):
    """A results folder that cannot be used as asked; the message names the file."""


class WriteError(StoreError):
    """A file could not be written (disk full, too large, no permission); what was on disk before is unchanged."""


FAULT_ENV = "MAGNET_FAULT_AT"
_fault_counts: dict[str, int] = {}


def fault_point(point: str) -> None:
    """SIGKILL this process the n-th time it gets here when MAGNET_FAULT_AT is `point:n` (the kill tests)."""
    spec = os.environ.get(FAULT_ENV)
    if not spec or spec.partition(":")[0] != point:
        return
    _fault_counts[point] = count = _fault_counts.get(point, 0) + 1
    if count == int(spec.partition(":")[2] or 1):
        os.kill(os.getpid(), signal.SIGKILL)


def records_frame(records: Iterable[dict]) -> pd.DataFrame:
    """Records as a DataFrame with the store's column types, sorted by game (same in memory and on disk)."""
    table = pa.Table.from_pylist(list(records), schema=SCHEMA)
    return table.to_pandas().sort_values("game", kind="stable").reset_index(drop=True)


def fsync_dir(path: Path) -> None:
    """Sync a folder, so a file just renamed into it keeps its name after a crash (best effort)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temporary_path(path: Path) -> Path:
    """The hidden name `path` is written under before it takes its own (one per process)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_temporary(path: Path, data: bytes | memoryview, point: str = "write") -> Path:
    """Write `data` to `path`'s temporary and sync it; the caller renames it into place.

    A failed write removes the temporary and raises a WriteError naming `path`,
    so the file it was to replace is untouched and no half file is left.
    """
    tmp = temporary_path(path)
    view = memoryview(data)
    try:
        with open(tmp, "wb") as f:
            f.write(view[: len(view) // 2])
            f.flush()
            fault_point(point)  # the kill tests: the process dies with half the file on disk
            f.write(view[len(view) // 2 :])
            f.flush()
            os.fsync(f.fileno())
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise WriteError(f"{path}: could not be written ({e.strerror or e}); the file there before, if any, "
                         "is unchanged") from e  # fmt: skip
    return tmp


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` via a hidden temporary file and a rename (readers never see half a file)."""
    os.replace(write_temporary(path, data), path)
    fsync_dir(path.parent)


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


class TournamentStore:
    """One tournament's folder; `open` checks or creates the manifest, `commit` adds a block of records."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.manifest_path = self.path / MANIFEST
        self.games_path = self.path / GAMES

    # -- opening ------------------------------------------------------------

    def open(self, manifest: dict, resume: bool) -> None:
        """Create the folder and manifest, or (resume) check the existing manifest matches `manifest`.

        Without resume an existing tournament is an error rather than something
        to overwrite; with resume, a manifest whose config differs names the key,
        and nothing is written here.
        """
        if self.manifest_path.exists():
            if not resume:
                raise StoreError(
                    f"{self.manifest_path}: this folder already holds a tournament; "
                    "pass --resume (resume=True) to finish it, or choose another --out"
                )
            self._check_config(self.read_manifest()["config"], manifest["config"])
            return  # the run is added by add_run once the records are checked
        if self.games_path.exists() and any(self._part_files()):
            raise StoreError(f"{self.games_path}: records without a {MANIFEST}; not a tournament this store wrote")
        self.path.mkdir(parents=True, exist_ok=True)
        self.games_path.mkdir(exist_ok=True)
        atomic_write_json(self.manifest_path, manifest)

    def add_run(self, run: dict) -> None:
        """Append a resumed run's command and provenance to the manifest."""
        manifest = self.read_manifest()
        manifest.setdefault("runs", []).append(run)
        atomic_write_json(self.manifest_path, manifest)

    def lock(self) -> None:
        """Hold the folder's lock until this process (and its workers) exit: one tournament per folder at a time.

        An flock on `.lock`; the kernel releases it when the process dies, however it dies.
        """
        import fcntl

        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            raise StoreError(f"{self.path / '.lock'}: another tournament is running in this folder") from e
        self._lock_fd = fd

    def unlock(self) -> None:
        fd = getattr(self, "_lock_fd", None)
        if fd is not None:
            os.close(fd)
            self._lock_fd = None

    def read_manifest(self) -> dict:
        try:
            data = json.loads(self.manifest_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise StoreError(f"{self.manifest_path}: not a readable manifest ({e})") from e
        if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("config"), dict):
            raise StoreError(f"{self.manifest_path}: not a {FORMAT!r} manifest")
        return data

    def _check_config(self, old: dict, new: dict) -> None:
        for key in sorted(set(old) | set(new)):
            if old.get(key) != new.get(key):
                raise StoreError(
                    f"{self.manifest_path}: cannot resume, {key!r} differs "
                    f"(recorded {old.get(key)!r}, asked {new.get(key)!r})"
                )

    # -- reading ------------------------------------------------------------

    def _part_files(self) -> list[Path]:
        if not self.games_path.is_dir():
            return []
        return sorted(p for p in self.games_path.iterdir() if not p.name.startswith((".", "_")))

    def load(self, expected: Sequence[GameSpec] | None = None, root_seed: int | None = None) -> pd.DataFrame:
        """Every recorded game, checked: a file that is unreadable, foreign or inconsistent is named in the error.

        With `expected` (the tournament's games), each record's game index, seed
        and seats must be those of the game it claims to be.
        """
        by_index = {g.index: g for g in expected} if expected is not None else None
        frames, owner = [], {}
        for path in self._part_files():
            if not (path.name.startswith("part-") and path.suffix == ".parquet" and path.is_file()):
                raise StoreError(f"{path}: a foreign file among the records (expected part-*.parquet)")
            try:
                table = pq.read_table(path)
            except Exception as e:  # noqa: BLE001 - any failure to read is a corrupt file
                raise StoreError(f"{path}: not a readable parquet file ({type(e).__name__}: {e})") from e
            if table.schema.names == BASE_SCHEMA.names:  # written before the diagnostics: null there
                for name, kind in DIAGNOSTIC_COLUMNS:
                    table = table.append_column(pa.field(name, kind), pa.nulls(table.num_rows, kind))
            if table.schema.names != SCHEMA.names:
                raise StoreError(f"{path}: not a tournament records file (columns {table.schema.names})")
            try:
                frame = table.cast(SCHEMA).to_pandas()
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
                raise StoreError(f"{path}: column types differ from a tournament records file ({e})") from e
            for row in frame[["root_seed", "game", "game_seed", "seats_a"]].itertuples(index=False):
                if root_seed is not None and row.root_seed != root_seed:
                    raise StoreError(f"{path}: game {row.game} has root seed {row.root_seed}, not {root_seed}")
                if by_index is not None:
                    spec = by_index.get(int(row.game))
                    if spec is None or int(row.game_seed) != spec.seed or row.seats_a != spec.seats_a:
                        raise StoreError(f"{path}: game {row.game} is not a game of this tournament")
                if row.game in owner:
                    raise StoreError(f"{path}: game {row.game} is also recorded in {owner[row.game]}")
                owner[row.game] = path
            frames.append(frame)
        if not frames:
            return records_frame([])
        return pd.concat(frames, ignore_index=True).sort_values("game", kind="stable").reset_index(drop=True)

    def remove_stale_temporaries(self) -> None:
        """Delete half-written temporaries an interrupted run left (hidden `.*.tmp`; never a record)."""
        for folder in (self.path, self.games_path):
            for p in folder.glob(".*.tmp") if folder.is_dir() else ():
                p.unlink(missing_ok=True)

    # -- writing ------------------------------------------------------------

    def commit(self, records: Sequence[dict]) -> Path:
        """Write one finished block of records as a new part file, atomically; never replaces a file."""
        if not records:
            raise ValueError("an empty block has nothing to commit")
        first = min(r["game"] for r in records)
        path = self.games_path / f"part-{first:09d}-n{len(records)}.parquet"
        if path.exists():
            raise StoreError(f"{path}: already exists; refusing to overwrite recorded games")
        table = pa.Table.from_pylist(sorted(records, key=lambda r: r["game"]), schema=SCHEMA)
        buffer = pa.BufferOutputStream()
        pq.write_table(table, buffer)
        tmp = write_temporary(path, buffer.getvalue(), "record")
        try:
            os.link(tmp, path)  # fails if the name exists: a recorded file is never replaced
            fault_point("record-linked")
        except FileExistsError as e:
            raise StoreError(f"{path}: already exists; refusing to overwrite recorded games") from e
        finally:
            tmp.unlink(missing_ok=True)
        fsync_dir(self.games_path)
        return path

    def write_summary(self, summary: dict) -> None:
        atomic_write_json(self.path / SUMMARY, summary)


TABLES_MARK = "tables.json"  # written after a training run's tables, naming the checkpoint they show


def tables_episodes(path: Path) -> int | None:
    """The episode of the checkpoint a run folder's tables show (None: never written, or unreadable); read by the
    reports and the suite runner without loading the training code."""
    try:
        return int(json.loads((Path(path) / TABLES_MARK).read_text())["episodes_done"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
