"""MCTSNet acting: the per-slot state and bound env that the learner and its greedy player share, and the player.

The search needs the engine state, which `act` does not get: `bind_env(env)` names the env whose games it copies.
"""

from __future__ import annotations

import numpy as np
import torch

from magnet.agents.base import Agent
from magnet.agents.learning import acting_safe
from magnet.pommerman import BatchedPommerman, GameStreams, Observations

from .network import MCTSNet
from .search import Search, choose, eval_keys, search_draws


class Acting:
    """Per-slot state and the bound env shared by the learner and its greedy player."""

    def __init__(self, search: Search) -> None:
        self.search = search
        self.env: BatchedPommerman | None = None
        self.prev = np.full((0, 2), -1, np.int64)

    def bind(self, env: BatchedPommerman) -> None:
        self.env = env

    def slots(self, B: int, k: int) -> None:
        if self.prev.shape[0] < B or self.prev.shape[1] != k:
            prev = np.full((B, k), -1, np.int64)
            r, c = min(B, self.prev.shape[0]), min(k, self.prev.shape[1])
            prev[:r, :c] = self.prev[:r, :c]
            self.prev = prev

    def clear(self, games: np.ndarray) -> None:
        games = np.atleast_1d(np.asarray(games))
        if games.dtype == np.bool_:
            games = np.flatnonzero(games)
        if games.size:
            self.slots(int(games.max()) + 1, max(self.prev.shape[1], 2))
            self.prev[games] = -1

    def bound(self, obs: Observations) -> BatchedPommerman:
        env = self.env
        if env is None:
            raise RuntimeError("MCTSNet searches the engine state: call bind_env(env) with the games' env first")
        if obs is not env.observations:
            raise ValueError("act's observations are not those of the bound env: call bind_env with their env")
        return env


class MCTSNetPlayer(Agent):
    """The greedy MCTSNet: argmax of the readout after M simulations (the simulation policy still samples); with
    the action filter, the search is masked as the learner's (its root's readout and every node's policy)."""

    description = "MCTSNet greedy player: model-based, full-state search (docs/PROTOCOL.md#mctsnet)"

    def __init__(
        self,
        net: MCTSNet,
        simulations: int,
        seed: int,
        device: torch.device,
        own_outcome: bool = False,
        action_filter: bool = False,
    ) -> None:
        self.net, self.seed, self.device = net, int(seed), device
        self.action_filter = bool(action_filter)
        if self.action_filter:
            self.description = f"{self.description}; with the action filter"
        self.M = int(simulations)
        self.acting = Acting(Search(net, simulations, device))
        self.acting.search.own_outcome = bool(own_outcome)

    def bind_env(self, env: BatchedPommerman) -> None:
        """Search from the states of `env`, whose observations `act` receives."""
        self.acting.bind(env)

    def reset(self, games: np.ndarray) -> None:
        self.acting.clear(games)

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        env = self.acting.bound(obs)
        seats = np.asarray(seats, dtype=np.int64)
        acting = np.asarray(acting, dtype=np.bool_)
        B, k = seats.shape
        self.acting.slots(B, k)
        out = np.zeros((B, k), np.int64)
        g, j = np.nonzero(acting)
        if len(g):
            s = seats[g, j]
            uniforms, stream_seeds, _ = search_draws(self.seed, eval_keys(env, g, s), self.M)
            safe = acting_safe(obs, seats, acting, self.action_filter)
            res = self.acting.search.run(env, g, s, self.acting.prev[g, j], (uniforms, stream_seeds), safe)
            out[g, j] = choose(res.logits, None)
            self.acting.prev[g, j] = out[g, j]
        return out
