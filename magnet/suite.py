"""Suites: one small TOML file per experiment of the paper, run as independent units at a chosen scale.

A suite names the learners to train (and their opponents and config), fixed
match-ups to play (the "Default" line), the budgets per scale (`smoke`,
`cpu`, `paper`), the number of independent runs and the evaluation protocol,
and what it produces. Running it (`magnet.runner.run_suite`) means running its
units: one training run per (agent, seed), one tournament per fixed match-up, and for Fig. 4 one recorded
game per team it draws (played once that team's run has trained). A unit whose outputs are
complete on disk is skipped, so an interrupted suite continues where it
stopped; a unit that was cut short resumes from its last checkpoint. Training
runs live in results/<scale>/runs/, named by their settings, so suites that
train the same run share it.

Everything in the file is checked before anything runs: an unknown key, an
unknown agent or an impossible budget is an error naming the file, the line
and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .products import PRODUCTS

if TYPE_CHECKING:
    from .harness.settings import TrainSettings

SCALES = ("smoke", "cpu", "paper")
SUITES_DIR = Path(__file__).resolve().parent.parent / "suites"
RESULTS_DIR = Path("results")

_KEYS = {
    "suite": {"name", "title", "description", "produces", "seed", "gated"},
    "train": {
        *("agents", "opponent", "config", "label", "opponent_learns", "opponent_config", "budget", "scale_config"),
        *("task", "controls", "eval_also", "pool", "pool_snapshots"),
    },
    "tournament": {"label", "team_a", "team_b", "task"},
    "scale": {
        "profile",
        "episodes",
        "graph_episodes",
        "seeds",
        "eval_games",
        "eval_every",
        "batch_games",
        "eval_batch",
        "checkpoint_episodes",
        "block_episodes",
        "vis_steps",
        "vis_top",
    },
}
_TOP = {"suite", "train", "tournament", "scale"}
_TRAINING_KEYS = ("episodes", "seeds", "eval_every", "batch_games")  # needed only by suites that train


class SuiteError(ValueError):
    """A suite file that cannot be run as written."""


@dataclass(frozen=True)
class Budget:
    """One scale's budgets: training episodes (stage 2 for MAGnet), stage-1 graph episodes, runs, evaluation."""

    profile: str
    episodes: int
    graph_episodes: int
    seeds: int
    eval_games: int
    eval_every: int
    batch_games: int
    eval_batch: int = 64
    checkpoint_episodes: tuple[int, ...] = ()  # extra curve points reported in tables (e.g. 50,000)
    block_episodes: int = 500  # head-to-head win % is counted over blocks of training episodes (Fig. 3a)
    vis_steps: tuple[int, ...] = (8, 41)  # steps of the game whose graphs Fig. 4 draws (the authors' steps)
    vis_top: int = 8  # edges drawn per agent
    note: str = ""  # the groups' config overrides at this scale, for captions (set by `Suite.budget_with_note`)


@dataclass(frozen=True)
class TrainGroup:
    agents: tuple[str, ...]
    opponent: str = "heuristic"
    config: dict = field(default_factory=dict)
    label: str = ""
    opponent_learns: bool = False  # head-to-head: the opponent trains at the same time
    opponent_config: dict = field(default_factory=dict)
    budgets: dict = field(default_factory=dict)  # scale -> Budget of this group where it differs from the suite's
    # scale -> config overrides at that scale only, over `config` (and over `opponent_config` when the opponent
    # learns): a warm-up of 10,000 steps is right for 500,000 episodes and leaves 40 without a single update
    scale_config: dict = field(default_factory=dict)
    task: str = "standard"  # how its games start (magnet.harness.tasks)
    controls: bool = False  # also train each run's negative control: the same run with no update at all
    eval_also: tuple[str, ...] = ()  # more teams every evaluation point plays the same games against
    # opponents drawn per round instead of `opponent` (docs/PROTOCOL.md#opponent-pool)
    pool: tuple[str, ...] | None = None
    pool_snapshots: int = 8

    @property
    def filtered(self) -> bool:
        """The learners play through the action filter (a departure from the paper, docs/PROTOCOL.md#ppo)."""
        return bool(self.config.get("action_filter", False))

    def learner(self, agent: str) -> str:
        """How the ladder and its gate name `agent` of this group: with " + filter" where it plays filtered."""
        return f"{agent} + filter" if self.filtered else agent

    def overrides(self, scale: str) -> tuple[dict, dict]:
        """The learner's and the learning opponent's config overrides at `scale`."""
        at_scale = self.scale_config.get(scale, {})
        return {**self.config, **at_scale}, {**self.opponent_config, **(at_scale if self.opponent_learns else {})}


