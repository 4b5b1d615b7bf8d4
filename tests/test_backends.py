"""Backends: units on local processes and on a real local Ray instance give the same records and weights.

Faults are real: workers are killed with SIGKILL mid-unit (a unit that kills
itself on the local backend; the test killing the Ray worker that runs a block
of games or a training run), and the results must equal a fault-free run's.
The Ray tests share one Ray instance with 2 CPUs started by this module; they
are skipped when Ray is not installed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from magnet.agents import Agent, Learner, register
from magnet.agents.encodings import encode_flat
from magnet.agents.learning import make_config, seeded_init, torch_generator
from magnet.harness.backends import Unit, UnitError, gpu_request, run_units
from magnet.harness.checkpoint import list_checkpoints, load_checkpoint
from magnet.harness.store import TournamentStore, records_frame
from magnet.harness.tournament import play_block, tournament, tournament_games
from magnet.harness.training import TIMING_COLUMNS, TrainSettings, train

TESTS = Path(__file__).resolve().parent
# One Ray instance for the module: with `pytest -n ... --dist loadgroup` its tests stay on one xdist worker.
pytestmark = pytest.mark.xdist_group("ray")


# -- a small learner that really trains ----------------------------------------------------


@dataclass(frozen=True)
class TinyConfig:
    profile: str = "cpu"
    lr: float = 0.05
    entropy: float = 0.01
    gamma: float = 0.99  # the harness discounts a dead agent's final reward by it


DELAY = [0.0]  # seconds slept per update (not config: the same run, slowed so a test can kill it mid-way)


class _Greedy(Agent):
    description = "greedy tiny policy"

    def __init__(self, policy: torch.nn.Linear) -> None:
        self.policy = policy

    def act(self, obs, seats, acting, streams):
        with torch.no_grad():
            a = self.policy(torch.from_numpy(encode_flat(obs, seats))).argmax(-1).numpy()
        return np.where(acting, a, 0).astype(np.int64)


class TinyLearner(Learner):
    """A linear softmax policy on E_flat trained by REINFORCE with an entropy bonus, one Adam step per step."""

    description = "test learner: linear policy, REINFORCE"

    def __init__(self, profile: str = "cpu", seed: int = 0, device: str = "cpu", **overrides) -> None:
        self.config = make_config({"cpu": TinyConfig(), "paper": TinyConfig("paper")}, profile, overrides)
        with seeded_init(seed, 0):
            self.policy = torch.nn.Linear(372, 6)
        self.opt = torch.optim.Adam(self.policy.parameters(), lr=self.config.lr)
        self.gen = torch_generator(seed, 1)
        self.x = self.a = None
        self.terms: list[torch.Tensor] = []

    def act(self, obs, seats, acting, streams):
        x = torch.from_numpy(encode_flat(obs, seats))
        with torch.no_grad():
            p = torch.softmax(self.policy(x), -1)
        a = torch.multinomial(p.reshape(-1, 6), 1, generator=self.gen).reshape(seats.shape)
        if self.x is None or self.x.shape[0] != x.shape[0]:
            self.x, self.a = torch.zeros_like(x), torch.zeros(seats.shape, dtype=torch.int64)
        m = torch.from_numpy(acting)
        self.x[m], self.a[m] = x[m], a[m]
        return np.where(acting, a.numpy(), 0).astype(np.int64)

    def observe(self, step):
        m = torch.from_numpy(step.complete)
        if m.any():
            logp = torch.log_softmax(self.policy(self.x[m]), -1)
            chosen = logp.gather(1, self.a[m][:, None])[:, 0]
            entropy = -(logp.exp() * logp).sum(-1)
            self.terms.append((-torch.from_numpy(step.reward)[m] * chosen - self.config.entropy * entropy).sum())

    def update(self):
        if DELAY[0]:
            time.sleep(DELAY[0])
        if not self.terms:
            return {}
        loss = torch.stack(self.terms).sum()
        self.terms = []
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        return {"loss": float(loss.detach())}

    def greedy_agent(self):
        clone = torch.nn.Linear(372, 6)
        clone.load_state_dict(self.policy.state_dict())
        return _Greedy(clone)

    def state_dict(self):
        return {"policy": self.policy.state_dict(), "opt": self.opt.state_dict(), "gen": self.gen.get_state()}

    def load_state_dict(self, state):
        self.policy.load_state_dict(state["policy"])
        self.opt.load_state_dict(state["opt"])
        self.gen.set_state(state["gen"])


register("test-tiny", TinyLearner)


# -- unit targets (imported by name in the workers) ----------------------------------------


def square(x: int) -> int:
    print(f"python says {x}")
    os.write(2, f"fd 2 says {x}\n".encode())  # C-level output is captured too
    return x * x


def broken() -> None:
    raise RuntimeError("this unit is broken")


def die_once(marker: str, value: int) -> int:
    """Kill this worker the first time (no marker yet); return `value` when run again."""
    if not os.path.exists(marker):
        Path(marker).write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)
    return value


def die_always() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def resources(on_ray: bool = True) -> dict:
    """What the unit was given: torch threads, and on Ray its GPU ids."""
    if not on_ray:
        return {"threads": torch.get_num_threads()}
    import ray

    return {"threads": torch.get_num_threads(), "gpus": ray.get_gpu_ids()}


def train_tiny(out: str, episodes: int = 32, delay: float = 0.0, stop_after: int | None = None) -> dict:
    """A training unit: continue from the newest checkpoint in `out` if there is one."""
    DELAY[0] = delay
    found = list_checkpoints(Path(out) / "checkpoints")
    if found:
        print(f"resuming from {found[-1].name}")
    settings = TrainSettings("test-tiny", episodes=episodes, seed=5, batch_games=8, eval_every=16, eval_games=4,
                             opponent="random")  # fmt: skip
    result = train(settings, out=out, resume=bool(found), stop_after=stop_after)
    return {"episodes": int(result.curve.iloc[-1]["episodes"]), "win_rate": float(result.curve.iloc[-1]["win_rate"])}


def _final_state(out: Path) -> dict:
    return load_checkpoint(list_checkpoints(out / "checkpoints")[-1])


def _assert_same_run(a: Path, b: Path) -> None:
    pa_, pb = _final_state(a), _final_state(b)
    assert pa_["episodes_done"] == pb["episodes_done"]
    for name in ("weight", "bias"):
        assert torch.equal(pa_["learner"]["policy"][name], pb["learner"]["policy"][name]), name
    assert torch.equal(pa_["learner"]["gen"], pb["learner"]["gen"])
    untimed = [[{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in p["curve"]] for p in (pa_, pb)]
    assert untimed[0] == untimed[1] and len(untimed[0]) > 1
    pd.testing.assert_frame_equal(pd.read_parquet(a / "episodes.parquet"), pd.read_parquet(b / "episodes.parquet"))


def _unit_starts(log: Path) -> int:
    return sum(1 for line in log.read_text().splitlines() if line.startswith("== ") and ": started " in line)


# -- local backend ---------------------------------------------------------------------------


def test_local_units_return_their_values_and_logs(tmp_path):
    units = [Unit(f"sq/{i}", square, {"x": i}) for i in range(5)]
    got = []
    values = run_units(
        units, "local", workers=2, progress=False, log_dir=tmp_path, on_result=lambda k, v: got.append(k)
    )
    assert values == {f"sq/{i}": i * i for i in range(5)} and list(values) == [u.key for u in units]
    assert sorted(got) == sorted(values)
    text = (tmp_path / "sq" / "3.log").read_text()
    assert "python says 3" in text and "fd 2 says 3" in text and "sq/3: done in" in text


def test_local_unit_that_raises_fails_the_run_and_names_its_log(tmp_path):
    with pytest.raises(UnitError, match=r"unit 'bad': raised RuntimeError: this unit is broken \(log: .*bad.log\)"):
        run_units([Unit("bad", broken)], "local", progress=False, log_dir=tmp_path)
    assert "Traceback" in (tmp_path / "bad.log").read_text()
    with pytest.raises(ValueError, match="appears twice"):
        run_units([Unit("a", broken), Unit("a", broken)], progress=False)
    with pytest.raises(ValueError, match=r"unit 'a': target .* cannot be sent to a worker process"):
        run_units([Unit("a", lambda: None)], progress=False)  # a worker cannot import it by name
    with pytest.raises(ValueError, match=r"unit 'a': target 'test_backends:square' is not a function"):
        run_units([Unit("a", "test_backends:square")], progress=False)  # a name, not the function


def test_local_worker_killed_mid_unit_is_run_again(tmp_path):
    units = [Unit(f"u{i}", die_once, {"marker": str(tmp_path / f"m{i}"), "value": i}) for i in range(3)]
    values = run_units(units, "local", workers=2, progress=False, log_dir=tmp_path / "logs")
    assert values == {"u0": 0, "u1": 1, "u2": 2}
    assert all(_unit_starts(tmp_path / "logs" / f"u{i}.log") == 2 for i in range(3))
    with pytest.raises(UnitError, match="'doomed': its worker died 2 times"):
        run_units([Unit("doomed", die_always)], "local", progress=False, retries=1)


def test_tournament_blocks_on_local_units_equal_the_local_tournament(tmp_path):
    """The block units that Ray runs, run here through the local backend, record the same games."""
    whole = tournament("heuristic", "random", 90, 4, workers=2, progress=False).records
    specs = tournament_games(4, 90)
    blocks = [specs[i : i + 40] for i in range(0, 90, 40)]
    units = [Unit(f"b{i}", play_block,
                  {"team_a": {"name": "heuristic"}, "team_b": {"name": "random"},
                   "games": [[g.index, g.seed, g.seats_a, g.root] for g in block], "batch_size": 16,
                   "names": ["heuristic", "random"]})
             for i, block in enumerate(blocks)]  # fmt: skip
    values = run_units(units, "local", workers=2, progress=False)
    pd.testing.assert_frame_equal(records_frame([r for v in values.values() for r in v]), whole)


# -- Ray -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'magnet-bench[ray]')")
    path = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH", "")) if p)
    # One logical GPU (none need exist): Ray hands out its id, which is what a GPU unit gets.
    ray.init(num_cpus=2, num_gpus=1, include_dashboard=False, log_to_driver=False, logging_level="WARNING",
             runtime_env={"env_vars": {"PYTHONPATH": path}})  # fmt: skip
    yield ray
    ray.shutdown()


def test_ray_units_return_their_values_and_logs(ray_instance, tmp_path):
    values = run_units([Unit(f"sq{i}", square, {"x": i}) for i in range(4)], "ray", progress=False,
                       log_dir=tmp_path)  # fmt: skip
    assert values == {f"sq{i}": i * i for i in range(4)}
    text = (tmp_path / "sq2.log").read_text()
    assert "python says 2" in text and "fd 2 says 2" in text and "on ray" in text
    with pytest.raises(UnitError, match="raised RuntimeError: this unit is broken"):
        run_units([Unit("bad", broken)], "ray", progress=False, log_dir=tmp_path)
    assert "Traceback" in (tmp_path / "bad.log").read_text()


def test_units_get_their_threads_and_gpus(ray_instance):
    units = [Unit("cpu", resources, cpus=1), Unit("gpu", resources, gpus=1),
             Unit("greedy", resources, gpus=4)]  # fmt: skip
    got = run_units(units, "ray", progress=False)
    assert got["cpu"] == {"threads": 1, "gpus": []}
    assert got["gpu"]["gpus"] == [0] and got["greedy"]["gpus"] == [0]  # more than a node has: what it has
    assert gpu_request(1, []) == gpu_request(1, [0.0, 0.0]) == 0.0 and gpu_request(0.5, [2.0]) == 0.5
    local = run_units([Unit("two", resources, {"on_ray": False}, cpus=2)], "local", progress=False)
    assert local["two"]["threads"] == 2


def test_cli_tournament_joins_a_running_ray_cluster(ray_instance, tmp_path):
    address = ray_instance.get_runtime_context().gcs_address
    args = ["tournament", "heuristic", "random", "--games", "24", "--seed", "6", "--batch", "8", "--json"]
    out = tmp_path / "t"
    r = subprocess.run([sys.executable, "-m", "magnet.cli", *args, "--out", str(out), "--backend", "ray",
                        "--ray-address", address], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    local = tournament("heuristic", "random", 24, 6, workers=1, progress=False)
    assert json.loads(r.stdout)["wins"] == local.summary["wins"]
    pd.testing.assert_frame_equal(TournamentStore(out).load(), local.records)
    assert json.loads((out / "manifest.json").read_text())["runs"][0]["backend"] == "ray"
    bad = subprocess.run([sys.executable, "-m", "magnet.cli", *args, "--ray-address", address], capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert bad.returncode == 2 and "--ray-address is for --backend ray" in bad.stderr


def test_ray_tournament_records_equal_local_for_any_workers(ray_instance, tmp_path):
    local = tournament("heuristic", "random", 120, 7, workers=2, batch_size=16, progress=False)
    for workers, block in ((1, 120), (None, 25)):
        out = tmp_path / f"ray-{workers}-{block}"
        ray = tournament("heuristic", "random", 120, 7, workers=workers, batch_size=16, commit_every=block, out=out,
                         backend="ray", progress=False)  # fmt: skip
        pd.testing.assert_frame_equal(ray.records, local.records)
        assert ray.summary == local.summary and ray.played == 120
        assert len(list((out / "games.parquet").glob("part-*"))) == -(-120 // block)
        assert len(list((out / "logs").glob("games-*.log"))) == -(-120 // block)


def test_interrupted_tournament_resumes_on_the_other_backend(ray_instance, tmp_path):
    whole = tournament("heuristic", "random", 150, 2, workers=1, progress=False).records
    for first, then in (("ray", "local"), ("local", "ray")):
        out = tmp_path / first
        part = tournament("heuristic", "random", 150, 2, workers=2, commit_every=25, out=out, backend=first,
                          max_new_games=60, progress=False)  # fmt: skip
        assert part.played == 60
        rest = tournament("heuristic", "random", 150, 2, workers=2, commit_every=25, out=out, backend=then,
                          resume=True, progress=False)  # fmt: skip
        assert rest.played == 90
        pd.testing.assert_frame_equal(rest.records, whole)


def _kill_first_running(log_dir: Path, stop: threading.Event, killed: list[int], pattern: str = "*.log") -> None:
    """Watch the unit logs; SIGKILL the worker of the first unit that has started and not finished."""
    while not stop.is_set():
        for log in sorted(log_dir.glob(pattern)) if log_dir.is_dir() else []:
            headers = [line for line in log.read_text().splitlines() if line.startswith("== ")]
            if headers and ": started " in headers[-1]:
                pid = int(headers[-1].rsplit("pid ", 1)[1].split()[0])
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
        time.sleep(0.005)


def test_ray_worker_killed_mid_block_loses_and_repeats_no_game(ray_instance, tmp_path):
    clean = tournament("heuristic", "heuristic", 96, 3, workers=1, progress=False).records
    out = tmp_path / "t"
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_first_running, args=(out / "logs", stop, killed))
    killer.start()
    try:
        result = tournament("heuristic", "heuristic", 96, 3, batch_size=4, commit_every=24, out=out, backend="ray",
                            progress=False)  # fmt: skip
    finally:
        stop.set()
        killer.join()
    assert len(killed) == 1, "no block was caught running"
    assert sorted(_unit_starts(p) for p in (out / "logs").glob("*.log")) == [1, 1, 1, 2]  # one block ran twice
    pd.testing.assert_frame_equal(result.records, clean)
    pd.testing.assert_frame_equal(TournamentStore(out).load().reset_index(drop=True), clean)  # each game once
    assert len(list((out / "games.parquet").glob("part-*"))) == 4


def test_training_units_same_weights_on_both_backends_and_after_a_kill(ray_instance, tmp_path):
    """One training run: on local; on Ray with its worker killed after a checkpoint; stopped on Ray, finished locally.

    Each ends with the same weights, generator state, evaluation curve and episode records.
    """
    local, killed_run, moved = (tmp_path / n for n in ("local", "killed", "moved"))
    run_units([Unit("local", train_tiny, {"out": str(local)})], "local", progress=False)

    logs = tmp_path / "logs"
    stop, killed = threading.Event(), []

    def kill_after_first_checkpoint() -> None:
        while not stop.is_set() and not list_checkpoints(killed_run / "checkpoints"):
            time.sleep(0.002)
        _kill_first_running(logs, stop, killed)

    killer = threading.Thread(target=kill_after_first_checkpoint)
    killer.start()
    try:
        unit = Unit("killed", train_tiny, {"out": str(killed_run), "delay": 0.004})
        values = run_units([unit], "ray", progress=False, log_dir=logs)
    finally:
        stop.set()
        killer.join()
    assert len(killed) == 1 and values["killed"]["episodes"] == 32
    text = (logs / "killed.log").read_text()
    assert _unit_starts(logs / "killed.log") == 2 and "resuming from episode-000000016.pt" in text
    _assert_same_run(killed_run, local)

    run_units([Unit("moved", train_tiny, {"out": str(moved), "stop_after": 16})], "ray",
              progress=False)  # fmt: skip
    assert _final_state(moved)["episodes_done"] == 16
    run_units([Unit("moved", train_tiny, {"out": str(moved)})], "local", progress=False)
    _assert_same_run(moved, local)
