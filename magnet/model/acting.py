"""MAGnet acting as a team: what the learner and its greedy player share, and the greedy player.

A MAGnet (learner or player) is a team controller: every call acts for both seats of the team in
every game of the batch, with one forward pass per network for the whole batch.

Recording. `record_graphs(True)` makes the learner (or a greedy player) keep
every graph it produces while acting; `take_graphs()` hands them over, one
record per game and slot: {"slot", "episode" (training episode, or None),
"game" (ordinal of the game in that slot), "seats" [2], "columns" int8[2, 4]
(the seat shown by each agent column of each row), "step" int16[T],
"weights" float32[T, 2, 125], "types" int8[T, 2, 125] (vertex type per column
as that row's graph saw it, -1 inactive)}. Rows are the learners in seat
order; with GS- row j is learner j's own graph (column 0 = itself).

Action filter. With `config.action_filter` the actor's logits are masked (`masked`) with the filter's answer
for both learners of each acting team before any choice: the greedy argmax here, the Gumbel-softmax sample
and the random actions in the learner (`random_safe`).
"""

from __future__ import annotations

import zlib

import numpy as np
import torch
from torch import nn

from ..agents.base import Agent
from ..agents.learning import acting_safe, masked, seed_sequence
from ..pommerman import GameStreams, Observations
from ..pommerman.constants import NUM_ACTIONS
from .config import MAGnetConfig
from .decision import GraphBatch, graph_input
from .encoder import FRAME_SCALARS, S_ALIVE, encode_frames, frames_from_obs
from .graph import NUM_COLS, GraphStage, column_seats, initial_graph, vertex_inputs

# Keys of a MAGnet's generators under the run's seed (magnet.agents.learning): the learner's, then its player's.
KEY_INIT, KEY_TRAIN, KEY_GUMBEL, KEY_DROPOUT, KEY_GRAPH0, KEY_PLAYER_GRAPH0 = range(6)
_ACTION_PLANES = slice(19, 25)  # E_M planes of the previous action


def check_team(seats: np.ndarray) -> np.ndarray:
    """The team's seats as [B, 2] rows (0, 2) or (1, 3); anything else is an error."""
    seats = np.asarray(seats, dtype=np.int64)
    if seats.ndim != 2 or seats.shape[1] != 2 or not np.all(seats[:, 1] == seats[:, 0] + 2):
        raise ValueError(f"MAGnet is a team controller: seats must be [B, 2] rows (0, 2) or (1, 3), got {seats}")
    return seats


def random_safe(rng: np.random.Generator, safe: np.ndarray) -> np.ndarray:
    """int64[...]: an action drawn uniformly among the safe ones of each row of `safe` bool[..., 6] (one draw
    per row; the filter never leaves a row without a safe action)."""
    k = rng.integers(0, safe.sum(axis=-1))  # which of the row's safe actions
    return np.argmax(np.cumsum(safe, axis=-1) > k[..., None], axis=-1)


