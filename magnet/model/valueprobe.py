"""The value probe: does stage 2's critic know what a state is worth, and does the greedy policy depend on the state?

DDPG's actor follows the critic's action gradient, so an actor is only as good as its critic. The probe plays
fixed games (the first `probe_games` evaluation seeds) with the learner's greedy player against the evaluation
team and, at every decision of a living learner, asks the critic (eval mode, the step's own planes and graph) for
Q(s, one-hot of the greedy action). After each game it scores those decisions with the Monte-Carlo return under
the project's reward rule (docs/PROTOCOL.md#dead-agent-rule): 0 while the game runs and the final reward R at the
end, so the return from step t is gamma^(T - t) R, with T the step of the game's last actions. A learner that died
gets its final reward discounted from its last action, gamma^(T - t_death) R, and its earlier decisions one hop of
gamma per step before that: gamma^(T - t) R as well. R is the team's +1 (won) or -1 (lost or tied), or -1 for a
learner that died where the run's task rewards each seat's own outcome.

Columns: `value_corr` (Pearson of Q against the return over all decisions; None where either is constant),
`value_q_mean`, `value_return_mean`, `value_decisions`, and the greedy actions' spread over the decisions:
`greedy_action_entropy` (nats; log 6 = 1.79 is every action equally often, 0 one action everywhere) and
`greedy_modal_share` (the share of the most common action). A critic whose Q follows the return and a greedy
policy that changes with the state show as a high correlation and an entropy well above 0.

Decisions are ordered by (game, step, learner) and the critic reads them in fixed chunks, so the figures are the
same at any batch size; the greedy player and the critic in eval mode draw from no generator, so probing never
changes training.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from ..agents.base import Agent
from ..pommerman.constants import NUM_ACTIONS
from .decision import graph_input
from .encoder import FRAME_MAPS, FRAME_SCALARS, S_ALIVE, encode_frames, frames_from_obs

VALUE_COLUMNS = (
    "value_corr", "value_q_mean", "value_return_mean", "value_decisions", "greedy_action_entropy",
    "greedy_modal_share",
)  # fmt: skip
_CHUNK = 2048  # decisions per critic forward pass


class ValueProbe:
    """A `play_games` recorder of team A, played by a MAGnet greedy player: per team step, the learners' frames,
    a(t-1), W_t (as the player made it for this step's decision) and the executed (greedy) actions; per game, its
    last step T and each learner's final reward R."""

    def __init__(self, player, own_outcome: bool = False) -> None:
        self.player = player
        self.own_outcome = bool(own_outcome)
        self.kept: list[tuple] = []
        self.ends: dict[int, tuple[int, np.ndarray]] = {}  # game -> (T, R of both learners)

    def start(self, env, agents) -> None:
        B = env.num_games
        self.env = env
        self.seats = np.zeros((B, 2), np.int64)
        self.game = np.zeros(B, np.int64)
        self.step = np.zeros(B, np.int64)
        self.prev = np.full((B, 2), -1, np.int64)  # a(t-1) of both learners, -1 at t = 0
        self.maps = np.zeros((B, 2, FRAME_MAPS, 11, 11), np.int8)  # frames of the coming decision per slot
        self.scal = np.zeros((B, 2, FRAME_SCALARS), np.int8)

    def dealt(self, slots: list[int], specs: list) -> None:
        idx = np.asarray(slots, np.int64)
        self.seats[idx] = [tuple(map(int, spec.seats_a)) for spec in specs]  # team A's seats: "02" -> (0, 2)
        self.game[idx] = [spec.index for spec in specs]
        self.step[idx] = 0
        self.prev[idx] = -1
        self._frames(idx)

    def stepped(self, actions: np.ndarray, running: np.ndarray) -> None:
        idx = np.flatnonzero(running)
        if idx.size == 0:
            return
        # a running game has a living learner on team A, so the player made W_t for each of these slots just now
        executed = np.take_along_axis(actions[idx], self.seats[idx], axis=1)
        kept = (self.game, self.step, self.maps, self.scal, self.prev, self.seats, self.player.w_last)
        self.kept.append((*(x[idx].copy() for x in kept), executed))
        self.prev[idx] = executed
        self.step[idx] += 1
        self._frames(idx)

    def finished(self, slot: int, record: dict) -> None:
        seats = self.seats[slot]
        team = 1.0 if record["winner"] == "A" else -1.0  # docs/PROTOCOL.md#dead-agent-rule: -1 to all on a tie
        dead = np.array([record[f"death_step_{s}"] >= 0 for s in seats])
        final = np.where(dead, -1.0, team) if self.own_outcome else np.full(2, team)
        self.ends[int(self.game[slot])] = (int(self.step[slot]) - 1, final)

    def _frames(self, idx: np.ndarray) -> None:
        self.maps[idx], self.scal[idx] = frames_from_obs(self.env.observations, self.seats[idx], idx)

    def decisions(self, gamma: float) -> dict[str, np.ndarray]:
        """Every decision of a living learner, ordered by (game, step, learner): its step's frames, a(t-1), seats,
        W_t, the learner's column j, its greedy action and its Monte-Carlo return gamma^(T - t) R."""
        if not self.kept:
            return {k: np.zeros(0, np.int64) for k in ("row", "learner", "action")} | {"return": np.zeros(0)}
        parts = [np.concatenate(x) for x in zip(*self.kept, strict=True)]
        order = np.lexsort((parts[1], parts[0]))
        game, step, maps, scal, prev, seats, w, action = (x[order] for x in parts)
        n, j = np.nonzero(scal[:, :, S_ALIVE] == 1)  # row-major: learner 0 before learner 1 at each step
        last = np.array([self.ends[g][0] for g in game[n].tolist()], np.int64)
        final = np.array([self.ends[g][1][k] for g, k in zip(game[n].tolist(), j.tolist(), strict=True)])
        returns = float(gamma) ** (last - step[n]) * final
        return {"row": n, "learner": j, "maps": maps, "scal": scal, "prev": prev, "seats": seats, "w": w,
                "action": action[n, j], "game": game[n], "step": step[n], "return": returns}  # fmt: skip


def critic_values(player, critic: nn.Module, shared: bool, d: dict[str, np.ndarray]) -> np.ndarray:
    """Q(s, one-hot greedy action) of every decision in `d` (`ValueProbe.decisions`), the critic in eval mode
    with its inputs as the DDPG update builds them (W_t in the replay's float16)."""
    out = []
    critic.eval()
    with torch.no_grad():
        for a in range(0, len(d["row"]), _CHUNK):
            n, j = d["row"][a : a + _CHUNK], d["learner"][a : a + _CHUNK]
            maps, scal, seats = d["maps"][n], d["scal"][n], d["seats"][n]
            planes = player._tensor(encode_frames(maps, scal, seats, d["prev"][n]))
            w = player._tensor(d["w"][n].astype(np.float16))  # as the replay stores W_t
            jt = player._tensor(j, torch.long)
            alive = player._tensor(scal[:, :, S_ALIVE] == 1, torch.bool)
            y = player._tensor(np.eye(NUM_ACTIONS, dtype=np.float32)[d["action"][a : a + _CHUNK]])
            rows = torch.arange(len(n), device=planes.device)
            out.append(critic(planes[rows, jt], graph_input(w, jt, shared, alive), y).cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def _pearson(x: np.ndarray, y: np.ndarray) -> float | None:
    if x.size < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(np.corrcoef(x, y)[0, 1])


def action_spread(actions: np.ndarray) -> tuple[float | None, float | None]:
    """(entropy in nats, share of the most common action) of the distribution of `actions` over 0..5."""
    if actions.size == 0:
        return None, None
    p = np.bincount(actions, minlength=NUM_ACTIONS) / actions.size
    nz = p[p > 0]
    return float(-(nz * np.log(nz)).sum()) + 0.0, float(p.max())


def value_probe(
    player, critic: nn.Module, opponent: Agent, games: list, batch: int, play: Callable[..., list[dict]],
    task: str = "standard", gamma: float = 0.99, own_outcome: bool = False,
) -> dict:  # fmt: skip
    """The probe's figures (`VALUE_COLUMNS`) of `player` (a MAGnet greedy player, team A) and `critic` over `games`
    (GameSpecs) against `opponent`, played through `play` (the harness's game loop) on `task`."""
    probe = ValueProbe(player, own_outcome)
    play(player, opponent, games, batch_size=batch, recorder=probe, task=task)
    d = probe.decisions(gamma)
    q = critic_values(player, critic, player.config.graph_sharing, d)
    entropy, modal = action_spread(d["action"])
    return {
        "value_corr": _pearson(q, d["return"]),
        "value_q_mean": float(q.mean()) if q.size else None,
        "value_return_mean": float(d["return"].mean()) if q.size else None,
        "value_decisions": int(q.size),
        "greedy_action_entropy": entropy,
        "greedy_modal_share": modal,
    }
