"""Worker processes: they start clean where the parent runs torch's threads, learn the parent's agents, and a
worker stuck where no time limit reaches (a lock in compiled code) is stopped with a message, nothing lost."""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from magnet.agents import register
from magnet.agents.random import RandomAgent
from magnet.harness.store import TournamentStore
from magnet.harness.tournament import tournament
from magnet.workers import PHASES, Heartbeat, StallError, Watchdog, context, start_method, watched

ROOT = Path(__file__).resolve().parents[1]
PYTHON_TIMEOUT_S = 240  # a hang fails the test instead of blocking the suite


def _block_forever() -> None:
    """Lock a pthread mutex twice: a wait in C that no signal ends, as a lock held by a thread that is gone."""
    libc = ctypes.CDLL(None)
    mutex = ctypes.create_string_buffer(64)  # zeroed: PTHREAD_MUTEX_INITIALIZER, a normal (non-recursive) mutex
    libc.pthread_mutex_lock(mutex)
    libc.pthread_mutex_lock(mutex)


def _first_claim(path: str) -> bool:
    """True in the one worker process that creates `path` first (never in the tournament's own process, which
    builds the agents to check and warm them up)."""
    if multiprocessing.parent_process() is None:
        return False
    try:
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


class LockingAgent(RandomAgent):
    """Random actions; the first worker to claim `claim` (a file) blocks for ever in its `after`-th act call,
    or in its build when `phase` is "build"."""

    def __init__(self, claim: str = "", after: int = 20, phase: str = "act") -> None:
        super().__init__()
        self.blocker = bool(claim) and _first_claim(claim)
        self.after, self.calls = int(after), 0
        if self.blocker and phase == "build":
            _block_forever()

    def act(self, obs, seats, acting, streams) -> np.ndarray:
        self.calls += 1
        if self.blocker and self.calls >= self.after:
            _block_forever()
        return super().act(obs, seats, acting, streams)


register("test-locking", LockingAgent)


class EnvironmentReader(RandomAgent):
    """Random actions, built only where the environment variable `variable` holds `value`."""

    def __init__(self, variable: str = "", value: str = "") -> None:
        super().__init__()
        if os.environ.get(variable) != value:
            raise RuntimeError(f"{variable} is {os.environ.get(variable)!r} here, not {value!r}")


register("test-environment", EnvironmentReader)


def _records(frame):
    cols = [c for c in frame.columns if c != "team_a"]
    return frame.sort_values("game").reset_index(drop=True)[cols]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a pthread mutex through ctypes")
def test_a_worker_blocked_in_a_lock_is_stopped_named_and_nothing_recorded_is_lost(tmp_path):
    """One worker blocks inside act (a C-level lock, past any signal); the watchdog stops it, the other worker
    finishes and commits its games, the error names worker, agent and phase, and resume completes the same
    records as a clean one-worker run."""
    out = tmp_path / "t"
    claim = str(tmp_path / "claim")
    team = f"test-locking:after=30,claim={claim}"
    with pytest.raises(StallError) as err:
        tournament(team, "random", 96, 3, workers=2, batch_size=8, out=out, commit_every=8, progress=False,
                   stall_s=2.0)  # fmt: skip
    text = str(err.value)
    assert "in act of agent 'test-locking:" in text and "worker " in text and "(pid " in text
    assert "resume" in text
    recorded = TournamentStore(out).load()
    assert 0 < len(recorded) < 96, "the healthy worker's games are kept, the stuck worker's are not all there"
    assert (recorded["error"].isna()).all()
    resumed = tournament(
        team, "random", 96, 3, workers=2, batch_size=8, out=out, resume=True, progress=False, stall_s=2.0
    )  # fmt: skip  (the claim file exists now: nobody blocks)
    assert resumed.played == 96 - len(recorded)
    clean = tournament("random", "random", 96, 3, workers=1, progress=False).records
    assert _records(resumed.records).equals(_records(clean))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a pthread mutex through ctypes")
