"""MAGnet as a learner: the two-stage schedule, graph training on Eq. 5 and DDPG, and the variants' factory.

One implementation serves the eight variants of docs/PROTOCOL.md#magnet-variants (`config.VARIANTS`); the
switches pick the graph network's form (SA: self-attention or MLP), whether the team shares one graph (GS)
and the actor's form (MG: message passing or MLP). Acting, shared with the greedy player, is `acting`.

Schedule (docs/PROTOCOL.md#magnet-schedule). Stage 1, the first `stage1_episodes` episodes: `behaviour()`
names the heuristic agent, which plays the learners' seats; the learner still
runs its graph network every step (eval mode: W_t is the next step's input and
smoothness target), stores graph samples and trains the graph on Eq. 5.
Stage 2: the actor plays (Gumbel-softmax DDPG, docs/PROTOCOL.md#gumbel-ddpg); the graph keeps training
on its own loss on the learners' own games and never receives RL gradients.

Storage. One ring of team steps holds what both stages need, once: both
learners' frames at t, their previous actions, W_{t-1} and W_t, the step's
events, and for stage 2 the relaxed actions, rewards and terminal flags. Graph
samples reach back to t-1 and t-2 and DDPG transitions forward to t+1 through
links to the neighbouring entries of the same game.

Action filter (`action_filter`, off by default and in every profile: a departure from the paper, whose actors
choose among all six actions; on, the run's config and the descriptions say so). The actor's logits are masked
with the action filter (magnet.agents.action_filter) wherever stage 2 picks an action: the Gumbel-softmax
sample and the greedy argmax, and the eps and warm-up random actions are drawn uniformly among the safe
actions. Each team step's mask of both learners is stored with its entry (the ring's `safe` column, there only
with the filter on, so checkpoints without the filter keep their form); the DDPG update masks the actor's
logits of the sampled state with its mask (the actor loss) and the target actor's logits of the next state
with the next state's (the critic's target), so the update scores the actions the filter lets the actor take.
The logit penalty is on the unmasked logits (the masked ones sit at the dtype's lowest value). Stage 1, where
the heuristic agent plays, is unchanged; so, with the filter off, is every number of a run.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..agents.base import Agent, Learner, TrainStep
from ..agents.learning import (
    ReplayBuffer,
    check_choice,
    check_switch,
    checkpoint_parts,
    frozen,
    gumbel_softmax,
    make_config,
    numpy_generator,
    polyak,
    resolve_device,
    restore_parts,
    seed_sequence,
    seeded_init,
    torch_generator,
)
from ..pommerman import GameStreams, Observations
from ..pommerman.constants import NUM_ACTIONS
from .acting import (
    KEY_DROPOUT,
    KEY_GRAPH0,
    KEY_GUMBEL,
    KEY_INIT,
    KEY_TRAIN,
    MAGnetPlayer,
    TeamActing,
    check_team,
    random_safe,
)
from .config import EVENT_LABELS, PROFILES, SWITCHES, VARIANTS, MAGnetConfig
from .decision import Critic, MessagePassingActor, MLPActor, graph_input
from .encoder import FRAME_SCALARS, S_ALIVE, encode_frames, frames_from_obs
from .events import NO_EVENT, detect_events, graph_loss, graph_loss_sums
from .graph import NUM_COLS, GraphStage, initial_graph

_NONE = -1  # a link to no entry


def _team_seats(seat0: np.ndarray) -> np.ndarray:
    return np.stack([seat0, seat0 + 2], axis=1).astype(np.int64)


@dataclass
class DecisionBatch:
    """Stored entries as the decision networks read them, for learner `learners[n]` of entry n: the frames
    (numpy [N, 2, ...]), both learners' E_M planes and graphs (torch [N, 2, 25, 11, 11], [N, 2, 125]), the acting
    learner's graph input g [N, 250] and planes [N, 25, 11, 11], and the filter's mask (None: filter off)."""

    maps: np.ndarray
    scal: np.ndarray
    seats: np.ndarray
    planes: torch.Tensor
    w: torch.Tensor
    learners: np.ndarray
    g: torch.Tensor
    own_planes: torch.Tensor
    safe: np.ndarray | None


class MAGnetNets(nn.Module):
    """All of one MAGnet's networks: the graph stage, the actor and the critic."""

    def __init__(self, config: MAGnetConfig) -> None:
        super().__init__()
        c = config
        self.graph = GraphStage(c.graph_sharing, c.self_attention, c.sa_layers, c.graph_dropout)
        self.actor = MessagePassingActor(c.mp_hidden, c.mp_steps) if c.message_generation else MLPActor()
        self.critic = Critic(c.critic_dropout)


