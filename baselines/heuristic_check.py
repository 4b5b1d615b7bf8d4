"""The heuristic agent's conformance checker: its decisions against the reference SimpleAgent's recorded ones.

It calls the agent's own compiled `decide` (baselines.heuristic), so what it validates is what the agent plays.
Each recorded decision is decided again on fresh streams of the reference's RNG: a support check (every
deterministic decision matched, random ones within the recorded support) and a pooled frequency test:

    python -m baselines.heuristic_check FILE...              # recorded decisions: support check
    python -m baselines.heuristic_check FILE... --samples S  # and the pooled frequency test

(The agent's speed is a benchmark: `python -m magnet.bench heuristic`.)
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from scipy import stats

from magnet.pommerman.constants import MT_N, NUM_ACTIONS, NUM_CELLS
from magnet.pommerman.rng import mt_seed

from .heuristic import NO_DIR, RECENT, N, decide, new_scratch

#: third key word of the checker's streams: decision i, sample s uses random.seed(i + (s << 32) + (SALT << 64))
SALT = 0x5EED


@dataclass(frozen=True)
class Decisions:
    """Recorded SimpleAgent decisions as arrays (one row per decision) plus the reference's counts."""

    board: np.ndarray  # int8[M, 121], row-major
    bomb_blast_strength: np.ndarray  # int8[M, 121]
    position: np.ndarray  # int8[M, 2]
    ammo: np.ndarray  # int8[M]
    blast_strength: np.ndarray  # int8[M]
    enemies: np.ndarray  # int64[M, 3]
    recent: np.ndarray  # int64[M, 6] cell indices, oldest first
    nrecent: np.ndarray  # int64[M]
    prev_dir: np.ndarray  # int64[M], 0 = none
    counts: np.ndarray  # int64[M, 6]: the reference's action counts
    keys: list  # (game_id, step, agent_id) per decision

    def __len__(self) -> int:
        return len(self.keys)

    @property
    def deterministic(self) -> np.ndarray:
        """bool[M]: one action got every sample."""
        return (self.counts == self.counts.sum(axis=1, keepdims=True)).any(axis=1)