@dataclass(frozen=True)
class Match:
    label: str
    team_a: str
    team_b: str
    task: str = "standard"


@dataclass(frozen=True)
class Suite:
    path: Path
    name: str
    title: str
    description: str
    produces: tuple[str, ...]
    seed: int
    train: tuple[TrainGroup, ...]
    tournaments: tuple[Match, ...]
    scales: dict[str, Budget]
    gated: bool = False  # a group's learners train only where they passed every earlier group (the ladder)

    def budget(self, scale: str) -> Budget:
        if scale not in self.scales:
            raise SuiteError(f"{self.path}: no [scale.{scale}] table; this suite has {', '.join(self.scales)}")
        return self.scales[scale]

    def budget_with_note(self, scale: str) -> Budget:
        """The scale's budget, its note naming every config override the groups make at this scale."""
        notes = [f"{', '.join(g.agents + ((g.opponent,) if g.opponent_learns else ()))}: "
                 + ", ".join(f"{k} = {v}" for k, v in g.scale_config[scale].items())
                 for g in self.train if g.scale_config.get(scale)]  # fmt: skip
        note = f" Config at this scale: {'; '.join(notes)}." if notes else ""
        return dataclasses.replace(self.budget(scale), note=note)

    def group_budget(self, group: TrainGroup, scale: str) -> Budget:
        return group.budgets.get(scale) or self.budget(scale)

    def agents(self) -> list[str]:
        return [a for group in self.train for a in group.agents]


def _line_of(text: str, key: str, table: str | None = None) -> int:
    """The 1-based line where `key` is set (inside `table` when given); 0 if not found."""
    lines = text.splitlines()
    start = 0
    if table is not None:
        header = re.compile(rf"^\s*\[\[?\s*{re.escape(table)}\s*\]?\]")
        for i, line in enumerate(lines):
            if header.match(line):
                start = i
                break
    pattern = re.compile(rf"^\s*{re.escape(key)}\s*=|^\s*\[\[?\s*([\w-]+\.)?{re.escape(key)}[\s.\]]")
    for i in range(start, len(lines)):
        if pattern.match(lines[i]):
            return i + 1
    return 0


@dataclass(frozen=True)
class _SuiteFile:
    """A suite file being checked: every error names the file and, where the key is found, its line."""

    path: Path
    text: str

    def fail(self, key: str, message: str, table: str | None = None) -> SuiteError:
        line = _line_of(self.text, key, table)
        return SuiteError(f"{self.path}:{line}: {message}" if line else f"{self.path}: {message}")

    def check_keys(self, table: dict, kind: str, where: str) -> None:
        for key in table:
            if key not in _KEYS[kind]:
                known = ", ".join(sorted(_KEYS[kind]))
                raise self.fail(key, f"unknown key {key!r} in [{where}]; known: {known}", where)

    def check_task(self, table: dict, where: str) -> str:
        from .harness.tasks import TASKS

        task = table.get("task", "standard")
        if task not in TASKS:
            raise self.fail("task", f"unknown task {task!r}; known: {', '.join(TASKS)}", where)
        return task


