"""What a training run is: one dataclass, the only definition of a run's settings.

`train(settings)` takes it, `magnet-bench train`'s flags are made from its
fields (`add_arguments`, `from_arguments`), a suite's training unit is one
(suites write only what differs), and the run's manifest and checkpoints store
it. With the same settings a run gives the same weights, curve and records.
Episode counts are named by stage: `episodes` are the decision stage's (every
episode of a learner without a graph stage), `graph_episodes` MAGnet's graph
pre-training (stage 1) before them (docs/training.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
from dataclasses import dataclass, field
from typing import Any

from .seeding import EVALUATION_ROOT
from .tasks import OWN_OUTCOME, TASKS, check_task, stage_parts

PROFILES = ("paper", "cpu")
CURRICULUM = ("static", "mover", "random", "heuristic")  # the default curriculum: stand, move, bomb, play
# Promotion above 80% wins against the stage: four games in five, well clear of chance even on 100 evaluation
# games (Wilson lower bound 71%), yet short of 100% so a stage's own randomness cannot hold training back.
PROMOTE_AT = 0.8
ADDED_LATER = {"eval_also": (), "pool": None, "pool_snapshots": 8}  # settings newer than stored runs: their defaults


def _option(default: Any = dataclasses.MISSING, help: str = "", **cli: Any) -> Any:
    """A field with its command-line help (and how the flag reads it, where not plain `--name VALUE`)."""
    kwargs = {"default_factory": dict} if default == {} else {"default": default}
    if default is dataclasses.MISSING:
        kwargs = {}
    return field(**kwargs, metadata={"help": help, **cli})


def _key_values(pairs: list[str]) -> dict:
    """KEY=VALUE (repeatable) -> {key: JSON value or raw text}."""
    out = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"takes key=value, got {pair!r}")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def _names(text: str) -> tuple[str, ...]:
    """Comma-separated team specs. A piece `key=value` with no `name:` in it is one more config item of the spec
    before it, since no agent's name holds `=`: `checkpoint:path=a.pt,device=cpu,heuristic` is two teams."""
    teams: list[str] = []
    for piece in text.split(","):
        if teams and "=" in piece and ":" not in piece:
            teams[-1] = f"{teams[-1]},{piece}"
        else:
            teams.append(piece)
    return tuple(teams)


SELF = "self"  # the pool entry that stands for the learner's own past greedy players (magnet.harness.pool)


def check_teams(teams: list[str] | tuple[str, ...], where: str, also: str = "") -> None:
    """Refuse the team specs of a list (`where` names it) whose agent is not registered or whose config items
    are malformed; `also` is a name the list may hold besides team specs."""
    from .. import agents as registry

    known = registry.names()
    unknown = [team for team in teams if team != also and (not team or team.partition(":")[0] not in known)]
    if unknown:
        raise ValueError(f"unknown agent(s) in {where}: {', '.join(map(repr, unknown))}; known agents: "
                         f"{', '.join(known)}{f', and {also}' if also else ''}")  # fmt: skip
    for team in teams:
        if team != also:
            registry.parse_team(team)


