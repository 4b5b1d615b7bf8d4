"""The GPU path: the learners' ms per team step through the harness loop on a device, Table 1's device-hours, and
a training run on CUDA (skipped where there is none; the same code runs on the CPU here)."""

from __future__ import annotations

import json

import pytest
import torch

from magnet.bench import gpu
from magnet.harness.training import TrainSettings, train
from magnet.model.config import VARIANTS

CUDA = torch.cuda.is_available()


@pytest.mark.parametrize(("agent", "stage"), [("magnet", 1), ("magnet-sa-gs-mg", 2), ("dqn", None), ("ppo", None)])
def test_a_learner_is_timed_through_the_harness_loop(agent, stage):
    row = gpu.team_step_ms(agent, "cpu", stage, profile="cpu", batch=4, steps=2, warm_steps=1)
    assert row["team_steps"] > 0 and row["seconds"] > 0
    assert row["ms_per_team_step"] == pytest.approx(1e3 * row["seconds"] / row["team_steps"])


def test_table1_is_priced_from_the_measured_variants_and_names_the_rest():
    rows = gpu.measure("cpu", ("magnet",), profile="cpu", batch=4, steps=1, warm_steps=1)
    assert [(r["agent"], r["stage"]) for r in rows] == [("magnet", 1), ("magnet", 2)]
    hours = gpu.table1_hours(rows)
    assert hours["device_hours"] > 0
    assert set(hours["missing"]) == set(VARIANTS) - {"magnet"}
    doubled = [dict(r, ms_per_team_step=2 * r["ms_per_team_step"]) for r in rows]
    assert gpu.table1_hours(doubled)["device_hours"] == pytest.approx(2 * hours["device_hours"])


@pytest.mark.skipif(CUDA, reason="a CUDA device is present")
def test_without_cuda_the_benchmark_measures_nothing_and_says_so():
    figures = gpu.run(quick=True)
    assert figures == {"cuda": False}
    assert "no CUDA device" in gpu.table(figures)


@pytest.mark.skipif(not CUDA, reason="no CUDA device")
@pytest.mark.parametrize("agent", ["magnet-sa-gs-mg", "dqn", "maddpg", "ppo"])
def test_a_run_trains_on_cuda_and_resumes_bit_for_bit(tmp_path, agent):
    kwargs = {"episodes": 8, "batch_games": 4, "eval_games": 4, "device": "cuda"}
    full = train(TrainSettings(agent, **kwargs), out=tmp_path / "full")
    train(TrainSettings(agent, **kwargs), out=tmp_path / "cut", stop_after=4)
    resumed = train(TrainSettings(agent, **kwargs), out=tmp_path / "cut", resume=True)
    assert json.loads((tmp_path / "full" / "manifest.json").read_text())["device"].startswith("cuda")
    cols = ["episodes", "wins", "ties", "losses"]
    assert resumed.curve[cols].equals(full.curve[cols]) and resumed.episodes.equals(full.episodes)