def _read_suite_file(path: str | Path) -> tuple[_SuiteFile, dict]:
    """The file (a suite name is looked up under suites/) and its TOML, or the error a person can act on."""
    path = Path(path)
    if not path.suffix and not path.exists():
        path = SUITES_DIR / f"{path}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in SUITES_DIR.glob("*.toml")))
        raise SuiteError(f"{path}: no such suite file (suites: {known})")
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SuiteError(f"{path}: not valid TOML: {e}") from e
    except RecursionError:  # tomllib recurses into nested arrays and tables
        raise SuiteError(f"{path}: not valid TOML: nested too deeply") from None
    return _SuiteFile(path, text), data


def _suite_head(file: _SuiteFile, data: dict) -> dict:
    """The checked [suite] table (after the file's top-level keys): its name, products and seed."""
    for key in data:
        if key not in _TOP:
            raise file.fail(key, f"unknown table or key {key!r}; known: {', '.join(sorted(_TOP))}")
    head = data.get("suite")
    if not isinstance(head, dict) or "name" not in head:
        raise file.fail("suite", "the file needs a [suite] table with a name")
    file.check_keys(head, "suite", "suite")
    if not isinstance(head.get("produces", []), list):
        raise file.fail("produces", "produces must be a list of product names", "suite")
    if type(head.get("seed", 0)) is not int:
        raise file.fail("seed", f"seed must be a whole number, got {head['seed']!r}", "suite")
    for product in head.get("produces", ()):
        if product not in PRODUCTS:
            raise file.fail("produces", f"unknown product {product!r}; known: {', '.join(PRODUCTS)}", "suite")
    return head


def _train_group(file: _SuiteFile, group: dict, known_agents: set[str]) -> TrainGroup:
    """One [[train]] table, checked; its budgets are checked once the scales are known (`_group_budgets`)."""
    file.check_keys(group, "train", "train")
    names = group.get("agents")
    if not isinstance(names, list) or not names:
        raise file.fail("agents", "[[train]] needs a non-empty list of agents", "train")
    for name in [*names, group.get("opponent", "heuristic")]:
        if not isinstance(name, str) or name.split(":")[0] not in known_agents:
            raise file.fail(
                "agents" if name in names else "opponent",
                f"unknown agent {name!r}; known: {', '.join(sorted(known_agents))}", "train",
            )  # fmt: skip
    if not isinstance(group.get("config", {}), dict):
        raise file.fail("config", "config must be a table of overrides", "train")
    for key, example in (("budget", "budget.smoke = {seeds = 3}"), ("scale_config", "scale_config.cpu = {...}")):
        tables = group.get(key, {})
        if not isinstance(tables, dict) or not all(isinstance(t, dict) for t in tables.values()):
            raise file.fail(key, f"{key} must be a table of scale tables, e.g. {example}", "train")
    task = file.check_task(group, "train")
    also = group.get("eval_also", [])
    if not isinstance(also, list) or not all(isinstance(t, str) and t.split(":")[0] in known_agents for t in also):
        raise file.fail("eval_also", f"eval_also must be a list of known agents' team specs, got {also!r}", "train")
    from .harness.settings import SELF

    pool = group.get("pool")
    if pool is not None and (not isinstance(pool, list) or not all(
            isinstance(t, str) and (t == SELF or t.split(":")[0] in known_agents) for t in pool)):  # fmt: skip
        raise file.fail("pool", f"pool must be a list of known agents' team specs and self, got {pool!r}", "train")
    if type(group.get("pool_snapshots", 8)) is not int:
        raise file.fail("pool_snapshots", "pool_snapshots must be a whole number", "train")
    return TrainGroup(tuple(names), group.get("opponent", "heuristic"), dict(group.get("config", {})),
                      str(group.get("label", "")), bool(group.get("opponent_learns", False)),
                      dict(group.get("opponent_config", {})), dict(group.get("budget", {})),
                      dict(group.get("scale_config", {})), task, bool(group.get("controls", False)),
                      tuple(also), None if pool is None else tuple(pool),
                      int(group.get("pool_snapshots", 8)))  # fmt: skip


