"""Reading a replay file of either format: this project's replays and the reference's `game_state.json`.

Kept apart from `record` (this project's format) and `reference` (the
reference's), which both build a `Replay`: choosing between them needs both.
"""

from __future__ import annotations

import json
from pathlib import Path

from .record import FORMAT, Replay, ReplayError, parse, read_text
from .reference import parse_reference


def load(path: str | Path) -> Replay:
    """Read a replay: this project's format or the reference's `game_state.json` (plain or gzipped).

    Every state is validated; a file that is neither format, is truncated or
    holds a bad step raises ReplayError naming the file and the first bad step.
    """
    path = Path(path)
    text, complete = read_text(path)
    if not complete and "\n" not in text:
        raise ReplayError(f"{path}: step 0: the file ends inside its first line (truncated)")
    first = text.lstrip()[:1]
    if first != "{":
        raise ReplayError(f"{path}: not a replay (neither {FORMAT} nor the reference's game_state.json)")
    head, _, _ = text.partition("\n")
    try:
        header = json.loads(head)
    except json.JSONDecodeError:
        header = None
    except RecursionError:  # json recurses into nested lists and objects
        raise ReplayError(f"{path}: step 0: not valid JSON (nested too deeply)") from None
    if header is None and head.startswith('{"format":"magnet-bench replay'):
        raise ReplayError(f"{path}: step 0: the file ends inside the header line (truncated)")
    if isinstance(header, dict) and header.get("format") == FORMAT:
        return parse(text, str(path))
    if isinstance(header, dict) and str(header.get("format", "")).startswith("magnet-bench replay"):
        raise ReplayError(f"{path}: replay format {header['format']!r} is not {FORMAT!r}")
    return parse_reference(text, complete, str(path))
