"""Agents by name: `make("heuristic")`, `register("mine")`, `magnet-bench agents`.

Built-in agents are named by import path and loaded on first use, so the
registry (and the harness above it) never imports `baselines` eagerly (nor
torch). MAGnet's eight variants are registered from its variant table
(`magnet.model.config`, named by import path like the rest and read the first
time names are looked up), all built by one factory. A
user's own agent registers with the `register` decorator, or from another
package through the `magnet_bench.agents` entry-point group
(`name = "package.module:Factory"`), without editing this project.
"""

from __future__ import annotations

import functools
import importlib
import json
import pickle
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from .base import Agent

ENTRY_POINT_GROUP = "magnet_bench.agents"


@dataclass
class _Entry:
    target: str | Callable[..., Agent]  # "module:attribute" or the factory itself
    description: str | None = None
    args: tuple = ()  # bound before the caller's config (a MAGnet variant's name)

    def factory(self) -> Callable[..., Agent]:
        built_by = self.target if callable(self.target) else _load(self.target)
        return functools.partial(built_by, *self.args) if self.args else built_by


def _load(path: str) -> Any:
    """The attribute named "module:attribute", imported now."""
    module, _, attribute = path.partition(":")
    return getattr(importlib.import_module(module), attribute)


_BUILTIN = {
    "heuristic": "baselines.heuristic:HeuristicAgent",
    "random": "magnet.agents.random:RandomAgent",
    "static": "magnet.agents.reference:StaticAgent",
    "mover": "magnet.agents.reference:MoverAgent",
    "dodger": "baselines.dodger:DodgerAgent",
    "filtered": "magnet.agents.action_filter:filtered",
    "dqn": "baselines.dqn:DQNLearner",
    "mctsnet": "baselines.mctsnet:MCTSNetLearner",
    "maddpg": "baselines.maddpg:MADDPGLearner",
    "ppo": "baselines.ppo:PPOLearner",
}
_MAGNET_VARIANTS = "magnet.model.config:variant_descriptions"  # {variant name: description}
_MAGNET_FACTORY = "magnet.model.learner:magnet_variant"  # called with the variant's name, then the config
_REGISTRY: dict[str, _Entry] = {name: _Entry(path) for name, path in _BUILTIN.items()}
_variants_loaded = False
_entry_points_loaded = False
_REGISTERED: set[str] = set()  # names given to `register` (in this process): what a worker must be told


class RegistrationError(ValueError):
    """A registered agent that worker processes cannot rebuild (made in an interactive session, or a lambda)."""


def register(name: str, factory: Callable[..., Agent] | str | None = None, *, description: str | None = None):
    """Register an agent factory under `name`; use as `@register("name")` or call directly."""

    def add(target):
        _load_variants()
        if name in _REGISTRY and _REGISTRY[name].target != target:
            raise ValueError(f"an agent named {name!r} is already registered")
        _REGISTRY[name] = _Entry(target, description)
        _REGISTERED.add(name)
        return target

    return add if factory is None else add(factory)


def _unportable(target: str | Callable[..., Agent]) -> str | None:
    """Why a worker process cannot rebuild `target` (None: it can)."""
    if isinstance(target, str):
        return None  # "module:attribute": imported where it is built
    module = getattr(target, "__module__", None)
    if module == "__main__" and getattr(sys.modules.get("__main__"), "__file__", None) is None:
        return "it was registered in an interactive session, which worker processes cannot import"
    try:
        pickle.dumps(target)
    except Exception as e:  # noqa: BLE001 - any failure to pickle means a worker cannot have it
        return f"its factory cannot be sent to a worker process ({type(e).__name__}: {e})"
    return None


def portable_registrations(needed: list[str] | tuple[str, ...] = ()) -> dict[str, tuple[Any, str | None]]:
    """The agents registered in this process with `register`, as {name: (target, description)} for `adopt` in a
    worker process (which starts without them). A name in `needed` that a worker cannot rebuild is a
    RegistrationError naming it; others of the kind are left out (a worker that builds one says it is unknown).
    """
    out: dict[str, tuple[Any, str | None]] = {}
    for name in sorted(_REGISTERED):
        entry = _REGISTRY[name]
        why = _unportable(entry.target)
        if why is None:
            out[name] = (entry.target, entry.description)
        elif name in needed:
            raise RegistrationError(
                f"agent {name!r} cannot be played by worker processes: {why}. Define it in a module or script "
                "file that registers it when imported, or play with one worker (--workers 1)"
            )
    return out


