"""Agents that misbehave in tournaments: wrong shapes, actions out of range, floats and NaN, hangs.

Each misbehaving agent plays Stop and misbehaves once, in one batched call; it must lose exactly the games in
progress in that batch at that moment, with the reason in their records, while every other game of the
tournament is played and recorded exactly as in a tournament without the fault. Real engine, real tournaments,
real worker processes; a hung call is stopped by the per-call time limit and leaves no thread, process, signal
handler or timer behind.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from magnet.agents import Agent, register
from magnet.cli import main as cli_main
from magnet.harness.play import TimeLimit
from magnet.harness.tournament import DEFAULT_ACT_TIMEOUT_S, tournament

LIMIT = 0.5  # seconds: the tests' per-call limit, short so a hang costs little
GAMES, BATCH, SEED = 16, 4, 5
AT_CALL = 30  # the misbehaving call: the 30th, i.e. after 29 steps of the batch


class MisbehavingAgent(Agent):
    """Stop everywhere; at its `at_call`-th call of act (or reset, for the reset faults) it does `fault` instead."""

    description = "test agent: plays Stop, misbehaves once"
    uses_game_stream = False

    def __init__(self, fault: str = "none", at_call: int = AT_CALL) -> None:
        self.fault, self.at_call = fault, at_call
        self.acts = self.resets = 0

    def reset(self, games):
        self.resets += 1
        if self.fault == "reset-hang" and self.resets == self.at_call:
            time.sleep(30)

    def act(self, obs, seats, acting, streams):
        self.acts += 1
        out = np.zeros(seats.shape, dtype=np.int64)
        if self.acts != self.at_call or self.fault.startswith("reset"):
            return out
        if self.fault == "shape":
            return np.zeros((seats.shape[0], 3), dtype=np.int64)
        if self.fault == "list":
            return [[0, 0]]  # a nested list, of the wrong length
        if self.fault == "range":
            return np.where(acting, 6, 0)
        if self.fault == "nan":
            return np.full(seats.shape, np.nan)
        if self.fault == "whole-floats":
            return out.astype(np.float64)  # 0.0 is a whole number, still not an action
        if self.fault == "nan-cast":
            with np.errstate(invalid="ignore"):
                return np.full(seats.shape, np.nan).astype(np.int64)  # garbage: the most negative int64
        if self.fault == "raise":
            raise RuntimeError("boom")
        if self.fault == "sleep":
            time.sleep(30)
        if self.fault == "busy":
            while True:
                pass
        if self.fault == "swallow":  # catches the first alarm and goes on sleeping, then returns valid actions
            for _ in range(3):
                try:
                    time.sleep(30)
                except BaseException:  # noqa: BLE001, S110 - exactly what a careless agent does
                    pass
            return out
        return out


register("test-misbehaving", MisbehavingAgent)


def _children() -> set[int]:
    """This process's child processes (Linux /proc)."""
    tasks = Path("/proc/self/task")
    return {int(p) for task in tasks.iterdir() for p in (task / "children").read_text().split()}


def _threads() -> set[threading.Thread]:
    """Live threads, less tqdm's monitor (one per process, started with the first progress bar, kept)."""
    return {t for t in threading.enumerate() if t.name != "tqdm_monitor"}


def _play(team_a: str, workers: int = 1, **kwargs) -> pd.DataFrame:
    """One tournament against random; checks it leaves no thread, process, SIGALRM handler or timer behind."""
    threads, children, handler = _threads(), _children(), signal.getsignal(signal.SIGALRM)
    result = tournament(
        team_a, "random", GAMES, SEED, workers=workers, batch_size=BATCH, progress=False, act_timeout_s=LIMIT, **kwargs
    )
    assert _threads() == threads and _children() == children
    assert signal.getsignal(signal.SIGALRM) == handler and signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
    assert len(result.records) == GAMES and result.summary["errors"] == result.records["error"].notna().sum()
    return result.records


def _schedule(lengths: list[int], batch: int) -> tuple[dict[int, tuple[int, int]], list[list[int]]]:
    """Replay one worker's slot schedule from the games' lengths: (first step, end step) of each game on the
    batch's clock, and the games of each refill (games in order, free slots in slot order, as play_games deals)."""
    span = {g: (0, lengths[g]) for g in range(batch)}
    slot_game, following, refills = list(range(batch)), batch, []
    active = set(range(batch))
    while active:
        t = min(span[slot_game[s]][1] for s in active)
        refill = []
        for s in sorted(active):
            if span[slot_game[s]][1] != t:
                continue
            if following < len(lengths):
                slot_game[s], span[following] = following, (t, t + lengths[following])
                refill.append(following)
                following += 1
            else:
                active.remove(s)
        if refill:
            refills.append(refill)
    return span, refills


@pytest.fixture(scope="module")
def clean() -> pd.DataFrame:
    """The same tournament with an agent that never misbehaves."""
    return _play("test-misbehaving")


def _same_games(faulty: pd.DataFrame, clean: pd.DataFrame) -> None:
    columns = [c for c in clean.columns if c not in ("team_a", "team_b")]
    pd.testing.assert_frame_equal(faulty[columns].reset_index(drop=True), clean[columns].reset_index(drop=True))


REASONS = {
    "shape": r"^ValueError: act returned int64\[4, 3\], expected an integer array of shape \(4, 2\)$",
    "list": r"^ValueError: act returned int64\[1, 2\], expected an integer array of shape \(4, 2\)$",
    "range": r"^ValueError: act returned action 6 for seat [0-3]$",
    "nan": r"^ValueError: act returned float64\[4, 2\] \(some NaN\), expected an integer array",
    "whole-floats": r"^ValueError: act returned float64\[4, 2\], expected an integer array",
    "nan-cast": r"^ValueError: act returned action -9223372036854775808 for seat [0-3]$",
    "raise": r"^RuntimeError: boom$",
    "sleep": r"^TimeoutError: act ran past its 0.5 s time limit$",
    "busy": r"^TimeoutError: act ran past its 0.5 s time limit$",
    "swallow": r"^TimeoutError: act ran past its 0.5 s time limit$",
}