def _match(file: _SuiteFile, match: dict, known_agents: set[str]) -> Match:
    file.check_keys(match, "tournament", "tournament")
    for side in ("team_a", "team_b"):
        name = str(match.get(side, "")).split(":")[0]
        if name not in known_agents:
            raise file.fail(side, f"unknown agent {name!r} in [[tournament]] {side}", "tournament")
    return Match(str(match.get("label", f"{match['team_a']} vs {match['team_b']}")), match["team_a"],
                 match["team_b"], file.check_task(match, "tournament"))  # fmt: skip


def _budget(file: _SuiteFile, table: dict, where: str, training: bool) -> Budget:
    """One scale table (or a group's adjusted copy of one) as a Budget; a suite without [[train]] groups (only
    tournaments) needs no training keys, which are then 0 and unchecked."""
    file.check_keys(table, "scale", where)
    values = {"profile": "paper" if where.endswith("paper") else "cpu", "graph_episodes": 0, "eval_batch": 64,
              "block_episodes": 500, **table}  # fmt: skip
    for key in ("eval_games", *_TRAINING_KEYS) if training else ("eval_games",):
        if key not in values:
            why = " (the suite has [[train]] groups)" if key in _TRAINING_KEYS else ""
            raise file.fail(where.split(".")[-1], f"[{where}] needs {key}{why}", "scale")
    if not training:
        values = {**dict.fromkeys(_TRAINING_KEYS, 0), **values}
    if not isinstance(values["graph_episodes"], int) or values["graph_episodes"] < 0:
        raise file.fail("graph_episodes", "graph_episodes must be a whole number >= 0", where)
    stage1_only = values["episodes"] == 0 and values["graph_episodes"] > 0  # graph pre-training alone
    for key in ("episodes", "seeds", "eval_games", "eval_every", "batch_games", "eval_batch", "block_episodes"):
        if (key == "episodes" and stage1_only) or (not training and key in _TRAINING_KEYS and key not in table):
            continue
        if not isinstance(values[key], int) or isinstance(values[key], bool) or values[key] < 1:
            raise file.fail(key, f"{key} must be a positive whole number, got {values[key]!r}", where)
    if values["eval_every"] > values["episodes"] and not stage1_only and training:
        raise file.fail("eval_every", f"eval_every ({values['eval_every']}) is longer than the training budget "
                        f"({values['episodes']} episodes): no evaluation would happen", where)  # fmt: skip
    if values["profile"] not in ("cpu", "paper"):
        raise file.fail("profile", f"unknown profile {values['profile']!r}; use cpu or paper", where)
    values["checkpoint_episodes"] = tuple(values.get("checkpoint_episodes", ()))
    values["vis_steps"] = tuple(values.get("vis_steps", (8, 41)))
    return Budget(**values)


def _group_budgets(file: _SuiteFile, group: TrainGroup, raw_scales: dict, training: bool) -> TrainGroup:
    """The group with its own budgets as Budgets: each adjusts a [scale.*] table the suite has."""
    budgets = {}
    for scale, table in group.budgets.items():
        if scale not in raw_scales or not isinstance(table, dict):
            known = ", ".join(raw_scales) or "none"
            raise file.fail(f"budget.{scale}", f"[[train]] budget.{scale}: the suite has no [scale.{scale}] table "
                            f"to adjust (scales: {known})", "train")  # fmt: skip
        budgets[scale] = _budget(file, {**raw_scales[scale], **table}, f"train.budget.{scale}", training)
    for scale in group.scale_config:
        if scale not in raw_scales:
            known = ", ".join(raw_scales) or "none"
            raise file.fail(f"scale_config.{scale}", f"[[train]] scale_config.{scale}: the suite has no "
                            f"[scale.{scale}] table (scales: {known})", "train")  # fmt: skip
    return dataclasses.replace(group, budgets=budgets)


