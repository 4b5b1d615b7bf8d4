"""The graph gate: does the relevance graph carry anything, and does it reach the decisions?

A claim that self-attention, graph sharing or message generation changes the win rate assumes that the graph is
part of the decision. At a small budget it may not be: if W stays near zero, the eight variants are one agent
and their differences are training noise. The gate measures two things on fixed probe games (the heuristic team
in the learner's seats, as in stage 1, so every point and every run sees the same states and events;
docs/PROTOCOL.md#graph-gate):

- **event share**: at every event entry of Eq. 5 (a kill or a power-up named by the heuristic events), the graph's
  weight W_t as a share of its target (100 or 10). Eq. 5's optimum at an event entry lies halfway between
  W_{t-1} and the target, about 0.5 when W_{t-1} is small; the gate asks for at least `EVENT_SHARE_MIN`.
- **reach**: the actor's logits on the probe states with W as made, with W zeroed and with the graphs of the
  states shuffled among them (a fixed permutation), as the mean absolute change of a logit divided by the
  logits' spread across states (the standard deviation of each logit over states, averaged over actions). The
  shuffle asks whether the graph of *this* state matters; zeroing whether the graph matters at all. The gate
  asks the shuffled reach to be at least `REACH_MIN`; the share of states whose greedy action changes is shown.

Both thresholds are stated choices: a graph at a quarter of its targets has learned the events it is trained
on (half of Eq. 5's optimum), and a graph that moves the logits by a tenth of what a change of state moves them
can tip decisions between close actions; below either, a module's effect on the win rate is not an effect of
the graph.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from ..agents.base import Agent
from ..agents.learning import seed_sequence
from .encoder import S_ALIVE, encode_frames
from .events import EVENT_KILL, NO_EVENT
from .graph import self_mask
from .probe import GraphLossProbe

EVENT_SHARE_MIN = 0.25  # a quarter of the target: half of Eq. 5's optimum at an event entry
REACH_MIN = 0.10  # the shuffled graphs' logit change, as a share of the logits' spread across states
KEY_SHUFFLE = 0x6A7E  # the probe's permutation of graphs among states: one fixed draw, seeded, never renumbered
_CHUNK = 2048  # team steps per actor forward pass

GATE_COLUMNS = (
    "graph_gate_events", "graph_event_share", "graph_event_share_kill", "graph_event_share_powerup",
    "graph_logit_spread", "graph_reach_zero", "graph_reach_shuffle", "graph_flip_zero", "graph_flip_shuffle",
    "graph_gate",
)  # fmt: skip


class GraphGateProbe(GraphLossProbe):
    """A `play_games` recorder that keeps, per team step of team A, the frames, a(t-1), W_t and the event entries'
    shares of their targets, ordered by (game, step) whatever the batch."""

    def start(self, env, agents) -> None:
        super().start(env, agents)
        self.game = np.zeros(env.num_games, np.int64)
        self.step = np.zeros(env.num_games, np.int64)
        self.kept: list[tuple] = []
        self.shares: list[tuple] = []

    def dealt(self, slots: list[int], specs: list) -> None:
        idx = np.asarray(slots, np.int64)
        self.game[idx] = [spec.index for spec in specs]
        self.step[idx] = 0
        super().dealt(slots, specs)

    def seen(self, idx, w_prev, maps, scal, w, events, rows) -> None:
        super().seen(idx, w_prev, maps, scal, w, events, rows)
        on = (events != NO_EVENT) & ~self_mask(self.player.config.graph_sharing)[None] & rows[:, :, None]
        n, j, col = np.nonzero(on)
        if n.size:
            kill = events[n, j, col] == EVENT_KILL
            target = np.where(kill, self.targets[0], self.targets[1])
            order = np.stack([self.game[idx][n], self.step[idx][n], j, col], axis=1)
            self.shares.append((order, w[n, j, col] / target, kill))
        prev = self.player.prev_action[idx].copy()  # a(t-1) of the planes the actor sees at t
        self.kept.append((self.game[idx].copy(), self.step[idx].copy(), maps, scal, prev, self.seats[idx].copy(), w))
        self.step[idx] += 1


def _reach(player, maps, scal, prev, seats, w, other: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Logits with W and with `other` in its place, chunk by chunk: (logits, |change| per row, greedy flipped)."""
    logits, change, flipped = [], [], []
    with torch.no_grad():
        player.actor.eval()
        for a in range(0, len(w), _CHUNK):
            s = slice(a, a + _CHUNK)
            planes = player._tensor(encode_frames(maps[s], scal[s], seats[s], prev[s]))
            base = player._logits(player.actor, maps[s], scal[s], seats[s], planes, player._tensor(w[s]))
            alt = player._logits(player.actor, maps[s], scal[s], seats[s], planes, player._tensor(other[s]))
            logits.append(base.cpu().numpy())
            change.append((alt - base).abs().mean(dim=-1).cpu().numpy())
            flipped.append((alt.argmax(dim=-1) != base.argmax(dim=-1)).cpu().numpy())
    return np.concatenate(logits), np.concatenate(change), np.concatenate(flipped)


