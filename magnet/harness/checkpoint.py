"""Training checkpoints: written whole or not at all, read back with errors that name the file and the mismatch.

A checkpoint holds everything a run needs to continue bit for bit: the
learner's `state_dict` (weights, optimisers, targets, replay, generator
states, counters), the harness's counters, the evaluation curve and the
per-episode records so far, and the settings that made it. A new one is
written to a temporary name, synced and renamed into place; older ones are
removed only after that, so a kill at any moment leaves a good checkpoint.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path
from typing import Any

import torch

from .store import _fsync_dir

FORMAT = "magnet-bench-checkpoint/1"
_NAME = re.compile(r"^episode-(\d{9})\.pt$")
KEEP = 2  # checkpoints kept per run: the newest and the one before it


class CheckpointError(Exception):
    """A checkpoint that cannot be read, or does not belong to the run that wants it."""


def checkpoint_path(folder: Path, episodes: int) -> Path:
    return Path(folder) / f"episode-{int(episodes):09d}.pt"


def list_checkpoints(folder: Path) -> list[Path]:
    """The run's checkpoints, oldest first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if _NAME.match(p.name))


def save_checkpoint(folder: Path, episodes: int, payload: dict) -> Path:
    """Write checkpoint `episodes` atomically, then drop all but the newest KEEP."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = checkpoint_path(folder, episodes)
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, **payload}, buffer)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(buffer.getbuffer())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(folder)
    for old in list_checkpoints(folder)[:-KEEP]:
        old.unlink(missing_ok=True)
    return path


def load_checkpoint(path: Path) -> dict:
    """A checkpoint's payload; a file that is not a complete magnet-bench checkpoint is a CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - truncated, corrupt or foreign files all fail here
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"{path}: not a magnet-bench checkpoint (format {found!r}, expected {FORMAT!r})")
    for key in ("settings", "config", "episodes_done", "learner"):
        if key not in payload:
            raise CheckpointError(f"{path}: incomplete checkpoint, no {key!r}")
    return payload


def compare(path: Path, stored: dict, wanted: dict, what: str) -> None:
    """Raise a CheckpointError listing every key whose stored value differs from the wanted one."""
    keys = sorted(set(stored) | set(wanted))
    diffs = [f"{k}: checkpoint has {stored.get(k)!r}, this run has {wanted.get(k)!r}" for k in keys
             if _plain(stored.get(k)) != _plain(wanted.get(k))]  # fmt: skip
    if diffs:
        raise CheckpointError(f"{path}: {what} does not match this run: " + "; ".join(diffs))


def _plain(value: Any) -> Any:
    """Tuples and lists compare equal (JSON and dataclasses disagree on them)."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value
