"""Shared test configuration.

The conformance data recorded from the reference Pommerman implementation is
vendored under tests/data/conformance/ (an unchanged copy of
shared/conformance/, README included), so a fresh clone runs every test without
the shared folder.
"""

from __future__ import annotations

from pathlib import Path

import pytest

CONFORMANCE_DIR = Path(__file__).resolve().parent / "data" / "conformance"


@pytest.fixture(scope="session")
def conformance_dir() -> Path:
    """The folder holding the vendored conformance data."""
    if not (CONFORMANCE_DIR / "games.jsonl").is_file():
        pytest.fail(f"conformance data missing: {CONFORMANCE_DIR} has no games.jsonl")
    return CONFORMANCE_DIR


AGENT_KEYS = ("position", "is_alive", "ammo", "blast_strength", "can_kick")
BOMB_KEYS = ("position", "bomber_id", "life", "blast_strength", "moving_direction")


def canonical_state(state: dict) -> dict:
    """A conformance-format state with what is not engine state dropped or put in a fixed order.

    Bomb order is kept (it is engine state); bomb uids are the recorder's
    numbering and dropped; flames are a multiset and items a map.
    """
    return {
        "step_count": state["step_count"],
        "board": [list(row) for row in state["board"]],
        "agents": [{k: (list(a[k]) if k == "position" else a[k]) for k in AGENT_KEYS} for a in state["agents"]],
        "bombs": [{k: (list(b[k]) if k == "position" else b[k]) for k in BOMB_KEYS} for b in state["bombs"]],
        "flames": sorted((tuple(f["position"]), f["life"]) for f in state["flames"]),
        "items": sorted((tuple(pos), code) for pos, code in state["items"]),
    }


def state_differences(got: dict, want: dict) -> list[str]:
    """Field-by-field differences between two states (boards cell by cell), empty if equal."""
    g, w = canonical_state(got), canonical_state(want)
    if g == w:
        return []
    out = []
    for r in range(len(w["board"])):
        for c in range(len(w["board"][r])):
            if g["board"][r][c] != w["board"][r][c]:
                out.append(f"board[{r}][{c}]: engine {g['board'][r][c]}, reference {w['board'][r][c]}")
    for i, (ga, wa) in enumerate(zip(g["agents"], w["agents"], strict=True)):
        for k in AGENT_KEYS:
            if ga[k] != wa[k]:
                out.append(f"agents[{i}].{k}: engine {ga[k]}, reference {wa[k]}")
    for k in ("step_count", "bombs", "flames", "items"):
        if g[k] != w[k]:
            out.append(f"{k}: engine {g[k]}, reference {w[k]}")
    return out
