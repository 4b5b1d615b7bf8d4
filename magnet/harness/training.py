"""The one training loop for every learner: the learners' team against a fixed team on the batched engine.

A run plays rounds of `batch_games` episodes side by side on one
`BatchedPommerman` (docs/PROTOCOL.md#seeds): episode e is seeded with
`SeedSequence(seed, spawn_key=(TRAINING, 0, e))` and the learners sit on seats
0 and 2 when e is even and on 1 and 3 when it is odd. Each step the learner
acts for both its seats in every game in one call, the fixed team acts, the
engine steps, and the learner `observe`s the step and `update`s. The reward
is the game's (+1 / -1 for the team at the end, a tie -1 to all), with the
dead-agent rule applied here once for every learner: a learner that dies
before its game ends completes its last transition at the end, terminal, with
the team's final reward discounted by the learner's gamma^(T - t_death) (T the
step of the game's last actions, t_death that of its own last action), which
is what a survivor's return would make of it at that state; undiscounted, an
early death in a won game would be worth more than surviving.

Every `eval_every` episodes (and before the first and after the last) the
learner's greedy agent plays `eval_games` games against the fixed team on a
fixed list of evaluation seeds, `SeedSequence(eval_seed, spawn_key=
(EVALUATION, 0, i))`, the same for every agent and checkpoint (common random
numbers); the curve stores win / tie / loss % with Wilson 95% intervals. In
head-to-head training (both teams learning) both teams' greedy policies play
those games against the heuristic team, the other team's in `rival_*` columns.

A curriculum (`curriculum`, e.g. static -> mover -> random -> heuristic)
replaces the fixed team by a list of them: training starts against the first,
and at every evaluation point the greedy agent also plays the same fixed
evaluation games against the current stage's team; a win rate above
`promote_at` moves training to the next stage from the next round on. Every
training game records its opponent, every curve point its stage, and the
stage is part of the checkpoint.

Checkpoints are taken at round boundaries, where no game is in flight, so a
run killed and resumed from its last checkpoint ends with the same weights
and curve, bit for bit, as the run that was never interrupted.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .. import agents as registry
from ..agents import Agent, Learner
from ..agents.learning import deterministic_torch, resolve_device, with_added_fields
from ..pommerman import BatchedPommerman
from ..pommerman.constants import ACTION_NAMES
from ..provenance import provenance
from ..stats import summarize
from ..workers import watched
from .checkpoint import (
    KEPT_AGENTS,
    CheckpointError,
    compare,
    kept_path,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from .play import GameSpec, play_games
from .rounds import TrainingRound, round_teams
from .seeding import EVALUATION_ROOT, evaluation_seeds, rival_seed, training_seed_text, training_seeds
from .store import atomic_write_bytes, atomic_write_json
from .tasks import OWN_OUTCOME, check_task

PROFILES = ("paper", "cpu")
CURRICULUM = ("static", "mover", "random", "heuristic")  # the default curriculum: stand, move, bomb, play
PROMOTE_AT = 0.8  # see TrainSettings.promote_at


@dataclass(frozen=True)
class TrainSettings:
    """What a run is: with the same settings a run gives the same weights, curve and records."""

    agent: str
    episodes: int
    profile: str = "cpu"
    seed: int = 0
    batch_games: int = 16
    eval_every: int | None = None  # None: episodes / 20 (docs/PROTOCOL.md#evaluation), at least one round
    eval_games: int = 100
    eval_seed: int = EVALUATION_ROOT
    eval_batch: int = 64
    eval_start: int = 0  # first evaluation (MAGnet: the start of stage 2, where its curves begin)
    opponent: str = "heuristic"
    overrides: dict = field(default_factory=dict)
    opponent_learns: bool = False  # the other team is a learner too (head-to-head training, Fig. 3a)
    opponent_overrides: dict = field(default_factory=dict)
    eval_opponent: str | None = None  # the greedy games' opponent: default the fixed team, or heuristic
    task: str = "standard"  # how every training and evaluation game starts (magnet.harness.tasks)
    learn: bool = True  # False: the negative control, the same run with no `update` (no gradient step at all)
    curriculum: tuple[str, ...] | None = None  # fixed teams in order, replacing `opponent`; the last is evaluated
    # Promotion above 80% wins against the stage: four games in five, well clear of chance even on 100 evaluation
    # games (Wilson lower bound 71%), yet short of 100% so a stage's own randomness cannot hold training back.
    promote_at: float = PROMOTE_AT

    def __post_init__(self) -> None:
        if self.curriculum is not None:  # JSON and checkpoints give a list back
            object.__setattr__(self, "curriculum", tuple(self.curriculum))

    def check(self) -> TrainSettings:
        if self.profile not in PROFILES:
            raise ValueError(f"unknown profile {self.profile!r}; use one of {', '.join(PROFILES)}")
        for name in ("episodes", "batch_games", "eval_games", "eval_batch"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.eval_every is not None and int(self.eval_every) < 1:
            raise ValueError(f"eval_every must be at least 1, got {self.eval_every}")
        if not 0 <= int(self.eval_start) <= int(self.episodes):
            raise ValueError(f"eval_start must be in 0..episodes ({self.episodes}), got {self.eval_start}")
        check_task(self.task)
        if self.curriculum is not None:
            if not self.curriculum:
                raise ValueError("the curriculum needs at least one opponent")
            if self.opponent_learns:
                raise ValueError("a curriculum is a list of fixed teams; it cannot train against a learning opponent")
            unknown = [name for name in self.curriculum if name not in registry.names()]
            if unknown:
                raise ValueError(f"unknown agent(s) in the curriculum: {', '.join(map(repr, unknown))}; known "
                                 f"agents: {', '.join(registry.names())}")  # fmt: skip
        if not float(self.promote_at) >= 0:
            raise ValueError(f"promote_at must be a win rate of at least 0 (above 1: never promote), got "
                             f"{self.promote_at}")  # fmt: skip
        return self

    def evaluation_points(self) -> list[int]:
        """Episode counts at which the greedy agent is evaluated (and a checkpoint is taken)."""
        every = int(self.eval_every) if self.eval_every is not None else max(self.batch_games, self.episodes // 20)
        points = set(range(self.eval_start, self.episodes + 1, every)) | {self.episodes}
        return sorted(p for p in points if p > 0 or self.eval_start == 0)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class TrainResult:
    learner: Learner
    curve: pd.DataFrame  # one row per evaluation
    episodes: pd.DataFrame  # one row per training episode
    path: Path | None
    steps: int  # team steps played in this call
    seconds: float
    rival: Learner | None = None  # the other team's learner in head-to-head training


def build_learner(agent: str, profile: str, seed: int, device: str, overrides: dict) -> Learner:
    built_by = registry.factory(agent)
    if isinstance(built_by, type) and not issubclass(built_by, Learner):
        raise ValueError(f"agent {agent!r} does not learn (it is a {built_by.__name__}); pick a learner")
    with watched("build", agent):
        learner = registry.make(agent, profile=profile, seed=seed, device=device, **overrides)
    if not isinstance(learner, Learner):
        raise ValueError(f"agent {agent!r} does not learn (it is a {type(learner).__name__}); pick a learner")
    return learner


def _config_json(learner: Learner) -> dict:
    config = getattr(learner, "config", None)
    return json.loads(json.dumps(dataclasses.asdict(config), default=str)) if config is not None else {}


def learner_for(settings: TrainSettings, device: str = "cpu") -> Learner:
    """The run's learner; one whose config has `total_episodes` (exploration schedules) is told the run length,
    and every one the task's reward rule."""
    learner = build_learner(settings.agent, settings.profile, settings.seed, device, settings.overrides)
    fields = {f.name for f in dataclasses.fields(learner.config)} if learner.config is not None else set()
    if "total_episodes" in fields and "total_episodes" not in settings.overrides:
        overrides = {**settings.overrides, "total_episodes": settings.episodes}
        learner = build_learner(settings.agent, settings.profile, settings.seed, device, overrides)
    learner.reward_rule(settings.task in OWN_OUTCOME)
    return learner