def _open(path: Path):
    with open(path, "rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
    return gzip.open(path, "rt") if gz else open(path)


def load_decisions(paths: Iterable[str | Path]) -> Decisions:
    """Read decision files (JSON Lines, plain or gzipped) into arrays."""
    rows = []
    for path in paths:
        with _open(Path(path)) as f:
            rows.extend(json.loads(line) for line in f if line.strip())
    M = len(rows)
    board = np.zeros((M, NUM_CELLS), dtype=np.int8)
    bbs = np.zeros((M, NUM_CELLS), dtype=np.int8)
    position = np.zeros((M, 2), dtype=np.int8)  # int8 like the observations: one compiled `decide` for both
    ammo = np.zeros(M, dtype=np.int8)
    blast = np.zeros(M, dtype=np.int8)
    enemies = np.zeros((M, 3), dtype=np.int64)
    recent = np.zeros((M, RECENT), dtype=np.int64)
    nrecent = np.zeros(M, dtype=np.int64)
    prev_dir = np.zeros(M, dtype=np.int64)
    counts = np.zeros((M, NUM_ACTIONS), dtype=np.int64)
    keys = []
    for i, d in enumerate(rows):
        o = d["obs"]
        board[i] = np.asarray(o["board"], dtype=np.int8).reshape(NUM_CELLS)
        bbs[i] = np.asarray(o["bomb_blast_strength"], dtype=np.float64).astype(np.int8).reshape(NUM_CELLS)
        position[i] = o["position"]
        ammo[i] = o["ammo"]
        blast[i] = o["blast_strength"]
        enemies[i] = o["enemies"]
        cells = [r * N + c for r, c in d["recently_visited_positions"]][-RECENT:]
        recent[i, : len(cells)] = cells
        nrecent[i] = len(cells)
        prev_dir[i] = d["prev_direction"] or NO_DIR
        counts[i] = d["action_counts"]
        keys.append((d["game_id"], d["step"], d["agent_id"]))
    return Decisions(board, bbs, position, ammo, blast, enemies, recent, nrecent, prev_dir, counts, keys)


@njit(cache=True)
def _decide_many(
    ids, board, bbs, position, ammo, blast, enemies, recent, nrecent, prev_dir, samples, salt, counts, first
):
    """For each decision i and sample s, decide from a fresh stream keyed (ids[i], s, salt); count the actions."""
    scratch, small, flags = new_scratch()
    mt = np.empty((1, MT_N), dtype=np.uint32)
    key = np.empty(3, dtype=np.uint32)
    rec = np.empty(RECENT, dtype=np.int64)
    g = np.int64(mt.shape[0] - 1)  # game 0 and position MT_N, as values typed like the agent's (not literals)
    fresh = np.int64(mt.shape[1])
    for i in range(board.shape[0]):
        for s in range(samples):
            key[0] = ids[i]
            key[1] = s
            key[2] = salt
            mt_seed(mt[0], key)
            rec[:] = recent[i]
            a, _, _, _ = decide(
                board[i], bbs[i], position[i, 0], position[i, 1], ammo[i], blast[i], enemies[i, 0], enemies[i, 1],
                enemies[i, 2], rec, nrecent[i], prev_dir[i], mt, g, fresh, scratch, small, flags,
            )  # fmt: skip
            counts[i, a] += 1
            if s == 0:
                first[i] = a


def _strided(maps: np.ndarray) -> np.ndarray:
    """The maps [m, 121] as a non-contiguous view, typed like the observations' maps, so that numba
    compiles `decide` once for the agent and the checker (compiling it takes most of a cold start)."""
    out = np.empty((maps.shape[0], 2, NUM_CELLS), dtype=maps.dtype)[:, 0]
    out[:] = maps
    out.flags.writeable = False  # like the observations
    return out


def our_counts(
    dec: Decisions, samples: int = 1, rows: np.ndarray | None = None, salt: int = SALT
) -> tuple[np.ndarray, np.ndarray]:
    """Our action counts int64[m, 6] over `samples` streams per decision, and the first sample's action int64[m].

    Decision i (its index in `dec`), sample s is decided on a fresh stream,
    `random.seed(i + (s << 32) + (salt << 64))`, so every sample is independent and reproducible.
    """
    idx = np.arange(len(dec)) if rows is None else np.asarray(rows, dtype=np.int64)
    counts = np.zeros((idx.size, NUM_ACTIONS), dtype=np.int64)
    first = np.zeros(idx.size, dtype=np.int64)
    _decide_many(
        idx, _strided(dec.board[idx]), _strided(dec.bomb_blast_strength[idx]),
        dec.position[idx], dec.ammo[idx], dec.blast_strength[idx], dec.enemies[idx],
        dec.recent[idx], dec.nrecent[idx], dec.prev_dir[idx], int(samples), int(salt), counts, first,
    )  # fmt: skip
    return counts, first


@dataclass(frozen=True)
class CheckResult:
    """What the checker found: matches, support misses, and the rows that failed."""

    det_matched: int
    det_total: int
    rnd_in_support: int
    rnd_total: int
    det_failures: list  # (key, our action, reference counts)
    rnd_outside: list  # (key, our action, reference counts)

    @property
    def ok(self) -> bool:
        """All deterministic decisions match and at most 0.5% of random ones fall outside the support."""
        return self.det_matched == self.det_total and (self.rnd_total - self.rnd_in_support) <= 0.005 * self.rnd_total

    def summary(self) -> str:
        lines = [
            f"deterministic: matched {self.det_matched} of {self.det_total}",
            f"random: in support {self.rnd_in_support} of {self.rnd_total}",
        ]
        for key, a, c in self.det_failures[:20]:
            lines.append(f"  deterministic mismatch {key}: ours {a}, reference counts {c}")
        for key, a, c in self.rnd_outside[:20]:
            lines.append(f"  outside support {key}: ours {a}, reference counts {c}")
        return "\n".join(lines)


def check_decisions(dec: Decisions) -> CheckResult:
    """One action per decision (stream seeded from the decision's index) against the recorded counts."""
    _, ours = our_counts(dec, 1)
    det = dec.deterministic
    hit = dec.counts[np.arange(len(dec)), ours] > 0
    det_fail = [(dec.keys[i], int(ours[i]), dec.counts[i].tolist()) for i in np.flatnonzero(det & ~hit)]
    rnd_out = [(dec.keys[i], int(ours[i]), dec.counts[i].tolist()) for i in np.flatnonzero(~det & ~hit)]
    return CheckResult(
        int((det & hit).sum()), int(det.sum()), int((~det & hit).sum()), int((~det).sum()), det_fail, rnd_out
    )


@dataclass(frozen=True)
class FrequencyResult:
    """Pooled chi-square test of homogeneity between our and the reference's action counts."""

    statistic: float
    dof: int
    p_value: float
    decisions: int
    samples: int
    rows: np.ndarray  # the random decisions' indices
    ours: np.ndarray  # int64[m, 6]: our counts over `samples` streams
    theirs: np.ndarray  # int64[m, 6]: the recorded counts

    @property
    def mean_l1(self) -> float:
        """Mean L1 distance between our and the reference's action frequencies."""
        f = self.ours / self.ours.sum(axis=1, keepdims=True)
        g = self.theirs / self.theirs.sum(axis=1, keepdims=True)
        return float(np.abs(f - g).sum(axis=1).mean())


def frequency_test(dec: Decisions, samples: int) -> FrequencyResult:
    """Pearson chi-square homogeneity test per random decision (2 x K table over the actions either side
    took), statistics and degrees of freedom summed over decisions, p from chi2(sum dof).

    Pearson rather than G: with 64-sample rows many expected cells are tiny, where G's
    mean drifts above its degrees of freedom and a pooled sum over thousands of tables
    turns that drift into a false rejection; Pearson's mean stays at the dof.
    """
    rows = np.flatnonzero(~dec.deterministic)
    ours, _ = our_counts(dec, samples, rows)
    theirs = dec.counts[rows]
    table = np.stack([ours, theirs], axis=1).astype(np.float64)  # [m, 2, 6]
    col = table.sum(axis=1, keepdims=True)
    row = table.sum(axis=2, keepdims=True)
    expected = row * col / table.sum(axis=(1, 2), keepdims=True)
    used = col > 0  # actions either side took
    safe = np.where(expected > 0, expected, 1.0)
    stat = float(np.where(expected > 0, (table - expected) ** 2 / safe, 0.0).sum())
    dof = int((used.sum(axis=(1, 2)) - 1).sum())
    return FrequencyResult(stat, dof, float(stats.chi2.sf(stat, dof)), int(rows.size), int(samples), rows, ours, theirs)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: check decision files; optionally the frequency test."""
    ap = argparse.ArgumentParser(prog="python -m baselines.heuristic_check", description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="decision files (JSON Lines, plain or .gz)")
    ap.add_argument("--samples", type=int, default=0, help="also run the frequency test with this many samples")
    args = ap.parse_args(argv)
    if not args.files:
        ap.error("give decision files to check")
    dec = load_decisions(args.files)
    result = check_decisions(dec)
    print(result.summary())
    ok = result.ok
    if args.samples:
        f = frequency_test(dec, args.samples)
        print(
            f"frequency: chi-square {f.statistic:.1f} on {f.dof} dof, p = {f.p_value:.4g} "
            f"({f.decisions} random decisions, {f.samples} samples each vs the reference's counts); "
            f"mean L1 distance {f.mean_l1:.3f}"
        )
        ok = ok and f.p_value > 0.001
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
