"""The graph loss on fixed games: Eq. 5 of a graph network along games that do not depend on it.

The online curve (the loss of every graph made while training, per block)
moves with two things: the network, and the games of the block, whose events
dominate Eq. 5 (a kill costs (0 - 100)^2 while the graph has not learned it)
and come and go with the games. Here the games are fixed: the evaluation
seeds, the heuristic agent in the learner's seats (as in stage 1), the same
opponent. Every point of a run, and every seed's run, is scored on the same
steps and the same events, so a fall is the network's own.

The events label the graphs as the learner's storage does (`event_label`,
docs/PROTOCOL.md#departure-event-label): under "after", the paper's rule, the
events of t label W_t; under "before" they label W_{t-1}, so each step is held
until the next one shows its events, and a game's last step, which nothing
follows, is shown with none when the game ends.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..agents.base import Agent
from .encoder import FRAME_MAPS, FRAME_SCALARS, S_ALIVE
from .events import detect_events, graph_loss_sums
from .graph import NUM_COLS


class GraphLossProbe:
    """A `play_games` recorder: a MAGnet player's graph stage watches team A's seats and adds up Eq. 5.

    The player only makes graphs (its actor is never called); the actions it is shown as a(t-1) are the ones
    team A executed. W_t is made at every observation of a game, its last included, as the learner does."""

    def __init__(self, player, kill_target: float, powerup_target: float) -> None:
        self.player = player
        self.targets = (kill_target, powerup_target)
        self.sums = {"smooth": 0.0, "event": 0.0, "rows": 0, "events": 0}

    def start(self, env, agents) -> None:
        B = env.num_games
        self.env = env
        self.seats = np.zeros((B, 2), np.int64)
        self.last_maps = np.zeros((B, 2, FRAME_MAPS, 11, 11), np.int8)  # frames of t-1 per slot
        self.last_scal = np.zeros((B, 2, FRAME_SCALARS), np.int8)
        self.before = self.player.config.event_label == "before"
        self.waiting = np.zeros(B, np.bool_)  # "before": a step of the slot waits for its events
        self.held = {
            "w_prev": np.zeros((B, 2, NUM_COLS), np.float32),
            "maps": np.zeros((B, 2, FRAME_MAPS, 11, 11), np.int8),
            "scal": np.zeros((B, 2, FRAME_SCALARS), np.int8),
            "w": np.zeros((B, 2, NUM_COLS), np.float32),
            "action": np.zeros((B, 2), np.int64),  # the a(t-1) the held step's graph was made with
        }

    def dealt(self, slots: list[int], specs: list) -> None:
        idx = np.asarray(slots, np.int64)
        self.seats[idx] = [tuple(map(int, spec.seats_a)) for spec in specs]  # team A's seats: "02" -> (0, 2)
        self.player.reset(idx)
        self._graphs(idx, first=True)

    def stepped(self, actions: np.ndarray, running: np.ndarray) -> None:
        idx = np.flatnonzero(running)
        if idx.size:
            self.player.prev_action[idx] = np.take_along_axis(actions[idx], self.seats[idx], axis=1)
            self._graphs(idx, first=False)

    def finished(self, slot: int, record: dict) -> None:
        if self.before and self.waiting[slot]:  # the game's last step: no step follows to label it
            self._flush(np.array([slot]), np.zeros((1, 2, NUM_COLS), np.int8))

    def _graphs(self, idx: np.ndarray, first: bool) -> None:
        w_prev, (maps, scal, _, w) = self.player.graphs(self.env.observations, self.seats, idx)
        last_maps, last_scal = self.last_maps, self.last_scal
        if first:  # t = 0: no events, the rows are the agents alive now
            events = np.zeros(w.shape, np.int8)
            rows = scal[:, :, S_ALIVE] == 1
        else:
            events = detect_events(last_maps[idx], last_scal[idx], maps, scal)
            rows = last_scal[idx, :, S_ALIVE] == 1
        last_maps[idx], last_scal[idx] = maps, scal
        if not self.before:
            self.seen(idx, w_prev, maps, scal, w, events, rows)
            return
        if not first:
            self._flush(idx, events)
        for k, v in (("w_prev", w_prev), ("maps", maps), ("scal", scal), ("w", w)):
            self.held[k][idx] = v
        self.held["action"][idx] = self.player.prev_action[idx]
        self.waiting[idx] = True

    def _flush(self, idx: np.ndarray, events: np.ndarray) -> None:
        """Under "before": show `seen` the held step of slots idx with `events`, those of the step after it; the
        graph rows are the agents alive at the held step. While `seen` runs, the player's a(t-1) is the held step's."""
        h = self.held
        scal, latest = h["scal"][idx], self.player.prev_action[idx].copy()
        self.player.prev_action[idx] = h["action"][idx]
        try:
            self.seen(idx, h["w_prev"][idx], h["maps"][idx], scal, h["w"][idx], events, scal[:, :, S_ALIVE] == 1)
        finally:
            self.player.prev_action[idx] = latest
        self.waiting[idx] = False

    def seen(self, idx, w_prev, maps, scal, w, events, rows) -> None:
        """One step of the teams in slots idx: W_{t-1}, the frames of t, W_t, the events that label W_t (of t; of
        t+1 under "before", shown a step late) and the graph rows (the agents alive at t-1; at t under "before")."""
        shared = self.player.config.graph_sharing
        for k, v in graph_loss_sums(w, w_prev, events, rows, shared, *self.targets).items():
            self.sums[k] += v


def fixed_games_graph_loss(
    player, opponent: Agent, games: list, batch: int, heuristic: Agent, play: Callable[..., list[dict]]
) -> dict:
    """Eq. 5 per graph row of `player`'s graph stage over `games` (GameSpecs) played by `heuristic` (team A) and
    `opponent` through `play`, the harness's game loop (`magnet.harness.play.play_games`)."""
    c = player.config
    probe = GraphLossProbe(player, c.kill_target_sign * c.kill_target, c.powerup_target)
    play(heuristic, opponent, games, batch_size=batch, recorder=probe)
    s, rows = probe.sums, max(1, probe.sums["rows"])
    return {
        "fixed_graph_loss_per_row": (s["smooth"] + s["event"]) / rows,
        "fixed_graph_smooth_per_row": s["smooth"] / rows,
        "fixed_graph_event_per_row": s["event"] / rows,
        "fixed_graph_rows": s["rows"],
        "fixed_graph_events": s["events"],
    }