def _mean(x: np.ndarray) -> float | None:
    return float(x.mean()) if x.size else None


def graph_gate(
    player, opponent: Agent, games: list, batch: int, heuristic: Agent, play: Callable[..., list[dict]],
    task: str = "standard",
) -> dict:  # fmt: skip
    """The gate's figures (`GATE_COLUMNS`) of `player`'s graph and actor over `games` (GameSpecs) played by
    `heuristic` (team A, in the learner's seats) against `opponent` through `play` (the harness's game loop)."""
    c = player.config
    probe = GraphGateProbe(player, c.kill_target_sign * c.kill_target, c.powerup_target)
    play(heuristic, opponent, games, batch_size=batch, recorder=probe, task=task)
    parts = [np.concatenate(x) for x in zip(*probe.kept, strict=True)]
    order = np.lexsort((parts[1], parts[0]))  # by game, then step: the same states in the same order at any batch
    _, _, maps, scal, prev, seats, w = (x[order] for x in parts)
    alive = scal[:, :, S_ALIVE] == 1  # the learners whose decisions count
    out: dict = {}
    if probe.shares:
        keys, share, kill = (np.concatenate(x) for x in zip(*probe.shares, strict=True))
        by = np.lexsort(keys.T[::-1])
        share, kill = share[by], kill[by]
    else:
        share, kill = np.zeros(0), np.zeros(0, np.bool_)
    out["graph_gate_events"] = int(share.size)
    out["graph_event_share"] = _mean(share)
    out["graph_event_share_kill"] = _mean(share[kill])
    out["graph_event_share_powerup"] = _mean(share[~kill])
    rng = np.random.Generator(np.random.PCG64(seed_sequence(0, KEY_SHUFFLE, len(w))))
    shuffled = w[rng.permutation(len(w))]
    logits, change_zero, flip_zero = _reach(player, maps, scal, prev, seats, w, np.zeros_like(w))
    _, change_shuffle, flip_shuffle = _reach(player, maps, scal, prev, seats, w, shuffled)
    spread = float(logits[alive].std(axis=0).mean()) if alive.sum() > 1 else 0.0
    out["graph_logit_spread"] = spread
    for name, change, flip in (("zero", change_zero, flip_zero), ("shuffle", change_shuffle, flip_shuffle)):
        out[f"graph_reach_{name}"] = float(change[alive].mean() / spread) if spread > 0 else 0.0
        out[f"graph_flip_{name}"] = float(flip[alive].mean()) if alive.any() else 0.0
    out["graph_gate"] = gate_passed(out)
    return out


def gate_passed(figures: dict) -> bool:
    """The gate's verdict on its figures: the events learned and the shuffled graphs moving the logits."""
    share = figures.get("graph_event_share")
    return bool(share is not None and share >= EVENT_SHARE_MIN and figures["graph_reach_shuffle"] >= REACH_MIN)
