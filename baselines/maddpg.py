"""MADDPG after Lowe et al. 2017 (docs/PROTOCOL.md#maddpg): two learners, decentralised actors, centralised critics.

Each learning agent (column 0 and column 1 of `seats`: the lower and the
higher seat of the learners' team) has its own actor, E_flat (372) -> 5 x 128
-> 6 logits, and its own critic, which sees every agent's E_flat in seat order
and every agent's action vector (1512 -> 3 x 128 -> 1). Six discrete actions go
through the Gumbel-softmax device of docs/PROTOCOL.md#gumbel-ddpg: the executed action is the argmax of
a soft sample y = softmax(l + g), the critic is fed y, and the actor is trained
through the reparameterised sample. Evaluation plays argmax of the logits.

The two learners' networks are kept as ensembles (weights stacked along a
leading member axis and applied with one batched matmul), so acting is one
forward pass for every game and both seats, and one update trains both
learners at once; members never share a parameter, and Adam is element-wise,
so this is exactly two separate learners with two separate optimisers.

Replay holds joint team steps. See `MADDPGLearner` for how per-learner
terminal flags (the dead-agent rule) live inside those joint entries.

`action_filter` (off by default, a departure from the paper; on, the run's config and the descriptions say so)
masks each actor's logits with the action filter (magnet.agents.action_filter) before the Gumbel-softmax or the
argmax: the actions that lead to certain death get a relaxed sample of 0, so they are never executed, in training
or by the greedy player. Each joint entry then keeps both learners' masks (`safe`), so the update's actor step
samples under the mask its state was played with and the target actors act under the next entry's (a column only
with the filter on: a run with it off draws, stores and learns exactly as before). The logit penalty reads the
unmasked logits, which stay the actor's own output.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
import torch
from torch import nn

from magnet.agents import Agent, GameStreams, Learner, TrainStep
from magnet.agents.action_filter import safe_actions
from magnet.agents.encodings import FLAT_DIVISOR, FLAT_SIZE, encode_flat, flat_numerators
from magnet.agents.learning import (
    ReplayBuffer,
    check_switch,
    checkpoint_parts,
    frozen,
    gumbel_softmax,
    make_config,
    masked,
    numpy_generator,
    polyak,
    resolve_device,
    restore_parts,
    seeded_init,
    torch_generator,
)
from magnet.pommerman import Observations
from magnet.pommerman.constants import NUM_ACTIONS


@dataclass(frozen=True)
class MADDPGConfig:
    """Hyper-parameters (docs/PROTOCOL.md#maddpg): the MADDPG reference code's, but for the learning rates and gamma."""

    profile: str = "paper"
    actor_hidden: tuple[int, ...] = (128, 128, 128, 128, 128)  # "5 fully connected layers with 128 neurons"
    critic_hidden: tuple[int, ...] = (128, 128, 128)  # "a 3 layer network with 128 neurons in each layer"
    critic_scope: str = "all"  # "all": all obs + all actions; "team": learners' obs + actions; "paper": own obs + all
    actor_lr: float = 1e-3  # 1e-2 in the particle tasks
    critic_lr: float = 1e-3
    gamma: float = 0.99  # 0.95 in the particle tasks; Pommerman episodes run to 800 steps
    tau: float = 0.01  # polyak step of both target networks, after every update
    minibatch: int = 1024
    replay_capacity: int = 1_000_000  # joint team steps
    warmup: int = 10_000  # stored team steps before the first update
    update_every: int = 100  # environment steps (team steps of one game) between updates
    grad_clip: float = 0.5  # clip-by-norm of each gradient tensor, per learner (the reference's minimize_and_clip)
    logit_penalty: float = 1e-3  # weight of mean(l^2) in the actor loss
    gumbel_tau: float = 1.0
    action_filter: bool = False  # mask the actors' logits with the action filter (module docstring)


PROFILES = {
    "paper": MADDPGConfig(),
    "cpu": MADDPGConfig(
        profile="cpu",
        replay_capacity=200_000,  # a plain cpu reduction (docs/PROTOCOL.md#cpu-departures): replay 1e6 -> 2e5
        warmup=500,  # docs/PROTOCOL.md#cpu-departures: a cpu run plays 1,500-3,000 team steps in all
        update_every=4,  # docs/PROTOCOL.md#cpu-departures: a few hundred updates in such a run, not a handful
    ),
}
CRITIC_SCOPES = ("all", "team", "paper")

# The replay keeps E_flat's int8 numerators (magnet.agents.encodings.flat_numerators) and decodes them with the
# same float32 division encode_flat does, so a stored observation is bit for bit what acting saw.
_ALL_SEATS = np.arange(4, dtype=np.int64)
_SLOT_FIELDS = ("last_obs", "x", "y", "alive", "prev_pos", "prev_serial", "awaiting", "last_pos", "last_serial")


class EnsembleMLP(nn.Module):
    """`members` independent MLPs applied with one batched matmul per layer: member k maps x[k] to out[k].

    Each member is initialised as its own stack of nn.Linear layers (PyTorch's default initialisation), built
    member after member, so member 0's weights do not depend on how many members there are.
    """

    def __init__(self, members: int, sizes: tuple[int, ...]) -> None:
        super().__init__()
        built = [[nn.Linear(a, b) for a, b in pairwise(sizes)] for _ in range(members)]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.stack([m[i].weight.detach().T for m in built]).contiguous())
            for i in range(len(sizes) - 1)
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.stack([m[i].bias.detach()[None, :] for m in built]).contiguous())
            for i in range(len(sizes) - 1)
        )

    def forward(self, x: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        """x [members, N, in] -> [members, N, out]; ReLU after every hidden layer, linear output.

        With `extra`, the input is concat(x, extra) without building it: the first layer applies its leading rows
        to x and the rest to extra, so a gradient wanted only for extra (the critic's actions) never computes one
        for the large x.
        """
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if i == 0 and extra is not None:
                k = x.shape[-1]
                x = torch.baddbmm(b, x, w[:, :k]) + torch.bmm(extra, w[:, k:])
            else:
                x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

    def member_parameters(self) -> int:
        return sum(p[0].numel() for p in self.parameters())


def clip_per_member(params, max_norm: float) -> None:
    """Clip each member's slice of each gradient tensor to norm `max_norm` (tf.clip_by_norm, per learner)."""
    for p in params:
        if p.grad is None:
            continue
        norm = p.grad.flatten(1).norm(dim=1)
        scale = max_norm / torch.clamp(norm, min=max_norm)
        p.grad.mul_(scale.view(-1, *([1] * (p.grad.dim() - 1))))


def _one_hot(actions: torch.Tensor) -> torch.Tensor:
    """float one-hot [..., 6] of actions, all zero where the action is -1 (the agent did not act)."""
    return torch.nn.functional.one_hot(actions.clamp_min(0), NUM_ACTIONS).float() * (actions >= 0)[..., None]


def member_safe(obs: Observations, seats: np.ndarray, on: bool, device: torch.device) -> torch.Tensor | None:
    """The action filter's bool[2, B, 6] for the learners' seats (member k: column k), laid out as the actors'
    logits; None when the filter is off."""
    if not on:
        return None
    return torch.from_numpy(np.ascontiguousarray(safe_actions(obs, seats).transpose(1, 0, 2))).to(device)


class MADDPGGreedy(Agent):
    """The evaluation player: argmax of each learner's actor logits (masked by the action filter when the
    learner's is on), on a copy of the weights; draws nothing."""

    description = "MADDPG greedy player (argmax of the actors' logits)"

    def __init__(self, actor: EnsembleMLP, device: torch.device, action_filter: bool = False) -> None:
        self.actor = actor
        self.device = device
        self.action_filter = bool(action_filter)
        if self.action_filter:
            self.description = f"{self.description}; with the action filter"

    @torch.no_grad()
    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        x = torch.from_numpy(encode_flat(obs, seats)).to(self.device).transpose(0, 1)  # [2, B, 372]
        safe = member_safe(obs, seats, self.action_filter, self.device)
        actions = masked(self.actor(x), safe).argmax(-1).T.cpu().numpy()
        return np.where(acting, actions, 0).astype(np.int64)


class MADDPGLearner(Learner):
    """Two MADDPG learners for the learners' team (registry name `maddpg`).

    Replay: one joint entry per team step of a running game (docs/PROTOCOL.md#maddpg). It
    holds x_t (all four agents' E_flat numerators, int8[4, 372], in seat order;
    a dead agent keeps its last observation, the one it last acted on), the
    learners' relaxed samples y (zeros for a learner that did not act), every
    seat's executed action (-1 for a seat that did not act, so it contributes a
    zero action vector), the learners' seats, and per learner column j:
    `reward[j]`, `done[j]`, `ready[j]`. The next state is not stored again:
    `next` is the ring position of the same game's next team step, which holds
    x_{t+1} and the opponents' logged next actions (their y' in the target).

    Entry t is learner j's transition when j acted at t. It is marked `ready`
    (sampleable for j) once it is complete: a living learner's transition is
    complete at t+1 and ready when entry t+1 is linked (at the next step); a
    learner that died keeps its last entry pending until the game ends, then
    that entry gets the team's final reward, `done[j]` and `ready[j]`
    (TrainStep's `complete` / `terminal` / `reward`), while its teammate's later
    entries keep coming with this learner's action at zero. A learner whose
    last transition is terminal has no next state, so `next` is only read where
    (1 - done) keeps it. Each learner samples its minibatch from its own ready
    entries; the other learner's action at t is the stored y (or zero), as in
    the reference (other agents' actions come from the replay).

    An entry evicted by the FIFO ring before it was completed is simply never
    marked (the serial numbers below guard it); with the profiles' capacities
    this does not happen.

    Updates: one update (a critic step and an actor step for both learners,
    then polyak steps of both targets) per `update_every` environment steps
    (team steps of one game, summed over the batch), once `warmup` entries are
    stored: the reference's "every 100 steps after the buffer holds enough"
    (the cpu profile: every 4 after 500, sized to its runs' few thousand steps).
    Both learners' targets are computed before either trains (a simultaneous
    update; the reference updates agents one after another).
    """

    description = "MADDPG baseline: per-agent MLP actors (Gumbel-softmax) and centralised critics"
    profiles = PROFILES  # its profile configs, read by the harness before building it (told the run's length)

    def __init__(self, profile: str = "cpu", seed: int = 0, device: str = "cpu", **overrides) -> None:
        self.config = cfg = make_config(PROFILES, profile, overrides)
        if cfg.critic_scope not in CRITIC_SCOPES:
            raise ValueError(f"unknown critic_scope {cfg.critic_scope!r}; use one of {', '.join(CRITIC_SCOPES)}")
        check_switch("action_filter", cfg.action_filter)
        if cfg.action_filter:
            self.description = f"{self.description}; with the action filter"
        self.seed = int(seed)
        self.device = resolve_device(device)
        views = {"all": 4, "team": 2, "paper": 1}[cfg.critic_scope]  # observations the critic reads
        self.critic_in = views * FLAT_SIZE + (2 if cfg.critic_scope == "team" else 4) * NUM_ACTIONS
        with seeded_init(self.seed, 1):
            self.actor = EnsembleMLP(2, (FLAT_SIZE, *cfg.actor_hidden, NUM_ACTIONS)).to(self.device)
        with seeded_init(self.seed, 2):
            self.critic = EnsembleMLP(2, (self.critic_in, *cfg.critic_hidden, 1)).to(self.device)
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr)
        self.sample_rng = numpy_generator(self.seed, 3)
        self.act_gen = torch_generator(self.seed, 4, device=self.device)
        self.update_gen = torch_generator(self.seed, 5, device=self.device)
        fields = {
            "obs": ((4, FLAT_SIZE), np.int8),
            "y": ((2, NUM_ACTIONS), np.float32),
            "actions": ((4,), np.int8),
            "seats": ((2,), np.int8),
            "reward": ((2,), np.float32),
            "done": ((2,), np.bool_),
            "ready": ((2,), np.bool_),
            "next": ((), np.int64),
        }
        if cfg.action_filter:  # the learners' safe actions at the entry's state, as they acted on it
            fields["safe"] = ((2, NUM_ACTIONS), np.bool_)
        self.replay = ReplayBuffer(cfg.replay_capacity, fields)
        self.env_steps = 0  # team steps of running games observed
        self.ticks = 0  # env_steps // update_every already accounted for
        self.updates = 0
        self.training = True
        self.history: list[dict] = []  # one row per update (the learner's own curve)
        self._resize(0)

    # -- per-slot state -------------------------------------------------------

    def _resize(self, slots: int) -> None:
        """Per-slot bookkeeping for `slots` game slots (cleared)."""
        self.slots = slots
        self.last_obs = np.zeros((slots, 4, FLAT_SIZE), np.int8)  # each seat's last observation while alive
        self.x = np.zeros((slots, 4, FLAT_SIZE), np.int8)  # x_t of the step being played
        self.y = np.zeros((slots, 2, NUM_ACTIONS), np.float32)  # learners' relaxed samples at t
        self.safe = np.ones((slots, 2, NUM_ACTIONS), np.bool_)  # with the action filter: learners' masks at t
        self.alive = np.zeros((slots, 4), np.bool_)  # who was alive at t
        self.prev_pos = np.full(slots, -1, np.int64)  # ring position / serial of the slot's previous entry
        self.prev_serial = np.full(slots, -1, np.int64)
        self.awaiting = np.zeros((slots, 2), np.bool_)  # previous entry complete for j, ready once linked
        self.last_pos = np.full((slots, 2), -1, np.int64)  # entry where learner j last acted
        self.last_serial = np.full((slots, 2), -1, np.int64)

    def _clear(self, games: np.ndarray) -> None:
        self.last_obs[games] = 0
        self.prev_pos[games] = self.prev_serial[games] = -1
        self.awaiting[games] = False
        self.last_pos[games] = self.last_serial[games] = -1

    def _ensure(self, slots: int) -> None:
        if slots > self.slots:
            self._resize(slots)

    def reset(self, games: np.ndarray) -> None:
        games = np.atleast_1d(np.asarray(games, dtype=np.int64))
        if games.size:
            self._ensure(int(games.max()) + 1)
            self._clear(games)

    def start_round(self, first_episode: int, num_episodes: int) -> None:
        self._ensure(num_episodes)
        self._clear(np.arange(num_episodes))

    def train(self) -> None:
        self.training = True

    def eval(self) -> None:
        self.training = False

    # -- acting ---------------------------------------------------------------

    @torch.no_grad()
    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        """Training: argmax of a Gumbel-softmax sample per acting seat (noise drawn only for those); eval: argmax;
        with the action filter both over the logits masked to the seat's safe actions."""
        B = seats.shape[0]
        num = flat_numerators(obs, np.broadcast_to(_ALL_SEATS, (B, 4)))  # all four seats, for the critics
        own = self._decode(num[np.arange(B)[None, :], seats.T])  # [2, B, 372], member k's rows in one block
        safe = member_safe(obs, seats, self.config.action_filter, self.device)
        logits = masked(self.actor(own), safe)  # [2, B, 6]
        if not self.training:
            return np.where(acting, logits.argmax(-1).T.cpu().numpy(), 0).astype(np.int64)
        if acting.all():  # the same draws in the same order as the masked form below, without its copies
            y = gumbel_softmax(logits, self.act_gen, self.config.gumbel_tau)
        else:
            mask = torch.from_numpy(np.ascontiguousarray(acting.T)).to(self.device)
            y = torch.zeros_like(logits)
            y[mask] = gumbel_softmax(logits[mask], self.act_gen, self.config.gumbel_tau)
        y = y.transpose(0, 1).cpu().numpy()  # [B, 2, 6]
        self._ensure(B)
        alive = obs.alive[:B] == 1
        self.last_obs[:B][alive] = num[alive]
        self.x[:B] = self.last_obs[:B]
        self.y[:B] = y
        if safe is not None:
            self.safe[:B] = safe.transpose(0, 1).cpu().numpy()
        self.alive[:B] = alive
        return np.where(acting, y.argmax(-1), 0).astype(np.int64)

    # -- storing --------------------------------------------------------------

    def _present(self, serial: np.ndarray) -> np.ndarray:
        """Whether entries with these serial numbers are still in the ring (not yet overwritten)."""
        return (serial >= 0) & (self.replay.added - serial <= self.replay.capacity)

    def observe(self, step: TrainStep) -> None:
        data = self.replay.data
        B = step.seats.shape[0]
        g = np.flatnonzero(step.running)
        if g.size:
            actions = np.where(self.alive[g], step.actions[g], -1).astype(np.int8)  # alive at t = acted at t
            y = self.y[g] * step.acted[g][:, :, None]
            serial = self.replay.added + np.arange(g.size)
            columns = {"safe": self.safe[g]} if self.config.action_filter else {}
            pos = self.replay.add(
                obs=self.x[g], y=y, actions=actions, seats=step.seats[g].astype(np.int8),
                reward=np.zeros((g.size, 2), np.float32), done=np.zeros((g.size, 2), np.bool_),
                ready=np.zeros((g.size, 2), np.bool_), next=np.full(g.size, -1, np.int64), **columns,
            )  # fmt: skip
            self.env_steps += int(g.size)
            # link the previous team step of these games to this one; its completed transitions become ready
            linked = self._present(self.prev_serial[g])
            prev = self.prev_pos[g][linked]
            data["next"][prev] = pos[linked]
            data["ready"][prev] |= self.awaiting[g][linked]
            self.awaiting[g] = False
            self.prev_pos[g], self.prev_serial[g] = pos, serial
            acted = step.acted[g]
            self.last_pos[g] = np.where(acted, pos[:, None], self.last_pos[g])
            self.last_serial[g] = np.where(acted, serial[:, None], self.last_serial[g])
        # transitions that complete now: terminal ones are final at once, the others wait for the next entry
        done_now = step.complete & step.terminal
        gg, jj = np.nonzero(done_now)
        keep = self._present(self.last_serial[gg, jj])
        gg, jj = gg[keep], jj[keep]
        p = self.last_pos[gg, jj]
        data["reward"][p, jj] = step.reward[gg, jj]
        data["done"][p, jj] = True
        data["ready"][p, jj] = True
        self.awaiting[:B] |= step.complete & ~step.terminal
        self.last_pos[gg, jj] = self.last_serial[gg, jj] = -1

    # -- learning -------------------------------------------------------------

    def update(self) -> dict:
        ticks = self.env_steps // self.config.update_every
        due, self.ticks = ticks - self.ticks, ticks
        if due <= 0 or len(self.replay) < self.config.warmup:
            return {}
        ready = self.replay.data["ready"][: len(self.replay)]
        if not ready.any(axis=0).all():
            return {}
        for _ in range(due):
            stats = self._update_once(ready)
        return stats

    def _decode(self, num: np.ndarray) -> torch.Tensor:
        """E_flat [..., k * 372] from stored numerators: the float32 division encode_flat does, so bit for bit what
        acting saw (on the CPU numpy's conversion and division, about 3x torch's at a minibatch's size)."""
        divisor = np.tile(FLAT_DIVISOR, num.shape[-1] // FLAT_SIZE)
        if self.device.type == "cpu":
            flat = num.astype(np.float32)
            return torch.from_numpy(np.divide(flat, divisor, out=flat))
        x = torch.from_numpy(np.ascontiguousarray(num)).to(self.device).float()
        return x / torch.from_numpy(divisor).to(self.device)

    def _critic_views(self, obs: np.ndarray, seats: np.ndarray) -> np.ndarray:
        """The numerators the critics read [2, N, views * 372] from obs [2, N, 4, 372] per `critic_scope`."""
        M, N = obs.shape[:2]
        if self.config.critic_scope == "all":
            return obs.reshape(M, N, -1)
        rows = np.arange(M)[:, None, None], np.arange(N)[None, :, None]
        if self.config.critic_scope == "team":
            return obs[rows[0], rows[1], seats].reshape(M, N, -1)
        return obs[np.arange(M)[:, None], np.arange(N), seats[[0, 1], :, [0, 1]]]  # member i: learner i's own

    def _batch(self, ready: np.ndarray) -> dict[str, torch.Tensor]:
        """Learner i's minibatch in member i (leading axis 2): its own ready entries and their next entries; with
        the action filter also the masks its actor and the target actors sample under (`safe`, `safe_next`)."""
        n = self.config.minibatch
        idx = np.empty((2, n), np.int64)
        for i in range(2):
            own = np.flatnonzero(ready[:, i])
            idx[i] = own[self.sample_rng.integers(0, own.size, n)]
        now = self.replay.get(idx)
        nxt = self.replay.get(np.where(now["next"] >= 0, now["next"], idx))  # a terminal entry's is never read
        seats_np = now["seats"].astype(np.int64)
        member, rows = np.arange(2)[:, None], np.arange(n)[None, :]
        # actor inputs: learner i's own observation in batch i; learner m's next observation in both batches
        own = now["obs"][member, rows, seats_np[[0, 1], :, [0, 1]]]
        own_next = np.stack([nxt["obs"][member, rows, seats_np[..., m]] for m in range(2)])  # [m, i, N, 372]
        t = lambda a, dtype=None: torch.from_numpy(np.ascontiguousarray(a)).to(self.device, dtype)  # noqa: E731
        seats = t(seats_np)
        seat_mask = torch.nn.functional.one_hot(seats, 4).float()  # [2, N, learner column, seat]
        opponent_seat = 1 - seat_mask.sum(2)[..., None]  # [2, N, 4, 1]
        next_actions = t(nxt["actions"], torch.int64)
        masks = {}
        if self.config.action_filter:
            masks["safe"] = t(now["safe"][[0, 1], :, [0, 1]])  # member i: learner i's own mask at t
            safe_next = np.stack([nxt["safe"][:, :, m] for m in range(2)])  # [m, i, N, 6], as own_next
            masks["safe_next"] = t(safe_next.reshape(2, 2 * n, NUM_ACTIONS))
        return masks | {
            "critic_obs": self._decode(self._critic_views(now["obs"], seats_np)),
            "critic_obs_next": self._decode(self._critic_views(nxt["obs"], seats_np)),
            "own": self._decode(own),
            "own_next": self._decode(own_next.reshape(2, 2 * n, FLAT_SIZE)),
            "seats": seats,
            "seat_mask": seat_mask,
            "y": t(now["y"]),
            "opp": _one_hot(t(now["actions"], torch.int64)) * opponent_seat,  # executed, zero where not acted
            "learners_next": (next_actions.gather(2, seats) >= 0).float(),  # [i, N, m]: learner m acted at t+1
            "opp_next": _one_hot(next_actions) * opponent_seat,  # logged next actions: the opponents' y'
            "reward": t(now["reward"][[0, 1], :, [0, 1]]),  # member i: learner i's own reward and flag
            "done": t(now["done"][[0, 1], :, [0, 1]], torch.float32),
        }

    def _actions(self, b: dict, opponents: torch.Tensor, y0: torch.Tensor, y1: torch.Tensor) -> torch.Tensor:
        """The critics' action input [2, N, 24 or 12]: seat-order vectors, learner 0's and 1's y at their seats."""
        mask = b["seat_mask"][..., None]
        acts = opponents + mask[:, :, 0] * y0[:, :, None] + mask[:, :, 1] * y1[:, :, None]  # [2, N, 4, 6]
        if self.config.critic_scope == "team":
            acts = acts.gather(2, b["seats"][..., None].expand(-1, -1, -1, NUM_ACTIONS))
        return acts.flatten(2)

    def _update_once(self, ready: np.ndarray) -> dict:
        return self._learn(self._batch(ready))

    @torch.no_grad()
    def _target(self, b: dict) -> torch.Tensor:
        """r + gamma (1 - done) Q'(x', y'): learners' y' sampled from the target actors, opponents' y' logged."""
        cfg = self.config
        logits_next = self.target_actor(b["own_next"])  # member m: learner m's next observations, both batches
        logits_next = masked(logits_next, b["safe_next"] if cfg.action_filter else None)
        y_next = gumbel_softmax(logits_next, self.update_gen, cfg.gumbel_tau).reshape(2, 2, -1, NUM_ACTIONS)
        y_next = y_next * b["learners_next"].permute(2, 0, 1)[..., None]  # a dead learner's y' is zero
        acts = self._actions(b, b["opp_next"], y_next[0], y_next[1])
        q_next = self.target_critic(b["critic_obs_next"], acts).squeeze(-1)
        return b["reward"] + cfg.gamma * (1 - b["done"]) * q_next

    def _critic_loss(self, b: dict, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per learner: mean (Q_i(x, y_1..y_4) - target)^2 over its minibatch, and the Q values."""
        y = b["y"]
        q = self.critic(b["critic_obs"], self._actions(b, b["opp"], y[:, :, 0], y[:, :, 1])).squeeze(-1)
        return ((q - target) ** 2).mean(1), q

    def _learn(self, b: dict) -> dict:
        """One MADDPG update of both learners on minibatch b: critic step, actor step, polyak steps."""
        cfg, y = self.config, b["y"]
        critic_loss, q = self._critic_loss(b, self._target(b))
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.sum().backward()
        clip_per_member(self.critic.parameters(), cfg.grad_clip)
        self.critic_opt.step()

        logits = self.actor(b["own"])
        safe = b["safe"] if cfg.action_filter else None
        y_new = gumbel_softmax(masked(logits, safe), self.update_gen, cfg.gumbel_tau)  # reparameterised
        y0 = torch.stack([y_new[0], y[1, :, 0]])  # learner i's own batch takes its fresh sample, the other's stored y
        y1 = torch.stack([y[0, :, 1], y_new[1]])
        with frozen(self.critic):  # the actor loss differentiates through the critic, not into it
            q_actor = self.critic(b["critic_obs"], self._actions(b, b["opp"], y0, y1)).squeeze(-1)
        actor_loss = -q_actor.mean(1) + cfg.logit_penalty * (logits**2).mean((1, 2))
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.sum().backward()
        clip_per_member(self.actor.parameters(), cfg.grad_clip)
        self.actor_opt.step()

        polyak(self.target_actor, self.actor, cfg.tau)
        polyak(self.target_critic, self.critic, cfg.tau)
        self.updates += 1
        row = {"updates": self.updates, "env_steps": self.env_steps}
        for name, value in (("critic_loss", critic_loss), ("actor_loss", actor_loss), ("q", q.mean(1))):
            for i in range(2):
                row[f"{name}_{i}"] = float(value[i].detach())
        self.history.append(row)
        return row

    # -- evaluation, curves and checkpoints -------------------------------------

    def greedy_agent(self) -> Agent:
        actor = copy.deepcopy(self.actor).requires_grad_(False).eval()
        return MADDPGGreedy(actor, self.device, self.config.action_filter)

    def curves(self) -> dict[str, list[dict]]:
        return {"losses": list(self.history)}

    CHECKPOINT_PARTS = (
        "actor", "critic", "target_actor", "target_critic", "actor_opt", "critic_opt",
        "sample_rng", "act_gen", "update_gen", "replay",
    )  # fmt: skip

    def state_dict(self) -> dict:
        return checkpoint_parts(self, self.CHECKPOINT_PARTS) | {
            "counters": {"env_steps": self.env_steps, "ticks": self.ticks, "updates": self.updates},
            "training": self.training,
            "history": copy.deepcopy(self.history),
            "slots": {name: getattr(self, name).copy() for name in _SLOT_FIELDS},
        }

    def load_state_dict(self, state: dict) -> None:
        restore_parts(self, state, self.CHECKPOINT_PARTS, "MADDPG")
        counters = state["counters"]
        self.env_steps, self.ticks, self.updates = counters["env_steps"], counters["ticks"], counters["updates"]
        self.training = bool(state["training"])
        self.history = copy.deepcopy(state["history"])
        slots = state["slots"]
        self._resize(slots["x"].shape[0])
        for name, value in slots.items():
            getattr(self, name)[...] = value
