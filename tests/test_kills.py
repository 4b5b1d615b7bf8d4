"""Kills at any moment: a tournament, a training run and a suite, SIGKILLed again and again and resumed, end
exactly where the uninterrupted run ends; a write that fails leaves the previous good state and names the file.

Every job runs through the real command line, in its own process group. The reference runs once, undisturbed.
Then the job is started in a fresh folder and killed, attempt after attempt, until it has taken its kills, and
then runs to the end. Each kill is drawn from a seeded generator: either SIGKILL from here after a random delay
within the reference's run time, or the fault hook (`MAGNET_FAULT_AT`, magnet.harness.store) making the process
kill itself half way through writing a block of records, a checkpoint or any other file, or just after a new
file took its name. A kill inside a worker (a tournament's pool worker, a suite's unit) counts too. The records
(game by game: the same games, each once, the same values) and the trained weights must equal the reference's.

`MAGNET_KILLS=N` (default 3) sets the kills per job and `MAGNET_KILL_SEED` the seed, for the longer version:
`MAGNET_KILLS=50 .venv/bin/python -m pytest -q -s tests/test_kills.py -p no:cacheprovider` (`-s` prints the
counts). Disk full is simulated for real with RLIMIT_FSIZE: the kernel refuses the write (EFBIG).
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from magnet.harness.checkpoint import list_checkpoints, load_checkpoint
from magnet.harness.store import FAULT_ENV, TournamentStore, WriteError, atomic_write_bytes, atomic_write_json
from magnet.harness.training import TIMING_COLUMNS, TrainSettings
from magnet.suite import TrainUnit, unit_done

ROOT = Path(__file__).resolve().parent.parent
KILLS = int(os.environ.get("MAGNET_KILLS", "3"))
SEED = int(os.environ.get("MAGNET_KILL_SEED", "20"))
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
ENV.pop(FAULT_ENV, None)
POOL_DIED = "A process in the process pool was terminated abruptly"

TINY_DQN = ["replay_capacity=2000", "learning_starts=40", "target_every=10", "round_length=8"]
TRAIN = ["train", "dqn", "--episodes", "24", "--batch-games", "4", "--eval-every", "4", "--eval-games", "4",
         "--task", "escape", "--opponent", "static", "--device", "cpu", "--no-progress",
         *(a for kv in TINY_DQN for a in ("--set", kv))]  # fmt: skip
TOURNAMENT = ["tournament", "heuristic", "random", "--games", "240", "--seed", "3", "--workers", "2", "--batch", "8",
              "--no-progress"]  # fmt: skip
SUITE = """
[suite]
name = "kills"
produces = []

[[train]]
agents = ["dqn"]
opponent = "static"
task = "escape"
config = {replay_capacity = 2000, learning_starts = 40, target_every = 10, round_length = 8}

[[tournament]]
label = "heuristic team"
team_a = "heuristic"
team_b = "static"
task = "escape"

[scale.smoke]
episodes = 16
seeds = 1
eval_games = 4
eval_every = 4
batch_games = 4
"""


@dataclass
class Job:
    """One job: the command for a folder (fresh or resumed), its fault points (point, most n), and its outputs."""

    name: str
    points: list[tuple[str, int]]

    def command(self, folder: Path) -> tuple[list[str], Path]:
        """argv (resuming whatever is on disk) and the working directory."""
        if self.name == "tournament":
            return [*TOURNAMENT, "--out", str(folder / "t"), "--resume"], folder
        if self.name == "train":
            resume = ["--resume"] if list_checkpoints(folder / "r" / "checkpoints") else []
            return [*TRAIN, "--out", str(folder / "r"), *resume], folder
        (folder / "kills.toml").write_text(SUITE)
        return ["suite", str(folder / "kills.toml"), "--scale", "smoke", "--workers", "2", "--no-progress"], folder


JOBS = {
    "tournament": Job("tournament", [("record", 2), ("record-linked", 2), ("write", 2)]),
    "train": Job("train", [("checkpoint", 6), ("checkpoint-renamed", 6), ("write", 20)]),
    "suite": Job("suite", [("checkpoint", 3), ("checkpoint-renamed", 3), ("write", 8)]),
}


def _start(job: Job, folder: Path, fault: str | None = None) -> subprocess.Popen:
    argv, cwd = job.command(folder)
    env = {**ENV, FAULT_ENV: fault} if fault else ENV
    return subprocess.Popen([sys.executable, "-m", "magnet.cli", *argv], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip


def _wait_group_gone(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """Workers die with their parent (PR_SET_PDEATHSIG); wait until the job's process group is empty."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    pytest.fail(f"processes of the killed job outlived it by {timeout} s")


