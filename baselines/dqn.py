"""Multi-agent DQN after Egorov 2016: the DQN baseline of the MAGnet paper (docs/PROTOCOL.md#dqn).

One Q-network theta plays both learners of a team. Training runs in rounds of
K episodes: in round k the team member in column k mod 2 (column 0 is the
lower seat) is the trainee, acting eps-greedily with theta, and only its
transitions enter the replay; its teammate acts greedily with a frozen copy
theta_fixed, which takes theta's weights when a new round starts (the trained
policy is "distributed to the allies"). Learning is plain DQN: Huber loss
against a hard-copied target network, uniform replay kept across rounds.

The replay holds the seat's three int8 maps (board, bomb blast strength, bomb
life), its position, seat and previous action, not encoded planes, so a
paper-sized buffer fits in memory; sampled entries are encoded with the same
`encode_e4` that acting uses.

`action_filter` (off by default, a departure from the paper; on, the run's config and the descriptions say so)
masks Q with the action filter (magnet.agents.action_filter): the greedy argmax, theta_fixed's included, and the
exploring random action range over the actions that do not lead to certain death, and the TD target's max runs
over the next state's safe actions, whose mask each transition keeps in the replay (`next_safe`, a column only
with the filter on, so a run with it off draws, stores and learns exactly as before).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from magnet.agents.action_filter import safe_actions
from magnet.agents.base import Agent, Learner, TrainStep
from magnet.agents.blocks import Tower
from magnet.agents.encodings import encode_e4
from magnet.agents.learning import (
    ReplayBuffer,
    acting_safe,
    check_switch,
    checkpoint_parts,
    make_config,
    masked,
    numpy_generator,
    resolve_device,
    restore_parts,
    seeded_init,
)
from magnet.pommerman import GameStreams, Observations
from magnet.pommerman.constants import NUM_ACTIONS


@dataclass(frozen=True)
class DQNConfig:
    profile: str = "cpu"
    round_length: int = 100  # K: episodes per Egorov round (one trainee, the teammate frozen)
    learning_rate: float = 1e-4  # Adam
    gamma: float = 0.99
    replay_capacity: int = 100_000  # trainee transitions, FIFO across rounds
    batch_size: int = 32
    learning_starts: int = 5_000  # trainee transitions stored before the first gradient step
    train_every: int = 4  # one gradient step per this many trainee transitions
    target_every: int = 1_000  # hard target copy every this many gradient steps
    eps_start: float = 1.0
    eps_end: float = 0.05
    # eps stays eps_start until learning starts (the first round after the first gradient step), then decays
    # linearly over this fraction of the episodes left: exploring before there is anything to exploit
    eps_fraction: float = 0.1
    total_episodes: int = 2_000  # the run's training budget (the harness passes its own)
    huber_delta: float = 1.0
    action_filter: bool = False  # mask Q with the action filter, acting and in the target (module docstring)


PROFILES = {
    "paper": DQNConfig(
        profile="paper", round_length=1_000, replay_capacity=1_000_000, learning_starts=10_000, total_episodes=500_000
    ),
    "cpu": DQNConfig(
        profile="cpu",
        learning_starts=500,  # docs/PROTOCOL.md#cpu-departures: a cpu run stores a few thousand transitions
        target_every=100,  # docs/PROTOCOL.md#cpu-departures: a cpu run takes a few hundred gradient steps
    ),
}

# Generator keys under the run's seed (magnet.agents.learning): initialisation, exploration, replay sampling.
INIT_KEY, EXPLORE_KEY, REPLAY_KEY = 0, 1, 2
MAPS_KEPT = 3  # board, bomb_blast_strength, bomb_life: what E_4 reads besides the position
CHANNELS = 64
HIDDEN = 128
BOARD = 11


# -- network (docs/PROTOCOL.md#dqn-network) ----------------------------------------


class QNetwork(Tower):
    """E_4 (4x11x11) and the previous-action one-hot (6) -> Q(s, a) for the six actions.

    Five 3x3 convolutions of 64 (a stem and two residual blocks), flatten to
    7744 and concatenate the action, then FC 128 and two residual FC blocks
    of 128 with batch norm, and a linear head: about 1.18 M parameters.
    """

    def __init__(self) -> None:
        super().__init__(CHANNELS, blocks=2, width=HIDDEN, fc_blocks=2)
        self.head = nn.Linear(HIDDEN, NUM_ACTIONS)

    def forward(self, planes: torch.Tensor, prev_action: torch.Tensor) -> torch.Tensor:
        return self.head(super().forward(planes, prev_action))


@torch.no_grad()
def greedy_actions(
    net: QNetwork, planes: np.ndarray, prev_action: np.ndarray, device: torch.device, safe: np.ndarray | None = None
) -> np.ndarray:
    """argmax_a Q(s, a) of the rows given (the network in eval mode: running BN statistics), over the actions
    `safe` (bool[rows, 6], the action filter's) keeps, or over all six without it."""
    if len(planes) == 0:
        return np.zeros(0, dtype=np.int64)
    q = net(torch.from_numpy(planes).to(device), torch.from_numpy(prev_action).to(device))
    return masked(q, None if safe is None else torch.from_numpy(safe).to(device)).argmax(dim=1).cpu().numpy()


def random_safe(rng: np.random.Generator, safe: np.ndarray | None, n: int) -> np.ndarray:
    """n uniform random actions, each among its row's safe actions (bool[n, 6]; all six without a mask): the
    unmasked draw is the one exploration always made, so a run without the filter draws as before."""
    if safe is None:
        return rng.integers(0, NUM_ACTIONS, size=n)
    pick = rng.integers(0, safe.sum(axis=1))  # the pick-th safe action of each row (safe is never all False)
    return np.argmax(np.cumsum(safe, axis=1) > pick[:, None], axis=1)


def encode_stored(maps: np.ndarray, position: np.ndarray, seat: np.ndarray, prev: np.ndarray):
    """E_4 of replay entries (int8 maps [n, 3, 11, 11], position [n, 2], seat [n], previous action [n]).

    The stored seat's fields are broadcast over the four seats so that the
    acting encoder reads them unchanged: one encoding for acting and learning.
    """
    n = len(maps)
    obs = SimpleNamespace(
        board=np.broadcast_to(maps[:, None, 0], (n, 4, BOARD, BOARD)),
        bomb_blast_strength=np.broadcast_to(maps[:, None, 1], (n, 4, BOARD, BOARD)),
        bomb_life=np.broadcast_to(maps[:, None, 2], (n, 4, BOARD, BOARD)),
        position=np.broadcast_to(position[:, None], (n, 4, 2)),
    )
    planes, one_hot = encode_e4(obs, seat.astype(np.int64)[:, None], prev.astype(np.int64)[:, None])
    return planes[:, 0], one_hot[:, 0]


# -- per-slot state ------------------------------------------------------------


class SlotState:
    """What the learner keeps per game slot and learner column: previous actions and the open transition."""

    def __init__(self, num_slots: int = 0) -> None:
        B = num_slots
        self.episode = np.zeros(B, dtype=np.int64)
        self.prev = np.full((B, 2), -1, dtype=np.int8)
        self.open = np.zeros((B, 2), dtype=np.bool_)  # an unstored trainee transition starts here
        self.maps = np.zeros((B, 2, MAPS_KEPT, BOARD, BOARD), dtype=np.int8)
        self.position = np.zeros((B, 2, 2), dtype=np.int8)
        self.seat = np.zeros((B, 2), dtype=np.int8)
        self.prev_at_open = np.full((B, 2), -1, dtype=np.int8)
        self.action = np.zeros((B, 2), dtype=np.int8)

    def arrays(self) -> dict[str, np.ndarray]:
        return dict(vars(self))

    def grow(self, num_slots: int) -> None:
        """At least num_slots slots; existing slots keep their state."""
        B = len(self.episode)
        if num_slots <= B:
            return
        bigger = SlotState(num_slots)
        for name, value in self.arrays().items():
            getattr(bigger, name)[:B] = value
        vars(self).update(bigger.arrays())

    def clear(self, games: np.ndarray) -> None:
        self.prev[games] = -1
        self.open[games] = False


# -- the learner -----------------------------------------------------------------


class DQNLearner(Learner):
    """Multi-agent DQN (Egorov 2016): one Q-network, one teammate trained at a time, the other frozen."""

    description = "multi-agent DQN after Egorov: one Q-network, one teammate trained at a time (docs/PROTOCOL.md#dqn)"
    profiles = PROFILES  # its profile configs, read by the harness before building it (told the run's length)

    def __init__(self, profile: str = "cpu", seed: int = 0, device: str = "cpu", **overrides) -> None:
        self.config: DQNConfig = make_config(PROFILES, profile, overrides)
        check_switch("action_filter", self.config.action_filter)
        if self.config.action_filter:
            self.description = f"{self.description}; with the action filter"
        self.seed = int(seed)
        self.device = resolve_device(device)
        with seeded_init(self.seed, INIT_KEY):
            self.q = QNetwork()
        self.q.to(self.device).eval()
        self.target = copy.deepcopy(self.q).requires_grad_(False)  # Q^past: running BN statistics
        self.fixed = copy.deepcopy(self.q).requires_grad_(False)  # theta_fixed: the teammate's policy
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=self.config.learning_rate)
        cells = (MAPS_KEPT, BOARD, BOARD)
        fields = {
            "maps": (cells, np.int8),
            "position": ((2,), np.int8),
            "seat": ((), np.int8),
            "prev": ((), np.int8),
            "action": ((), np.int8),
            "reward": ((), np.float32),
            "done": ((), np.bool_),
            "next_maps": (cells, np.int8),
            "next_position": ((2,), np.int8),
        }
        if self.config.action_filter:  # the next state's safe actions, for the target's max
            fields["next_safe"] = ((NUM_ACTIONS,), np.bool_)
        self.replay = ReplayBuffer(self.config.replay_capacity, fields)
        self.explore_rng = numpy_generator(self.seed, EXPLORE_KEY)
        self.replay_rng = numpy_generator(self.seed, REPLAY_KEY)
        self.gradient_steps = 0
        self.decay_from: int | None = None  # the episode where eps starts to decay (see `epsilon`)
        self.fixed_round = 0  # the Egorov round whose start last copied theta into theta_fixed
        self.training = True
        self.slots = SlotState()
        self.log: list[dict] = []  # one row per round of episodes that had gradient steps (`curves`)
        self._since = {"steps": 0, "loss": 0.0, "q": 0.0}

    # -- schedule --------------------------------------------------------------

    def epsilon(self, episode: np.ndarray | int) -> np.ndarray:
        """eps_start until `decay_from` (the first round to start after the first gradient step), then linear to
        eps_end over eps_fraction of the episodes left, then eps_end: a decay before learning would fill the
        replay with the untrained greedy policy's play."""
        c = self.config
        episode = np.asarray(episode, dtype=np.float64)
        if self.decay_from is None:
            return np.full(episode.shape, c.eps_start)
        span = max(c.eps_fraction * (c.total_episodes - self.decay_from), 1e-9)
        frac = np.clip((episode - self.decay_from) / span, 0.0, 1.0)
        return c.eps_start + (c.eps_end - c.eps_start) * frac

    def trainee_column(self, episode: np.ndarray) -> np.ndarray:
        """0 or 1 per slot: the learner column being trained in that episode's round."""
        return (np.asarray(episode, dtype=np.int64) // self.config.round_length) % 2

    # -- Learner hooks ---------------------------------------------------------

    def train(self) -> None:
        self.training = True

    def eval(self) -> None:
        self.training = False

    def reset(self, games: np.ndarray) -> None:
        games = np.atleast_1d(np.asarray(games, dtype=np.int64))
        if games.size:
            self.slots.grow(int(games.max()) + 1)
            self.slots.clear(games)

    def milestones(self) -> list[int]:
        """Every Egorov round's start: the harness ends its batches there, so a batch never mixes two rounds."""
        k = self.config.round_length
        return list(range(k, self.config.total_episodes, k))

    def start_round(self, first_episode: int, num_episodes: int) -> None:
        """New episodes in slots 0..n-1; when they open a new Egorov round, theta_fixed <- theta; the first round
        after the first gradient step starts the eps decay."""
        n = int(num_episodes)
        if self.decay_from is None and self.gradient_steps > 0:
            self.decay_from = int(first_episode)
        self.slots.grow(n)
        self.slots.episode[:n] = int(first_episode) + np.arange(n)
        self.slots.clear(np.arange(n))
        if self._since["steps"]:
            k = self._since["steps"]
            row = {"episodes": int(first_episode), "gradient_steps": self.gradient_steps, "steps_in_round": k}
            self.log.append({**row, "loss": self._since["loss"] / k, "q": self._since["q"] / k})
            self._since = {"steps": 0, "loss": 0.0, "q": 0.0}
        latest = (int(first_episode) + n - 1) // self.config.round_length
        if latest > self.fixed_round:
            self.fixed.load_state_dict(self.q.state_dict())
            self.fixed_round = latest

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        """Trainee eps-greedy with theta, teammate greedy with theta_fixed (greedy theta for both in eval mode);
        with the action filter every choice, greedy or random, is among the seat's safe actions."""
        seats = np.asarray(seats, dtype=np.int64)
        acting = np.asarray(acting, dtype=np.bool_)
        B = seats.shape[0]
        self.slots.grow(B)
        s = self.slots
        out = np.zeros((B, 2), dtype=np.int64)
        if not acting.any():
            return out
        planes, one_hot = encode_e4(obs, seats, s.prev[:B])
        if not self.training:
            safe = acting_safe(obs, seats, acting, self.config.action_filter)
            out[acting] = greedy_actions(self.q, planes[acting], one_hot[acting], self.device, safe)
            return out
        safe_all = safe_actions(obs, seats) if self.config.action_filter else None  # bool[B, 2, 6]
        safe = lambda rows: None if safe_all is None else safe_all[rows]  # noqa: E731
        episode = s.episode[:B]
        trainee = acting & (np.arange(2)[None, :] == self.trainee_column(episode)[:, None])
        mate = acting & ~trainee
        out[mate] = greedy_actions(self.fixed, planes[mate], one_hot[mate], self.device, safe(mate))
        greedy = greedy_actions(self.q, planes[trainee], one_hot[trainee], self.device, safe(trainee))
        g, j = np.nonzero(trainee)
        n = len(g)
        explore = self.explore_rng.random(n) < self.epsilon(episode[g])
        random_action = random_safe(self.explore_rng, safe(trainee), n)
        out[g, j] = np.where(explore, random_action, greedy)
        # remember where each trainee transition starts
        sg = seats[g, j]
        s.maps[g, j] = obs.maps[g, sg, :MAPS_KEPT]
        s.position[g, j] = obs.position[g, sg]
        s.seat[g, j] = sg
        s.prev_at_open[g, j] = s.prev[g, j]
        s.open[g, j] = True
        return out

    def observe(self, step: TrainStep) -> None:
        """Store the trainee transitions that completed; remember every seat's executed action. With the action
        filter each keeps its next state's safe actions; a terminal one's are stored too but never read (the
        target's 1 - done zeroes them), and a dead seat's are all six (the filter keeps them for the dead)."""
        B = step.seats.shape[0]
        self.slots.grow(B)
        s = self.slots
        rows = np.arange(B)[:, None]
        executed = step.actions[rows, step.seats].astype(np.int8)  # [B, 2]
        s.action[:B][step.acted] = executed[step.acted]
        s.prev[:B][step.acted] = executed[step.acted]
        g, j = np.nonzero(step.complete & s.open[:B])
        if len(g):
            seat = s.seat[g, j].astype(np.int64)
            columns = {}
            if self.config.action_filter:
                columns["next_safe"] = safe_actions(step.obs, step.seats)[g, j]
            self.replay.add(
                maps=s.maps[g, j],
                position=s.position[g, j],
                seat=s.seat[g, j],
                prev=s.prev_at_open[g, j],
                action=s.action[g, j],
                reward=step.reward[g, j].astype(np.float32),
                done=step.terminal[g, j],
                next_maps=step.obs.maps[g, seat, :MAPS_KEPT],
                next_position=step.obs.position[g, seat],
                **columns,
            )
            s.open[g, j] = False
        s.open[:B][step.game_done] = False

    def update(self) -> dict:
        """The gradient steps due: one per train_every trainee transitions once learning_starts are stored."""
        c = self.config
        if self.replay.added < c.learning_starts or not self.training:
            return {}
        due = (self.replay.added - c.learning_starts) // c.train_every + 1 - self.gradient_steps
        losses, qs = [], []
        for _ in range(max(due, 0)):
            loss, q = self.gradient_step()
            losses.append(loss)
            qs.append(q)
        if not losses:
            return {}
        self._since["steps"] += len(losses)
        self._since["loss"] += float(np.sum(losses))
        self._since["q"] += float(np.sum(qs))
        return {"loss": float(np.mean(losses)), "q": float(np.mean(qs)), "gradient_steps": self.gradient_steps}

    def gradient_step(self, batch: dict[str, np.ndarray] | None = None) -> tuple[float, float]:
        """One DQN step, Huber(Q(s, a), r + gamma (1 - done) max Q_target(s', .)), on a uniform minibatch
        (or on `batch`, replay columns); its loss and mean Q(s, a) before the step."""
        c = self.config
        if batch is None:
            batch = self.replay.get(self.replay.sample(self.replay_rng, c.batch_size))
        loss, q_sa = self.loss(batch, train=True)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.gradient_steps += 1
        if self.gradient_steps % c.target_every == 0:
            self.target.load_state_dict(self.q.state_dict())
        return float(loss.detach()), float(q_sa.detach().mean())

    def loss(self, batch: dict[str, np.ndarray], train: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """The Huber loss on a batch of replay entries and Q(s, a); batch statistics when train, else running.
        With the action filter the target's max is over the next state's safe actions (the batch's `next_safe`)."""
        c, dev = self.config, self.device
        if c.action_filter and "next_safe" not in batch:
            raise ValueError("with the action filter on, the DQN loss needs each transition's next mask ('next_safe')")
        planes, one_hot = encode_stored(batch["maps"], batch["position"], batch["seat"], batch["prev"])
        next_planes, next_one_hot = encode_stored(
            batch["next_maps"], batch["next_position"], batch["seat"], batch["action"]
        )
        action = torch.from_numpy(batch["action"].astype(np.int64)).to(dev)
        reward = torch.from_numpy(batch["reward"]).to(dev)
        not_done = torch.from_numpy(~batch["done"]).to(dev, torch.float32)
        with torch.no_grad():
            next_q = self.target(torch.from_numpy(next_planes).to(dev), torch.from_numpy(next_one_hot).to(dev))
            if c.action_filter:
                next_q = masked(next_q, torch.from_numpy(batch["next_safe"]).to(dev))
            y = reward + c.gamma * not_done * next_q.max(dim=1).values
        self.q.train(train)
        try:
            q = self.q(torch.from_numpy(planes).to(dev), torch.from_numpy(one_hot).to(dev))
        finally:
            self.q.eval()
        q_sa = q.gather(1, action[:, None])[:, 0]
        return F.huber_loss(q_sa, y, delta=c.huber_delta), q_sa

    def curves(self) -> dict[str, list[dict]]:
        """Mean loss and Q(s, a) of the gradient steps of each round of episodes, by episodes done."""
        rows = list(self.log)
        k = self._since["steps"]
        if k:  # the round just played
            done = int(self.slots.episode.max()) + 1 if len(self.slots.episode) else 0
            row = {"episodes": done, "gradient_steps": self.gradient_steps, "steps_in_round": k}
            rows.append({**row, "loss": self._since["loss"] / k, "q": self._since["q"] / k})
        return {"loss": rows}

    def greedy_agent(self) -> Agent:
        return DQNGreedyAgent(copy.deepcopy(self.q).eval(), self.device, self.config.action_filter)

    # -- checkpoints -------------------------------------------------------------

    CHECKPOINT_PARTS = ("q", "target", "fixed", "optimizer", "replay", "explore_rng", "replay_rng")

    def state_dict(self) -> dict:
        return checkpoint_parts(self, self.CHECKPOINT_PARTS) | {
            "seed": self.seed,
            "gradient_steps": self.gradient_steps,
            "decay_from": self.decay_from,
            "fixed_round": self.fixed_round,
            "training": self.training,
            "slots": {k: v.copy() for k, v in self.slots.arrays().items()},
            "log": copy.deepcopy(self.log),
            "since": dict(self._since),
        }

    def load_state_dict(self, state: dict) -> None:
        restore_parts(self, state, self.CHECKPOINT_PARTS, "DQN")
        self.gradient_steps = int(state["gradient_steps"])
        self.decay_from = None if state["decay_from"] is None else int(state["decay_from"])
        self.fixed_round = int(state["fixed_round"])
        self.training = bool(state["training"])
        self.slots = SlotState()
        vars(self.slots).update({k: np.array(v) for k, v in state["slots"].items()})
        self.log = copy.deepcopy(state["log"])
        self._since = dict(state["since"])


class DQNGreedyAgent(Agent):
    """Both seats greedy with a snapshot of theta (running BN statistics), over the safe actions when the learner
    has the action filter on; its own previous actions per slot."""

    description = "DQN, greedy with a snapshot of the learner's Q-network"

    def __init__(self, net: QNetwork, device: torch.device | str = "cpu", action_filter: bool = False) -> None:
        self.net = net
        self.device = torch.device(device)
        self.action_filter = bool(action_filter)
        if self.action_filter:
            self.description = f"{self.description}; with the action filter"
        self.prev = np.full((0, 4), -1, dtype=np.int8)  # [slot, column]

    def _grow(self, num_slots: int) -> None:
        if num_slots > len(self.prev):
            prev = np.full((num_slots, 4), -1, dtype=np.int8)
            prev[: len(self.prev)] = self.prev
            self.prev = prev

    def reset(self, games: np.ndarray) -> None:
        games = np.atleast_1d(np.asarray(games, dtype=np.int64))
        if games.size:
            self._grow(int(games.max()) + 1)
            self.prev[games] = -1

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        seats = np.asarray(seats, dtype=np.int64)
        acting = np.asarray(acting, dtype=np.bool_)
        B, k = seats.shape
        self._grow(B)
        out = np.zeros((B, k), dtype=np.int64)
        if acting.any():
            planes, one_hot = encode_e4(obs, seats, self.prev[:B, :k])
            safe = acting_safe(obs, seats, acting, self.action_filter)
            out[acting] = greedy_actions(self.net, planes[acting], one_hot[acting], self.device, safe)
            self.prev[:B, :k][acting] = out[acting]
        return out
