"""Agents: one batched interface (`Agent`) and a registry of names (`make`)."""

from .base import Agent, GameStreams, Learner
from .registry import describe, make, names, register

__all__ = ["Agent", "GameStreams", "Learner", "describe", "make", "names", "register"]
