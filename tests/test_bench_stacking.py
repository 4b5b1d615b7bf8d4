"""Stacked runs: S networks' gradient steps as one vmapped model compute what S separate steps compute."""

from __future__ import annotations

import pytest
import torch

from magnet.bench import stacking
from magnet.model.encoder import CeilMaxPool2x2


@pytest.mark.parametrize("name", list(stacking.NETWORKS))
def test_a_stacked_run_takes_the_step_its_separate_twin_takes(name, one_torch_thread):
    separate, stacked = stacking.twin_runs(name, runs=2)
    start = {k: v.clone() for k, v in stacked.buffers.items()}
    batch = stacking.minibatches(name, 2, 1, seed=3)[0]
    separate.step(batch)
    stacked.step(batch)
    difference = stacking.largest_difference(separate, stacked)
    assert difference["gradient"] < 1e-5
    assert difference["statistic"] < 1e-5
    moved = [k for k, v in stacked.buffers.items() if v.dtype.is_floating_point and not torch.equal(v, start[k])]
    assert bool(moved) == (name == "dqn Q-network")  # batch-norm statistics move inside vmap too (the critic has none)
    # the two runs are different runs: their own seeds and minibatches
    first = stacked.params[next(iter(stacked.params))]
    assert not torch.equal(first[0], first[1])


def test_a_twin_on_other_minibatches_is_told_apart(one_torch_thread):
    separate, stacked = stacking.twin_runs("magnet critic", runs=2)
    batches = stacking.minibatches("magnet critic", 2, 2, seed=3)  # the same first weights, other rows
    separate.step(batches[0])
    stacked.step(batches[1])
    assert stacking.largest_difference(separate, stacked)["gradient"] > 1e-2


def test_the_pooling_gives_the_same_values_inside_vmap():
    x = torch.randn(3, 4, 8, 11, 11)
    pool = CeilMaxPool2x2()
    assert torch.equal(torch.func.vmap(pool)(x), torch.stack([pool(row) for row in x]))


def test_the_benchmark_times_both_forms(one_torch_thread):
    figures = stacking.run(quick=True)
    assert {r["network"] for r in figures["rows"]} == set(stacking.NETWORKS)
    assert all(r["ms_separate"] > 0 and r["ms_stacked"] > 0 for r in figures["rows"])
    assert "stacked" in stacking.table(figures)