@pytest.mark.parametrize("fault", list(REASONS))
def test_a_misbehaving_agent_loses_exactly_the_games_of_its_batch(fault, clean):
    start = time.perf_counter()
    rec = _play(f"test-misbehaving:fault={fault}")
    took = time.perf_counter() - start
    step = AT_CALL - 1  # the batch had stepped this often before the faulty call
    span, _ = _schedule(clean["length"].tolist(), BATCH)
    in_progress = sorted(g for g, (first, end) in span.items() if first <= step < end)
    lost = rec[rec["error"].notna()]
    assert 1 < len(in_progress) <= BATCH and lost["game"].tolist() == in_progress
    assert (lost["winner"] == "B").all() and (lost["error_team"] == "A").all()
    assert lost["error"].str.match(REASONS[fault]).all(), lost["error"].iloc[0]
    assert lost["length"].tolist() == [step - span[g][0] for g in in_progress]  # each ended where it stood
    # every other game, before and after the fault, is played exactly as without it
    _same_games(rec[rec["error"].isna()], clean[~clean["game"].isin(in_progress)])
    if fault in ("sleep", "busy"):
        assert took < 5 * LIMIT + 5  # stopped at the limit, not after the agent's 30 s
    if fault == "swallow":  # each caught alarm comes again one limit later; the call ends when the agent returns
        assert took < 3 * LIMIT + 5


def test_an_agent_whose_reset_hangs_forfeits_the_games_being_dealt(clean):
    rec = _play("test-misbehaving:fault=reset-hang,at_call=2")  # reset 1 deals the first batch; 2 the first refill
    _, refills = _schedule(clean["length"].tolist(), BATCH)
    lost = rec[rec["error"].notna()]
    assert lost["game"].tolist() == refills[0]
    assert (lost["length"] == 0).all() and (lost["winner"] == "B").all()
    assert (lost["error"] == "TimeoutError in reset: reset ran past its 0.5 s time limit").all()
    _same_games(rec[rec["error"].isna()], clean[~clean["game"].isin(refills[0])])


def test_hung_agents_in_worker_processes_lose_and_the_pool_ends_cleanly():
    # at_call=1: the parent's warm-up call hangs first (stopped after WARM_UP_ALLOWANCE limits, the time a cold
    # compile may take), then each worker's first call (stopped after one limit)
    start = time.perf_counter()
    rec = _play("test-misbehaving:fault=sleep,at_call=1", workers=2)
    assert time.perf_counter() - start < 30  # three stopped hangs, not three 30 s sleeps
    lost = rec[rec["error"].notna()]
    # each worker loses the batch it was dealt (a worker that started after the other dealt every game, none)
    assert len(lost) in (BATCH, 2 * BATCH) and (lost["length"] == 0).all() and (lost["winner"] == "B").all()
    assert (lost["error"] == "TimeoutError: act ran past its 0.5 s time limit").all()
    assert rec[rec["error"].isna()]["length"].gt(0).all()


def test_the_manifest_states_the_limit(tmp_path):
    tournament("random", "random", 2, 0, workers=1, out=tmp_path / "default", progress=False)
    tournament("random", "random", 2, 0, workers=1, out=tmp_path / "off", progress=False, act_timeout_s=None)
    cli_main(["tournament", "random", "random", "--games", "2", "--workers", "1", "--act-timeout", "2.5",
              "--out", str(tmp_path / "cli"), "--no-progress"])  # fmt: skip
    cli_main(["tournament", "random", "random", "--games", "2", "--workers", "1", "--act-timeout", "0",
              "--out", str(tmp_path / "cli-off"), "--no-progress"])  # fmt: skip
    limits = {
        name: json.loads((tmp_path / name / "manifest.json").read_text())["runs"][0]["act_timeout_s"]
        for name in ("default", "off", "cli", "cli-off")
    }
    assert limits == {"default": DEFAULT_ACT_TIMEOUT_S, "off": None, "cli": 2.5, "cli-off": None}
    assert DEFAULT_ACT_TIMEOUT_S == 10.0
    for bad in (0, -1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="act_timeout_s"):
            tournament("random", "random", 2, 0, workers=1, progress=False, act_timeout_s=bad)


def test_the_limit_puts_back_the_handler_and_timer_it_found():
    fired = []
    previous = signal.signal(signal.SIGALRM, lambda signum, frame: fired.append(signum))
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.8)
        with TimeLimit(0.2) as limit:
            assert limit("act", lambda: 7) == 7
            with pytest.raises(TimeoutError, match="act ran past its 0.2 s"):
                limit("act", time.sleep, 30)
        delay, _ = signal.getitimer(signal.ITIMER_REAL)
        assert 0.2 < delay < 0.6 and not fired  # the other timer resumes with what it had left
        time.sleep(delay + 0.2)
        assert fired == [signal.SIGALRM]
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def test_outside_the_main_thread_a_late_call_is_refused_when_it_returns():
    caught = []

    def worker() -> None:
        with TimeLimit(0.1) as limit:
            assert limit("act", time.sleep, 0.01) is None
            try:
                limit("act", time.sleep, 0.3)
            except TimeoutError as e:
                caught.append(str(e))

    thread = threading.Thread(target=worker)
    thread.start()
    thread.join()
    assert caught == ["act ran past its 0.1 s time limit"]
