"""A pool of opponents for training: each round plays one team drawn from a list of fixed teams and the learner's
own past greedy players (docs/PROTOCOL.md#opponent-pool).

The round of episodes first..first+n-1 draws its opponent with its own generator,
`SeedSequence(run seed, spawn_key=(TRAINING, POOL, first))`: an entry of `pool` uniformly (an entry written
twice is drawn twice as often), and for the entry `self` one of the newest `pool_snapshots` snapshots uniformly.
A snapshot is the learner's state at an evaluation point, the first before any update; it plays as that point's
greedy player. The snapshots live in the run's state and its checkpoints, and the draw depends only on the seed
and the round's first episode, so a resumed run plays the same opponents as one never stopped. Every training
game records the team it played (`episodes.parquet`'s `opponent`: the team spec, or `self@<episode>`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np

from ..agents import Agent, Learner
from .evaluation import named
from .seeding import POOL, TRAINING
from .settings import SELF


def pool_generator(run_seed: int, first_episode: int) -> np.random.Generator:
    """The draw of the round that starts at `first_episode`."""
    seq = np.random.SeedSequence(int(run_seed), spawn_key=(TRAINING, POOL, int(first_episode)))
    return np.random.Generator(np.random.PCG64(seq))


class OpponentPool:
    """The pool's teams, the learner's snapshots (episode -> learner state) and the agents made from them."""

    def __init__(self, entries: tuple[str, ...], keep: int, run_seed: int, snapshots: dict[int, dict],
                 rebuild: Callable[[dict], Learner]) -> None:  # fmt: skip
        self.entries, self.keep, self.run_seed = tuple(entries), int(keep), int(run_seed)
        self.snapshots = snapshots  # the run state's own dict: a checkpoint saves what is here
        self.rebuild = rebuild  # a fresh learner of the run, loaded with a snapshot's state
        self.agents: dict[str, Agent] = {}  # one instance per team or snapshot trained against

    @property
    def plays_self(self) -> bool:
        return SELF in self.entries

    def snapshot(self, episode: int, learner: Learner) -> None:
        """Keep the learner's state at evaluation point `episode`, dropping snapshots past the newest `keep`."""
        if not self.plays_self:
            return
        self.snapshots[int(episode)] = copy.deepcopy(learner.state_dict())
        for old in sorted(self.snapshots)[: -self.keep]:
            del self.snapshots[old]
            self.agents.pop(f"{SELF}@{old}", None)

    def draw(self, first_episode: int) -> str:
        """The opponent of the round that starts at `first_episode`: a team spec or `self@<episode>`."""
        rng = pool_generator(self.run_seed, first_episode)
        entry = self.entries[int(rng.integers(len(self.entries)))]
        if entry != SELF:
            return entry
        if not self.snapshots:
            raise RuntimeError("the pool drew the learner's own snapshot before any was taken (no evaluation yet)")
        kept = sorted(self.snapshots)
        return f"{SELF}@{kept[int(rng.integers(len(kept)))]}"

    def agent(self, name: str) -> Agent:
        """The agent that plays `name` (made on first use and kept while it can be drawn)."""
        if not name.startswith(f"{SELF}@"):
            return named(self.agents, name)
        if name not in self.agents:
            learner = self.rebuild(self.snapshots[int(name.partition("@")[2])])
            learner.eval()
            self.agents[name] = learner.greedy_agent()
        return self.agents[name]