def _unfinished_units(folder: Path) -> int:
    """Unit attempts (suite logs) that started and never ended: their worker was killed."""
    total = 0
    for log in (folder / "results").rglob("logs/*.log"):
        heads = [line for line in log.read_text(errors="replace").splitlines() if line.startswith("== ")]
        total += sum(": started " in h for h in heads) - sum(": done in " in h or ": failed after " in h for h in heads)
    return total


def _attempt(
    job: Job, folder: Path, rng: np.random.Generator | None, seconds: float, fault: str | None = None
) -> tuple[int, str, bool]:
    """Run the job once in `folder`, armed with `fault` or one kill drawn from `rng`. (kills, what was armed, done?)

    A kill of the main process is one; on a suite, each unit attempt whose worker died counts (the suite runs
    a unit again when its worker dies, so it may still finish)."""
    delay = None
    if rng is not None and rng.random() < 0.5:
        point, most = job.points[int(rng.integers(len(job.points)))]
        fault = f"{point}:{int(rng.integers(1, most + 1))}"
    elif rng is not None:
        delay = float(rng.uniform(0.05, 1.0)) * seconds
    before = _unfinished_units(folder)
    proc = _start(job, folder, fault)
    if delay is not None:
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    _wait_group_gone(proc)
    armed = fault or (f"{delay:.1f} s" if delay is not None else "nothing")
    died = _unfinished_units(folder) - before
    if proc.returncode == -signal.SIGKILL or (fault and proc.returncode != 0 and POOL_DIED in err):
        return 1, armed, False
    if fault and proc.returncode != 0 and "its worker died" in err:  # every retry of the unit killed
        return died, armed, False
    assert proc.returncode == 0, f"{job.name}, armed with {armed}: exit {proc.returncode}\n{err[-3000:]}"
    return died, armed, True


# -- comparing outputs ----------------------------------------------------------------------------


def _assert_equal_state(a, b, where: str = "learner") -> None:
    """Two learner states, exactly: every tensor and array bit for bit, everything else equal."""
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _assert_equal_state(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_equal_state(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, (np.ndarray, np.generic)):
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), where
    else:
        assert a == b or (a != a and b != b), where  # NaN equals NaN here


