"""A run's evaluations: its greedy agent on the fixed evaluation games, one curve row per evaluation point.

The games are the same for every agent and checkpoint (common random numbers,
docs/PROTOCOL.md#evaluation): game i on seeds (EVALUATION, 0, i), the learners
on seats 0/2 for even i and 1/3 for odd i. The curve stores win / tie / loss %
with Wilson 95% intervals. A curriculum also plays those games against the
current stage's team and promotes above `promote_at`; head to head, the other
team's greedy policy plays them too, in the `rival_*` columns.
"""

from __future__ import annotations

import time
from typing import Any

from .. import agents as registry
from ..agents import Agent, Learner
from ..pommerman.constants import ACTION_NAMES
from ..stats import summarize
from .play import GameSpec, play_games
from .seeding import EVALUATION_ROOT, evaluation_seeds
from .settings import TrainSettings, column_slug
from .tasks import stage_parts

TIMING_COLUMNS = ["train_seconds", "eval_seconds"]  # a curve's wall-clock columns; the rest is reproducible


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


def curve_row(episodes: int, summary: dict, seconds: float) -> dict:
    """One evaluation as the curve stores it: counts, rates and intervals, how the agent played, the time so far."""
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


# per team of eval_also, after its prefix
ALSO_COLUMNS = ("wins", "games", "win_rate", "win_lo", "win_hi", "tie_rate", "loss_rate", "bombs_per_agent",
                "own_bomb_deaths", "opponent_kills")  # fmt: skip


def also_columns(team: str, summary: dict) -> dict:
    """The curve columns of the same games against one more team (`eval_also`): `vs_<team>_win_rate`, ..."""
    row = curve_row(0, summary, 0.0)
    return {f"{column_slug(team)}_{key}": row[key] for key in ALSO_COLUMNS}


def named(cache: dict[str, Agent], name: str) -> Agent:
    """The team spec `name`'s agent, made on first use and kept in `cache` (agents keep per-slot state sized to
    one batch: one instance per use)."""
    if name not in cache:
        cache[name] = registry.build(name)
    return cache[name]


class Curriculum:
    """Which fixed team training plays: the stages in order, the next after an evaluation won above `promote_at`."""

    def __init__(self, settings: TrainSettings, stage: int = 0) -> None:
        # without a curriculum, one stage; a stage "TEAM@TASK" also names how its games start
        self.stages = tuple(stage_parts(name, settings.task) for name in settings.curriculum or (settings.opponent,))
        self.staged = settings.curriculum is not None
        self.promote_at = float(settings.promote_at)
        self.stage = stage

    @property
    def current(self) -> str:
        """The current stage's team."""
        return self.stages[self.stage][0]

    @property
    def current_task(self) -> str:
        return self.stages[self.stage][1]

    def judge(self, summary: dict) -> dict:
        """The curve columns of this evaluation against the current stage; promotes past a win rate above the bar."""
        promoted = self.stage + 1 < len(self.stages) and summary["win_rate"] > self.promote_at
        lo, hi = summary["win_ci"]
        row = {"stage": self.stage, "stage_opponent": self.current, "stage_task": self.current_task,
               "stage_win_rate": summary["win_rate"],
               "stage_win_lo": lo, "stage_win_hi": hi, "promoted": promoted}  # fmt: skip
        self.stage += int(promoted)
        return row


class Evaluator:
    """A run's evaluation points: the greedy agent's curve row, the curriculum's stage games, the rival's games."""

    def __init__(self, settings: TrainSettings, curriculum: Curriculum, rival: Learner | None) -> None:
        self.settings, self.curriculum, self.rival = settings, curriculum, rival
        self.against = settings.evaluation_team
        self.opponent = registry.build(self.against)
        self.also = {team: registry.build(team) for team in settings.eval_also}
        self.stage_opponents: dict[str, Agent] = {}

    def _summary(self, agent: Agent, opponent: Agent, task: str | None = None) -> dict:
        s = self.settings
        return evaluate_agent(agent, opponent, s.eval_games, s.eval_seed, s.eval_batch, task or s.task)

    def row(self, learner: Learner, at: int, seconds: float) -> dict:
        """Evaluate `learner` greedily at episode `at` (`seconds` of training so far); the curve row."""
        learner.eval()
        begun = time.perf_counter()
        greedy = learner.greedy_agent()
        summary = self._summary(greedy, self.opponent)
        row = curve_row(at, summary, seconds)
        s = self.settings
        row |= learner.evaluation_columns(self.opponent, evaluation_games(s.eval_seed, s.eval_games), s.eval_batch,
                                          play_games, s.task)  # fmt: skip
        for team, opponent in self.also.items():  # the same games against each further team
            row |= also_columns(team, self._summary(greedy, opponent))
        if self.curriculum.staged:  # the same games against the current stage decide promotion
            name, task = self.curriculum.current, self.curriculum.current_task
            same = (name, task) == (self.against, self.settings.task)
            stage_games = summary if same else self._summary(greedy, named(self.stage_opponents, name), task)
            row |= self.curriculum.judge(stage_games)
        if self.rival is not None:  # head to head: the other team's greedy policy on the same games shows if it learned
            self.rival.eval()
            theirs = self._summary(self.rival.greedy_agent(), self.opponent)
            self.rival.train()
            lo, hi = theirs["win_ci"]
            row |= {"rival_wins": theirs["wins"], "rival_games": theirs["games"],
                    "rival_win_rate": theirs["win_rate"], "rival_win_lo": lo, "rival_win_hi": hi}  # fmt: skip
        learner.train()
        return row | {"eval_seconds": round(time.perf_counter() - begun, 3)}