def load_suite(path: str | Path) -> Suite:
    """Read and check a suite file (or a suite name under suites/)."""
    file, data = _read_suite_file(path)
    head = _suite_head(file, data)

    from . import agents as registry

    known_agents = set(registry.names())
    groups = [_train_group(file, group, known_agents) for group in data.get("train", [])]
    matches = [_match(file, match, known_agents) for match in data.get("tournament", [])]
    training = bool(groups)  # a tournament-only suite needs no training budget
    raw_scales = data.get("scale", {})
    scales = {}
    for scale, table in raw_scales.items():
        if scale not in SCALES:
            raise file.fail(scale, f"unknown scale {scale!r}; known: {', '.join(SCALES)}", "scale")
        scales[scale] = _budget(file, table, f"scale.{scale}", training)
    groups = [_group_budgets(file, group, raw_scales, training) for group in groups]
    if not scales:
        raise file.fail("scale", "the suite defines no [scale.<smoke|cpu|paper>] budgets")
    return Suite(
        path=file.path, name=str(head["name"]), title=str(head.get("title", head["name"])),
        description=str(head.get("description", "")), produces=tuple(head.get("produces", ())),
        seed=int(head.get("seed", 0)), train=tuple(groups), tournaments=tuple(matches), scales=scales,
        gated=bool(head.get("gated", False)),
    )  # fmt: skip


# -- units ---------------------------------------------------------------------------


def suite_dir(suite: Suite, scale: str, results: Path = RESULTS_DIR) -> Path:
    return Path(results) / scale / suite.name


def is_staged(agent: str) -> bool:
    """MAGnet's variants (its variant table) have a graph pre-training stage (stage 1) before the decision stage."""
    from .model.config import VARIANTS

    return agent in VARIANTS


@dataclass(frozen=True)
class TrainUnit:
    """One training run of a suite: its settings (all the run is), its key in the suite and its folder."""

    key: str
    settings: TrainSettings
    out: str


def run_dir(key: str, settings: TrainSettings, scale: str, results: Path = RESULTS_DIR) -> Path:
    """results/<scale>/runs/<key>-<digest of the run's settings>: suites that train the same run (Table 1 and
    Fig. 2b, the paper's one experiment) share it, and a run with other settings never takes its place."""
    digest = hashlib.sha256(json.dumps(settings.identity(), sort_keys=True).encode()).hexdigest()[:10]
    return Path(results) / scale / "runs" / f"{key}-{digest}"


def train_units(suite: Suite, scale: str, results: Path = RESULTS_DIR) -> list[TrainUnit]:
    """One unit per (group, agent, seed), negative controls included."""
    suite.budget(scale)
    return [unit for group in suite.train for unit in group_units(suite, group, scale, results)]


def slug(label: str) -> str:
    """A label as a file and key name: lower case, runs of other characters as one hyphen."""
    return re.sub(r"[^A-Za-z0-9]+", "-", label).strip("-").lower()


def group_tag(suite: Suite, group: TrainGroup, agent: str) -> str:
    """The run key's group tag: empty for the only group training `agent` against its opponent, else "-<label
    slug>", so that two groups of one agent (e.g. with and without the action filter) keep their runs apart."""
    twins = [g for g in suite.train if agent in g.agents and g.opponent == group.opponent]
    if len(twins) == 1:
        return ""
    if not group.label or len({g.label for g in twins}) < len(twins):
        raise SuiteError(f"suite {suite.name!r}: the [[train]] groups of {agent!r} against {group.opponent!r} need "
                         "distinct labels to keep their runs apart")  # fmt: skip
    return f"-{slug(group.label)}"


def run_key_prefix(suite: Suite, group: TrainGroup, agent: str) -> str:
    """The unit keys of `agent`'s runs in `group` up to the seed's index: "<agent>-vs-<opponent><tag>-seed"."""
    return f"{agent}-vs-{group.opponent}{group_tag(suite, group, agent)}-seed"


