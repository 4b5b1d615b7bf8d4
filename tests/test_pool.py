"""The opponent pool: each round's seeded draw, the learner's snapshots, resume, the shares, bad settings.

Real PPO runs through the harness on the escape task (games of about ten steps), a round of 8 games, evaluation
every 16 episodes, the pool `static, self, mover` keeping the newest 2 snapshots.
"""

from __future__ import annotations

import pytest
import torch
from conftest import one_group_suite

from magnet.harness.checkpoint import list_checkpoints, load_checkpoint
from magnet.harness.pool import OpponentPool, pool_generator
from magnet.harness.training import TrainSettings, train
from magnet.stats import wilson
from magnet.suite import SuiteError, load_suite, train_units

RUN = dict(episodes=64, batch_games=8, eval_every=16, eval_games=8, opponent="static", task="escape", seed=7,
           pool=("static", "self", "mover"), pool_snapshots=2)  # fmt: skip

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("pool") / "run"
    full = train(TrainSettings("ppo", **RUN))
    train(TrainSettings("ppo", **RUN), out=path, stop_after=32)
    resumed = train(TrainSettings("ppo", **RUN), out=path, resume=True)
    return full, resumed, path


def round_opponents(result) -> list[str]:
    by_round = result.episodes.groupby(result.episodes["episode"] // RUN["batch_games"])["opponent"]
    assert (by_round.nunique() == 1).all()  # one opponent per round, recorded in every game of it
    return list(by_round.first())


def test_each_round_plays_its_seeded_draw_from_the_pool(runs):
    full, _, _ = runs
    played = round_opponents(full)
    assert len(played) == RUN["episodes"] // RUN["batch_games"]
    for r, name in enumerate(played):
        first = r * RUN["batch_games"]
        rng = pool_generator(RUN["seed"], first)
        entry = RUN["pool"][int(rng.integers(3))]
        if entry != "self":
            assert name == entry
            continue
        # the snapshots kept when the round starts: at 0 and every evaluation point up to it, the newest 2
        kept = sorted({0, *range(16, first + 1, 16)})[-2:]
        assert name == f"self@{kept[int(rng.integers(len(kept)))]}"
    assert {n.partition("@")[0] for n in played} == {"static", "self", "mover"}


def test_a_snapshot_is_the_learner_at_its_evaluation_point(runs):
    _, _, path = runs
    found = list_checkpoints(path / "checkpoints")
    last = load_checkpoint(found[-1])
    assert sorted(last["pool_snapshots"]) == [48, 64]
    at_48 = load_checkpoint(next(p for p in found if p.stem.endswith("000000048")))
    for key, value in at_48["learner"]["policy"].items():
        assert torch.equal(last["pool_snapshots"][48]["policy"][key], value)


def test_the_resumed_run_plays_the_same_opponents_and_learns_the_same(runs):
    full, resumed, _ = runs
    assert round_opponents(full) == round_opponents(resumed)
    for a, b in zip(full.learner.params, resumed.learner.params, strict=True):
        assert torch.equal(a, b)
    timing = ["train_seconds", "eval_seconds"]
    assert full.curve.drop(columns=timing).equals(resumed.curve.drop(columns=timing))


def test_an_entry_written_twice_is_drawn_twice_as_often():
    pool = OpponentPool(("heuristic", "heuristic", "dodger"), 8, 11, {}, rebuild=None)
    draws = [pool.draw(first) for first in range(0, 64 * 3000, 64)]
    share = draws.count("heuristic") / len(draws)
    lo, hi = wilson(draws.count("heuristic"), len(draws))  # 3,000 rounds: the 95% interval is about +-1.7 points
    assert lo <= 2 / 3 <= hi and 0.6 < share < 0.73


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"pool": ("static", "heuristc")}, r"unknown agent\(s\) in the pool: 'heuristc'"),
        ({"pool": ()}, "the pool needs at least one opponent"),
        ({"curriculum": ("static", "mover")}, "cannot go with a curriculum"),
        ({"pool_snapshots": 0}, "pool_snapshots must be at least 1"),
    ],
)
def test_bad_pools_are_named(change, message):
    with pytest.raises(ValueError, match=message):
        TrainSettings("ppo", **{**RUN, **change}).check()


SUITE = one_group_suite(
    'agents = ["ppo"]\nopponent = "heuristic"\npool = ["heuristic", "self", "filtered:agent=dodger"]\n'
    "pool_snapshots = 3"
)


def test_a_suite_group_trains_against_its_pool(tmp_path):
    path = tmp_path / "pool.toml"
    path.write_text(SUITE)
    (unit,) = train_units(load_suite(path), "smoke", tmp_path)
    assert unit.settings.pool == ("heuristic", "self", "filtered:agent=dodger") and unit.settings.pool_snapshots == 3
    path.write_text(SUITE.replace('"self"', '"slef"'))
    with pytest.raises(SuiteError, match="pool must be a list of known agents' team specs and self"):
        load_suite(path)
