"""The live log of a training run: curve.csv rows and TensorBoard scalars written as each evaluation point is
measured, changing no result, and a resumed run that logs each point once (docs/training.md#watching-a-run).

Every run here is a real DQN run (real engine, real torch updates) of 16 or 24 episodes against the random team,
4 evaluation games a point: the smallest runs whose learner also has update statistics to log.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from magnet.harness.checkpoint import list_checkpoints, load_checkpoint
from magnet.harness.evaluation import TIMING_COLUMNS
from magnet.harness.learners import learner_for, resolved
from magnet.harness.training import CURVE_CSV, TENSORBOARD, LiveLog, RunState, TrainSettings, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")

try:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
except ImportError:  # the optional extra `tensorboard` is not installed
    EventAccumulator = None
needs_tensorboard = pytest.mark.skipif(
    EventAccumulator is None, reason="TensorBoard is not installed (pip install -e '.[tensorboard]')"
)


def settings(episodes: int = 16) -> TrainSettings:
    return TrainSettings("dqn", episodes=episodes, batch_games=4, eval_games=4, eval_every=8, opponent="random",
                         overrides={"learning_starts": 32, "batch_size": 8})  # fmt: skip


def read_csv(run: Path) -> pd.DataFrame:
    return pd.read_csv(run / CURVE_CSV)


def untimed(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.drop(columns=[c for c in TIMING_COLUMNS if c in frame])


def assert_same_state(a, b, where: str = "learner") -> None:
    """Two learner states equal value for value (tensors, arrays, generator states, counters)."""
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for key in a:
            assert_same_state(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same_state(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, np.ndarray | np.generic):
        assert np.array_equal(a, b, equal_nan=True), where
    else:
        assert a == b or (a != a and b != b), where


def scalars(run: Path) -> EventAccumulator:
    events = EventAccumulator(str(run / TENSORBOARD))
    events.Reload()
    return events


def read_back(events: EventAccumulator, tag: str) -> list[tuple[int, float]]:
    return [(e.step, e.value) for e in events.Scalars(tag)]


def as_logged(curve: pd.DataFrame, column: str) -> list[tuple[int, float]]:
    """A curve column as TensorBoard stores it: (episodes, the value in 32-bit floats)."""
    return [(int(s), float(np.float32(v))) for s, v in zip(curve["episodes"], curve[column], strict=True)]


def test_the_live_log_changes_no_result_and_its_rows_are_the_curve(tmp_path, monkeypatch):
    logged = train(settings(), out=tmp_path / "logged")
    in_memory = train(settings())  # no folder: no live log at all
    with monkeypatch.context() as patch:  # TensorBoard not importable: curve.csv only
        patch.setitem(sys.modules, "torch.utils.tensorboard", None)
        csv_only = train(settings(), out=tmp_path / "csv-only")
    assert not (tmp_path / "csv-only" / TENSORBOARD).exists()
    assert EventAccumulator is None or list((tmp_path / "logged" / TENSORBOARD).glob("events.out.tfevents.*"))

    curve = pd.read_parquet(tmp_path / "logged" / "curve.parquet")
    assert list(curve["episodes"]) == [0, 8, 16]
    pd.testing.assert_frame_equal(untimed(curve), untimed(pd.read_parquet(tmp_path / "csv-only" / "curve.parquet")))
    pd.testing.assert_frame_equal(untimed(curve), untimed(in_memory.curve))
    names = [p.name for p in list_checkpoints(tmp_path / "logged" / "checkpoints")]
    assert names == [p.name for p in list_checkpoints(tmp_path / "csv-only" / "checkpoints")] and len(names) == 2
    for name in names:
        a, b = (load_checkpoint(tmp_path / run / "checkpoints" / name) for run in ("logged", "csv-only"))
        assert_same_state(a["learner"], b["learner"])
        assert a["episode_records"] == b["episode_records"]
    final = load_checkpoint(tmp_path / "logged" / "checkpoints" / names[-1])
    assert_same_state(final["learner"], in_memory.learner.state_dict())
    assert_same_state(logged.learner.state_dict(), csv_only.learner.state_dict())

    for run in ("logged", "csv-only"):  # every column of every row, timing included: the rows the curve holds
        pd.testing.assert_frame_equal(read_csv(tmp_path / run), pd.read_parquet(tmp_path / run / "curve.parquet"),
                                      check_dtype=False)  # fmt: skip


@needs_tensorboard
def test_tensorboard_scalars_read_back_as_the_curve_and_the_update_statistics(tmp_path):
    train(settings(), out=tmp_path / "run")
    curve = pd.read_parquet(tmp_path / "run" / "curve.parquet")
    events = scalars(tmp_path / "run")
    numeric = [c for c in curve.columns if c != "episodes" and pd.api.types.is_numeric_dtype(curve[c])]
    assert {"win_rate", "tie_rate", "loss_rate", "bombs_per_agent", "opponent_kills"} <= set(numeric)
    for column in numeric:
        assert read_back(events, f"evaluation/{column}") == as_logged(curve, column), column
    loss = pd.read_parquet(tmp_path / "run" / "curve_loss.parquet")  # DQN's update statistics per round
    assert len(loss) > 0
    last = events.Scalars("loss/loss")[-1]
    assert (last.step, last.value) == (16, float(np.float32(loss["loss"].iloc[-1])))


def test_a_resumed_run_logs_each_point_once(tmp_path):
    """Killed after the evaluation at 16 was logged and before its checkpoint: the resume measures 16 again."""
    run = tmp_path / "run"
    train(settings(24), out=run, stop_after=16)
    assert list(read_csv(run)["episodes"]) == [0, 8, 16]
    list_checkpoints(run / "checkpoints")[-1].unlink()  # the checkpoint at 16 never reached the disk
    train(settings(24), out=run, resume=True)
    curve = pd.read_parquet(run / "curve.parquet")
    assert list(curve["episodes"]) == [0, 8, 16, 24]
    pd.testing.assert_frame_equal(read_csv(run), curve, check_dtype=False)
    if EventAccumulator is not None:  # the events past the resumed checkpoint (8) are purged: 16 once, measured anew
        assert read_back(scalars(run), "evaluation/win_rate") == as_logged(curve, "win_rate")


def test_a_row_with_a_new_column_rewrites_the_header(tmp_path):
    learner = learner_for(resolved(settings()), "cpu")
    log = LiveLog(tmp_path, RunState())
    curve = [{"episodes": 0, "win_rate": 0.25}]
    log.append(curve, learner)
    curve.append({"episodes": 8, "win_rate": 0.5, "stage": 1})
    log.append(curve, learner)
    curve.append({"episodes": 16, "win_rate": 0.75, "stage": 2})
    log.append(curve, learner)
    log.close()
    assert (tmp_path / CURVE_CSV).read_text().splitlines() == [
        "episodes,win_rate,stage", "0,0.25,", "8,0.5,1.0", "16,0.75,2",
    ]  # fmt: skip
    pd.testing.assert_frame_equal(read_csv(tmp_path), pd.DataFrame(curve))