def test_a_worker_blocked_while_building_its_agent_is_named_in_build(tmp_path):
    """Agent construction counts as an agent call: a build that never returns is found and named."""
    team = f'test-locking:claim={tmp_path / "claim"},phase="build"'
    with pytest.raises(StallError, match=r"in build of agent 'test-locking"):
        tournament(team, "random", 16, 0, workers=2, batch_size=4, out=tmp_path / "t", progress=False, stall_s=2.0)


def test_workers_see_the_environment_of_the_parent_as_it_is_when_they_start(tmp_path, monkeypatch):
    """The fork server keeps the environment it started with; each worker takes the parent's current one."""
    tournament("random", "random", 4, 0, workers=2, batch_size=2, progress=False)  # the server is up
    monkeypatch.setenv("MAGNET_TEST_MARK", "set-later")
    result = tournament("test-environment:variable=MAGNET_TEST_MARK,value=set-later", "random", 8, 0, workers=2,
                        batch_size=2, out=tmp_path / "t", progress=False)  # fmt: skip
    assert result.records["error"].isna().all() and len(result.records) == 8


def test_watchdog_limit_is_the_floor_or_ten_times_the_slowest_call():
    """The limit grows with the slowest finished call, so a slow but working agent is never taken for stuck."""
    beat = Heartbeat()
    beat.claim()
    dog = Watchdog([beat], floor_s=5.0)
    assert dog.limit() == 5.0
    started = beat.enter(PHASES.index("act"), "slow")
    beat.leave(started - 0.8)  # a call that took 0.8 s
    assert dog.limit() == pytest.approx(8.0, rel=0.01)
    assert dog.check() is None
    beat.enter(PHASES.index("act"), "slow")
    beat._numbers[1] -= 9.0  # in act for 9 s now: past 10 x 0.8
    stuck = dog.check()
    assert stuck is not None and stuck.phase == "act" and stuck.who == "slow" and stuck.pid == os.getpid()
    assert Watchdog([beat], floor_s=None).check() is None


def test_watched_reports_nothing_outside_a_worker():
    """In a process without a heartbeat (the one-worker path), `watched` is free and has no effect."""
    with watched("act", "x"):
        pass


def test_pools_never_fork():
    assert start_method() in ("forkserver", "spawn")
    assert context().get_start_method() == start_method()


def _run_script(tmp_path: Path, body: str, *, name: str = "script.py") -> subprocess.CompletedProcess:
    script = tmp_path / name
    script.write_text(textwrap.dedent(body))
    return subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=PYTHON_TIMEOUT_S)  # fmt: skip