def load_learner(path: str | Path, device: str = "cpu") -> tuple[Learner, dict]:
    """The learner saved in checkpoint `path`, rebuilt from its settings, and the checkpoint's payload."""
    payload = load_checkpoint(Path(path))
    try:
        settings = TrainSettings(**payload["settings"]).check()
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: the stored settings are not valid ({e})") from e
    learner = learner_for(settings, str(resolve_device(device)))
    stored = payload["config"]["learner"] if settings.opponent_learns else payload["config"]
    stored = with_added_fields(stored, getattr(learner, "config", None))
    compare(Path(path), stored, _config_json(learner), f"the {settings.agent} config")
    try:
        learner.load_state_dict(payload["learner"])
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"{path}: the learner state does not load ({type(e).__name__}: {e})") from e
    learner.eval()
    return learner, payload


def checkpoint_agent(path: str, device: str = "cpu") -> Agent:
    """The greedy player of a saved learner (registry name `checkpoint`, e.g. `checkpoint:path=run/x.pt`)."""
    if Path(path).is_dir():  # a run folder or its checkpoints folder: the newest checkpoint in it
        found = list_checkpoints(Path(path) / "checkpoints") or list_checkpoints(Path(path))
        if not found:
            raise CheckpointError(f"{path}: no checkpoint in this folder")
        path = str(found[-1])
    learner, _ = load_learner(path, device)
    return learner.greedy_agent()


