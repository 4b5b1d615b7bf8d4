"""Training checkpoints: written whole or not at all, read back with errors that name the file and the mismatch.

A checkpoint holds everything a run needs to continue bit for bit: the
learner's `state_dict` (weights, optimisers, targets, replay, generator
states, counters), the harness's counters, the evaluation curve and the
per-episode records so far, and the settings that made it. A new one is
written to a temporary name, synced and renamed into place; older ones are
removed only after that, so a kill at any moment leaves a good checkpoint.

Checkpoints are exchanged between people, so reading one must not run code:
a file holds only tensors and plain data (numbers, strings, bytes, lists,
tuples, dicts, None) and is read with `torch.load(weights_only=True)`, which
refuses anything else. Numpy arrays and scalars are written as their dtype,
shape and raw bytes (`to_plain`) and rebuilt on reading (`from_plain`), so
every learner gets back exactly what its `state_dict` returned.
"""

from __future__ import annotations

import io
import os
import pickle
import re
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .store import atomic_write_bytes, fault_point, fsync_dir, write_temporary

FORMAT = "magnet-bench-checkpoint/2"  # /1 pickled numpy objects and needed an unsafe load
_OLD_FORMATS = (b"magnet-bench-checkpoint/1",)
_PLAIN = (type(None), bool, int, float, complex, str, bytes, torch.device)
_NUMPY = "__numpy__"  # the key of an encoded numpy array or scalar: {_NUMPY: dtype, "shape": ..., "bytes": uint8}
_NAME = re.compile(r"^episode-(\d{9})\.pt$")
KEEP = 2  # checkpoints kept per run: the newest and the one before it


class CheckpointError(Exception):
    """A checkpoint that cannot be read, or does not belong to the run that wants it."""


def checkpoint_path(folder: Path, episodes: int) -> Path:
    return Path(folder) / f"episode-{int(episodes):09d}.pt"


def checkpoint_episodes(path: Path) -> int:
    """The episodes done at checkpoint `path` (its name, `checkpoint_path`)."""
    found = _NAME.match(Path(path).name)
    if found is None:
        raise CheckpointError(f"{path}: not a checkpoint's name (episode-<9 digits>.pt)")
    return int(found.group(1))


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
    # Half-written by a killed run (a run has one writer at a time). Removed before this write, not after it: a
    # kill between the rename below and the pruning would otherwise leave them beside a finished run for good.
    for stale in folder.glob(".episode-*.tmp"):
        stale.unlink(missing_ok=True)
    buffer = io.BytesIO()
    torch.save(to_plain({"format": FORMAT, **payload}), buffer)
    tmp = write_temporary(path, buffer.getbuffer(), "checkpoint")
    os.replace(tmp, path)
    fsync_dir(folder)
    fault_point("checkpoint-renamed")
    for old in list_checkpoints(folder)[:-KEEP]:
        old.unlink(missing_ok=True)
    return path


def load_checkpoint(path: Path) -> dict:
    """A checkpoint's payload; a file that is not a complete magnet-bench checkpoint is a CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:  # the file needs a type outside tensors and plain data
        raise CheckpointError(_refusal(path, e)) from e
    except Exception as e:  # noqa: BLE001 - truncated, corrupt or foreign files all fail here
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from e
    # an old-format file that holds only plain data loads safely under weights_only: it is accepted as it is
    if not isinstance(payload, dict) or payload.get("format") not in (FORMAT, *(f.decode() for f in _OLD_FORMATS)):
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"{path}: not a magnet-bench checkpoint (format {found!r}, expected {FORMAT!r})")
    for key, kind in (("settings", dict), ("config", dict), ("episodes_done", int), ("learner", dict)):
        if key not in payload:
            raise CheckpointError(f"{path}: incomplete checkpoint, no {key!r}")
        if not isinstance(payload[key], kind) or isinstance(payload[key], bool):
            raise CheckpointError(f"{path}: {key!r} is a {type(payload[key]).__name__}, expected a {kind.__name__}")
    for key in ("curve", "episode_records"):
        if not isinstance(payload.get(key, []), list):
            raise CheckpointError(f"{path}: {key!r} is a {type(payload[key]).__name__}, expected a list")
    try:
        return from_plain(payload)
    except (ValueError, TypeError, RecursionError) as e:
        raise CheckpointError(f"{path}: a stored numpy value does not decode ({e})") from e


def _refusal(path: Path, error: pickle.UnpicklingError) -> str:
    """The refusal of a file that needs more than tensors and plain data: the type it asks for, and whether it is
    an older magnet-bench checkpoint (whose pickled numpy objects can no longer be loaded safely)."""
    found = re.search(r"GLOBAL ([\w.]+)", str(error))
    needs = found.group(1) if found else str(error).strip().splitlines()[-1][:200]
    message = (f"{path}: refused: it needs the type {needs}, and a checkpoint may hold only tensors, numpy arrays "
               "and plain data (loading anything else could run code)")  # fmt: skip
    if _old_format(path):
        message += (
            "; it was made by an older magnet-bench whose checkpoints pickled numpy objects: retrain, "
            "or convert a file you made yourself with magnet.harness.checkpoint.convert_old_checkpoint"
        )
    return message


def _old_format(path: Path) -> bool:
    """Whether the file names an old checkpoint format, read from the archive's bytes without unpickling them."""
    try:
        with zipfile.ZipFile(path) as archive:
            name = next(n for n in archive.namelist() if n.endswith("/data.pkl"))
            data = archive.read(name)
    except (OSError, zipfile.BadZipFile, StopIteration):
        return False
    return any(old in data for old in _OLD_FORMATS)


