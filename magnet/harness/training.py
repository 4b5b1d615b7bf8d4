"""A training run, composed: the learner against a fixed team (or a learner) in rounds, evaluated and checkpointed.

A run plays rounds of `batch_games` episodes side by side (`rounds.TrainingRound`,
the dead-agent rule included): episode e is seeded with `SeedSequence(seed,
spawn_key=(TRAINING, 0, e))` (docs/PROTOCOL.md#seeds). At evaluation points
the greedy agent plays the fixed evaluation games (`evaluation.Evaluator`,
a curriculum's promotions with it), and a checkpoint is taken there, at a round
boundary where no game is in flight, so a run killed and resumed from its last
checkpoint ends with the same weights and curve, bit for bit, as one never
interrupted (`RunState`). Each evaluation point is also appended to the run folder's `curve.csv` as soon as it
is measured, and written as TensorBoard scalars where TensorBoard is installed (`LiveLog`,
docs/training.md#watching-a-run).
"""

from __future__ import annotations

import numbers
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import agents as registry
from ..agents import Agent, Learner
from ..agents.learning import deterministic_torch, resolve_device
from ..pommerman import BatchedPommerman
from ..provenance import provenance
from .checkpoint import CheckpointError, compare, list_checkpoints, load_checkpoint, save_checkpoint
from .evaluation import TIMING_COLUMNS, Curriculum, Evaluator, evaluate_agent, evaluation_games, named
from .learners import learner_for, resolved, rival_settings, run_config, stored_config
from .play import play_games
from .pool import OpponentPool
from .rounds import TrainingRound, round_teams
from .seeding import training_seed_text, training_seeds
from .settings import CURRICULUM, PROMOTE_AT, TrainSettings
from .store import TABLES_MARK, WriteError, atomic_write_bytes, atomic_write_json, tables_episodes

__all__ = ["CURRICULUM", "PROMOTE_AT", "TIMING_COLUMNS", "TrainResult", "TrainSettings", "evaluate_agent",
           "evaluation_games", "tables_episodes", "train"]  # fmt: skip
CURVE_CSV = "curve.csv"  # the live log: one row per evaluation point, appended as it is measured
TENSORBOARD = "tensorboard"  # the live log's TensorBoard event files, one folder per run folder


@dataclass
class TrainResult:
    learner: Learner
    curve: pd.DataFrame  # one row per evaluation
    episodes: pd.DataFrame  # one row per training episode
    path: Path | None
    steps: int  # team steps played in this call
    seconds: float
    rival: Learner | None = None  # the other team's learner in head-to-head training


@dataclass
class RunState:
    """Where a run stands at a round boundary: what a checkpoint keeps and a resume starts from."""

    done: int = 0  # episodes played, graph pre-training included
    curve: list[dict] = field(default_factory=list)
    episode_records: list[dict] = field(default_factory=list)
    elapsed: float = 0.0  # training seconds before this call
    stage: int = 0  # the curriculum's stage for the next round
    pool: dict[int, dict] = field(default_factory=dict)  # the opponent pool's snapshots: episode -> learner state

    @classmethod
    def resume(cls, checkpoints: Path, settings: TrainSettings, learner: Learner, rival: Learner | None) -> RunState:
        """The state of the newest checkpoint in `checkpoints`, whose run must be this one (a longer run may go on)."""
        found = list_checkpoints(checkpoints)
        if not found:
            raise CheckpointError(f"{checkpoints}: no checkpoint to resume from")
        newest = found[-1]
        payload = load_checkpoint(newest)
        try:
            stored = resolved(TrainSettings.from_json(payload["settings"])).to_json()
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"{newest}: the stored settings are not valid ({e})") from e
        compare(newest, {k: v for k, v in stored.items() if k != "episodes"},
                {k: v for k, v in settings.to_json().items() if k != "episodes"}, "the run's settings")  # fmt: skip
        compare(newest, stored_config(payload["config"], learner, rival), run_config(learner, rival),
                f"the {settings.agent} config")  # fmt: skip
        if payload["episodes_done"] > settings.total_episodes:
            raise CheckpointError(f"{newest}: the checkpoint is at episode {payload['episodes_done']}, past this run's "
                                  f"{settings.total_episodes} episodes")  # fmt: skip
        try:
            learner.load_state_dict(payload["learner"])
            if rival is not None:
                rival.load_state_dict(payload["opponent_learner"])
        except Exception as e:  # noqa: BLE001 - a learner's state that does not fit is the file's fault
            raise CheckpointError(f"{newest}: the learner state does not load ({type(e).__name__}: {e})") from e
        return cls(int(payload["episodes_done"]), list(payload["curve"]), list(payload["episode_records"]),
                   float(payload.get("elapsed", 0.0)), int(payload.get("curriculum_stage", 0)),
                   {int(k): v for k, v in payload.get("pool_snapshots", {}).items()})  # fmt: skip

    def payload(self, settings: TrainSettings, config: dict, learner: Learner, rival: Learner | None,
                elapsed: float) -> dict:  # fmt: skip
        payload = {
            "settings": settings.to_json(), "config": config, "episodes_done": self.done,
            "learner": learner.state_dict(), "curve": self.curve, "episode_records": self.episode_records,
            "elapsed": elapsed, "curriculum_stage": self.stage, "provenance": provenance(),
        }  # fmt: skip
        if self.pool:
            payload["pool_snapshots"] = self.pool
        if rival is not None:
            payload["opponent_learner"] = rival.state_dict()
        return payload


