"""Agents: one batched interface (`Agent`) and a registry of names (`make`)."""

from .base import Agent, GameStreams, Learner, TrainStep
from .registry import TeamSpec, build, describe, factory, make, names, parse_team, register

__all__ = [
    "Agent",
    "GameStreams",
    "Learner",
    "TeamSpec",
    "TrainStep",
    "build",
    "describe",
    "factory",
    "make",
    "names",
    "parse_team",
    "register",
]
