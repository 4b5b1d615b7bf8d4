"""PPO's `cells` encoder: E_flat's map entries read as categories by the first layer, the same function as a linear
layer over their one-hot encoding."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import assert_same_ppo_run, trained_and_resumed

from baselines.ppo import CELL_VALUES, MAP_ENTRIES, CellLayer
from magnet.agents import make
from magnet.agents.encodings import FLAT_DIVISOR, flat_numerators
from magnet.harness.evaluation import evaluate_agent
from magnet.harness.learners import checkpoint_agent
from magnet.harness.play import start_games
from magnet.harness.training import TrainSettings
from magnet.pommerman import BatchedPommerman

pytestmark = pytest.mark.usefixtures("one_torch_thread")
RUN = dict(episodes=16, batch_games=8, eval_every=8, eval_games=4, opponent="heuristic", seed=2,
           overrides={"hidden": [32, 32], "action_filter": True, "encoder": "cells", "shared_torso": True})  # fmt: skip


def played_rows(steps: int = 10) -> np.ndarray:
    """E_flat numerators of every seat of 6 real games after `steps` steps of random play (bombs, flames, power-ups
    and agents on the boards)."""
    env = BatchedPommerman(6, auto_reset=False)
    start_games(env, np.arange(6), [11, 12, 13, 14, 15, 16], "standard")
    rng = np.random.default_rng(0)
    for _ in range(steps):
        env.step(rng.integers(0, 6, size=(6, 4)))
    seats = np.tile(np.arange(4), (6, 1))
    return flat_numerators(env.observe(), seats).reshape(-1, 372)


def test_the_cell_layer_is_a_linear_layer_over_the_maps_one_hot():
    numerators = played_rows()
    assert (numerators[:, 121:363] > 0).any() and numerators[:, :MAP_ENTRIES].max() < CELL_VALUES
    x = torch.from_numpy(numerators.astype(np.float32) / FLAT_DIVISOR)
    torch.manual_seed(0)
    layer = CellLayer(8)
    one_hot = torch.zeros(len(x), MAP_ENTRIES, CELL_VALUES)
    one_hot.scatter_(2, torch.from_numpy(numerators[:, :MAP_ENTRIES].astype(np.int64))[..., None], 1.0)
    want = one_hot.reshape(len(x), -1) @ layer.table.weight + layer.scalars(x[:, MAP_ENTRIES:])
    assert torch.allclose(layer(x), want, atol=1e-5)
    # every entry's value is recovered exactly from E_flat: two boards that differ in one cell differ in the output
    moved = numerators.copy()
    moved[0, 5] = (moved[0, 5] + 1) % 14
    y = torch.from_numpy(moved.astype(np.float32) / FLAT_DIVISOR)
    assert not torch.allclose(layer(y)[0], layer(x)[0])
    assert torch.equal(layer(y)[1:], layer(x)[1:])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    path = tmp_path_factory.mktemp("cells") / "run"
    return trained_and_resumed(TrainSettings("ppo", **RUN), path, stop_after=8), path


def test_a_cells_run_trains_resumes_bit_for_bit_and_its_checkpoint_plays(runs):
    (full, resumed), path = runs
    assert_same_ppo_run(full, resumed)
    assert full.learner.updates == 2 and "maps read as categories" in full.learner.description
    assert isinstance(full.learner.policy[0][0], CellLayer)  # one torso, its first layer
    summary = evaluate_agent(checkpoint_agent(str(path)), make("heuristic"), games=4, batch=4)
    assert summary["games"] == 4


def test_an_unknown_encoder_is_refused_by_name():
    with pytest.raises(ValueError, match="encoder must be one of flat, cells, got 'conv'"):
        make("ppo", encoder="conv")