def group_units(
    suite: Suite, group: TrainGroup, scale: str, results: Path = RESULTS_DIR, agents: Iterable[str] | None = None
) -> list[TrainUnit]:
    """The training units of one group (of its `agents` only, when given), negative controls included."""
    from .harness.seeding import run_seeds
    from .harness.settings import TrainSettings

    units = []
    budget = suite.group_budget(group, scale)
    overrides, rival_overrides = group.overrides(scale)
    for agent in group.agents if agents is None else [a for a in group.agents if a in set(agents)]:
        for k, run_seed in enumerate(run_seeds(suite.seed, budget.seeds)):
            settings = TrainSettings(
                agent, budget.episodes, graph_episodes=budget.graph_episodes if is_staged(agent) else None,
                profile=budget.profile, seed=run_seed, batch_games=budget.batch_games, eval_every=budget.eval_every,
                eval_games=budget.eval_games, eval_batch=budget.eval_batch, opponent=group.opponent,
                overrides=overrides, opponent_learns=group.opponent_learns,
                opponent_overrides=rival_overrides if group.opponent_learns else {}, task=group.task,
                eval_also=group.eval_also, pool=group.pool, pool_snapshots=group.pool_snapshots,
            )  # fmt: skip
            key = f"{run_key_prefix(suite, group, agent)}{k}"
            runs = [(key, settings)] + ([(f"{key}-control", replace(settings, learn=False))] if group.controls else [])
            units += [TrainUnit(key, s, str(run_dir(key, s, scale, results).resolve())) for key, s in runs]
    return units


def run_training_unit(unit: TrainUnit) -> dict:
    """Train one unit to its budget (continuing a cut-short run from its checkpoint); a short summary."""
    from .harness.checkpoint import list_checkpoints
    from .harness.training import train

    resume = bool(list_checkpoints(Path(unit.out) / "checkpoints"))
    result = train(unit.settings, out=unit.out, resume=resume, progress=False)
    last = result.curve.iloc[-1]
    return {"episodes": int(last["episodes"]), "win_rate": float(last["win_rate"]), "seconds": result.seconds}


def unit_done(unit: TrainUnit) -> bool:
    """A training unit is done when its newest checkpoint is at its budget and its tables show that checkpoint
    (a kill between the last checkpoint and its tables leaves the unit to a resume, which rewrites them)."""
    from .harness.checkpoint import checkpoint_episodes, list_checkpoints
    from .harness.store import tables_episodes

    out = Path(unit.out)
    found = list_checkpoints(out / "checkpoints")
    if not found:
        return False
    at = checkpoint_episodes(found[-1])
    return at >= unit.settings.total_episodes and tables_episodes(out) == at


def tournament_units(suite: Suite, scale: str, results: Path = RESULTS_DIR) -> list[dict]:
    """Fixed match-ups, evaluated like the learners: the evaluation protocol's games and seeds."""
    budget = suite.budget(scale)
    return [
        {"key": f"match-{slug(m.label)}", "label": m.label,
         "team_a": m.team_a, "team_b": m.team_b, "games": budget.eval_games, "batch": budget.eval_batch,
         "task": m.task,
         "out": str((suite_dir(suite, scale, results) / "matches" / re.sub(r"[^A-Za-z0-9]+", "-", m.label).lower())
                    .resolve())}
        for m in suite.tournaments
    ]  # fmt: skip


def run_match_unit(**unit: Any) -> dict:
    """Play a fixed match-up on the evaluation seeds; the summary is written beside the records."""
    from .harness.seeding import EVALUATION_ROOT
    from .harness.store import atomic_write_json
    from .harness.tournament import parse_team
    from .harness.training import evaluate_agent

    out = Path(unit["out"])
    out.mkdir(parents=True, exist_ok=True)
    a, b = parse_team(unit["team_a"]).build(), parse_team(unit["team_b"]).build()
    summary = evaluate_agent(a, b, unit["games"], EVALUATION_ROOT, unit["batch"], unit.get("task", "standard"))
    atomic_write_json(out / "summary.json", {"label": unit["label"], "team_a": unit["team_a"],
                                             "team_b": unit["team_b"], "task": unit.get("task", "standard"),
                                             **summary})  # fmt: skip
    return {"win_rate": summary["win_rate"]}


