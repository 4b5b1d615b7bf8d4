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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..pommerman import BatchedPommerman, GameStreams, Observations


class Agent(ABC):
    """A policy for any number of seats in a batch of games."""

    #: one-line description shown by `magnet-bench agents`
    description: str = ""
    #: draws from the game's own stream; the harness calls it one seat at a time in seat order
    uses_game_stream: bool = False

    def reset(self, games: np.ndarray) -> None:  # noqa: B027 - stateless agents need nothing
        """Episode starts in these game slots: forget whatever the agent kept about them."""

    def bind_env(self, env: BatchedPommerman) -> None:  # noqa: B027 - only agents that search the game need it
        """Called by the harness with the batch's env before its games are played: an agent that searches copies
        of the true state (MCTSNet) keeps it, to check that `act`'s observations are that env's; others ignore it."""

    @abstractmethod
    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        """Actions int64[B, k] for the seats[g, j] of every game g (Stop where not acting)."""


@dataclass(frozen=True)
class TrainStep:
    """One step of the training games, as a learner sees it right after the engine stepped.

    A transition of learner column j in slot g runs from the state where that
    seat last acted to `obs`. It `complete`s at the next step for a living
    agent; an agent that dies before its game ends takes no more actions and
    its transition completes only when the game ends, terminal, with the
    team's final reward discounted by the learner's gamma^(T - t_death) (T the
    step of the game's last actions, t_death that of the agent's last action):
    what the reward is worth where the agent last acted, as a survivor's
    return there would discount it, so an early death is worth no more than
    surviving to the same end. So a learner stores (its remembered state and
    action of (g, j), reward, terminal, encoding of `obs` for (g, j)) wherever
    `complete` is set, and nothing else.
    """

    obs: Any  # Observations after the step: read-only views, copy what you keep
    seats: np.ndarray  # int64[B, 2]: the learners' seats in each slot, lower seat first
    running: np.ndarray  # bool[B]: the slot's game was running before this step
    acted: np.ndarray  # bool[B, 2]: that seat was alive and acted at this step
    actions: np.ndarray  # int64[B, 4]: the actions executed by all four seats
    complete: np.ndarray  # bool[B, 2]: a transition of that seat completes now
    reward: np.ndarray  # float32[B, 2]: its reward (0 unless terminal: the team's final +1 / -1, discounted if dead)
    terminal: np.ndarray  # bool[B, 2]: it ends the seat's episode
    game_done: np.ndarray  # bool[B]: the game ended at this step
    episode: np.ndarray  # int64[B]: the training episode index of each slot's game
    events: np.ndarray  # int8[B, 4, NUM_EVENTS]: what each seat did at this step (pommerman.constants.EV_*)
    # bool[B, 4, 4]: kills[g, k, v] when seat k's bomb killed its opponent v at this step, credited as the game
    # records' kill counts are (magnet.harness.play.step_kills); a death by its own or a teammate's bomb is no kill
    kills: np.ndarray


class Learner(Agent):
    """An agent that trains: the hooks the training harness (`magnet.harness.training`) drives.

    Built by the registry as `make(name, profile="cpu", seed=S, device="cpu", **overrides)`;
    `config` is its hyper-parameter dataclass (recorded with the run). Training
    runs in rounds: `start_round(first, n)` announces episodes first..first+n-1
    in slots 0..n-1, then per step the harness calls `act` (training
    behaviour), steps the engine, calls `observe` and `update`. `behaviour()`
    may name a registered agent that plays the learners' seats this round
    instead (MAGnet's stage 1 lets the heuristic act): `act` is still called,
    its actions are ignored, and `observe` shows what was executed.
    """

    config: Any = None
    own_outcome: bool = False  # the task rewards each seat by its own survival (see `reward_rule`)

    @property
    def gamma(self) -> float:
        """The learner's discount (its config's `gamma`; override it without one): the harness discounts a dead
        agent's final reward by it (see `TrainStep`)."""
        return float(self.config.gamma)

    def reward_rule(self, own_outcome: bool) -> None:
        """Told by the harness before training: whether the task gives a seat that died -1 instead of its team's
        final reward (docs/PROTOCOL.md#tasks). Learners that only learn from the rewards they are handed need
        nothing more; one that simulates the game (MCTSNet) scores its simulated outcomes the same way."""
        self.own_outcome = bool(own_outcome)

    def train(self) -> None:  # noqa: B027
        """Switch to training behaviour (exploration, dropout)."""

    def eval(self) -> None:  # noqa: B027
        """Switch to greedy evaluation behaviour."""

    def start_round(self, first_episode: int, num_episodes: int) -> None:  # noqa: B027
        """Episodes first_episode .. first_episode + num_episodes - 1 start now, in slots 0 .. num_episodes - 1."""

    def milestones(self) -> list[int]:
        """Episode counts where a round must end (a stage switch, a DQN round): rounds never straddle them."""
        return []

    def behaviour(self) -> str | None:
        """A registered agent name that acts for the learners' seats this round, or None: the learner acts."""
        return None

    def probe(  # noqa: B027
        self, episodes: int, opponent: Agent, games: list, batch: int, play: Callable[..., list[dict]]
    ) -> None:
        """Called at the start and after every round (`episodes` done): the learner may measure itself on the
        fixed evaluation games (`games`: GameSpecs, against `opponent`) and keep the figures in its `curves`.
        `play` is the harness's game loop (`magnet.harness.play.play_games`), handed in because agents sit
        below the harness and never import it."""

    def evaluation_columns(
        self, opponent: Agent, games: list, batch: int, play: Callable[..., list[dict]], task: str
    ) -> dict:
        """Called at every evaluation point, after the greedy games: the learner's own figures on the fixed
        evaluation games (`games`, `task`, against `opponent`), added as columns of that curve row (MAGnet's
        graph gate). Measuring must draw nothing from the training generators. None by default."""
        return {}

    def curves(self) -> dict[str, list[dict]]:
        """The learner's own curves by name (rows of figures, e.g. MAGnet's graph loss): the harness writes each
        as curve_<name>.parquet beside the run's evaluation curve. None by default."""
        return {}

    @abstractmethod
    def observe(self, step: TrainStep) -> None:
        """Take one step of the training games (see `TrainStep`): store the transitions that completed."""

    @abstractmethod
    def update(self) -> dict:
        """Whatever learning is due after the steps observed so far (often nothing); its losses and statistics."""

    @abstractmethod
    def greedy_agent(self) -> Agent:
        """An evaluation player with the current weights: greedy, with its own per-slot state for any batch size,
        and drawing nothing from the learner's training generators (evaluating must not change training)."""

    @abstractmethod
    def state_dict(self) -> dict:
        """Everything needed to resume bit for bit: weights, optimisers, target networks, replay, generator
        states, counters (torch tensors, numpy arrays and plain Python values)."""

    @abstractmethod
    def load_state_dict(self, state: dict) -> None:
        """Restore what `state_dict` returned."""