class TeamActing:
    """What the learner and its greedy player share: the per-slot history and one acting step of the team.

    Per slot: the E_M planes of t-1 (with a(t-2)) and t-2, the previous actions, the last graph W_{t-1}
    and the number of steps seen in the episode."""

    config: MAGnetConfig
    device: torch.device
    graph: GraphStage
    actor: nn.Module

    def _allocate(self, B: int) -> None:
        self.num_slots = B
        self.hist = np.zeros((B, 2, 2, 25, 11, 11), np.float32)
        self.prev_action = np.full((B, 2), -1, np.int64)
        self.w_last = np.zeros((B, 2, NUM_COLS), np.float32)
        self.t = np.zeros(B, np.int64)
        self._open: dict[int, dict] = {}

    def _tensor(self, x: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device, dtype)

    @torch.no_grad()
    def _team_step(self, obs: Observations, seats: np.ndarray, idx: np.ndarray):
        """W_t of the teams in slots idx from their histories; the frames and planes of t for the actor."""
        s = seats[idx]
        maps, scal = frames_from_obs(obs, s, idx)
        planes = encode_frames(maps, scal, s, self.prev_action[idx])
        hist = self.hist[idx]
        fresh = self.t[idx] == 0  # t = 0: three copies of the first state, no actions
        hist[fresh, :, 0] = planes[fresh]
        hist[fresh, :, 1] = planes[fresh]
        older = hist[:, :, 1].copy()
        older[:, :, _ACTION_PLANES] = 0
        stack = np.stack([planes, hist[:, :, 0], older], axis=2)
        self.graph.eval()
        w = self.graph(self._tensor(stack), self._tensor(self.w_last[idx])).cpu().numpy()
        np.clip(w, -self.config.graph_clip, self.config.graph_clip, out=w)  # W_t feeds W_{t+1}: keep it bounded
        self.hist[idx, :, 1] = hist[:, :, 0]
        self.hist[idx, :, 0] = planes
        self.w_last[idx] = w
        self.t[idx] += 1
        if self._recording:
            self._record(obs, s, idx, maps, scal, w)
        return maps, scal, planes, w

    def _safe(self, obs: Observations, seats: np.ndarray, idx: np.ndarray) -> np.ndarray | None:
        """bool[len(idx), 2, 6]: the action filter's mask of both learners of the teams in slots idx (sorted, as
        np.flatnonzero gives them); None when the filter is off."""
        slots = np.zeros(obs.board.shape[0], np.bool_)
        slots[idx] = True
        return acting_safe(obs, seats, slots, self.config.action_filter)

    def _masked(self, logits: torch.Tensor, safe: np.ndarray | None) -> torch.Tensor:
        """`logits` with the filter's removed actions at the dtype's lowest value (unchanged without a mask)."""
        return masked(logits, None if safe is None else self._tensor(safe, torch.bool))

    def _logits(self, actor, maps, scal, seats, planes, w, learners=None) -> torch.Tensor:
        """Actor logits: [N, 2, 6] for both learners of N team steps, or [N, 6] for learners[n] of step n.

        maps, scal: numpy frames [N, 2, ...]; seats [N, 2]; planes, w: torch [N, 2, 25, 11, 11], [N, 2, 125]."""
        c = self.config
        N = planes.shape[0]
        both = learners is None
        if both:
            rows, cols = np.repeat(np.arange(N), 2), np.tile(np.arange(2), N)
        else:
            rows, cols = np.arange(N), np.asarray(learners, dtype=np.int64)
        r_t, c_t = self._tensor(rows, torch.long), self._tensor(cols, torch.long)
        if not c.message_generation:
            alive = self._tensor(scal[rows, :, S_ALIVE] == 1, torch.bool)
            out = actor(planes[r_t, c_t], graph_input(w[r_t], c_t, c.graph_sharing, alive))
        elif c.graph_sharing:  # one team graph per step yields both learners' logits
            types, feats = vertex_inputs(maps, scal, column_seats(seats, True)[:, 0], 2)
            team = actor(GraphBatch(self._tensor(types, torch.long), self._tensor(feats), w, planes))
            out = team[r_t, c_t]
        else:  # each learner on its own star graph
            cs = column_seats(seats, False)[rows, cols]
            types, feats = vertex_inputs(maps[rows, cols][:, None], scal[rows, cols][:, None], cs, 1)
            graphs = GraphBatch(
                self._tensor(types, torch.long), self._tensor(feats), w[r_t, c_t][:, None], planes[r_t, c_t][:, None]
            )
            out = actor(graphs)[:, 0]
        return out.reshape(N, 2, NUM_ACTIONS) if both else out

    # -- recording ------------------------------------------------------------------------------

    _recording = False

    def record_graphs(self, on: bool = True) -> None:
        """Keep (or stop keeping) every graph produced while acting; see `take_graphs`."""
        self._recording = bool(on)
        if not on:
            self._records, self._open = [], {}
        elif not hasattr(self, "_records"):
            self._records = []

    def take_graphs(self) -> list[dict]:
        """The graphs recorded since the last call, one record per (slot, game), as numpy arrays."""
        out = []
        for rec in [*getattr(self, "_records", []), *getattr(self, "_open", {}).values()]:
            if rec["step"]:
                out.append(
                    {
                        **{k: rec[k] for k in ("slot", "episode", "game", "seats", "columns")},
                        "step": np.array(rec["step"], np.int16),
                        "weights": np.stack(rec["weights"]).astype(np.float32),
                        "types": np.stack(rec["types"]).astype(np.int8),
                    }
                )
            rec["step"], rec["weights"], rec["types"] = [], [], []
        self._records = []
        return out

    def _episode_of(self, slot: int) -> int | None:
        return None

    def _record(self, obs, seats, idx, maps, scal, w) -> None:
        c = self.config
        if c.graph_sharing:
            types, _ = vertex_inputs(maps, scal, column_seats(seats, True)[:, 0], 2)
            types = np.repeat(types[:, None], 2, axis=1)
        else:
            n = len(idx)
            cs = column_seats(seats, False).reshape(n * 2, 4)
            types, _ = vertex_inputs(maps.reshape(n * 2, 1, 5, 11, 11), scal.reshape(n * 2, 1, FRAME_SCALARS), cs, 1)
            types = types.reshape(n, 2, NUM_COLS)
        columns = column_seats(seats, c.graph_sharing).astype(np.int8)
        for k, g in enumerate(idx.tolist()):
            rec = self._open.get(g)
            if rec is None or self.t[g] == 1:  # the slot's first step of a game
                if rec is not None:
                    self._records.append(rec)
                game = 0 if rec is None else rec["game"] + 1
                rec = {"slot": g, "episode": self._episode_of(g), "game": game, "seats": seats[k].tolist(),
                       "columns": columns[k], "step": [], "weights": [], "types": []}  # fmt: skip
                self._open[g] = rec
            rec["step"].append(int(obs.step_count[g]))
            rec["weights"].append(w[k].copy())
            rec["types"].append(types[k])


