"""The one interface every agent plays through: batched, seat-aware.

An agent acts for many games at once. Each call names, per game, the seats it
plays (`seats`, int[B, k]) and which of them must act now (`acting`,
bool[B, k]: the game is running and that seat's agent is alive). Seats that do
not act get Stop and must not consume randomness: the reference never asks a
dead agent for an action, and a game's draws must not depend on anything but
the game itself.

Agents whose policy is random draw from the game's own stream (`GameStreams`,
the engine's per-game Mersenne Twister) when they say so with
`uses_game_stream = True`; the harness then calls them one seat at a time in
seat order, as the reference does, so a game's outcome depends only on its seed
and never on batch size, slot or worker. Other agents keep their own seeded
generators.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from ..pommerman import GameStreams, Observations


class Agent(ABC):
    """A policy for any number of seats in a batch of games."""

    #: one-line description shown by `magnet-bench agents`
    description: str = ""
    #: draws from the game's own stream; the harness calls it one seat at a time in seat order
    uses_game_stream: bool = False

    def reset(self, games: np.ndarray) -> None:  # noqa: B027 - stateless agents need nothing
        """Episode starts in these game slots: forget whatever the agent kept about them."""

    @abstractmethod
    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        """Actions int64[B, k] for the seats[g, j] of every game g (Stop where not acting)."""


class Learner(Agent):
    """An agent that trains: the hooks the training harness drives."""

    def train(self) -> None:  # noqa: B027
        """Switch to training behaviour (exploration, dropout)."""

    def eval(self) -> None:  # noqa: B027
        """Switch to greedy evaluation behaviour."""

    @abstractmethod
    def observe(self, transition: Any) -> None:
        """Take a batch of transitions (observations, actions, rewards, done) the agent acted in."""

    @abstractmethod
    def update(self) -> dict:
        """One learning step; returns its losses and statistics."""

    @abstractmethod
    def state_dict(self) -> dict:
        """Everything needed to resume: weights, optimiser, buffers, random generator states."""

    @abstractmethod
    def load_state_dict(self, state: dict) -> None:
        """Restore what `state_dict` returned."""