def match_done(unit: dict) -> bool:
    path = Path(unit["out"]) / "summary.json"
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("games") == unit["games"]
    except json.JSONDecodeError:
        return False


GRAPH_GAME_AGENTS = ("magnet-sa-gs-mg", "magnet-sa-mg")  # Fig. 4: a team's shared graph, a team's individual ones


def first_run_seed(suite: Suite) -> int:
    """The run seed of each agent's first run in the suite: the run whose games Fig. 4 draws."""
    from .harness.seeding import run_seeds

    return run_seeds(suite.seed, 1)[0]


def graph_game_units(suite: Suite, scale: str, results: Path = RESULTS_DIR) -> list[dict]:
    """Fig. 4's games, one unit per team it draws: evaluation game 0, played by the greedy player of that agent's
    first run against the heuristic team and recorded with its graphs; only a suite producing the figure has
    them. Each runs after its training run, whose newest checkpoint plays."""
    if "figure-graph-vis" not in suite.produces:
        return []
    first = first_run_seed(suite)
    runs = {u.settings.agent: u.out for u in train_units(suite, scale, results)
            if u.settings.seed == first and u.settings.learn}  # fmt: skip
    base = suite_dir(suite, scale, results) / "graph-games"
    return [{"key": f"graph-game-{agent}", "agent": agent, "run": runs[agent], "out": str((base / agent).resolve())}
            for agent in GRAPH_GAME_AGENTS if agent in runs]  # fmt: skip


def run_graph_game_unit(**unit: Any) -> dict:
    """Play one of Fig. 4's games and store it: the replay with its graphs, and `game.json` naming the checkpoint
    that played and the replay's file."""
    from .agents.registry import make
    from .harness.checkpoint import CheckpointError, list_checkpoints
    from .harness.evaluation import evaluation_games
    from .harness.learners import checkpoint_agent
    from .harness.play import play_games
    from .harness.seeding import EVALUATION_ROOT
    from .harness.store import atomic_write_json
    from .replay import Recorder

    out = Path(unit["out"])
    checkpoints = list_checkpoints(Path(unit["run"]) / "checkpoints")
    if not checkpoints:
        raise CheckpointError(f"{unit['run']}: no checkpoint to play Fig. 4's game with (the run has not trained)")
    recorder = Recorder(out, Recorder.first(1))
    (record,) = play_games(checkpoint_agent(str(checkpoints[-1])), make("heuristic"),
                           evaluation_games(EVALUATION_ROOT, 1), batch_size=1, team_names=(unit["agent"], "heuristic"),
                           recorder=recorder)  # fmt: skip
    stored = {"agent": unit["agent"], "run": unit["run"], "checkpoint": checkpoints[-1].name,
              "replay": recorder.written[0].name, "game": record["game"], "game_seed": record["game_seed"],
              "opponent": "heuristic"}  # fmt: skip
    atomic_write_json(out / "game.json", stored)
    return {"length": record["length"], "winner": record["winner"]}


def graph_game_replay(unit: dict) -> Path | None:
    """The stored replay of one of Fig. 4's games, if it is stored and was played by its run's newest checkpoint."""
    from .harness.checkpoint import list_checkpoints

    path = Path(unit["out"]) / "game.json"
    found = list_checkpoints(Path(unit["run"]) / "checkpoints")
    if not path.is_file() or not found:
        return None
    try:
        stored = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    replay = Path(unit["out"]) / str(stored.get("replay", ""))
    return replay if stored.get("checkpoint") == found[-1].name and replay.is_file() else None


def graph_game_done(unit: dict) -> bool:
    return graph_game_replay(unit) is not None