class LiveLog:
    """A run's evaluation points as they are measured: rows of `curve.csv` and, where TensorBoard is installed
    (torch.utils.tensorboard), scalars under `tensorboard/` at step = episodes played (graph pre-training included).

    Opened on what a run starts from (nothing, or the resumed checkpoint's curve): `curve.csv` is rewritten with
    those rows, so rows past the checkpoint (measured before a kill) are dropped, and TensorBoard is told to purge
    its events past the checkpoint's episode. It writes and reads nothing the run's results depend on."""

    def __init__(self, path: Path, state: RunState) -> None:
        self.csv = path / CURVE_CSV
        self.columns = _columns(state.curve)
        atomic_write_bytes(self.csv, _csv_text(state.curve, self.columns, header=True))
        self.writer = _summary_writer(path / TENSORBOARD, purge_step=state.done + 1 if state.done else 0)

    def append(self, curve: list[dict], learner: Learner) -> None:
        """Log `curve`'s newest row (the point just measured) and the learner's latest update statistics."""
        row = curve[-1]
        if set(row) - set(self.columns):  # a column the header lacks: the file is written anew with all of them
            self.columns = _columns(curve)
            atomic_write_bytes(self.csv, _csv_text(curve, self.columns, header=True))
        else:
            try:
                with open(self.csv, "ab") as f:
                    f.write(_csv_text([row], self.columns, header=f.tell() == 0))
            except OSError as e:
                raise WriteError(f"{self.csv}: the evaluation point at episode {row.get('episodes')} could not be "
                                 f"appended ({e.strerror or e})") from e  # fmt: skip
        if self.writer is None:
            return
        step = int(row["episodes"])
        for column, value in row.items():
            if column != "episodes" and _is_number(value):
                self.writer.add_scalar(f"evaluation/{column}", float(value), step)
        for name, rows in learner.curves().items():  # the learner's own curves: their latest row
            for column, value in (rows[-1] if rows else {}).items():
                if _is_number(value):
                    self.writer.add_scalar(f"{name}/{column}", float(value), step)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _columns(rows: list[dict]) -> list[str]:
    """Every column of `rows`, in order of first appearance (as `pandas.DataFrame(rows)` orders them)."""
    return list(dict.fromkeys(column for row in rows for column in row))


def _csv_text(rows: list[dict], columns: list[str], header: bool) -> bytes:
    if not columns:
        return b""
    return pd.DataFrame(rows, columns=columns).to_csv(index=False, header=header).encode()


def _is_number(value: Any) -> bool:
    """A value TensorBoard can plot: a number or a bool, not None, text or a list."""
    return isinstance(value, numbers.Number | np.bool_) and not isinstance(value, complex)