class MAGnetPlayer(TeamActing, Agent):
    """A MAGnet team playing greedily (graph in eval mode, argmax of the actor's logits, masked by the action
    filter when the learner's config has it on) with fixed weights.

    Its initial graph W_{-1} per game is drawn from the learner's seed and the game's first observations, so
    a game's play depends on nothing but the game (not on the slot, batch or order of dealing)."""

    description = "MAGnet greedy player"

    def __init__(self, config: MAGnetConfig, seed: int, device: torch.device, graph: GraphStage, actor: nn.Module):
        self.config, self.seed, self.device = config, int(seed), device
        self.graph, self.actor = graph.eval(), actor.eval()
        self.num_slots = None
        if config.action_filter:
            self.description = f"{self.description}; with the action filter"

    def reset(self, games: np.ndarray) -> None:
        if self.num_slots is None:
            return
        idx = np.atleast_1d(np.asarray(games))
        idx = np.flatnonzero(idx) if idx.dtype == np.bool_ else idx.astype(np.int64)
        self.t[idx] = 0
        self.prev_action[idx] = -1

    def _initial_graphs(self, obs: Observations, seats: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """W_{-1} of fresh games from the first observations of the graph's own rows (GS-: the agent's own)."""
        shared = self.config.graph_sharing
        out = np.empty((len(idx), 2, NUM_COLS), np.float32)
        for k, g in enumerate(idx.tolist()):
            for j in (0,) if shared else (0, 1):
                seen = seats[g] if shared else seats[g, j : j + 1]
                key = zlib.crc32(obs.maps[g, seen].tobytes() + obs.position[g, seen].tobytes())
                rng = np.random.Generator(np.random.PCG64(seed_sequence(self.seed, KEY_PLAYER_GRAPH0, key)))
                w = initial_graph(rng, 1, shared)[0]
                if shared:
                    out[k] = w
                else:
                    out[k, j] = w[j]
        return out

    def graphs(self, obs: Observations, seats: np.ndarray, idx: np.ndarray):
        """W_{t-1} and (frames, planes, W_t) of the teams in slots idx; a game's first call draws its W_{-1}."""
        if self.num_slots != obs.board.shape[0]:
            self._allocate(obs.board.shape[0])
        fresh = idx[self.t[idx] == 0]
        if fresh.size:
            self.w_last[fresh] = self._initial_graphs(obs, seats, fresh)
        w_prev = self.w_last[idx].copy()
        return w_prev, self._team_step(obs, seats, idx)

    @torch.no_grad()
    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        seats = check_team(seats)
        B = obs.board.shape[0]
        if self.num_slots != B:
            self._allocate(B)
        out = np.zeros((B, 2), np.int64)
        idx = np.flatnonzero(np.asarray(acting).any(axis=1))
        if idx.size == 0:
            return out
        _, (maps, scal, planes, w) = self.graphs(obs, seats, idx)
        self.actor.eval()
        logits = self._logits(self.actor, maps, scal, seats[idx], self._tensor(planes), self._tensor(w))
        a = self._masked(logits, self._safe(obs, seats, idx)).argmax(dim=-1).cpu().numpy()
        out[idx] = np.where(acting[idx], a, 0)
        self.prev_action[idx] = out[idx]
        return out
