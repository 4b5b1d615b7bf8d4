"""Agents: one batched interface (`Agent`) and a registry of names (`make`)."""

from .base import Agent, GameStreams, Learner, TrainStep
from .registry import describe, factory, make, names, register

__all__ = ["Agent", "GameStreams", "Learner", "TrainStep", "describe", "factory", "make", "names", "register"]