def _untimed(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.drop(columns=[c for c in TIMING_COLUMNS if c in frame])


def _assert_same_run(run: Path, ref: Path) -> None:
    """The same checkpoints, the same final weights and generator states, curve and every episode's record."""
    names = [p.name for p in list_checkpoints(run / "checkpoints")]
    # a kill between a checkpoint's rename and the pruning of old ones leaves older ones behind (harmless: the run
    # resumes from the newest, and the next save prunes them); the newest two are the uninterrupted run's
    assert names[-2:] == [p.name for p in list_checkpoints(ref / "checkpoints")]
    assert not list((run / "checkpoints").glob("*.tmp")), "a half-written checkpoint was left behind"
    got, want = load_checkpoint(run / "checkpoints" / names[-1]), load_checkpoint(ref / "checkpoints" / names[-1])
    _assert_equal_state(got["learner"], want["learner"])
    assert got["episode_records"] == want["episode_records"]
    untimed = [[{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in p["curve"]] for p in (got, want)]
    assert untimed[0] == untimed[1]
    for table in sorted(p.name for p in ref.glob("*.parquet")):
        pd.testing.assert_frame_equal(_untimed(pd.read_parquet(run / table)), _untimed(pd.read_parquet(ref / table)),
                                      obj=table)  # fmt: skip
    episodes = pd.read_parquet(run / "episodes.parquet")["episode"]
    assert list(episodes) == list(range(got["episodes_done"])), "an episode lost or counted twice"


def _assert_same_tournament(out: Path, ref: Path, games: int) -> None:
    """The same records game by game; every game in exactly one part file; the same summary; no temporaries."""
    parts = [pd.read_parquet(p) for p in sorted((out / "games.parquet").glob("part-*.parquet"))]
    ids = sorted(int(g) for frame in parts for g in frame["game"])
    assert ids == list(range(games)), "a game lost or counted twice"
    pd.testing.assert_frame_equal(TournamentStore(out).load(), TournamentStore(ref).load())
    assert json.loads((out / "summary.json").read_text()) == json.loads((ref / "summary.json").read_text())
    assert not list(out.rglob("*.tmp")), "a half-written file was left behind"


def _assert_same_outputs(job: Job, folder: Path, ref: Path) -> None:
    if job.name == "tournament":
        _assert_same_tournament(folder / "t", ref / "t", 240)
    elif job.name == "train":
        _assert_same_run(folder / "r", ref / "r")
    else:
        (run,) = (folder / "results" / "smoke" / "runs").iterdir()
        _assert_same_run(run, ref / "results" / "smoke" / "runs" / run.name)
        (match,) = (folder / "results" / "smoke" / "kills" / "matches").iterdir()
        want = ref / "results" / "smoke" / "kills" / "matches" / match.name
        assert json.loads((match / "summary.json").read_text()) == json.loads((want / "summary.json").read_text())


# -- the tests ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    """`reference(name)`: the job run once without a kill (on first use), its folder and its wall time."""
    refs: dict[str, tuple[Path, float]] = {}

    def reference(name: str) -> tuple[Path, float]:
        if name not in refs:
            folder = tmp_path_factory.mktemp(f"ref-{name}")
            began = time.perf_counter()
            assert _attempt(JOBS[name], folder, None, 0.0) == (0, "nothing", True)
            refs[name] = (folder, time.perf_counter() - began)
        return refs[name]

    return reference


@pytest.mark.parametrize("name", list(JOBS))
def test_killed_at_any_moment_the_job_ends_as_if_never_killed(name, references, tmp_path):
    job, (ref, seconds) = JOBS[name], references(name)
    rng = np.random.default_rng([SEED, list(JOBS).index(name)])
    kills, rounds, attempts, armed = 0, 0, 0, []
    while kills < KILLS:  # a round: a fresh folder, killed until it has run to the end
        rounds += 1
        folder = tmp_path / f"round-{rounds}"
        folder.mkdir()
        done = False
        while not done:
            attempts += 1
            killed, what, done = _attempt(job, folder, rng if kills < KILLS else None, seconds)
            kills += killed
            armed += [what] * killed
        _assert_same_outputs(job, folder, ref)
    print(f"\n{name}: {kills} kills survived over {rounds} round(s), {attempts} attempts, reference {seconds:.1f} s; "
          f"outputs equal; kills: {', '.join(armed)}")  # fmt: skip


def test_a_write_that_fails_leaves_the_file_it_would_replace(tmp_path):
    """Past RLIMIT_FSIZE the kernel refuses the write (EFBIG): the old file stays, no temporary is left."""
    path = tmp_path / "summary.json"
    atomic_write_json(path, {"games": 1})
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, hard))
    try:
        with pytest.raises(WriteError, match=rf"{path}: could not be written \(File too large\)"):
            atomic_write_bytes(path, b"x" * 10_000)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert json.loads(path.read_text()) == {"games": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_a_checkpoint_that_cannot_be_written_leaves_the_last_good_one(references, tmp_path):
    """A training run whose last checkpoint is too large for the file-size limit: it stops with an error naming
    that checkpoint, the one before it is intact (the reference's), and the run resumes to the reference's end."""
    ref = references("train")[0] / "r" / "checkpoints"
    before, last = list_checkpoints(ref)
    assert before.stat().st_size < last.stat().st_size, "checkpoints do not grow: pick another limit"
    limit = (before.stat().st_size + last.stat().st_size) // 2
    run = tmp_path / "r"

    def small_disk() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    proc = subprocess.run([sys.executable, "-m", "magnet.cli", *TRAIN, "--out", str(run)], cwd=tmp_path, env=ENV,
                          capture_output=True, text=True, timeout=600, preexec_fn=small_disk)  # fmt: skip
    assert proc.returncode == 1, proc.stderr[-3000:]
    failed = run / "checkpoints" / last.name
    assert f"magnet-bench train: error: {failed}: could not be written (File too large)" in proc.stderr
    assert list_checkpoints(run / "checkpoints")[-1].name == before.name
    assert not list((run / "checkpoints").glob("*.tmp"))
    kept = load_checkpoint(run / "checkpoints" / before.name)
    _assert_equal_state(kept["learner"], load_checkpoint(before)["learner"])
    resumed = subprocess.run([sys.executable, "-m", "magnet.cli", *TRAIN, "--out", str(run), "--resume"],
                             cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    _assert_same_run(run, ref.parent)


def test_killed_after_the_last_checkpoint_before_its_tables(references, tmp_path):
    """Killed just after the final checkpoint took its name (the sixth: every 4 of 24 episodes), before its
    tables: the run is at its budget, yet a suite must not count it done, and the resume must leave the tables."""
    ref = references("train")[0]
    unit = TrainUnit("r", TrainSettings("dqn", 24), str(tmp_path / "r"))  # the run of TRAIN, as a suite sees it
    killed, what, _ = _attempt(JOBS["train"], tmp_path, None, 0.0, fault="checkpoint-renamed:6")
    assert killed == 1, what
    assert (
        list_checkpoints(tmp_path / "r" / "checkpoints")[-1].name
        == list_checkpoints(ref / "r" / "checkpoints")[-1].name
    )
    assert len(pd.read_parquet(tmp_path / "r" / "curve.parquet")) < len(pd.read_parquet(ref / "r" / "curve.parquet"))
    assert not unit_done(unit), "a run whose tables lag its final checkpoint counted as done"
    assert _attempt(JOBS["train"], tmp_path, None, 0.0)[2]
    _assert_same_run(tmp_path / "r", ref / "r")
    assert unit_done(unit)