def convert_old_checkpoint(path: Path) -> Path:
    """Rewrite an old-format checkpoint in place in the safe format. This unpickles the file with
    `weights_only=False`, which can run any code in it: use it only on files you made yourself."""
    path = Path(path)
    payload = torch.load(path, map_location="cpu", weights_only=False)
    payload["format"] = FORMAT
    buffer = io.BytesIO()
    torch.save(to_plain(payload), buffer)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def to_plain(value: Any, where: str = "checkpoint") -> Any:
    """`value` as tensors and plain data only: numpy arrays and scalars become {_NUMPY: dtype, "shape", "bytes"}
    (shape None for a scalar; bytes a uint8 tensor); anything else that is not plain is refused, naming where it
    is, so a learner whose state would need an unsafe load fails when it saves, not when someone else loads."""
    if type(value) in _PLAIN or isinstance(value, torch.Tensor):  # exact types: np.float64 is a float subclass
        return value
    if isinstance(value, (np.ndarray, np.generic)):
        array = np.array(value, order="C")  # a copy, 0-d kept 0-d
        if array.dtype.hasobject or array.dtype.fields is not None:
            raise TypeError(f"{where}: a numpy array of dtype {array.dtype} cannot be saved in a checkpoint")
        raw = torch.from_numpy(array.reshape(-1).view(np.uint8))
        return {_NUMPY: array.dtype.str, "shape": None if isinstance(value, np.generic) else list(array.shape),
                "bytes": raw}  # fmt: skip
    if type(value) in (dict, OrderedDict):
        bad = next((k for k in value if type(k) not in _PLAIN), None)
        if bad is not None:
            raise TypeError(f"{where}: a dict key of type {type(bad).__name__} cannot be saved in a checkpoint")
        return type(value)((k, to_plain(v, f"{where}[{k!r}]")) for k, v in value.items())
    if type(value) in (list, tuple, set):
        return type(value)(to_plain(v, f"{where}[{i}]") for i, v in enumerate(value))
    raise TypeError(f"{where}: a {type(value).__module__}.{type(value).__qualname__} cannot be saved in a "
                    "checkpoint (tensors, numpy arrays and plain data only)")  # fmt: skip


def from_plain(value: Any) -> Any:
    """What `to_plain` encoded, numpy arrays and scalars rebuilt exactly (dtype, shape, bytes)."""
    if isinstance(value, dict):
        if _NUMPY in value:
            return _numpy(value)
        return type(value)((k, from_plain(v)) for k, v in value.items())
    if isinstance(value, (list, tuple, set)):
        return type(value)(from_plain(v) for v in value)
    return value


def _numpy(stored: dict) -> np.ndarray | np.generic:
    dtype, shape, raw = np.dtype(stored[_NUMPY]), stored.get("shape"), stored.get("bytes")
    if dtype.hasobject or not isinstance(raw, torch.Tensor) or raw.dtype != torch.uint8 or raw.dim() != 1:
        raise ValueError(f"bad numpy entry (dtype {dtype}, bytes {type(raw).__name__})")
    if shape is not None and not (isinstance(shape, list) and all(type(n) is int and n >= 0 for n in shape)):
        raise ValueError(f"bad numpy shape {shape!r}")
    count = 1 if shape is None else int(np.prod(shape, dtype=object))
    if raw.numel() != count * dtype.itemsize:
        raise ValueError(f"numpy entry of shape {shape} and dtype {dtype} has {raw.numel()} bytes")
    array = raw.numpy().view(dtype)
    return array[0] if shape is None else array.reshape(shape)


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
