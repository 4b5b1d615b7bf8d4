"""Torch agents on 2 worker processes through the command line: no hang, and the records of 1 worker.

Worker pools used to be forked from the command's own process. A process forked after torch's OpenMP thread pool
had started there inherits the pool's locks without its threads and can block for ever in its first parallel call:
`magnet-bench tournament ppo-best heuristic --games 400` on the default 2 workers hung in
torch.nn.init.orthogonal_ while a worker built the agent. Pools now start from a fork server (magnet/workers.py).

Each test runs `python -m magnet.cli` in a fresh subprocess, the way a user does, so the parent is a real command
process that computed with torch before its workers started; a hang fails on the timeout instead of blocking the
test run, and 2 workers must record the same games, field by field, as 1. A command on 2 workers gets 2 torch
threads whatever the environment says: with one thread there is no pool to inherit, and the old fork did not hang
(checked). The rest get 1: on a busy 2-core machine two OpenMP threads make torch's small calls tens of times
slower, and the 1-worker reference plays its games in the command's own process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from magnet.harness.checkpoint import checkpoint_episodes, list_checkpoints
from magnet.harness.store import FAULT_ENV, TournamentStore
from magnet.harness.training import TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
GAMES = 16  # of the tournament: 8 a worker
EVAL_GAMES = 4  # of an evaluation: 2 a worker
TIMEOUT_S = 300  # each command takes seconds to tens of seconds alone; a hung worker never ends
RUNS = (("2", 2), ("1", 1))  # (--workers, the command's torch threads): the pool under test, then the reference
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
ENV.pop(FAULT_ENV, None)  # the fault-injection hook would kill the commands on purpose


def _cli(*args: str, cwd: Path = ROOT, threads: int = 1) -> subprocess.CompletedProcess:
    """Run `magnet-bench ARGS` with `threads` torch threads; on the timeout kill its whole process group (fork
    server and workers too) and fail with what it printed."""
    env = {**ENV, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    proc = subprocess.Popen([sys.executable, "-m", "magnet.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"`magnet-bench {' '.join(args)}` did not end in {TIMEOUT_S} s (a worker hung?)\n"
                    f"stdout:\n{out[-3000:]}\nstderr:\n{err[-3000:]}")  # fmt: skip
    assert proc.returncode == 0, f"`magnet-bench {' '.join(args)}` exited {proc.returncode}\n{out[-3000:]}\n{err}"
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _records(folder: Path, games: int) -> pd.DataFrame:
    """A tournament folder's game records in game order, checked complete and free of agent errors."""
    records = TournamentStore(folder).load().sort_values("game").reset_index(drop=True)
    assert records["game"].tolist() == list(range(games))
    assert records["error"].isna().all(), records.loc[records["error"].notna(), ["game", "error"]]
    return records


def test_kept_torch_agent_tournament_on_two_workers_matches_one(tmp_path):
    """The command that hung: the parent builds ppo-best (orthogonal_ init, checkpoint load) and warms it up,
    starting torch's thread pool, before the pool's workers build it again."""
    frames = []
    for workers, threads in RUNS:
        out = tmp_path / f"workers{workers}"
        r = _cli("tournament", "ppo-best", "heuristic", "--games", str(GAMES), "--workers", workers, "--out",
                 str(out), "--no-progress", "--json", threads=threads)  # fmt: skip
        summary = json.loads(r.stdout)
        assert summary["games"] == summary["played"] == GAMES and summary["errors"] == 0
        assert Path(summary["records"]) == out / "games.parquet"
        frames.append(_records(out, GAMES))
    # Nothing in a record depends on the worker that played it: every column is compared.
    pd.testing.assert_frame_equal(frames[0], frames[1])
    assert set(frames[0]["team_a"]) == {"ppo-best"} and set(frames[0]["team_b"]) == {"heuristic"}


# The smallest real training runs that leave a checkpoint: two escape-task episodes against the static team (games
# of about ten steps), evaluated once, at the end, on one game; each learner's config cut so that it still takes
# gradient steps (checked: dqn 3, maddpg 2, mctsnet 1, magnet 4 graph and 1 DDPG, ppo 1 update). About 6 s each.
TRAIN = ["--episodes", "2", "--batch-games", "2", "--eval-every", "2", "--eval-start", "2", "--eval-games", "1",
         "--task", "escape", "--opponent", "static", "--device", "cpu", "--no-progress"]  # fmt: skip
MCTSNET_SMALL = {"embed_channels": 8, "embed_blocks": 1, "sim_channels": 8, "sim_blocks": 1, "memory": 16,
                 "readout_hidden": 16, "backup_hidden": 16, "fc_blocks": 1}  # fmt: skip