def ppo_best(device: str = "cpu") -> Agent:
    """The greedy player of the best cpu-scale PPO run of `make figure-ppo` (an addition; registry `ppo-best`),
    kept by magnet.report.ppo where `KEPT_AGENTS` says."""
    path = kept_path("ppo-best")
    if not path.is_file():
        raise CheckpointError(f"ppo-best: {path} is missing; `{KEPT_AGENTS['ppo-best'].make}` keeps the best run's "
                              "final checkpoint there")  # fmt: skip
    return checkpoint_agent(str(path), device)


# -- evaluation -----------------------------------------------------------------


def evaluation_games(eval_seed: int, games: int) -> list[GameSpec]:
    """The fixed evaluation list: game i on seeds (EVALUATION, 0, i), learners on 0/2 for even i, 1/3 for odd."""
    seeds = evaluation_seeds(eval_seed, games)
    return [GameSpec(i, s, "02" if i % 2 == 0 else "13", int(eval_seed)) for i, s in enumerate(seeds)]


def evaluate_agent(
    agent: Agent,
    opponent: Agent,
    games: int,
    eval_seed: int = EVALUATION_ROOT,
    batch: int = 64,
    task: str = "standard",
    act_timeout_s: float | None = None,
) -> dict:
    """Greedy games of `agent` (team A) against `opponent` on the fixed evaluation games of `task`: the
    tournament summary with Wilson intervals.

    A game lost to an agent's error is a bug here, not a result (it would count as a win for the other team):
    it raises, naming the game, the team and the error; so does a call past `act_timeout_s` (none by default)."""
    records = play_games(agent, opponent, evaluation_games(eval_seed, games), batch_size=batch, task=task,
                         act_timeout_s=act_timeout_s)  # fmt: skip
    failed = [r for r in records if r["error"] is not None]
    if failed:
        r = failed[0]
        raise RuntimeError(f"evaluation game {r['game']} (seed {r['game_seed']}): team {r['error_team']} failed: "
                           f"{r['error']} ({len(failed)} of {len(records)} games)")  # fmt: skip
    return summarize(records)


TABLES_MARK = "tables.json"  # written after a run's tables, naming the checkpoint they show
TIMING_COLUMNS = ["train_seconds", "eval_seconds"]  # a curve's wall-clock columns; the rest is reproducible


def _curve_row(episodes: int, summary: dict, seconds: float) -> dict:
    row: dict[str, Any] = {"episodes": int(episodes), "games": summary["games"]}
    for key, count in (("win", "wins"), ("tie", "ties"), ("loss", "losses")):
        row[count] = summary[count]
        row[f"{key}_rate"] = summary[f"{key}_rate"]
        row[f"{key}_lo"], row[f"{key}_hi"] = summary[f"{key}_ci"]
    row["mean_length"] = summary["mean_length"]
    for key in ("bombs_per_agent", "deaths_per_agent", "own_bomb_deaths", "opponent_kills"):  # passive, suicidal...
        row[key] = summary[key]
    hist = summary["action_hist"] or [None] * len(ACTION_NAMES)
    for name, share in zip(ACTION_NAMES, hist, strict=True):
        row[f"act_{name}"] = share
    row["both_alive"], row["both_alive_rate"] = summary["both_alive"], summary["both_alive_rate"]
    row["both_alive_lo"], row["both_alive_hi"] = summary["both_alive_ci"] or (None, None)
    row["train_seconds"] = round(float(seconds), 3)
    return row