def test_a_parent_running_torch_threads_starts_workers_that_run_torch_threads(tmp_path):
    """The hang's recipe: torch's thread pool started in the parent, then workers whose agents run parallel torch
    ops on two threads while they are built (as a learner's orthogonal init does) and a kept torch agent. Forked
    workers block for ever in that build (the watchdog, floor 60 s here, would say so); workers from the fork
    server play, with the same records as one worker."""
    result = _run_script(
        tmp_path,
        """
        import torch
        from magnet.agents import register
        from magnet.agents.random import RandomAgent
        from magnet.harness.tournament import tournament

        @register("threaded-random")
        class ThreadedRandom(RandomAgent):
            def __init__(self):
                super().__init__()
                torch.set_num_threads(2)
                torch.nn.init.orthogonal_(torch.empty(256, 256))

        if __name__ == "__main__":
            torch.set_num_threads(2)
            torch.nn.init.orthogonal_(torch.empty(256, 256))
            (torch.randn(512, 512) @ torch.randn(512, 512)).sum().item()
            two = tournament("threaded-random", "ppo-best", 12, 7, workers=2, batch_size=4, progress=False,
                             stall_s=60).records
            one = tournament("threaded-random", "ppo-best", 12, 7, workers=1, progress=False).records
            print("same" if two.equals(one) else "differ", len(two))
        """,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.split() == ["same", "12"]


def test_an_agent_registered_at_the_top_of_a_script_plays_in_every_worker(tmp_path):
    """`@register` in the user's script, the README's way: workers import the script and know the agent."""
    result = _run_script(
        tmp_path,
        """
        import numpy as np
        from magnet.agents import Agent, register
        from magnet.harness.tournament import tournament

        @register("my-stopper")
        class Stopper(Agent):
            def act(self, obs, seats, acting, streams):
                return np.zeros(seats.shape, dtype=np.int64)

        if __name__ == "__main__":
            r = tournament("my-stopper", "random", 16, 0, workers=2, batch_size=4, progress=False)
            print(len(r.records), int(r.records["error"].notna().sum()))
        """,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.split() == ["16", "0"]


def test_an_agent_registered_interactively_is_refused_for_workers_with_a_clear_error():
    """A factory defined where no worker can import it (`python -c`, a notebook) fails before anything runs,
    naming the agent and the way out; one worker still plays it."""
    code = textwrap.dedent(
        """
        import numpy as np
        from magnet.agents import Agent, register
        from magnet.harness.tournament import tournament

        class Stopper(Agent):
            def act(self, obs, seats, acting, streams):
                return np.zeros(seats.shape, dtype=np.int64)

        register("typed-in", Stopper)
        print(len(tournament("typed-in", "random", 4, 0, workers=1, progress=False).records))
        try:
            tournament("typed-in", "random", 4, 0, workers=2, progress=False)
        except ValueError as e:
            print("refused:", e)
        """
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                            timeout=PYTHON_TIMEOUT_S)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    lines = result.stdout.splitlines()
    assert lines[0] == "4"
    assert lines[1].startswith("refused: agent 'typed-in' cannot be played by worker processes")
    assert "interactive session" in lines[1] and "--workers 1" in lines[1]


def test_a_script_that_plays_when_imported_gets_a_clear_error(tmp_path):
    """Without the `if __name__ == "__main__":` guard the workers would start the tournament again: the user
    is told so, instead of a broken pool's traceback."""
    result = _run_script(
        tmp_path,
        """
        from magnet.harness.tournament import tournament
        from magnet.workers import WorkerStartError

        try:
            tournament("random", "random", 8, 0, workers=2, batch_size=2, progress=False)
            print("played")
        except WorkerStartError as e:
            print("told:", e)
        """,
    )
    assert "told: a worker process ended abruptly" in result.stdout, result.stdout + result.stderr[-2000:]
    assert 'if __name__ == "__main__":' in result.stdout


def blocking_unit(block: bool) -> str:
    """A suite unit that builds an agent: for ever when `block` (a C-level lock), else at once."""
    with watched("build", "unit-agent"):
        if block:
            _block_forever()
    return "built"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a pthread mutex through ctypes")
def test_a_suite_unit_stuck_in_a_build_is_stopped_and_the_others_are_kept(tmp_path):
    """The units' runner watches its workers too: the stuck unit is killed and named, the healthy unit's
    result still reaches the driver, and the run fails with the unit, agent and phase."""
    from magnet.harness.backends import Unit, UnitError, run_units

    got = {}
    units = [Unit("stuck", blocking_unit, {"block": True}), Unit("fine", blocking_unit, {"block": False})]
    with pytest.raises(UnitError, match=r"unit 'stuck'.*in build of agent 'unit-agent'"):
        run_units(units, workers=2, progress=False, log_dir=tmp_path / "logs", stall_s=2.0,
                  on_result=lambda key, value: got.update({key: value}))  # fmt: skip
    assert got == {"fine": "built"}


def test_a_queue_shorter_than_the_batch_leaves_valid_seats_in_the_slots_no_game_reaches():
    """A worker's share of the shared queue can be smaller than its batch: the slots no game reaches still
    hold a valid seat pair, so a team controller (MAGnet checks its rows) plays the games it does get."""
    from magnet.agents import make
    from magnet.harness.play import play_games
    from magnet.harness.training import evaluation_games

    records = play_games(make("magnet", profile="cpu", seed=0), make("random"), iter(evaluation_games(0, 1)),
                         batch_size=2)  # fmt: skip
    assert len(records) == 1 and records[0]["error"] is None