# One stage-1 episode, one stage-2; probe_games 0: the cpu profile scores stage 1 on 50 games, most of the time.
MAGNET_SMALL = {"probe_games": 0, "graph_batch": 4, "batch_size": 4, "warmup_steps": 2,
                "graph_update_every": 4, "ddpg_update_every": 4}  # fmt: skip
LEARNERS = {
    "dqn": {"learning_starts": 10, "batch_size": 8, "round_length": 2},
    "maddpg": {"warmup": 10, "minibatch": 8, "update_every": 5},
    "mctsnet": {**MCTSNET_SMALL, "simulations": 2, "episodes_per_update": 2},
    "magnet": MAGNET_SMALL,
    "ppo": {},
}


@pytest.fixture(scope="module", params=sorted(LEARNERS))
def trained(request, tmp_path_factory) -> tuple[str, Path]:
    """(learner, run folder) of one tiny `magnet-bench train` run per learner, once per module."""
    agent = request.param
    run = tmp_path_factory.mktemp(f"train-{agent}") / "run"
    overrides = [a for key, value in LEARNERS[agent].items() for a in ("--set", f"{key}={json.dumps(value)}")]
    stages = ["--episodes", "1", "--graph-episodes", "1"] if agent == "magnet" else []  # a graph episode, a decision
    _cli("train", agent, *TRAIN, *stages, *overrides, "--out", str(run))
    found = list_checkpoints(run / "checkpoints")
    assert found and checkpoint_episodes(found[-1]) == 2, found
    return agent, run


def test_evaluate_learner_checkpoint_on_two_workers_matches_one(trained, tmp_path):
    """Each worker rebuilds the learner from its checkpoint (network init, state load) in a fresh process while
    the parent has built and warmed up the same agent. Against the random team, which bombs itself within a few
    dozen steps: the build is what hung, and games against the heuristic team last hundreds of steps."""
    agent, run = trained
    frames = []
    for workers, threads in RUNS:
        out = tmp_path / f"workers{workers}"
        r = _cli("evaluate", str(run), "--games", str(EVAL_GAMES), "--opponent", "random", "--workers", workers,
                 "--no-progress", "--out", str(out), threads=threads)  # fmt: skip
        assert f"records: {out / 'games.parquet'}" in r.stdout
        frames.append(_records(out, EVAL_GAMES))
    pd.testing.assert_frame_equal(frames[0], frames[1])
    assert frames[0]["team_a"].str.startswith("checkpoint:path=").all()
    assert str(run / "checkpoints") in frames[0]["team_a"].iloc[0]


SUITE = """
[suite]
name = "parallel"
produces = []

[[train]]
agents = ["ppo"]
opponent = "static"
task = "escape"
budget.smoke = {eval_games = 1}

[[tournament]]
label = "kept PPO vs heuristic"
team_a = "ppo-best"
team_b = "heuristic"

[[tournament]]
label = "kept PPO vs random"
team_a = "ppo-best"
team_b = "random"

[scale.smoke]
episodes = 2
seeds = 1
eval_games = 8
eval_every = 2
batch_games = 2
"""


def test_suite_with_torch_units_on_two_workers_matches_one(tmp_path):
    """A suite's units each run in a worker from the fork server, torch preloaded there: a PPO training run and
    two match-ups of the kept PPO agent at once on 2 workers, then one at a time on 1. The suite's driver never
    computes with torch, so the old fork passed this one; it guards the preload and the units' pool. The suite
    writes under ./results, so each run has its own working folder."""
    suite = tmp_path / "parallel.toml"
    suite.write_text(SUITE)
    found = []
    for workers, threads in RUNS:
        cwd = tmp_path / f"workers{workers}"
        cwd.mkdir()
        _cli("suite", str(suite), "--scale", "smoke", "--workers", workers, "--no-progress", cwd=cwd, threads=threads)
        base = cwd / "results" / "smoke"
        summaries = sorted((base / "parallel" / "matches").glob("*/summary.json"))
        matches = {path.parent.name: json.loads(path.read_text()) for path in summaries}
        assert sorted(matches) == ["kept-ppo-vs-heuristic", "kept-ppo-vs-random"]
        for summary in matches.values():
            assert summary["team_a"] == "ppo-best" and summary["games"] == 8 and summary["errors"] == 0
        (run,) = (base / "runs").glob("ppo-vs-static-seed0-*")
        assert checkpoint_episodes(list_checkpoints(run / "checkpoints")[-1]) == 2
        curve = pd.read_parquet(run / "curve.parquet").drop(columns=TIMING_COLUMNS)
        found.append((matches, curve, pd.read_parquet(run / "episodes.parquet"), run.name))
    (matches2, curve2, episodes2, name2), (matches1, curve1, episodes1, name1) = found
    assert matches2 == matches1
    assert name2 == name1  # the run folder is named by its settings, not by where it ran
    pd.testing.assert_frame_equal(curve2, curve1)
    pd.testing.assert_frame_equal(episodes2, episodes1)