# -- the run ------------------------------------------------------------------------


def train(
    agent: str,
    *,
    episodes: int,
    profile: str = "cpu",
    seed: int = 0,
    out: str | Path | None = None,
    batch_games: int = 16,
    eval_every: int | None = None,
    eval_games: int = 100,
    eval_seed: int = EVALUATION_ROOT,
    eval_batch: int = 64,
    eval_start: int = 0,
    opponent: str = "heuristic",
    overrides: dict | None = None,
    opponent_learns: bool = False,
    opponent_overrides: dict | None = None,
    eval_opponent: str | None = None,
    task: str = "standard",
    learn: bool = True,
    curriculum: tuple[str, ...] | list[str] | None = None,
    promote_at: float = PROMOTE_AT,
    device: str = "cpu",
    resume: bool = False,
    progress: bool = False,
    stop_after: int | None = None,
    command: str | None = None,
) -> TrainResult:
    """Train `agent` for `episodes` episodes (see the module docstring); `out` keeps manifest, curve and checkpoints.

    `resume` continues from the newest checkpoint in `out` (its settings must
    match); `stop_after` stops after the checkpoint at that episode count, as a
    kill would (for tests). `device` is auto, cpu or cuda. `curriculum` (fixed
    teams, in order) replaces `opponent`; see the module docstring.
    """
    settings = TrainSettings(
        agent=agent, episodes=int(episodes), profile=profile, seed=int(seed), batch_games=int(batch_games),
        eval_every=eval_every, eval_games=int(eval_games), eval_seed=int(eval_seed), eval_batch=int(eval_batch),
        eval_start=int(eval_start), opponent=opponent, overrides=dict(overrides or {}),
        opponent_learns=bool(opponent_learns), opponent_overrides=dict(opponent_overrides or {}),
        eval_opponent=eval_opponent, task=task, learn=bool(learn),
        curriculum=None if curriculum is None else tuple(curriculum), promote_at=float(promote_at),
    ).check()  # fmt: skip
    torch_device = resolve_device(device)
    deterministic_torch()
    learner = learner_for(settings, str(torch_device))
    rival = None  # the other team's learner in head-to-head training
    if settings.opponent_learns:
        rival = learner_for(rival_settings(settings), str(torch_device))
    stages = settings.curriculum or (opponent,)  # without a curriculum, one stage: the fixed team
    stage = 0  # the stage the next round trains against
    # agents keep per-slot state sized to one batch: one instance per name for training, one for stage evaluations
    train_opponents: dict[str, Agent] = {}
    stage_opponents: dict[str, Agent] = {}
    eval_name = settings.eval_opponent or ("heuristic" if rival is not None else stages[-1])
    eval_opponent = registry.make(eval_name)
    probe_opponent = registry.make(eval_name)  # its own instance: agents keep per-slot state sized to one batch
    probe_games = evaluation_games(settings.eval_seed, settings.eval_games)
    config = _config_json(learner)
    if rival is not None:
        config = {"learner": config, "opponent": _config_json(rival)}
    path = Path(out) if out is not None else None
    checkpoints = path / "checkpoints" if path is not None else None

    curve: list[dict] = []
    episode_records: list[dict] = []
    done_episodes = 0
    elapsed = 0.0
    if resume:
        if checkpoints is None:
            raise ValueError("resume needs the run's folder (out)")
        found = list_checkpoints(checkpoints)
        if not found:
            raise CheckpointError(f"{checkpoints}: no checkpoint to resume from")
        payload = load_checkpoint(found[-1])
        compare(found[-1], {k: v for k, v in payload["settings"].items() if k != "episodes"},
                {k: v for k, v in settings.to_json().items() if k != "episodes"}, "the run's settings")  # fmt: skip
        stored = payload["config"]
        if rival is None:
            stored = with_added_fields(stored, getattr(learner, "config", None))
        else:
            stored = {"learner": with_added_fields(stored["learner"], getattr(learner, "config", None)),
                      "opponent": with_added_fields(stored["opponent"], getattr(rival, "config", None))}  # fmt: skip
        compare(found[-1], stored, config, f"the {agent} config")
        if payload["episodes_done"] > settings.episodes:
            raise CheckpointError(
                f"{found[-1]}: the checkpoint is at episode {payload['episodes_done']}, past this run's "
                f"{settings.episodes} episodes"
            )
        try:
            learner.load_state_dict(payload["learner"])
            if rival is not None:
                rival.load_state_dict(payload["opponent_learner"])
        except Exception as e:  # noqa: BLE001 - a learner's state that does not fit is the file's fault
            raise CheckpointError(f"{found[-1]}: the learner state does not load ({type(e).__name__}: {e})") from e
        done_episodes = int(payload["episodes_done"])
        curve = list(payload["curve"])
        episode_records = list(payload["episode_records"])
        elapsed = float(payload.get("elapsed", 0.0))
        stage = int(payload.get("curriculum_stage", 0))
    elif path is not None and list_checkpoints(checkpoints):
        raise CheckpointError(f"{path}: this run folder already has checkpoints; pass resume to continue it")

    if path is not None:
        path.mkdir(parents=True, exist_ok=True)
        manifest = {
            "kind": "training run", "command": command, "settings": settings.to_json(), "config": config,
            "device": str(torch_device), "seeds": training_seed_text(settings.seed, settings.eval_seed), **provenance(),
        }  # fmt: skip
        atomic_write_json(path / "manifest.json", manifest)
        if resume:  # a kill between a checkpoint and its tables left them one point behind: the checkpoint is right
            _write_tables(path, done_episodes, curve, episode_records, learner)

    B = settings.batch_games
    env = BatchedPommerman(B, auto_reset=False)
    behaviour_cache: dict[str, Agent] = {}
    points = settings.evaluation_points()
    own_milestones = [*learner.milestones(), *(rival.milestones() if rival is not None else [])]
    milestones = sorted(set(points) | {int(m) for m in own_milestones if 0 < int(m) <= settings.episodes})
    bar = _progress_bar(settings.episodes, done_episodes, progress, agent)
    last_win = curve[-1]["win_rate"] if curve else None
    started = time.perf_counter()
    steps_total = 0

    def evaluate_now(at: int) -> None:
        nonlocal last_win, stage
        learner.eval()
        begun = time.perf_counter()
        greedy = learner.greedy_agent()
        summary = evaluate_agent(greedy, eval_opponent, settings.eval_games, settings.eval_seed,
                                 settings.eval_batch, settings.task)  # fmt: skip
        row = _curve_row(at, summary, elapsed + time.perf_counter() - started)
        if settings.curriculum is not None:  # the same games against the current stage decide promotion
            name = stages[stage]
            if name != eval_name:
                against = _named(stage_opponents, name)
                summary_stage = evaluate_agent(greedy, against, settings.eval_games, settings.eval_seed,
                                               settings.eval_batch, settings.task)  # fmt: skip
            else:
                summary_stage = summary
            promoted = stage + 1 < len(stages) and summary_stage["win_rate"] > settings.promote_at
            lo, hi = summary_stage["win_ci"]
            row |= {"stage": stage, "stage_opponent": name, "stage_win_rate": summary_stage["win_rate"],
                    "stage_win_lo": lo, "stage_win_hi": hi, "promoted": promoted}  # fmt: skip
            stage += int(promoted)
        if rival is not None:  # head to head: the other team's greedy policy on the same games shows if it learned
            rival.eval()
            theirs = evaluate_agent(rival.greedy_agent(), eval_opponent, settings.eval_games, settings.eval_seed,
                                    settings.eval_batch, settings.task)  # fmt: skip
            rival.train()
            lo, hi = theirs["win_ci"]
            row |= {"rival_wins": theirs["wins"], "rival_games": theirs["games"],
                    "rival_win_rate": theirs["win_rate"], "rival_win_lo": lo, "rival_win_hi": hi}  # fmt: skip
        learner.train()
        curve.append(row | {"eval_seconds": round(time.perf_counter() - begun, 3)})
        last_win = summary["win_rate"]

    def probe(at: int) -> None:
        learner.probe(at, probe_opponent, probe_games, settings.eval_batch, play_games)

    def checkpoint(at: int) -> None:
        payload = {
            "settings": settings.to_json(), "config": config, "episodes_done": at, "learner": learner.state_dict(),
            "curve": curve, "episode_records": episode_records, "elapsed": elapsed + time.perf_counter() - started,
            "curriculum_stage": stage, "provenance": provenance(),
        }  # fmt: skip
        if rival is not None:
            payload["opponent_learner"] = rival.state_dict()
        save_checkpoint(checkpoints, at, payload)
        _write_tables(path, at, curve, episode_records, learner)

    try:
        learner.train()
        if rival is not None:
            rival.train()
        if done_episodes == 0 and not curve:
            probe(0)
            if points[0] == 0:
                evaluate_now(0)
        while done_episodes < settings.episodes:
            n = min(B, next(m for m in milestones if m > done_episodes) - done_episodes)
            seeds = training_seeds(settings.seed, range(done_episodes, done_episodes + n))
            against = stages[stage]
            opponent_agent = rival if rival is not None else _named(train_opponents, against)
            teams = round_teams((learner, opponent_agent), done_episodes, n, behaviour_cache)
            rnd = TrainingRound(env, teams, settings.task, settings.learn)

            def on_step(k: int) -> None:
                nonlocal steps_total
                steps_total += k

            records, _ = rnd.play(done_episodes, n, seeds, on_step)
            episode_records.extend(r | {"opponent": against} for r in records)
            done_episodes += n
            bar.update(n)
            if done_episodes in points:
                evaluate_now(done_episodes)
            probe(done_episodes)
            rate = steps_total / max(time.perf_counter() - started, 1e-9)
            bar.set_postfix_str(f"{rate:,.0f} steps/s, eval win {_fmt(last_win)}", refresh=False)
            if checkpoints is not None and done_episodes in points:
                checkpoint(done_episodes)
            if stop_after is not None and done_episodes >= stop_after:
                break
    finally:
        bar.close()
    seconds = time.perf_counter() - started
    return TrainResult(learner, pd.DataFrame(curve), pd.DataFrame(episode_records), path, steps_total, seconds, rival)