class MAGnetLearner(TeamActing, Learner):
    """MAGnet (docs/PROTOCOL.md#magnet): relevance graph + decision network, trained in two stages; module doc."""

    description = "MAGnet"
    profiles = PROFILES  # its profile configs, read by the harness before building it (told the run's length)

    def __init__(self, profile: str = "cpu", seed: int = 0, device: str = "cpu", **overrides) -> None:
        self.config = c = make_config(PROFILES, profile, overrides)
        if c.kill_target_sign not in (1, -1):
            raise ValueError(f"kill_target_sign must be 1 or -1, got {c.kill_target_sign}")
        check_choice("event_label", c.event_label, EVENT_LABELS)
        share = c.graph_event_share
        if isinstance(share, bool) or not isinstance(share, int | float) or not 0 <= share <= 1:
            raise ValueError(f"graph_event_share must be a number in [0, 1], got {share!r}")
        check_switch("action_filter", c.action_filter)
        if c.action_filter:
            self.description = f"{self.description}; with the action filter"
        self.seed = int(seed)
        self.device = resolve_device(device)
        with seeded_init(self.seed, KEY_INIT):
            self.nets = MAGnetNets(c).to(self.device)
        self.graph, self.actor, self.critic = self.nets.graph, self.nets.actor, self.nets.critic
        self.target_actor = copy.deepcopy(self.actor).eval()
        self.target_critic = copy.deepcopy(self.critic).eval()
        self.graph_opt = torch.optim.Adam(self.graph.parameters(), lr=c.graph_lr, fused=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=c.critic_lr, fused=True)
        self.store = ReplayBuffer(max(c.replay_capacity, c.graph_window), self._store_fields())
        self.rng = numpy_generator(self.seed, KEY_TRAIN)
        self.gumbel = torch_generator(self.seed, KEY_GUMBEL, device=self.device)
        self._dropout_state = self._seeded_global_state(int(seed_sequence(self.seed, KEY_DROPOUT).generate_state(1)[0]))
        self.counters = {
            "episodes_started": 0,
            "team_steps": 0,
            "stage2_team_steps": 0,
            "graph_updates": 0,
            "ddpg_updates": 0,
        }
        self._history: list[dict] = []  # finished graph-loss and DDPG blocks
        self._probes: list[dict] = []  # the graph loss on fixed games (see `probe`)
        self._block: dict | None = None
        self.stage = 1
        self.training = True
        self.num_slots = None
        self.first_episode = self.round_size = 0

    def _store_fields(self) -> dict:
        """The ring's columns (module docstring): the action filter's masks only with the filter on."""
        fields = {
            "serial": ((), np.int64),
            "prev": ((), np.int64),  # entry of t-1 (_NONE at t = 0)
            "prev2": ((), np.int64),  # entry of t-2 (_NONE at t <= 1)
            "next": ((), np.int64),  # entry of t+1 (_NONE until it exists)
            "seat0": ((), np.int8),  # the team's lower seat
            "maps": ((2, 5, 11, 11), np.int8),
            "scalars": ((2, FRAME_SCALARS), np.int8),
            "prev_action": ((2,), np.int8),  # a(t-1), -1 = none
            "w_prev": ((2, NUM_COLS), np.float16),  # W_{t-1}
            "w": ((2, NUM_COLS), np.float16),  # W_t, as used for acting
            "w_ready": ((), np.bool_),
            "events": ((2, NUM_COLS), np.int8),  # the events of t (targets for W_t)
            "rows": ((2,), np.bool_),  # the row agent was alive at t-1: the graph sample has that row
            "y": ((2, NUM_ACTIONS), np.float16),  # relaxed actions (stage 2)
            "acted": ((2,), np.bool_),  # the learner acted at t in stage 2: a transition starts here
            "done": ((2,), np.bool_),  # that transition has completed
            "terminal": ((2,), np.bool_),
            "reward": ((2,), np.float32),
        }
        if self.config.action_filter:
            fields["safe"] = ((2, NUM_ACTIONS), np.bool_)  # the filter's mask of both learners at t (stage 2)
        return fields

    # -- generators -----------------------------------------------------------------------------

    def _seeded_global_state(self, seed: int) -> dict:
        with torch.random.fork_rng(devices=self._rng_devices()):
            torch.manual_seed(seed)
            return self._global_state()

    def _rng_devices(self) -> list:
        return [self.device] if self.device.type == "cuda" else []

    def _global_state(self) -> dict:
        state = {"cpu": torch.get_rng_state()}
        if self.device.type == "cuda":
            state["cuda"] = torch.cuda.get_rng_state(self.device)
        return state

    @contextlib.contextmanager
    def _dropout_rng(self) -> Iterator[None]:
        """Dropout draws from torch's global generator: run it from the learner's own saved state, restored after."""
        with torch.random.fork_rng(devices=self._rng_devices()):
            torch.set_rng_state(self._dropout_state["cpu"])
            if "cuda" in self._dropout_state:
                torch.cuda.set_rng_state(self._dropout_state["cuda"], self.device)
            try:
                yield
            finally:
                self._dropout_state = self._global_state()

    # -- schedule -------------------------------------------------------------------------------

    def train(self) -> None:
        self.training = True

    def eval(self) -> None:
        self.training = False

    def behaviour(self) -> str | None:
        return "heuristic" if self.stage == 1 else None

    def milestones(self) -> list[int]:
        return [self.config.stage1_episodes]

    def _episode_of(self, slot: int) -> int | None:
        return self.first_episode + slot

    def epsilon(self, episode: int) -> float:
        """Exploration rate of a stage-2 episode (before the warm-up ends every action is random)."""
        c = self.config
        k = max(0, episode - c.stage1_episodes)
        span = c.exploration_episodes
        if span is None:
            span = 100 if c.total_episodes is None else (c.total_episodes - c.stage1_episodes) // 10
        frac = min(1.0, k / max(1, span))
        return c.eps_start + frac * (c.eps_end - c.eps_start)

    def start_round(self, first_episode: int, num_episodes: int) -> None:
        """Episodes run in slots 0..n-1 of the next batch; the round is stage 1 when it starts in stage 1
        (the harness never lets a round straddle `stage1_episodes`, see `milestones`)."""
        self.first_episode, self.round_size = int(first_episode), int(num_episodes)
        self.stage = 1 if first_episode < self.config.stage1_episodes else 2
        self.num_slots = None  # sized to the batch at the round's first act
        self.counters["episodes_started"] = max(self.counters["episodes_started"], first_episode + num_episodes)
        self._open_block(first_episode, first_episode + num_episodes - 1)

    def _allocate(self, B: int) -> None:
        if B < self.round_size:
            raise ValueError(f"a batch of {B} games cannot hold the round's {self.round_size} episodes")
        if getattr(self, "_open", None):  # games recorded in the last round are finished
            self._records.extend(self._open.values())
        super()._allocate(B)
        c = self.config
        self.w0 = np.zeros((B, 2, NUM_COLS), np.float32)
        for g, e in enumerate(self._episodes()[: self.round_size].tolist()):
            self.w0[g] = initial_graph(numpy_generator(self.seed, KEY_GRAPH0, e), 1, c.graph_sharing)[0]
        self.cur = np.full(B, _NONE, np.int64)  # entry of the slot's latest step
        self.prv = np.full(B, _NONE, np.int64)  # entry of the step before
        self.pend = np.full((B, 2), _NONE, np.int64)  # entry where each learner last acted (stage 2)
        self.last_maps = np.zeros((B, 2, 5, 11, 11), np.int8)
        self.last_scal = np.zeros((B, 2, FRAME_SCALARS), np.int8)

    def _episodes(self) -> np.ndarray:
        return self.first_episode + np.arange(self.num_slots)

    # -- acting ---------------------------------------------------------------------------------

    def _add_entries(self, seats, maps, scal, prev_action, w_prev, events, rows, prev, prev2) -> np.ndarray:
        n = len(seats)
        serial = self.store.added + np.arange(n, dtype=np.int64)
        z2 = np.zeros((n, 2), np.bool_)
        # the filter's mask is set when the step's actor acts (stage 2); until then nothing is removed
        masks = {"safe": np.ones((n, 2, NUM_ACTIONS), np.bool_)} if self.config.action_filter else {}
        self.store.add(
            serial=serial, prev=prev, prev2=prev2, next=np.full(n, _NONE, np.int64), seat0=seats[:, 0],
            maps=maps, scalars=scal, prev_action=prev_action, w_prev=w_prev, w=np.zeros((n, 2, NUM_COLS)),
            w_ready=np.zeros(n, np.bool_), events=events, rows=rows, y=np.zeros((n, 2, NUM_ACTIONS)),
            acted=z2, done=z2, terminal=z2, reward=np.zeros((n, 2), np.float32), **masks,
        )  # fmt: skip
        return serial

    def _pos(self, serial: np.ndarray) -> np.ndarray:
        return np.asarray(serial) % self.store.capacity

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        seats = check_team(seats)
        B = obs.board.shape[0]
        if self.num_slots is None:
            self._allocate(B)
        elif self.num_slots != B:
            raise RuntimeError(f"act on a batch of {B} games in a round begun on {self.num_slots}: call start_round")
        acting = np.asarray(acting, dtype=np.bool_)
        out = np.zeros((B, 2), np.int64)
        idx = np.flatnonzero(acting.any(axis=1))
        if idx.size == 0:
            return out
        fresh = idx[self.t[idx] == 0]
        if fresh.size:  # the episode's first step: an entry for t = 0 with the random initial graph
            self.w_last[fresh] = self.w0[fresh]
            maps, scal = frames_from_obs(obs, seats[fresh], fresh)
            self.cur[fresh] = self._add_entries(
                seats[fresh], maps, scal, np.full((fresh.size, 2), -1), self.w0[fresh],
                np.zeros((fresh.size, 2, NUM_COLS)), scal[:, :, S_ALIVE] == 1, np.full(fresh.size, _NONE),
                np.full(fresh.size, _NONE),
            )  # fmt: skip
            self.last_maps[fresh], self.last_scal[fresh] = maps, scal
        w_prev = self.w_last[idx].copy()
        maps, scal, planes, w = self._team_step(obs, seats, idx)
        pos = self._pos(self.cur[idx])
        self._graph_made(pos, w_prev, w)
        if self.stage == 1:
            return out  # the heuristic agent plays; its actions reach us through observe
        safe = self._safe(obs, seats, idx)
        with torch.no_grad():
            self.actor.eval()
            logits = self._logits(self.actor, maps, scal, seats[idx], self._tensor(planes), self._tensor(w))
            logits = self._masked(logits, safe)
            if not self.training:
                a = logits.argmax(dim=-1).cpu().numpy()
                out[idx] = np.where(acting[idx], a, 0)
                return out
            y = gumbel_softmax(logits, self.gumbel, self.config.gumbel_tau, self.config.straight_through).cpu().numpy()
        n = idx.size
        u = self.rng.random((n, 2))
        if safe is None:
            random_action = self.rng.integers(0, NUM_ACTIONS, size=(n, 2))
        else:
            random_action = random_safe(self.rng, safe)
        warm = self.counters["stage2_team_steps"] < self.config.warmup_steps
        eps = np.array([1.0 if warm else self.epsilon(int(e)) for e in self._episodes()[idx]])
        explore = u < eps[:, None]
        y[explore] = np.eye(NUM_ACTIONS, dtype=np.float32)[random_action[explore]]
        a = y.argmax(axis=-1)
        out[idx] = np.where(acting[idx], a, 0)
        self.store.data["y"][pos] = y
        self.store.data["acted"][pos] = acting[idx]
        if safe is not None:
            self.store.data["safe"][pos] = safe
        return out

    # -- observing ------------------------------------------------------------------------------

    def observe(self, step: TrainStep) -> None:
        idx = np.flatnonzero(step.running)
        if idx.size == 0:
            return
        if np.any(self.cur[idx] == _NONE):
            raise RuntimeError("observe before act: every running game needs an act() at its first step")
        seats = check_team(step.seats)[idx]
        maps, scal = frames_from_obs(step.obs, seats, idx)
        executed = np.take_along_axis(np.asarray(step.actions)[idx], seats, axis=1)
        events = detect_events(self.last_maps[idx], self.last_scal[idx], maps, scal)
        if self.config.event_label == "before":  # the step's events label the entry before (its W_{t-1})
            self._label_before(idx, events)
            events, rows = np.zeros_like(events), scal[:, :, S_ALIVE] == 1
        else:  # the paper's rule: the events of t label W_t, of the agents alive at t-1
            rows = self.last_scal[idx, :, S_ALIVE] == 1
        serial = self._add_entries(
            seats, maps, scal, executed, self.w_last[idx], events, rows, self.cur[idx], self.prv[idx],
        )  # fmt: skip
        d = self.store.data
        d["next"][self._pos(self.cur[idx])] = serial
        if self.stage == 2:
            acted = np.asarray(step.acted)[idx]
            self.pend[idx] = np.where(acted, self.cur[idx][:, None], self.pend[idx])
            complete = np.asarray(step.complete)[idx] & (self.pend[idx] != _NONE)
            k, j = np.nonzero(complete)
            pos = self._pos(self.pend[idx][k, j])
            d["done"][pos, j] = True
            d["terminal"][pos, j] = np.asarray(step.terminal)[idx][k, j]
            d["reward"][pos, j] = np.asarray(step.reward)[idx][k, j]
            self.pend[idx[k], j] = _NONE
            self.counters["stage2_team_steps"] += idx.size
        self.prv[idx], self.cur[idx] = self.cur[idx], serial
        self.last_maps[idx], self.last_scal[idx] = maps, scal
        self.prev_action[idx] = executed
        self.counters["team_steps"] += idx.size
        ended = idx[np.asarray(step.game_done)[idx]]
        if ended.size:  # no act follows a game's last step: make its graph here, for the online loss (and records)
            w_prev = self.w_last[ended].copy()
            w = self._team_step(step.obs, np.asarray(step.seats), ended)[3]
            self._graph_made(self._pos(self.cur[ended]), w_prev, w)

    def _label_before(self, idx: np.ndarray, events: np.ndarray) -> None:
        """event_label "before" (docs/PROTOCOL.md#departure-event-label): the events between t-1 and t become the
        targets of the entry of t-1, whose rows are the agents alive at t-1 (the ones events can befall), and
        their part of Eq. 5 joins the online curve (the smoothness part joined it when W_{t-1} was made)."""
        c, d = self.config, self.store.data
        pos = self._pos(self.cur[idx])
        d["events"][pos] = events
        made = d["w_ready"][pos]
        if self._block is None or not made.any():
            return
        w = self.w_last[idx][made]  # W_{t-1} as made while acting: the slot's latest graph
        sums = graph_loss_sums(w, w, events[made], d["rows"][pos][made], c.graph_sharing,
                               c.kill_target_sign * c.kill_target, c.powerup_target)  # fmt: skip
        block = self._block["sums"].setdefault("online", {})
        for k in ("event", "events"):
            block[k] = block.get(k, 0) + sums[k]

    def _graph_made(self, pos: np.ndarray, w_prev: np.ndarray, w: np.ndarray) -> None:
        """Store W_t with its step's entry and add Eq. 5 of this graph (as produced while acting) to the block."""
        c, d = self.config, self.store.data
        d["w"][pos] = w
        d["w_ready"][pos] = True
        if self._block is None:
            return
        sums = graph_loss_sums(w, w_prev, d["events"][pos], d["rows"][pos], c.graph_sharing,
                               c.kill_target_sign * c.kill_target, c.powerup_target)  # fmt: skip
        if sums["rows"]:
            block = self._block["sums"].setdefault("online", {})
            for k, v in sums.items():
                block[k] = block.get(k, 0) + v

    # -- learning -------------------------------------------------------------------------------

    def update(self) -> dict:
        c = self.config
        stats: dict = {}
        steps = self.counters["team_steps"]
        due = steps // c.graph_update_every - self.counters["graph_updates"]
        if self.stage == 2 and not c.ggn_train_in_stage2:
            self.counters["graph_updates"] += max(0, due)
            due = 0
        if due > 0:
            candidates = self._graph_candidates()
            if all(len(cand) for cand in candidates):
                runs = [self._graph_update(candidates) for _ in range(due)]
                stats.update({k: float(np.mean([r[k] for r in runs])) for k in runs[0]})
                stats["graph_updates"] = due
                self._add_to_block("graph", runs)
            self.counters["graph_updates"] += due
        if self.stage == 2:
            ready = self.counters["stage2_team_steps"] - c.warmup_steps
            due = max(0, ready) // c.ddpg_update_every - self.counters["ddpg_updates"]
            if ready >= 0 and due > 0:
                candidates = self._transition_candidates()
                if len(candidates):
                    runs = [self._ddpg_update(candidates) for _ in range(due)]
                    stats.update({k: float(np.mean([r[k] for r in runs])) for k in runs[0]})
                    stats["ddpg_updates"] = due
                    self._add_to_block("ddpg", runs)
                self.counters["ddpg_updates"] += due
        return stats

    def _resolve(self, link: np.ndarray, fallback: np.ndarray) -> np.ndarray:
        return np.where(link == _NONE, fallback, self._pos(link))

    def _graph_candidates(self) -> list[np.ndarray]:
        """Per graph network, the ring positions of graph samples it may draw: within the window, their t-1
        and t-2 entries still stored, with the network's row(s); under event_label "before", only entries whose
        next step has come (their targets are known; a game's last graph has no step after it to label it)."""
        s, d = self.store, self.store.data
        n = s.size
        oldest = s.added - n
        ok = d["serial"][:n] >= s.added - self.config.graph_window
        for link in ("prev", "prev2"):
            ok &= (d[link][:n] == _NONE) | (d[link][:n] >= oldest)
        if self.config.event_label == "before":
            ok &= d["next"][:n] != _NONE
        rows = d["rows"][:n]
        if self.config.graph_sharing:
            return [np.flatnonzero(ok & rows.any(axis=1))]
        return [np.flatnonzero(ok & rows[:, j]) for j in range(2)]

    def _graph_minibatch(self, cand: np.ndarray, cols: list[int]) -> np.ndarray:
        """One graph network's minibatch: `graph_batch` draws uniform over its candidates, or, with
        `graph_event_share` > 0, that share of them from the candidates holding an event on the network's rows
        `cols` and the rest uniform over all (docs/PROTOCOL.md#departure-event-minibatch). With no event stored
        yet, all are uniform."""
        c, d = self.config, self.store.data
        n_event = round(c.graph_event_share * c.graph_batch)
        if n_event:
            held = ((d["events"][np.ix_(cand, cols)] != NO_EVENT).any(axis=2) & d["rows"][np.ix_(cand, cols)]).any(1)
            pool = cand[held]
            if len(pool):
                with_event = pool[self.rng.integers(0, len(pool), size=n_event)]
                rest = cand[self.rng.integers(0, len(cand), size=c.graph_batch - n_event)]
                return np.concatenate([with_event, rest])
        return cand[self.rng.integers(0, len(cand), size=c.graph_batch)]

    def _sample_planes(self, pos: np.ndarray, cols: list[int]) -> np.ndarray:
        """E_M planes [N, R, 3, 25, 11, 11] of the rows `cols` at t, t-1 (with a(t-2)) and t-2 (no action)."""
        d = self.store.data
        seats = _team_seats(d["seat0"][pos].astype(np.int64))[:, cols]
        p1 = self._resolve(d["prev"][pos], pos)
        p2 = self._resolve(d["prev2"][pos], p1)
        none = np.full(seats.shape, -1)
        frames = [(pos, d["prev_action"][pos][:, cols]), (p1, d["prev_action"][p1][:, cols]), (p2, none)]
        return np.stack(
            [encode_frames(d["maps"][p][:, cols], d["scalars"][p][:, cols], seats, a) for p, a in frames], axis=2
        )

    def _graph_update(self, candidates: list[np.ndarray]) -> dict:
        c, d = self.config, self.store.data
        shared = c.graph_sharing
        total, parts = 0.0, []
        self.graph.train()
        with self._dropout_rng():
            for k, net in enumerate(self.graph.nets):
                cols = [0, 1] if shared else [k]
                pos = self._graph_minibatch(candidates[k], cols)
                planes = self._tensor(self._sample_planes(pos, cols))
                w_prev = self._tensor(d["w_prev"][pos][:, cols])
                events = self._tensor(d["events"][pos][:, cols], torch.int8)
                rows = self._tensor(d["rows"][pos][:, cols], torch.bool)
                w = net(planes, w_prev)
                loss, stats = graph_loss(
                    w, w_prev, events, rows, net.self_cols, c.kill_target_sign * c.kill_target, c.powerup_target
                )
                total = total + loss
                parts.append(stats)
            self.graph_opt.zero_grad(set_to_none=True)
            total.backward()
            self.graph_opt.step()
        self.graph.eval()
        n_rows = [p["graph_loss_per_row"] for p in parts]
        return {
            "graph_loss": float(total.detach()),
            "graph_loss_per_row": float(np.mean(n_rows)),
            "graph_smooth_per_row": float(np.mean([p["graph_smooth_per_row"] for p in parts])),
            "graph_event_per_row": float(np.mean([p["graph_event_per_row"] for p in parts])),
            "graph_events": float(sum(p["graph_events"] for p in parts)),
        }

    def _transition_candidates(self) -> np.ndarray:
        """Flat (position * 2 + learner) indices of completed transitions whose next state is ready."""
        s, d = self.store, self.store.data
        n = s.size
        nxt = d["next"][:n]
        ready = (nxt >= s.added - n) & d["w_ready"][self._pos(np.maximum(nxt, 0))]
        ok = d["done"][:n] & (d["terminal"][:n] | ready[:, None])
        return np.flatnonzero(ok.ravel())

    def _decision_inputs(self, pos: np.ndarray):
        d = self.store.data
        seats = _team_seats(d["seat0"][pos].astype(np.int64))
        maps, scal = d["maps"][pos], d["scalars"][pos]
        planes = self._tensor(encode_frames(maps, scal, seats, d["prev_action"][pos]))
        return maps, scal, seats, planes, self._tensor(d["w"][pos])

    def decision_batch(self, pos: np.ndarray, learners: np.ndarray) -> DecisionBatch:
        """What the actor and critic read of learner `learners[n]` at ring position `pos[n]`, with that entry's
        own filter mask (so a transition's next state is masked as it was when it was played)."""
        maps, scal, seats, planes, w = self._decision_inputs(pos)
        jt = self._tensor(learners, torch.long)
        alive = self._tensor(scal[:, :, S_ALIVE] == 1, torch.bool)
        g = graph_input(w, jt, self.config.graph_sharing, alive)
        safe = self.store.data["safe"][pos, learners] if self.config.action_filter else None
        own = planes[torch.arange(len(pos), device=self.device), jt]
        return DecisionBatch(maps, scal, seats, planes, w, np.asarray(learners), g, own, safe)

    def actor_step(
        self, actor: nn.Module, optimizer: torch.optim.Optimizer, critic: nn.Module, batch: DecisionBatch,
        generator: torch.Generator,
    ) -> torch.Tensor:  # fmt: skip
        """One gradient step of the DDPG actor loss (docs/PROTOCOL.md#gumbel-ddpg): `actor`'s Gumbel-softmax
        action on `batch`, scored by `critic`, which the step differentiates through and never trains."""
        c = self.config
        actor.train()
        logits = self._logits(actor, batch.maps, batch.scal, batch.seats, batch.planes, batch.w, batch.learners)
        y_pi = gumbel_softmax(self._masked(logits, batch.safe), generator, c.gumbel_tau, c.straight_through)
        with frozen(critic):
            q_pi = critic(batch.own_planes, batch.g, y_pi)
            loss = -q_pi.mean() + c.logit_penalty * (logits**2).mean()  # unmasked: finite
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
        optimizer.step()
        actor.eval()
        return loss

    def _ddpg_update(self, candidates: np.ndarray) -> dict:
        c, d = self.config, self.store.data
        pick = candidates[self.rng.integers(0, len(candidates), size=c.batch_size)]
        pos, j = pick // 2, pick % 2
        terminal = d["terminal"][pos, j]
        nxt = np.where(terminal, pos, self._pos(np.maximum(d["next"][pos], 0)))
        now, after = self.decision_batch(pos, j), self.decision_batch(nxt, j)
        y = self._tensor(d["y"][pos, j])
        r = self._tensor(d["reward"][pos, j])
        notdone = self._tensor(~terminal)
        with torch.no_grad():
            logits2 = self._logits(self.target_actor, after.maps, after.scal, after.seats, after.planes, after.w, j)
            y2 = gumbel_softmax(self._masked(logits2, after.safe), self.gumbel, c.gumbel_tau, c.straight_through)
            target = r + c.gamma * notdone * self.target_critic(after.own_planes, after.g, y2)
        with self._dropout_rng():
            self.critic.train()
            q = self.critic(now.own_planes, now.g, y)
            critic_loss = ((q - target) ** 2).mean()
            self.critic_opt.zero_grad(set_to_none=True)
            critic_loss.backward()
            self.critic_opt.step()
        self.critic.eval()
        actor_loss = self.actor_step(self.actor, self.actor_opt, self.critic, now, self.gumbel)
        polyak(self.target_actor, self.actor, c.tau)
        polyak(self.target_critic, self.critic, c.tau)
        return {
            "critic_loss": critic_loss.item(),
            "actor_loss": actor_loss.item(),
            "q": q.mean().item(),
            "target": float(target.mean()),
        }

    # -- curves ---------------------------------------------------------------------------------

    def _open_block(self, first_episode: int, last_episode: int) -> None:
        block = first_episode // self.config.graph_curve_block
        stage = self.stage
        if self._block is not None and (self._block["block"] != block or self._block["stage"] != stage):
            self._history.append(self._block)
            self._block = None
        if self._block is None:
            self._block = {"block": block, "stage": stage, "first_episode": first_episode, "sums": {}, "counts": {}}
        self._block["last_episode"] = last_episode

    def _add_to_block(self, kind: str, runs: list[dict]) -> None:
        b = self._block
        if b is None:
            return
        sums = b["sums"].setdefault(kind, {})
        for r in runs:
            for k, v in r.items():
                sums[k] = sums.get(k, 0.0) + v
        b["counts"][kind] = b["counts"].get(kind, 0) + len(runs)

    def curves(self) -> dict[str, list[dict]]:
        """Per block of `graph_curve_block` episodes: {"graph_loss": [...], "ddpg": [...]}, each point
        {"block", "stage", "first_episode", "last_episode", "episodes" (= last_episode + 1), "stage_episodes"
        (episodes of that stage by the block's end), "updates", and the mean of each update statistic}.
        Graph points also hold "online_loss_per_row" (with its smooth and event parts): Eq. 5 of every graph
        the learner produced while playing the block's games, per graph row, the curve of Fig. 3b; the
        update statistics ("graph_loss_per_row" ...) are of replay minibatches, whose mix drifts while the
        replay fills. "graph_probe": the graph loss on fixed games at stage 1's start and blocks' ends (`probe`)."""
        out: dict[str, list[dict]] = {"graph_loss": [], "ddpg": []}
        if self._probes:
            out["graph_probe"] = copy.deepcopy(self._probes)
        blocks = self._history + ([self._block] if self._block is not None else [])
        for b in blocks:
            end = b["last_episode"] + 1
            point = {k: b[k] for k in ("block", "stage", "first_episode", "last_episode")}
            point.update(episodes=end, stage_episodes=end if b["stage"] == 1 else end - self.config.stage1_episodes)
            online = b["sums"].get("online")
            graph = {"updates": b["counts"].get("graph", 0)}
            graph.update({k: v / graph["updates"] for k, v in b["sums"].get("graph", {}).items()})
            if online:
                rows = max(1, online["rows"])
                graph.update(
                    online_loss_per_row=(online["smooth"] + online["event"]) / rows,
                    online_smooth_per_row=online["smooth"] / rows,
                    online_event_per_row=online["event"] / rows,
                    online_rows=online["rows"],
                    online_events=online["events"],
                )
            if online or graph["updates"]:
                out["graph_loss"].append({**point, **graph})
            n = b["counts"].get("ddpg", 0)
            if n:
                out["ddpg"].append({**point, "updates": n, **{k: v / n for k, v in b["sums"]["ddpg"].items()}})
        return out

    # -- evaluation and checkpoints ------------------------------------------------------------

    def probe(self, episodes: int, opponent: Agent, games: list, batch: int, play: Callable[..., list[dict]]) -> None:
        """At the start and at every graph-loss block's end in stage 1: Eq. 5 per row of the current graph network
        on the first `probe_games` fixed evaluation games, the heuristic team in the learner's seats
        (`magnet.model.probe`); the "graph_probe" curve."""
        c = self.config
        last = self._probes[-1]["episodes"] if self._probes else None
        due = last is None or episodes == c.stage1_episodes or episodes >= last + c.graph_curve_block
        if c.probe_games == 0 or episodes > c.stage1_episodes or not due or episodes == last:
            return
        from ..agents.registry import make
        from .probe import fixed_games_graph_loss

        heuristic = make("heuristic")
        figures = fixed_games_graph_loss(self.greedy_agent(), opponent, games[: c.probe_games], batch, heuristic, play)
        self._probes.append({"episodes": int(episodes), "stage_episodes": int(episodes), **figures})

    def evaluation_columns(
        self, opponent: Agent, games: list, batch: int, play: Callable[..., list[dict]], task: str
    ) -> dict:
        """The graph gate (`magnet.model.graphgate`) of the current graph and actor and the value probe
        (`magnet.model.valueprobe`) of the critic and the greedy policy, on the first `probe_games` evaluation
        games (none with `probe_games = 0`)."""
        c = self.config
        if c.probe_games == 0:
            return {}
        from ..agents.registry import make
        from .graphgate import graph_gate
        from .valueprobe import value_probe

        probe = games[: c.probe_games]
        gate = graph_gate(self.greedy_agent(), opponent, probe, batch, make("heuristic"), play, task)
        critic = copy.deepcopy(self.critic)
        return gate | value_probe(self.greedy_agent(), critic, opponent, probe, batch, play, task, c.gamma,
                                  self.own_outcome)  # fmt: skip

    def greedy_agent(self) -> MAGnetPlayer:
        return MAGnetPlayer(self.config, self.seed, self.device, copy.deepcopy(self.graph), copy.deepcopy(self.actor))

    CHECKPOINT_PARTS = ("nets", "target_actor", "target_critic", "graph_opt", "actor_opt", "critic_opt", "store",
                        "rng", "gumbel")  # fmt: skip

    def state_dict(self) -> dict:
        return checkpoint_parts(self, self.CHECKPOINT_PARTS) | {
            "dropout": {k: v.clone() for k, v in self._dropout_state.items()},
            "counters": dict(self.counters),
            "history": copy.deepcopy(self._history),
            "probes": copy.deepcopy(self._probes),
            "block": copy.deepcopy(self._block),
            "stage": self.stage,
        }

    def load_state_dict(self, state: dict) -> None:
        restore_parts(self, state, self.CHECKPOINT_PARTS, "MAGnet")
        self._dropout_state = {k: v.clone() for k, v in state["dropout"].items()}
        self.counters = dict(state["counters"])
        self._history = copy.deepcopy(state["history"])
        self._probes = copy.deepcopy(state["probes"])
        self._block = copy.deepcopy(state["block"])
        self.stage = state["stage"]


def magnet_variant(name: str, profile: str = "cpu", seed: int = 0, device: str = "cpu", **overrides) -> MAGnetLearner:
    """The registered variant `name` of `config.VARIANTS`, the one factory of all eight: the table sets its switches."""
    fixed = sorted(set(overrides) & set(SWITCHES))
    if fixed:
        raise ValueError(f"{', '.join(fixed)} is fixed by the variant's name; pick another magnet-* agent instead")
    return MAGnetLearner(profile, seed, device, **VARIANTS[name]._asdict(), **overrides)


magnet_variant.profiles = PROFILES  # as MAGnetLearner's: the one factory of all eight variants builds it