@dataclass(frozen=True)
class TrainSettings:
    """One training run: the learner, its budget by stage, its opponents, its evaluation and its seeds."""

    agent: str = _option(help="a registered learner (see `magnet-bench agents`)", positional=True)
    episodes: int = _option(help="decision-stage training episodes (for a learner without a graph stage: all)")
    graph_episodes: int | None = _option(
        None, "graph pre-training (stage 1) episodes before the decision stage, MAGnet's only (default: the "
        "learner's profile; 0 for every other learner)"
    )  # fmt: skip
    profile: str = _option("cpu", "hyper-parameter profile", choices=PROFILES)
    seed: int = _option(0, "root seed of the run")
    batch_games: int = _option(16, "games played side by side")
    eval_every: int | None = _option(None, "episodes between evaluations (default: all episodes / 20, at least one "
                                     "round)")  # fmt: skip
    eval_games: int = _option(100, "greedy games per evaluation")
    eval_seed: int = _option(EVALUATION_ROOT, "root of the fixed evaluation seeds")
    eval_batch: int = _option(64, "evaluation games per batch")
    eval_start: int | None = _option(None, "first evaluation, in episodes (default: the start of the decision stage)")
    opponent: str = _option("heuristic", "the fixed team, or the other learner with --opponent-learns")
    overrides: dict = _option({}, "override a config value of the learner", flag="--set", parse=_key_values)
    opponent_learns: bool = _option(False, "the opponent is a learner training at the same time (head to head)")
    opponent_overrides: dict = _option({}, "override a config value of the learning opponent", flag="--opponent-set",
                                       parse=_key_values)  # fmt: skip
    eval_opponent: str | None = _option(None, "the evaluation curve's team (default: the fixed team, or the "
                                        "curriculum's last; the heuristic team head to head)")  # fmt: skip
    eval_also: tuple[str, ...] = _option(
        (), "more teams every evaluation point plays the same games against, in the curve's vs_TEAM_ columns (e.g. "
        "filtered:agent=heuristic, the filtered levels' best)", parse=_names, metavar="A,B,...",
    )  # fmt: skip
    task: str = _option("standard", "how games start (escape: all four agents on a fresh bomb, a learning check)",
                        choices=TASKS)  # fmt: skip
    learn: bool = _option(True, "the negative control: play the same run, never update", flag="--no-learning")
    curriculum: tuple[str, ...] | None = _option(
        None, f"fixed teams in order, replacing --opponent; the next from the round after an evaluation won above "
        f"--promote-at against the current one; TEAM@TASK also sets how its games start (e.g. static@fight) "
        f"(bare flag: {','.join(CURRICULUM)})", const=CURRICULUM,
        parse=_names, metavar="A,B,...",
    )  # fmt: skip
    promote_at: float = _option(PROMOTE_AT, "the curriculum's promotion threshold, a win rate", metavar="RATE")
    pool: tuple[str, ...] | None = _option(
        None, "opponents drawn per round, replacing --opponent in training (which still names the curve's team): "
        "fixed teams, and self for one of the learner's own past greedy players (an entry twice is drawn twice as "
        "often)", parse=_names, metavar="A,B,...",
    )  # fmt: skip
    pool_snapshots: int = _option(8, "the newest past greedy players `self` draws from (a snapshot at the start and "
                                  "at each evaluation point)")  # fmt: skip

    def __post_init__(self) -> None:
        for name in ("curriculum", "eval_also", "pool"):  # JSON and checkpoints give a list back
            if getattr(self, name) is not None:
                object.__setattr__(self, name, tuple(getattr(self, name)))

    @property
    def stage1(self) -> int:
        """Graph pre-training episodes (0 until `resolved` has read the learner's profile)."""
        return int(self.graph_episodes or 0)

    @property
    def total_episodes(self) -> int:
        """Every episode the run plays: graph pre-training, then the decision stage."""
        return self.stage1 + int(self.episodes)

    @property
    def first_evaluation(self) -> int:
        return self.stage1 if self.eval_start is None else int(self.eval_start)

    @property
    def evaluation_team(self) -> str:
        """The evaluation curve's team: `eval_opponent`, else the heuristic head to head, else the fixed team (the
        curriculum's last)."""
        if self.eval_opponent:
            return self.eval_opponent
        return "heuristic" if self.opponent_learns else stage_parts((self.curriculum or (self.opponent,))[-1],
                                                                    self.task)[0]  # fmt: skip

    def check(self) -> TrainSettings:
        if self.profile not in PROFILES:
            raise ValueError(f"unknown profile {self.profile!r}; use one of {', '.join(PROFILES)}")
        for name in ("batch_games", "eval_games", "eval_batch"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("episodes", "graph_episodes"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be at least 0, got {getattr(self, name)}")
        if self.total_episodes < 1:
            raise ValueError(f"a run needs at least one episode, got {self.episodes} (and {self.stage1} graph)")
        if self.eval_every is not None and int(self.eval_every) < 1:
            raise ValueError(f"eval_every must be at least 1, got {self.eval_every}")
        if not 0 <= self.first_evaluation <= self.total_episodes:
            raise ValueError(f"eval_start must be in 0..{self.total_episodes} (all episodes), got {self.eval_start}")
        check_task(self.task)
        if self.curriculum is not None:
            if not self.curriculum:
                raise ValueError("the curriculum needs at least one opponent")
            if self.opponent_learns:
                raise ValueError("a curriculum is a list of fixed teams; it cannot train against a learning opponent")
            stages = [stage_parts(name, self.task) for name in self.curriculum]  # unknown tasks raise here
            check_teams([team for team, _ in stages], "the curriculum")
            for team, task in stages:
                if (task in OWN_OUTCOME) != (self.task in OWN_OUTCOME):
                    raise ValueError(f"the curriculum's stage {team}@{task}: a learner's reward rule is set once per "
                                     "run, so the escape task cannot share a curriculum with other tasks")  # fmt: skip
        check_teams(self.eval_also, "eval_also")
        if len({column_slug(team) for team in self.eval_also}) < len(self.eval_also):
            raise ValueError(f"eval_also names a team twice: {', '.join(self.eval_also)}")
        self._check_pool()
        if not float(self.promote_at) >= 0:
            raise ValueError(f"promote_at must be a win rate of at least 0 (above 1: never promote), got "
                             f"{self.promote_at}")  # fmt: skip
        return self

    def _check_pool(self) -> None:
        if self.pool is None:
            return
        if not self.pool:
            raise ValueError("the pool needs at least one opponent")
        if self.curriculum is not None or self.opponent_learns:
            raise ValueError("a pool replaces the training opponent: it cannot go with a curriculum or a learning "
                             "opponent")  # fmt: skip
        check_teams(self.pool, "the pool", also=SELF)
        if isinstance(self.pool_snapshots, bool) or int(self.pool_snapshots) < 1:
            raise ValueError(f"pool_snapshots must be at least 1, got {self.pool_snapshots}")

    def evaluation_points(self) -> list[int]:
        """Episode counts (of all episodes) at which the greedy agent is evaluated and a checkpoint is taken."""
        total, start = self.total_episodes, self.first_evaluation
        every = int(self.eval_every) if self.eval_every is not None else max(self.batch_games, total // 20)
        points = set(range(start, total + 1, every)) | {total}
        return sorted(p for p in points if p > 0 or start == 0)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def identity(self) -> dict:
        """The settings that name a run (its folder's digest): `to_json` without the settings added later while
        they are at their defaults, so a run stored before they existed keeps its name."""
        stored = self.to_json()
        return {k: v for k, v in stored.items() if not (k in ADDED_LATER and v == ADDED_LATER[k])}

    @classmethod
    def from_json(cls, data: dict) -> TrainSettings:
        """Settings stored by a run (its manifest or a checkpoint); unknown keys are an error naming them."""
        if "graph_episodes" not in data:  # stored before the stages had names: episodes counted both
            data = _named_stages(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown run setting(s) {', '.join(unknown)}")
        return cls(**data)


def column_slug(team: str) -> str:
    """A team spec as a curve column's prefix: `vs_` and its words joined by `_` (filtered:agent=heuristic ->
    vs_filtered_agent_heuristic)."""
    return "vs_" + "_".join(re.findall(r"[A-Za-z0-9.]+", team)).replace(".", "p")


def _named_stages(data: dict) -> dict:
    """Settings stored when `episodes` counted every episode and MAGnet's stage 1 was a config override."""
    overrides = dict(data.get("overrides") or {})
    rival = {k: v for k, v in (data.get("opponent_overrides") or {}).items() if k != "stage1_episodes"}
    graph = overrides.pop("stage1_episodes", None)
    stage1, start = int(graph or 0), data.get("eval_start")
    return {
        **data,
        "overrides": overrides,
        "opponent_overrides": rival,
        "graph_episodes": graph,
        "episodes": int(data["episodes"]) - stage1,
        "eval_start": None if start == stage1 else start,
    }


# -- the command line, made from the fields ---------------------------------------------------------


def _flag(f: dataclasses.Field) -> str:
    return f.metadata.get("flag", "--" + f.name.replace("_", "-"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One option per field of `TrainSettings`, with its help and default (`magnet-bench train`)."""
    for f in dataclasses.fields(TrainSettings):
        meta, default = f.metadata, f.default
        help_text = meta["help"]
        if meta.get("positional"):
            parser.add_argument(f.name, help=help_text)
            continue
        kwargs: dict[str, Any] = {"dest": f.name}
        if f.type == "bool":
            kwargs["action"] = "store_false" if default else "store_true"
        elif "parse" in meta and f.default_factory is dict:
            kwargs.update(action="append", default=[], metavar="KEY=VALUE")
        else:
            kwargs["type"] = meta.get("parse") or _value_type(f.type)
            if "const" in meta:
                kwargs.update(nargs="?", const=meta["const"])
            if "choices" in meta:
                kwargs["choices"] = meta["choices"]
            if "metavar" in meta:
                kwargs["metavar"] = meta["metavar"]
            if default is dataclasses.MISSING:
                kwargs["required"] = True
            else:
                kwargs["default"] = default
                if default not in (None, ()):
                    help_text += f" (default {default:g})" if isinstance(default, float) else f" (default {default})"
        parser.add_argument(_flag(f), help=help_text, **kwargs)


def _value_type(annotation: str):
    return int if annotation.startswith("int") else float if annotation.startswith("float") else str


def from_arguments(args: argparse.Namespace) -> TrainSettings:
    """The settings the parsed flags of `add_arguments` give; a malformed KEY=VALUE is a ValueError naming it."""
    values = {}
    for f in dataclasses.fields(TrainSettings):
        value = getattr(args, f.name)
        if f.default_factory is dict:
            try:
                value = f.metadata["parse"](value)
            except ValueError as e:
                raise ValueError(f"{_flag(f)} {e}") from None
        values[f.name] = value
    return TrainSettings(**values)