def _named(cache: dict[str, Agent], name: str) -> Agent:
    """The registry agent `name`, made on first use and kept in `cache`."""
    if name not in cache:
        cache[name] = registry.make(name)
    return cache[name]


def rival_settings(settings: TrainSettings) -> TrainSettings:
    """The other team's learner: its own agent and config, and its own seed drawn from the run's."""
    return dataclasses.replace(
        settings, agent=settings.opponent, overrides=settings.opponent_overrides, seed=rival_seed(settings.seed)
    )


def _fmt(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}%"


def _write_tables(path: Path | None, at: int, curve: list[dict], episodes: list[dict], learner: Learner) -> None:
    """curve.parquet / curve.csv, episodes.parquet and the learner's own curves, each written atomically, then
    TABLES_MARK saying which checkpoint they show: a kill among these writes leaves the mark one point behind."""
    if path is None:
        return
    frame = pd.DataFrame(curve)
    atomic_write_bytes(path / "curve.parquet", frame.to_parquet(index=False))
    atomic_write_bytes(path / "curve.csv", frame.to_csv(index=False).encode())
    atomic_write_bytes(path / "episodes.parquet", pd.DataFrame(episodes).to_parquet(index=False))
    curves = learner.curves()
    for name, rows in curves.items():
        atomic_write_bytes(path / f"curve_{name}.parquet", pd.DataFrame(rows).to_parquet(index=False))
    atomic_write_json(path / TABLES_MARK, {"episodes_done": at})


def tables_episodes(path: Path) -> int | None:
    """The episode of the checkpoint a run folder's tables show (None: never written, or unreadable)."""
    try:
        return int(json.loads((path / TABLES_MARK).read_text())["episodes_done"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _progress_bar(total: int, initial: int, enabled: bool, desc: str):
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, unit="episode", desc=desc, disable=not enabled, smoothing=0.05,
        mininterval=0.5, dynamic_ncols=True, file=sys.stderr,
    )  # fmt: skip