def adopt(registrations: dict[str, tuple[Any, str | None]]) -> None:
    """In a worker: add the parent's registrations that this process does not have yet."""
    _load_variants()
    for name, (target, description) in registrations.items():
        if name not in _REGISTRY:
            _REGISTRY[name] = _Entry(target, description)
            _REGISTERED.add(name)


def team_agent_names(*teams: TeamSpec) -> list[str]:
    """The registered names a team's agents are built from: its own and any string config value that is one
    (`filtered:agent=mine`)."""
    known = set(names())
    found = []
    for team in teams:
        found.append(team.name)
        found += [v for _, v in team.config if isinstance(v, str) and v in known]
    return found


def _load_variants() -> None:
    """MAGnet's variants, from its variant table: before any other name is added, so none can take theirs."""
    global _variants_loaded
    if _variants_loaded:
        return
    _variants_loaded = True
    for name, description in _load(_MAGNET_VARIANTS)().items():
        _REGISTRY.setdefault(name, _Entry(_MAGNET_FACTORY, description, (name,)))


def _load_entry_points() -> None:
    global _entry_points_loaded
    _load_variants()
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        _REGISTRY.setdefault(ep.name, _Entry(ep.value))


def names() -> list[str]:
    """Every registered agent name, sorted."""
    _load_entry_points()
    return sorted(_REGISTRY)


def factory(name: str) -> Callable[..., Agent]:
    """The class or function registered as `name` (not called)."""
    _load_entry_points()
    if name not in _REGISTRY:
        raise ValueError(f"unknown agent {name!r}; known agents: {', '.join(names())}")
    return _REGISTRY[name].factory()


def make(name: str, **config: Any) -> Agent:
    """A new agent of the registered kind `name`, built with `config`."""
    agent = factory(name)(**config)
    if not isinstance(agent, Agent):
        raise TypeError(f"agent {name!r} was built as {type(agent).__name__}, which is not a magnet.agents.Agent")
    return agent


def describe(name: str) -> str:
    """The agent's one-line description."""
    _load_entry_points()
    if name not in _REGISTRY:
        raise ValueError(f"unknown agent {name!r}; known agents: {', '.join(names())}")
    entry = _REGISTRY[name]
    if entry.description is None:
        factory = entry.factory()
        entry.description = getattr(factory, "description", "") or (factory.__doc__ or "").strip().split("\n")[0]
    return entry.description


# -- teams: an agent name and its config, as the command line and suite files write them --------------


@dataclass(frozen=True)
class TeamSpec:
    """A team: a registered agent name and its config (sorted key/value pairs, so it hashes and pickles)."""

    name: str
    config: tuple[tuple[str, Any], ...] = field(default=())

    def build(self) -> Agent:
        return make(self.name, **dict(self.config))

    def to_json(self) -> dict:
        return {"name": self.name, "config": dict(self.config)}

    def __str__(self) -> str:
        if not self.config:
            return self.name
        return self.name + ":" + ",".join(f"{k}={json.dumps(v) if isinstance(v, str) else v}" for k, v in self.config)


def _value(text: str) -> Any:
    """A config value: JSON when it parses (numbers, true/false, null, quoted strings), else the raw text."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_team(spec: str | TeamSpec | dict) -> TeamSpec:
    """`name` or `name:key=value,key=value` (or a TeamSpec, or {"name", "config"}) -> a checked TeamSpec.

    Unknown names are an error listing the registered ones, raised before anything runs.
    """
    if isinstance(spec, TeamSpec):
        name, config = spec.name, dict(spec.config)
    elif isinstance(spec, dict):
        name, config = spec["name"], dict(spec.get("config") or {})
    else:
        name, _, rest = str(spec).strip().partition(":")
        config = {}
        for item in filter(None, (p.strip() for p in rest.split(","))):
            key, eq, value = item.partition("=")
            if not eq or not key.strip():
                raise ValueError(f"team {spec!r}: config item {item!r} is not key=value")
            config[key.strip()] = _value(value.strip())
    known = names()
    if name not in known:
        raise ValueError(f"unknown agent {name!r}; known agents: {', '.join(known)}")
    return TeamSpec(name, tuple(sorted(config.items())))


def build(spec: str) -> Agent:
    """A new agent from a team spec (`name` or `name:key=value,...`, e.g. `filtered:agent=dodger`): fixed teams,
    training opponents and curricula are named as tournaments name them."""
    return parse_team(spec).build()
