"""A run's learners: built once from the run's settings (its length included), and rebuilt from a checkpoint."""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .. import agents as registry
from ..agents import Agent, Learner
from ..agents.learning import resolve_device, with_added_fields
from ..workers import watched
from .checkpoint import CheckpointError, compare, list_checkpoints, load_checkpoint
from .seeding import rival_seed
from .settings import TrainSettings
from .tasks import OWN_OUTCOME

STAGE1_KEY = "stage1_episodes"  # the config field of a learner with a graph pre-training stage (MAGnet)
LENGTH_KEY = "total_episodes"  # the config field of a learner whose schedules span the run (DQN's exploration)


def _learner_class(agent: str) -> Any:
    built_by = registry.factory(agent)
    target = built_by.func if isinstance(built_by, functools.partial) else built_by
    if isinstance(target, type) and not issubclass(target, Learner):
        raise ValueError(f"agent {agent!r} does not learn (it is a {target.__name__}); pick a learner")
    return target


def _profile_config(agent: str, profile: str) -> Any:
    """The learner's profile config before overrides (None for a learner that declares no `profiles`)."""
    profiles: Mapping[str, Any] | None = getattr(_learner_class(agent), "profiles", None)
    return None if not profiles or profile not in profiles else profiles[profile]


def resolved(settings: TrainSettings) -> TrainSettings:
    """The settings with `graph_episodes` read from the learner's profile where unset: what the run stores."""
    config = _profile_config(settings.agent, settings.profile)
    staged = config is not None and hasattr(config, STAGE1_KEY)
    if STAGE1_KEY in settings.overrides:
        raise ValueError(f"set the graph pre-training length with graph_episodes (--graph-episodes), not "
                         f"{STAGE1_KEY}")  # fmt: skip
    if settings.graph_episodes is None:
        return dataclasses.replace(settings, graph_episodes=int(getattr(config, STAGE1_KEY)) if staged else 0)
    if settings.graph_episodes and not staged:
        raise ValueError(f"{settings.agent} has no graph pre-training stage; graph_episodes must be 0")
    return settings


def run_overrides(settings: TrainSettings) -> dict:
    """The learner's config overrides with the run's length where its config has the fields for it."""
    config = _profile_config(settings.agent, settings.profile)
    overrides = dict(settings.overrides)
    if config is not None and hasattr(config, STAGE1_KEY):
        overrides[STAGE1_KEY] = settings.stage1
    if config is not None and hasattr(config, LENGTH_KEY) and LENGTH_KEY not in overrides:
        overrides[LENGTH_KEY] = settings.total_episodes
    return overrides


def learner_for(settings: TrainSettings, device: str = "cpu") -> Learner:
    """The run's learner, built once: told the run's length, and the task's reward rule."""
    _learner_class(settings.agent)
    with watched("build", settings.agent):
        learner = registry.make(settings.agent, profile=settings.profile, seed=settings.seed, device=device,
                                **run_overrides(settings))  # fmt: skip
    if not isinstance(learner, Learner):
        raise ValueError(f"agent {settings.agent!r} does not learn (it is a {type(learner).__name__}); pick a learner")
    learner.reward_rule(settings.task in OWN_OUTCOME)
    return learner


def rival_settings(settings: TrainSettings) -> TrainSettings:
    """The other team's learner: its own agent and config, and its own seed drawn from the run's."""
    rival = dataclasses.replace(
        settings, agent=settings.opponent, overrides=settings.opponent_overrides, seed=rival_seed(settings.seed),
        graph_episodes=None,
    )  # fmt: skip
    config = _profile_config(rival.agent, rival.profile)
    if config is not None and hasattr(config, STAGE1_KEY):  # a staged rival pre-trains as long as the run's learner
        rival = dataclasses.replace(rival, graph_episodes=settings.stage1)
    return resolved(rival)


def config_json(learner: Learner | None) -> dict:
    """The learner's config as the manifest and checkpoints store it."""
    config = getattr(learner, "config", None)
    return json.loads(json.dumps(dataclasses.asdict(config), default=str)) if config is not None else {}


def run_config(learner: Learner, rival: Learner | None) -> dict:
    return config_json(learner) if rival is None else {"learner": config_json(learner), "opponent": config_json(rival)}


def stored_config(stored: dict, learner: Learner, rival: Learner | None) -> dict:
    """A checkpoint's config with the fields added to the learners' configs since it was written (defaults)."""
    if rival is None:
        return with_added_fields(stored, getattr(learner, "config", None))
    return {"learner": with_added_fields(stored["learner"], getattr(learner, "config", None)),
            "opponent": with_added_fields(stored["opponent"], getattr(rival, "config", None))}  # fmt: skip


def load_learner(path: str | Path, device: str = "cpu") -> tuple[Learner, dict]:
    """The learner saved in checkpoint `path`, rebuilt from its settings, and the checkpoint's payload."""
    payload = load_checkpoint(Path(path))
    try:
        settings = TrainSettings.from_json(payload["settings"]).check()
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: the stored settings are not valid ({e})") from e
    learner = learner_for(settings, str(resolve_device(device)))
    stored = payload["config"]["learner"] if settings.opponent_learns else payload["config"]
    stored = with_added_fields(stored, getattr(learner, "config", None))
    compare(Path(path), stored, config_json(learner), f"the {settings.agent} config")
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