def _summary_writer(folder: Path, purge_step: int) -> Any:
    """A TensorBoard writer for `folder`, or None where TensorBoard is not installed (the extra `tensorboard`)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(folder), purge_step=purge_step)


class RunFolder:
    """A run's folder: manifest, checkpoints and tables (curve, episodes, the learner's own curves) and the live
    log (`LiveLog`); None: memory only, nothing written."""

    def __init__(self, out: str | Path | None) -> None:
        self.path = None if out is None else Path(out)
        self.checkpoints = None if self.path is None else self.path / "checkpoints"
        self.live: LiveLog | None = None

    def start(self, resume: bool, manifest: dict) -> None:
        if self.path is None:
            if resume:
                raise ValueError("resume needs the run's folder (out)")
            return
        if not resume and list_checkpoints(self.checkpoints):
            raise CheckpointError(f"{self.path}: this run folder already has checkpoints; pass resume to continue it")
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.path / "manifest.json", manifest)

    def open_live_log(self, state: RunState) -> None:
        """Start the live log from `state` (a fresh run's, or the resumed checkpoint's)."""
        if self.path is not None:
            self.live = LiveLog(self.path, state)

    def log_point(self, state: RunState, learner: Learner) -> None:
        """Append the evaluation point just measured (the newest row of `state.curve`) to the live log."""
        if self.live is not None:
            self.live.append(state.curve, learner)

    def close(self) -> None:
        if self.live is not None:
            self.live.close()

    def write_tables(self, state: RunState, learner: Learner) -> None:
        """curve.parquet, episodes.parquet and the learner's own curves, each written atomically, then TABLES_MARK
        saying which checkpoint they show: a kill among these writes leaves the mark one point behind."""
        if self.path is None:
            return
        frame = pd.DataFrame(state.curve)
        atomic_write_bytes(self.path / "curve.parquet", frame.to_parquet(index=False))
        atomic_write_bytes(self.path / "episodes.parquet", pd.DataFrame(state.episode_records).to_parquet(index=False))
        for name, rows in learner.curves().items():
            atomic_write_bytes(self.path / f"curve_{name}.parquet", pd.DataFrame(rows).to_parquet(index=False))
        atomic_write_json(self.path / TABLES_MARK, {"episodes_done": state.done})

    def checkpoint(self, state: RunState, payload: dict, learner: Learner) -> None:
        if self.checkpoints is not None:
            save_checkpoint(self.checkpoints, state.done, payload)
            self.write_tables(state, learner)


def train(
    settings: TrainSettings,
    *,
    out: str | Path | None = None,
    device: str = "cpu",
    resume: bool = False,
    progress: bool = False,
    stop_after: int | None = None,
    command: str | None = None,
) -> TrainResult:
    """Train as `settings` say; `out` keeps manifest, curve and checkpoints (None: nothing is written).

    `resume` continues from the newest checkpoint in `out` (its settings must match; a longer run may go on from
    a shorter one's); `stop_after` stops after the checkpoint at that episode count, as a kill would (for tests).
    `device` is auto, cpu or cuda."""
    settings = resolved(settings.check())
    torch_device = resolve_device(device)
    deterministic_torch()
    learner = learner_for(settings, str(torch_device))
    rival = learner_for(rival_settings(settings), str(torch_device)) if settings.opponent_learns else None
    curriculum = Curriculum(settings)
    evaluator = Evaluator(settings, curriculum, rival)
    probe_opponent = registry.build(evaluator.against)  # its own instance: agents keep per-slot state sized to a batch
    folder = RunFolder(out)
    state = RunState.resume(folder.checkpoints, settings, learner, rival) if resume and out is not None else RunState()
    config = run_config(learner, rival)
    folder.start(resume, {"kind": "training run", "command": command, "settings": settings.to_json(),
                          "config": config, "device": str(torch_device),
                          "seeds": training_seed_text(settings.seed, settings.eval_seed), **provenance()})  # fmt: skip
    if resume:  # a kill between a checkpoint and its tables left them one point behind: the checkpoint is right
        folder.write_tables(state, learner)
    curriculum.stage = state.stage
    probe_games = evaluation_games(settings.eval_seed, settings.eval_games)

    def probe(at: int) -> None:
        learner.probe(at, probe_opponent, probe_games, settings.eval_batch, play_games)

    pool = None
    if settings.pool is not None:

        def rebuild(snapshot: dict) -> Learner:
            past = learner_for(settings, str(torch_device))
            past.load_state_dict(snapshot)
            return past

        pool = OpponentPool(settings.pool, settings.pool_snapshots, settings.seed, state.pool, rebuild)
    loop = _RunLoop(settings, learner, rival, curriculum, evaluator, folder, state, config, probe, pool)
    folder.open_live_log(state)
    try:
        steps, seconds = loop.run(progress, stop_after)
    finally:
        folder.close()
    curve, episodes = pd.DataFrame(state.curve), pd.DataFrame(state.episode_records)
    return TrainResult(learner, curve, episodes, folder.path, steps, seconds, rival)


class _RunLoop:
    """The rounds of one `train` call: play, evaluate at the settings' points, checkpoint there."""

    def __init__(self, settings: TrainSettings, learner: Learner, rival: Learner | None, curriculum: Curriculum,
                 evaluator: Evaluator, folder: RunFolder, state: RunState, config: dict,
                 probe: Callable[[int], None], pool: OpponentPool | None = None) -> None:  # fmt: skip
        self.settings, self.learner, self.rival, self.curriculum = settings, learner, rival, curriculum
        self.pool = pool
        self.evaluator, self.folder, self.state, self.config, self.probe = evaluator, folder, state, config, probe
        self.points = settings.evaluation_points()
        own = [*learner.milestones(), *(rival.milestones() if rival is not None else [])]
        self.milestones = sorted(set(self.points) | {int(m) for m in own if 0 < int(m) <= settings.total_episodes})
        self.env = BatchedPommerman(settings.batch_games, auto_reset=False)
        self.opponents: dict[str, Agent] = {}  # one instance per fixed team trained against
        self.behaviours: dict[str, Agent] = {}
        self.steps = 0
        self.started = time.perf_counter()

    def seconds(self) -> float:
        return self.state.elapsed + time.perf_counter() - self.started

    def evaluate(self, at: int) -> None:
        self.state.curve.append(self.evaluator.row(self.learner, at, self.seconds()))
        self.state.stage = self.curriculum.stage
        if self.pool is not None:
            self.pool.snapshot(at, self.learner)
        self.folder.log_point(self.state, self.learner)

    def play_round(self) -> int:
        """Play the next round (up to the next milestone); the episodes played."""
        state, s = self.state, self.settings
        n = min(s.batch_games, next(m for m in self.milestones if m > state.done) - state.done)
        if self.pool is not None:
            against = self.pool.draw(state.done)
            opponent = self.pool.agent(against)
        else:
            against = self.curriculum.current
            opponent = self.rival if self.rival is not None else named(self.opponents, against)
        teams = round_teams((self.learner, opponent), state.done, n, self.behaviours)
        seeds = training_seeds(s.seed, range(state.done, state.done + n))
        task = self.curriculum.current_task
        records, steps = TrainingRound(self.env, teams, task, s.learn).play(state.done, n, seeds)
        self.steps += steps
        state.episode_records.extend(r | {"opponent": against} for r in records)
        state.done += n
        return n

    def run(self, progress: bool, stop_after: int | None) -> tuple[int, float]:
        s, state = self.settings, self.state
        bar = _progress_bar(s.total_episodes, state.done, progress, s.agent)
        last = state.curve[-1]["win_rate"] if state.curve else None
        try:
            self.learner.train()
            if self.rival is not None:
                self.rival.train()
            if state.done == 0 and not state.curve:
                if self.pool is not None:  # the pool's first snapshot: the learner before any update
                    self.pool.snapshot(0, self.learner)
                self.probe(0)
                if self.points[0] == 0:
                    self.evaluate(0)
            while state.done < s.total_episodes:
                bar.update(self.play_round())
                if state.done in self.points:
                    self.evaluate(state.done)
                    last = state.curve[-1]["win_rate"]
                self.probe(state.done)
                rate = self.steps / max(time.perf_counter() - self.started, 1e-9)
                bar.set_postfix_str(f"{rate:,.0f} steps/s, eval win {_fmt(last)}", refresh=False)
                if state.done in self.points:
                    payload = state.payload(s, self.config, self.learner, self.rival, self.seconds())
                    self.folder.checkpoint(state, payload, self.learner)
                if stop_after is not None and state.done >= stop_after:
                    break
        finally:
            bar.close()
        return self.steps, time.perf_counter() - self.started


def _fmt(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}%"


def _progress_bar(total: int, initial: int, enabled: bool, desc: str):
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, unit="episode", desc=desc, disable=not enabled, smoothing=0.05,
        mininterval=0.5, dynamic_ncols=True, file=sys.stderr,
    )  # fmt: skip
