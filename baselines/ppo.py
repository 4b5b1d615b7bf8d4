"""PPO for the learners' team: clipped surrogate, GAE(lambda), after CleanRL's ppo.py.

An addition, not one of the paper's agents: an on-policy baseline with a
well-known recipe, trained and evaluated under the same protocol as the others.

One policy network and one value network are shared by both teammates; each
seat acts on its own E_flat observation (the 372-vector MADDPG's actors read,
agent codes relative to the observer), both seats of every game of the batch
in one forward pass. Training samples each action from the policy with the
learner's own seeded torch generator; evaluation plays the argmax.

A rollout is one harness round: the round's episodes played side by side from
their first step to their last. Every seat's trajectory ends inside the round
with a terminal transition (the end of its game, or for a seat that died
early, its last action with the team's discounted final reward, as the
harness delivers it in `TrainStep`), so GAE(lambda) never needs a bootstrap
value. After the round's last step, `update` runs `epochs` passes of
`minibatches` minibatches over the round's transitions (advantages normalised
per minibatch, gradients clipped by global norm) and discards the rollout.
Checkpoints are taken between rounds, where no rollout is held, so a resumed
run is the uninterrupted run bit for bit.

`action_filter` (off by default; on, the run's config in its manifest and
checkpoints says so) masks the policy with the action filter
(magnet.agents.action_filter): the actions that lead to certain death get
probability 0 in training and can never win the greedy player's argmax. The
mask of every transition is kept in the rollout, so the update's ratios and
entropy are those of the same masked distribution the actions were drawn from.

`shaping` (off by default, and never on in the paper's suites; on, the run's config and the learner's
description say so) adds a small shaped reward to the game's in the rollout, so GAE and the returns see it,
while evaluation still scores the game's win, tie or loss (docs/PROTOCOL.md#ppo-shaping). A seat's transition
from step t earns, for what happened in step t: `shape_kill` per opponent the team's bombs killed in it,
`shape_powerup` per power-up the seat picked up, and, alive after it on a cell it had not stood on before in its
game, `shape_explore` times a weight that falls linearly from 1 at episode 0 to 0 at `shape_anneal_episodes`. A
kill is credited to the team whose bomb's blast killed the opponent, as the game records' kill counts are
(`TrainStep.kills`): an opponent dead by its own or its teammate's bomb, or on flames of an earlier step, earns
nothing. Pick-ups are the engine's step events (`TrainStep.events`), the cell is the seat's own observed position.
The cells stood on are kept for the round's games only and the weight follows from the episode index, so the
shaping has no state in a checkpoint and a resumed run is the uninterrupted one.

`imitate` (off by default, in no suite) is a warm start by imitation (docs/PROTOCOL.md#ppo-imitation): for the
run's first `imitate_episodes` episodes the team spec `imitate` (e.g. `filtered:agent=heuristic`) plays the
learner's seats, through `behaviour()` as MAGnet's stage 1 lets the heuristic play, and each of those rounds is
learned from the executed actions: `imitate_epochs` x `imitate_minibatches` steps of the policy's cross-entropy
towards them (under the filter's mask) plus `vf_coef` times the value's squared error to the rounds' returns.
PPO's own rounds follow from the same weights and optimiser. Rounds never straddle `imitate_episodes`, and an
imitation round keeps no more state than a PPO round, so a resumed run is the uninterrupted one.

`kickstart` (off by default; the long runs' suite uses it) keeps a teacher in PPO's loss
(docs/PROTOCOL.md#ppo-kickstart): the learner plays, and at every state its seats act in, the team spec
`kickstart` is asked what it would play there. PPO's loss adds `kickstart_coef` times the policy's cross-entropy
towards that action (under the filter's mask, an action the filter removes left out), the weight falling linearly
to 0 at episode `kickstart_episodes` (a round takes the weight of its first episode). The teacher draws from a copy
of the games' streams, so asking it changes no game; its memory is reset with the round's games, so a checkpoint
holds none of it. With `kickstart_states = "decisive"` only the states where the teacher lays a bomb or the filter
removes an action are in that cross-entropy (docs/PROTOCOL.md#ppo-kickstart-decisive).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
import torch
from torch import nn

from magnet.agents import Agent, GameStreams, Learner, TrainStep, build, parse_team
from magnet.agents.encodings import FLAT_DIVISOR, FLAT_SIZE, flat_numerators
from magnet.agents.learning import (
    acting_rows,
    acting_safe,
    check_choice,
    check_switch,
    checkpoint_parts,
    make_config,
    masked,
    resolve_device,
    restore_parts,
    seeded_init,
    torch_generator,
)
from magnet.pommerman import Observations
from magnet.pommerman.constants import (
    BOARD_SIZE,
    EV_PICKED_EXTRA_BOMB,
    EV_PICKED_INCR_RANGE,
    EV_PICKED_KICK,
    LAY_BOMB,
    MAX_STEPS,
    NUM_ACTIONS,
    NUM_CELLS,
)


@dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters: CleanRL's PPO defaults (its classic-control script), sized for cpu-scale runs."""

    profile: str = "cpu"
    hidden: tuple[int, ...] = (128, 128)  # tanh layers of the policy and of the value network
    # One torso for both: the hidden layers are shared and only the two output layers are the policy's and the
    # value's own (CleanRL's Atari PPO), which halves the networks' cost per transition
    # (docs/PROTOCOL.md#ppo-throughput)
    shared_torso: bool = False
    # How the first layer reads E_flat: "flat" (the 372 values as numbers) or "cells" (its 363 map entries, board
    # codes, blast strengths and bomb lives, as categories: one learned vector per cell, map and value, summed, plus
    # a linear layer over the 9 scalars), the first layer a one-hot encoding of the maps would give
    # (docs/PROTOCOL.md#ppo-cells)
    encoder: str = "flat"
    learning_rate: float = 3e-4  # Adam (eps 1e-5), one optimiser for both networks
    # 0: constant; else the rate falls linearly from learning_rate at episode 0 to 0 at this episode, as CleanRL's
    # anneal_lr does over its run (a round's update uses the rate at the round's first episode)
    lr_anneal_episodes: int = 0
    gamma: float = 0.99
    gae_lambda: float = 0.95
    epochs: int = 4  # passes over each rollout
    minibatches: int = 4  # per pass
    clip_coef: float = 0.2  # the surrogate's ratio clip
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    norm_adv: bool = True  # normalise advantages per minibatch
    action_filter: bool = False  # mask the actions of certain death (see the module docstring)
    # Reward shaping, an addition (module docstring): off, the reward is the game's alone, as for every other agent.
    shaping: bool = False
    shape_kill: float = 0.2  # per opponent the team's bombs kill: a step towards the win the game rewards at the end
    shape_powerup: float = 0.05  # per power-up picked: more bombs, range or kick make kills possible
    shape_explore: float = 0.01  # per new cell: leaving the start corner, where the sparse reward gives no signal
    shape_anneal_episodes: int = 1000  # the exploration bonus falls to 0 by this episode, leaving the game's goal
    # Imitation warm start, an addition (module docstring): "" none, else a team spec that plays the learner's
    # seats, and whose actions the policy learns, for the run's first `imitate_episodes` episodes
    imitate: str = ""
    imitate_episodes: int = 0
    imitate_epochs: int = 4  # an imitation round's passes over its transitions: supervised steps, smaller and more
    imitate_minibatches: int = 64  # than PPO's, since cross-entropy towards fixed targets is safe to take often
    # Kickstarting, an addition (module docstring): "" none, else a team spec asked for its action wherever the
    # learner's seats act; PPO's loss adds `kickstart_coef` (falling linearly to 0 at `kickstart_episodes`) times
    # the cross-entropy towards it
    kickstart: str = ""
    kickstart_coef: float = 1.0
    kickstart_episodes: int = 0
    # the states whose teacher action is in that loss: "all", or "decisive" (the teacher lays a bomb, or the filter
    # removes an action: a blast or flames are near; needs the action filter's mask)
    kickstart_states: str = "all"


# Not one of the paper's agents, so no `paper` profile: `cpu` is the only one.
PROFILES = {"cpu": PPOConfig()}

# Generator keys under the run's seed (magnet.agents.learning): initialisation, action sampling, minibatch order.
INIT_KEY, ACT_KEY, UPDATE_KEY = 0, 1, 2


def mlp(sizes: tuple[int, ...], out_std: float) -> nn.Sequential:
    """Linear layers with tanh between them, orthogonal weights (gain sqrt 2, the last `out_std`), zero biases."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(pairwise(sizes)):
        last = i == len(sizes) - 2
        layer = nn.Linear(a, b)
        nn.init.orthogonal_(layer.weight, out_std if last else np.sqrt(2))
        nn.init.zeros_(layer.bias)
        layers += [layer] if last else [layer, nn.Tanh()]
    return nn.Sequential(*layers)


MAP_ENTRIES = 3 * NUM_CELLS  # E_flat's board, blast-strength and bomb-life maps, before its 9 scalars
CELL_VALUES = 16  # the values a map entry can take (board codes 0-13, strengths and lives 0-10), the rest clipped
ENCODERS = ("flat", "cells")


class CellLayer(nn.Module):
    """A first layer that reads E_flat's map entries as categories: out = sum over the 363 entries of a learned
    vector for (entry, value) + a linear layer over the 9 scalars. The same function as a linear layer over a
    one-hot encoding of the maps, computed as 363 lookups and a sum per row (on a CPU about 14 times the dense
    layer's cost, forward and backward: docs/PROTOCOL.md#ppo-cells). It takes E_flat rows, as the flat network
    does, and recovers each entry's integer value exactly (numerator = E_flat x divisor, rounded)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.table = nn.EmbeddingBag(MAP_ENTRIES * CELL_VALUES, width, mode="sum")
        nn.init.normal_(self.table.weight, std=1.0 / np.sqrt(MAP_ENTRIES))  # the sum's spread about 1, as tanh wants
        self.scalars = nn.Linear(FLAT_SIZE - MAP_ENTRIES, width)
        nn.init.orthogonal_(self.scalars.weight, np.sqrt(2))
        nn.init.zeros_(self.scalars.bias)
        self.register_buffer("divisor", torch.from_numpy(FLAT_DIVISOR[:MAP_ENTRIES].copy()), persistent=False)
        self.register_buffer("offset", torch.arange(MAP_ENTRIES) * CELL_VALUES, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        values = torch.round(x[:, :MAP_ENTRIES] * self.divisor).long().clamp_(0, CELL_VALUES - 1)
        return self.table(values + self.offset) + self.scalars(x[:, MAP_ENTRIES:])


def layers(sizes: tuple[int, ...], out_std: float, encoder: str) -> nn.Sequential:
    """E_flat through layers of `sizes` (tanh between them, the last with `out_std`): an MLP (`flat`), or with
    `cells` a `CellLayer` of width sizes[0] and the MLP after it."""
    if encoder == "flat":
        return mlp((FLAT_SIZE, *sizes), out_std)
    rest = [nn.Tanh(), *mlp(sizes, out_std)] if len(sizes) > 1 else []
    return nn.Sequential(CellLayer(sizes[0]), *rest)


def networks(hidden: tuple[int, ...], shared: bool, encoder: str = "flat") -> tuple[nn.Sequential, nn.Sequential]:
    """The policy (E_flat -> logits) and the value network (E_flat -> V): two networks, or with `shared` one torso
    of tanh layers that both Sequentials hold as their first module, each with its own output layer after it."""
    if not shared:
        return layers((*hidden, NUM_ACTIONS), 0.01, encoder), layers((*hidden, 1), 1.0, encoder)
    torso = nn.Sequential(*layers(tuple(hidden), np.sqrt(2), encoder), nn.Tanh())
    return nn.Sequential(torso, mlp((hidden[-1], NUM_ACTIONS), 0.01)), nn.Sequential(torso, mlp((hidden[-1], 1), 1.0))


def gae(
    reward: np.ndarray, value: np.ndarray, done: np.ndarray, gamma: float, lam: float
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(lambda) advantages and returns (advantage + value) of [T, N] arrays, time along axis 0.

    delta_t = r_t + gamma (1 - done_t) V_{t+1} - V_t and A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}: a
    trajectory ends at its `done` step, and nothing after it in the column reaches it. A column that does not
    end in `done` is cut off as if V were 0 after its last step.
    """
    adv = np.zeros(value.shape, np.float64)
    following = np.zeros(value.shape[1:], np.float64)  # A_{t+1}
    for t in reversed(range(len(reward))):
        nonterminal = 1.0 - done[t].astype(np.float64)
        next_value = value[t + 1] if t + 1 < len(reward) else 0.0
        delta = reward[t] + gamma * nonterminal * next_value - value[t]
        following = delta + gamma * lam * nonterminal * following
        adv[t] = following
    return adv.astype(np.float32), (adv + value).astype(np.float32)


SHAPING_TERMS = ("kill", "powerup", "explore")  # the shaped reward's terms, in `shaping_counts`'s order
PICK_UPS = [EV_PICKED_EXTRA_BOMB, EV_PICKED_INCR_RANGE, EV_PICKED_KICK]


def cell_index(position: np.ndarray) -> np.ndarray:
    """int64 row * 11 + col of int8[..., 2] positions."""
    return position[..., 0].astype(np.int64) * BOARD_SIZE + position[..., 1]


def explore_weight(episode: np.ndarray, anneal_episodes: int) -> np.ndarray:
    """The exploration bonus's weight in each training episode: 1 at episode 0, linearly down to 0 at
    `anneal_episodes`, 0 after."""
    return np.clip(1.0 - np.asarray(episode, np.float64) / anneal_episodes, 0.0, 1.0)


def shaping_counts(
    events: np.ndarray,
    kills: np.ndarray,
    seats: np.ndarray,
    acted: np.ndarray,
    alive_after: np.ndarray,
    cell_after: np.ndarray,
    visited: np.ndarray,
) -> np.ndarray:
    """float64[B, 2, 3]: what each learner seat that acted at a step is shaped for, in `SHAPING_TERMS` order: the
    opponents the team's bombs killed in the step (each counts once, for both teammates, whichever teammate's
    bomb it was), the power-ups the seat picked up, and 1 when the seat is alive after the step on a cell it had
    not stood on before in its game; 0 for seats that did not act. `events` int8[B, 4, NUM_EVENTS] are the
    step's engine events, `kills` bool[B, 4, 4] its kill credit (`TrainStep.kills`), `seats` int[B, 2] the
    learners' seats, `acted` and `alive_after` bool[B, 2], `cell_after` int[B, 2] the seats' cells after the
    step (`cell_index`) and `visited` bool[B, 2, 121] the cells each seat stood on before it."""
    rows, cols = np.arange(len(seats))[:, None], np.arange(2)[None, :]
    team_kills = kills[rows, seats].any(1).sum(1)  # [B]: opponents killed by a bomb of either teammate
    picks = events[rows, seats][..., PICK_UPS].sum(-1)  # [B, 2]
    new_cell = alive_after & ~visited[rows, cols, cell_after]
    counts = np.stack([np.broadcast_to(team_kills[:, None], picks.shape), picks, new_cell], axis=-1)
    return np.where(acted[..., None], counts, 0).astype(np.float64)


def shaped_reward(counts: np.ndarray, episode: np.ndarray, config: PPOConfig) -> np.ndarray:
    """float32[B, 2]: `shaping_counts` weighted by the config's coefficients, the exploration bonus's annealed
    at each game's training `episode` (int[B])."""
    weights = np.empty((len(counts), len(SHAPING_TERMS)), np.float64)
    weights[:, 0], weights[:, 1] = config.shape_kill, config.shape_powerup
    weights[:, 2] = config.shape_explore * explore_weight(episode, config.shape_anneal_episodes)
    return (counts * weights[:, None, :]).sum(-1).astype(np.float32)


class Shaping:
    """The shaped reward of one round's games: the cells each learner seat has stood on in its game (a round's
    slots play one game each, so nothing outlives the round), and each step's reward for the seats that acted."""

    def __init__(self, config: PPOConfig, slots: int) -> None:
        self.config = config
        self.visited = np.zeros((slots, 2, NUM_CELLS), np.bool_)

    @staticmethod
    def cells(obs: Observations, seats: np.ndarray) -> np.ndarray:
        """int64[B, 2]: the cell each seat sees itself on."""
        return cell_index(obs.position[np.arange(len(seats))[:, None], seats])

    def stand(self, obs: Observations, seats: np.ndarray, acting: np.ndarray) -> None:
        """The acting seats stand where they are, before they act (so a seat's start cell is never new)."""
        g, j = np.nonzero(acting)
        self.visited[g, j, self.cells(obs, seats)[g, j]] = True

    def reward(self, step: TrainStep) -> np.ndarray:
        """float32[B, 2]: the shaped reward of the transitions that start at the step `step` shows."""
        alive = step.obs.alive[np.arange(len(step.seats))[:, None], step.seats] == 1
        counts = shaping_counts(step.events, step.kills, step.seats, step.acted, alive,
                                self.cells(step.obs, step.seats), self.visited)  # fmt: skip
        return shaped_reward(counts, step.episode, self.config)


class Rollout:
    """One round's transitions.

    Scalars are dense in (step of the round, slot, column): a seat acts at a prefix of the round's steps (from
    the first until it dies or its game ends), so GAE runs down the step axis for every seat at once. Steps
    where no seat acts (every game over or every learner dead) are not stored: nothing acts after them.
    Observations are kept only for the seats that acted, step by step in the order `np.nonzero` gives, which
    is the order in which the dense mask `valid` selects them. With `shaping`, each transition's shaped reward
    is kept beside the game's (`shaped`) and the two are summed for GAE. With `teacher`, the kickstarting
    teacher's action at each transition's state is kept beside the learner's (`teacher`).
    """

    def __init__(self, slots: int, games: int, shaping: Shaping | None = None, teacher: bool = False) -> None:
        shape = (MAX_STEPS, slots, 2)
        self.valid = np.zeros(shape, np.bool_)  # the seat acted at this step: a transition starts here
        self.action = np.zeros(shape, np.int64)
        self.logp = np.zeros(shape, np.float32)
        self.value = np.zeros(shape, np.float32)
        self.reward = np.zeros(shape, np.float32)
        self.done = np.zeros(shape, np.bool_)  # the transition is terminal
        self.completed = np.zeros(shape, np.bool_)
        self.obs: list[np.ndarray] = []  # per step: int8[seats that acted, 372], E_flat's numerators
        self.safe: list[np.ndarray] = []  # per step, with the action filter: bool[seats that acted, 6]
        self.open = np.full((slots, 2), -1, np.int64)  # the step of each seat's transition not yet completed
        self.ended = np.zeros(slots, np.bool_)
        self.ended[games:] = True  # slots without a game this round
        self.steps = 0
        self.shaping = shaping
        self.shaped = None if shaping is None else np.zeros(shape, np.float32)  # the shaped part of the reward
        self.teacher = np.zeros(shape, np.int64) if teacher else None  # the kickstarting teacher's actions

    def add(self, acting: np.ndarray, obs: np.ndarray, action: np.ndarray, logp: np.ndarray, value: np.ndarray,
            safe: np.ndarray | None = None, teacher: np.ndarray | None = None):  # fmt: skip
        """The transitions that start at the current step (`acting` bool[slots, 2], the others per acting seat;
        `safe` the action filter's mask they were drawn under, `teacher` the kickstarting teacher's actions, if
        any)."""
        t = self.steps
        if t >= MAX_STEPS:
            raise RuntimeError(f"a round longer than the game's {MAX_STEPS} steps")
        self.valid[t] = acting
        self.obs.append(obs)
        if safe is not None:
            self.safe.append(safe)
        self.action[t][acting], self.logp[t][acting], self.value[t][acting] = action, logp, value
        if teacher is not None:
            self.teacher[t][acting] = teacher
        self.open[acting] = t
        self.steps += 1

    def executed(self, step: TrainStep) -> None:
        """The actions the seats that acted at `step` executed become their transitions' actions (a behaviour
        policy, the imitation's teacher, played them instead of the learner)."""
        g, j = np.nonzero(step.acted)
        self.action[self.open[g, j], g, j] = step.actions[g, step.seats[g, j]]

    def observe(self, step: TrainStep) -> None:
        """Complete the transitions `step` completes (reward and terminal flag at the step they started); with
        shaping, give the transitions that start at this step their shaped reward."""
        if self.shaping is not None:
            g, j = np.nonzero(step.acted)
            if (self.open[g, j] < 0).any():
                raise RuntimeError("a seat acted that PPO never saw act (act was not called for it)")
            self.shaped[self.open[g, j], g, j] = self.shaping.reward(step)[g, j]
        g, j = np.nonzero(step.complete)
        t = self.open[g, j]
        if (t < 0).any():
            raise RuntimeError("a transition completed that PPO never saw start (act was not called for it)")
        self.reward[t, g, j] = step.reward[g, j]
        self.done[t, g, j] = step.terminal[g, j]
        self.completed[t, g, j] = True
        self.open[g, j] = -1
        self.ended |= step.game_done

    def over(self) -> bool:
        return bool(self.ended.all())

    def rewards(self) -> np.ndarray:
        """float32[MAX_STEPS, slots, 2]: each transition's reward, the game's plus the shaped (the game's alone,
        the same array, without shaping)."""
        return self.reward if self.shaped is None else self.reward + self.shaped

    def batch(self, gamma: float, lam: float) -> dict[str, np.ndarray]:
        """Every transition of the round, flattened in (step, slot, column) order, with advantages and returns."""
        T = self.steps
        valid = self.valid[:T]
        if not (self.completed[:T] == valid).all() or (self.open >= 0).any():
            raise RuntimeError("the rollout holds transitions that never completed: was the round played out?")
        reward, value, done = (x[:T].reshape(T, -1) for x in (self.rewards(), self.value, self.done))
        adv, ret = (x.reshape(valid.shape)[valid] for x in gae(reward, value, done, gamma, lam))
        obs = np.concatenate(self.obs) if self.obs else np.zeros((0, FLAT_SIZE), np.int8)
        out = {"obs": obs, "action": self.action[:T][valid], "logp": self.logp[:T][valid],
               "value": self.value[:T][valid], "advantage": adv, "return": ret}  # fmt: skip
        if self.safe:
            out["safe"] = np.concatenate(self.safe)
        if self.shaped is not None:
            out["shaped"] = self.shaped[:T][valid]  # not learned from (it is in `return`): for the curve
        if self.teacher is not None:
            out["teacher"] = self.teacher[:T][valid]
        return out


def acting_numerators(obs: Observations, seats: np.ndarray, acting: np.ndarray) -> np.ndarray:
    """int8[acting seats, 372]: E_flat's numerators of the acting seats only, in np.nonzero order (a round's
    finished games and dead seats are not encoded); `flat_rows` makes them E_flat."""
    chosen, games = acting_rows(seats, acting)
    return flat_numerators(obs, chosen, games=games)[:, 0]


def flat_rows(rows: np.ndarray | torch.Tensor) -> torch.Tensor:
    """float32 E_flat of stored rows: int8 numerators divided by FLAT_DIVISOR (the float32 encode_flat gives,
    exactly), or rows that are E_flat already. The rollout keeps numerators: a quarter of the bytes to copy."""
    rows = torch.as_tensor(rows)
    return rows.float() / DIVISOR.to(rows.device) if rows.dtype == torch.int8 else rows


DIVISOR = torch.from_numpy(FLAT_DIVISOR)


def check_episodes(name: str, value: object, minimum: int, zero: str = "") -> None:
    """Refuse an episode count that is not a whole number of at least `minimum` (`zero`: what 0 means, if
    allowed)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        allowed = f"({zero})" if zero else f"at least {minimum}"
        raise ValueError(f"{name} must be a whole number of episodes, {allowed}, got {value!r}")


def check_teacher(config: PPOConfig, key: str, length: str, meaning: str) -> None:
    """Refuse a teacher (`imitate`, `kickstart`) that cannot mean what it says: a length without a teacher or the
    reverse, or a teacher that is no team spec of the registry (refused now, not at the first round)."""
    teacher, episodes = getattr(config, key), getattr(config, length)
    check_episodes(length, episodes, 0, f"0: {key} off")
    if not isinstance(teacher, str):
        raise ValueError(f"{key} must be a team spec (a string), got {teacher!r}")
    if bool(teacher) != bool(episodes):
        raise ValueError(
            f"{key} and {length} go together (a teacher's team spec and {meaning}), got {key}={teacher!r}, "
            f"{length}={episodes}"
        )
    if teacher:
        parse_team(teacher)


def check_number(name: str, value: object, at_least: float | None = None) -> None:
    """Refuse a coefficient that is not a finite number (or is under `at_least`)."""
    bad = isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value)
    if bad or (at_least is not None and value < at_least):
        floor = "" if at_least is None else f" of at least {at_least:g}"
        raise ValueError(f"{name} must be a finite number{floor}, got {value!r}")


def kickstart_weight(config: PPOConfig, first_episode: int) -> float:
    """The teacher's weight in PPO's loss for a round that starts at `first_episode`: `kickstart_coef` at episode
    0, linearly down to 0 at `kickstart_episodes`, 0 after (and without kickstarting)."""
    if not config.kickstart:
        return 0.0
    return float(config.kickstart_coef) * max(0.0, 1.0 - int(first_episode) / config.kickstart_episodes)


def toward(log_probs: torch.Tensor, actions: torch.Tensor, safe: torch.Tensor | None, rows: torch.Tensor | None = None):
    """The cross-entropy of the (masked) policy `log_probs` towards a teacher's `actions`, leaving out the actions
    the filter's mask `safe` removes (the learner could never take them) and the states `rows` leaves out (if
    given), and the argmax's agreement with them at every state."""
    logp = log_probs.gather(1, actions[:, None])[:, 0]
    allowed = torch.ones_like(logp, dtype=torch.bool) if safe is None else safe.gather(1, actions[:, None])[:, 0]
    if rows is not None:
        allowed = allowed & rows
    loss = -logp[allowed].mean() if allowed.any() else logp.new_zeros(())
    with torch.no_grad():
        agreement = (log_probs.argmax(-1) == actions).float().mean()
    return loss, agreement


KICKSTART_STATES = ("all", "decisive")


def decisive(teacher: torch.Tensor, safe: torch.Tensor) -> torch.Tensor:
    """bool[n]: the states where the teacher lays a bomb or the filter removes an action (a blast or flames are
    near): where the teacher attacks or escapes, not where it wanders."""
    return (teacher == LAY_BOMB) | ~safe.all(-1)


def shadow_streams(streams: GameStreams) -> GameStreams:
    """A copy of the games' streams for an agent that is only asked (the kickstarting teacher): its draws change
    no game."""
    return GameStreams(streams.mt.copy(), streams.pos.copy())


def check_shaping(config: PPOConfig) -> None:
    """Refuse shaping settings that cannot mean what they say (a string for the switch, an annealing length
    under one episode, a coefficient that is not a finite number)."""
    check_switch("shaping", config.shaping)
    check_episodes("shape_anneal_episodes", config.shape_anneal_episodes, 1)
    for name in ("shape_kill", "shape_powerup", "shape_explore"):
        check_number(name, getattr(config, name))


class PPOGreedy(Agent):
    """The evaluation player: argmax of the policy's logits (masked by the action filter when the learner's is
    on), on a copy of the weights; draws nothing."""

    description = "PPO greedy player (argmax of the policy's logits)"

    def __init__(self, policy: nn.Module, device: torch.device, action_filter: bool = False, shaped: bool = False):
        self.policy, self.device, self.action_filter = policy, device, bool(action_filter)
        if self.action_filter:
            self.description = "PPO greedy player (argmax of the policy's logits, with the action filter)"
        if shaped:  # plays as any other, but its weights were trained on a shaped reward
            self.description = f"{self.description}; trained with reward shaping"

    @torch.no_grad()
    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        acting = np.asarray(acting, np.bool_)
        out = np.zeros(seats.shape, np.int64)
        if acting.any():
            x = flat_rows(acting_numerators(obs, seats, acting)).to(self.device)
            safe = acting_safe(obs, seats, acting, self.action_filter)
            mask = None if safe is None else torch.from_numpy(safe).to(self.device)
            out[acting] = masked(self.policy(x), mask).argmax(-1).cpu().numpy()
        return out


class PPOLearner(Learner):
    """Clipped PPO with GAE(lambda), one policy and one value network shared by both teammates (registry `ppo`)."""

    description = "PPO (an addition, not one of the paper's agents): clipped PPO, GAE, MLPs on E_flat shared by both"
    profiles = PROFILES  # its profile configs, read by the harness before building it (told the run's length)

    def __init__(self, profile: str = "cpu", seed: int = 0, device: str = "cpu", **overrides) -> None:
        self.config = cfg = make_config(PROFILES, profile, overrides)
        for name in ("epochs", "minibatches", "imitate_epochs", "imitate_minibatches"):
            if int(getattr(cfg, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(cfg, name)}")
        check_episodes("lr_anneal_episodes", cfg.lr_anneal_episodes, 0, "0: no annealing")
        check_switch("action_filter", cfg.action_filter)
        if cfg.action_filter:
            self.description = f"{self.description}; with the action filter"
        check_shaping(cfg)
        if cfg.shaping:
            self.description = f"{self.description}; with reward shaping (kills, power-ups, exploration)"
        self.seed = int(seed)
        self.device = resolve_device(device)
        check_teacher(cfg, "imitate", "imitate_episodes", "how many episodes it plays")
        check_teacher(cfg, "kickstart", "kickstart_episodes", "the episode its weight falls to 0 at")
        check_number("kickstart_coef", cfg.kickstart_coef, at_least=0)
        check_choice("kickstart_states", cfg.kickstart_states, KICKSTART_STATES)
        if cfg.kickstart_states == "decisive" and not cfg.action_filter:
            raise ValueError("kickstart_states 'decisive' reads the action filter's mask: set action_filter=true")
        self.teacher = build(cfg.kickstart) if cfg.kickstart else None
        if cfg.kickstart:
            self.description = (
                f"{self.description}; kickstarted by {cfg.kickstart} (weight {cfg.kickstart_coef} falling to 0 at "
                f"episode {cfg.kickstart_episodes}"
                + ("" if cfg.kickstart_states == "all" else f", on its {cfg.kickstart_states} states only")
                + ")"
            )
        if cfg.imitate:
            self.description = (
                f"{self.description}; imitating {cfg.imitate} for its first {cfg.imitate_episodes} episodes"
            )
        check_choice("encoder", cfg.encoder, ENCODERS)
        if cfg.encoder == "cells":
            self.description = f"{self.description}; E_flat's maps read as categories"
        check_switch("shared_torso", cfg.shared_torso)
        if cfg.shared_torso:
            self.description = f"{self.description}; one torso for policy and value"
        with seeded_init(self.seed, INIT_KEY):
            nets = networks(tuple(cfg.hidden), cfg.shared_torso, cfg.encoder)
            self.policy, self.critic = (net.to(self.device) for net in nets)
        self.params = list(dict.fromkeys([*self.policy.parameters(), *self.critic.parameters()]))  # a torso once
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.learning_rate, eps=1e-5)
        self.act_gen = torch_generator(self.seed, ACT_KEY, device=self.device)
        self.update_gen = torch_generator(self.seed, UPDATE_KEY)  # minibatch order, drawn on the CPU
        self.training = True
        self.updates = 0  # PPO updates (rollouts learned from)
        self.gradient_steps = 0
        self.episodes = 0  # episodes started
        self.history: list[dict] = []  # one row per update (the learner's own curve)
        self.rollout: Rollout | None = None
        self.games = None  # games of the round being played (start_round); None: every slot
        self.imitating = False  # this round's seats are played by the teacher, and `update` imitates it
        self.kick = 0.0  # this round's kickstarting weight: above 0, the teacher is asked wherever a seat acts

    # -- Learner hooks ------------------------------------------------------------

    def train(self) -> None:
        self.training = True

    def eval(self) -> None:
        self.training = False

    def start_round(self, first_episode: int, num_episodes: int) -> None:
        """A new round: a new rollout (any unused one, as after a run without updates, is dropped)."""
        self.rollout, self.games = None, int(num_episodes)
        self.episodes = int(first_episode) + int(num_episodes)
        self.imitating = int(first_episode) < self.config.imitate_episodes
        self.kick = 0.0 if self.imitating else kickstart_weight(self.config, first_episode)
        if self.kick:
            self.teacher.reset(np.arange(int(num_episodes)))

    def behaviour(self) -> str | None:
        """The teacher, in an imitation round."""
        return self.config.imitate if self.imitating and self.training else None

    def milestones(self) -> list[int]:
        """Imitation ends where a round ends."""
        return [self.config.imitate_episodes] if self.config.imitate else []

    @torch.no_grad()
    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        """Training: an action sampled from the policy per acting seat (draws only for those); eval: argmax."""
        acting = np.asarray(acting, np.bool_)
        out = np.zeros(seats.shape, np.int64)
        if not acting.any():
            return out
        numerators = acting_numerators(obs, seats, acting)
        x = flat_rows(numerators).to(self.device)
        safe = acting_safe(obs, seats, acting, self.config.action_filter)
        mask = None if safe is None else torch.from_numpy(safe).to(self.device)
        if not self.training:
            out[acting] = masked(self.policy(x), mask).argmax(-1).cpu().numpy()
            return out
        logits, value = self.heads(x)
        value = value[:, 0]
        if self.imitating:  # the teacher acts (the harness plays its actions, `observe` stores them): no draw
            action = torch.zeros(len(x), dtype=torch.int64)
            logp = torch.zeros(len(x))
        else:
            logits = masked(logits, mask)
            action = torch.multinomial(torch.softmax(logits, -1), 1, generator=self.act_gen)[:, 0]
            logp = torch.log_softmax(logits, -1).gather(1, action[:, None])[:, 0]
        if self.rollout is None:
            B = seats.shape[0]
            shaping = Shaping(self.config, B) if self.config.shaping else None
            self.rollout = Rollout(B, B if self.games is None else self.games, shaping, teacher=bool(self.kick))
        teacher = None
        if self.kick:
            teacher = np.asarray(self.teacher.act(obs, seats, acting, shadow_streams(streams)), np.int64)[acting]
        chosen = action.cpu().numpy()
        self.rollout.add(acting, numerators, chosen, logp.cpu().numpy(), value.cpu().numpy(), safe, teacher)
        if self.rollout.shaping is not None:
            self.rollout.shaping.stand(obs, seats, acting)
        out[acting] = chosen
        return out

    def heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The policy's logits and the value of a batch of E_flat rows; a shared torso is run once for both."""
        if not self.config.shared_torso:
            return self.policy(x), self.critic(x)
        hidden = self.policy[0](x)
        return self.policy[1](hidden), self.critic[1](hidden)

    def observe(self, step: TrainStep) -> None:
        if self.training and self.rollout is not None:
            if self.imitating:
                self.rollout.executed(step)
            self.rollout.observe(step)

    def update(self) -> dict:
        """After a round's last step: `epochs` x `minibatches` PPO steps on its transitions, then drop them."""
        if not self.training or self.rollout is None or not self.rollout.over():
            return {}
        batch = self.rollout.batch(self.config.gamma, self.config.gae_lambda)
        self.rollout = None
        if not len(batch["action"]):
            return {}
        return self.imitate(batch) if self.imitating else self.learn(batch)

    def imitate(self, batch: dict[str, np.ndarray]) -> dict:
        """An imitation round's update, on the teacher's transitions: `imitate_epochs` x `imitate_minibatches`
        steps of cross-entropy towards the teacher's actions plus `vf_coef` times the value's squared error to the
        returns, so the critic knows the teacher's returns when PPO takes over. With the action filter, the
        policy's distribution is the masked one it plays, and a teacher action the filter removes (a teacher
        that is not filtered) is left out of the cross-entropy: the learner could never take it."""
        c = self.config
        b = {k: torch.from_numpy(v).to(self.device) for k, v in batch.items()}

        def step_loss(mb: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
            logits, value = self.heads(flat_rows(b["obs"][mb]))
            safe = b["safe"][mb] if "safe" in b else None
            log_probs = torch.log_softmax(masked(logits, safe), -1)
            imitation_loss, accuracy = toward(log_probs, b["action"][mb], safe)
            value_loss = 0.5 * ((value[:, 0] - b["return"][mb]) ** 2).mean()
            with torch.no_grad():
                entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
            figures = {"imitation_loss": imitation_loss, "imitation_accuracy": accuracy, "value_loss": value_loss,
                       "entropy": entropy}  # fmt: skip
            return imitation_loss + c.vf_coef * value_loss, figures

        return self.optimise(batch, c.imitate_epochs, c.imitate_minibatches, step_loss)

    def optimise(self, batch: dict[str, np.ndarray], epochs: int, minibatches: int, step_loss) -> dict:
        """`epochs` passes of `minibatches` shuffled minibatches over the batch's transitions, one clipped Adam step
        on `step_loss(minibatch indices)`'s loss each (the rate of the round's first episode, when annealed); the
        update's losses row, with the mean of each figure `step_loss` returns beside its loss."""
        n = len(batch["action"])
        self.set_learning_rate()
        sums: dict[str, float] = {}
        steps = 0
        for _ in range(epochs):
            order = torch.randperm(n, generator=self.update_gen).to(self.device)
            for mb in torch.tensor_split(order, min(minibatches, n)):
                loss, figures = step_loss(mb)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.params, self.config.max_grad_norm)
                self.optimizer.step()
                for k, v in figures.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
                steps += 1
        return self.record(batch, n, sums, steps)

    def set_learning_rate(self) -> None:
        """With `lr_anneal_episodes`, the rate at the round's first episode."""
        c = self.config
        if c.lr_anneal_episodes:
            first = self.episodes - (self.games or 0)  # the round's first episode
            for group in self.optimizer.param_groups:
                group["lr"] = c.learning_rate * max(0.0, 1.0 - first / c.lr_anneal_episodes)

    def record(self, batch: dict[str, np.ndarray], n: int, sums: dict[str, float], steps: int) -> dict:
        """The update's row of the learner's curve: counters, the mean of each summed figure, the value's
        explained variance, and the options' own figures."""
        self.updates += 1
        self.gradient_steps += steps
        returns, values = batch["return"], batch["value"]
        spread = float(np.var(returns))
        row = {"updates": self.updates, "episodes": self.episodes, "gradient_steps": self.gradient_steps,
               "samples": n, **{k: v / steps for k, v in sums.items()},
               "explained_variance": None if spread == 0 else 1 - float(np.var(returns - values)) / spread}  # fmt: skip
        if self.config.lr_anneal_episodes:  # the rate this update used (only when annealed: the row is unchanged)
            row["learning_rate"] = self.optimizer.param_groups[0]["lr"]
        if "teacher" in batch:  # the kickstarting weight this update used (only while above 0)
            row["kickstart_weight"] = self.kick
        if "shaped" in batch:  # the mean shaped reward per transition (only with shaping on: the row is unchanged)
            row["shaped_reward"] = float(batch["shaped"].astype(np.float64).mean())
        self.history.append(row)
        return row

    def learn(self, batch: dict[str, np.ndarray]) -> dict:
        """PPO's update on one rollout's transitions (`Rollout.batch`); its losses and statistics."""
        c = self.config
        if c.action_filter and "safe" not in batch:
            raise ValueError("with the action filter on, learn needs each transition's mask (the batch's 'safe')")
        b = {k: torch.from_numpy(v).to(self.device) for k, v in batch.items()}

        def step_loss(mb: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
            logits, value = self.heads(flat_rows(b["obs"][mb]))
            logits = masked(logits, b["safe"][mb] if "safe" in b else None)
            log_probs = torch.log_softmax(logits, -1)
            logp = log_probs.gather(1, b["action"][mb][:, None])[:, 0]
            entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
            log_ratio = logp - b["logp"][mb]
            ratio = log_ratio.exp()
            adv = b["advantage"][mb]
            if c.norm_adv and len(mb) > 1:
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            policy_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - c.clip_coef, 1 + c.clip_coef)).mean()
            value_loss = 0.5 * ((value[:, 0] - b["return"][mb]) ** 2).mean()
            with torch.no_grad():
                approx_kl = ((ratio - 1) - log_ratio).mean()  # the k3 estimator
                clip_fraction = ((ratio - 1).abs() > c.clip_coef).float().mean()
            figures = {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy,
                       "approx_kl": approx_kl, "clip_fraction": clip_fraction}  # fmt: skip
            loss = policy_loss - c.ent_coef * entropy + c.vf_coef * value_loss
            if "teacher" in b:  # kickstarting: the teacher's actions at the same states, weighted for this round
                teacher, safe = b["teacher"][mb], b["safe"][mb] if "safe" in b else None
                rows = decisive(teacher, safe) if c.kickstart_states == "decisive" else None
                kick_loss, agreement = toward(log_probs, teacher, safe, rows)
                figures |= {"kickstart_loss": kick_loss, "teacher_agreement": agreement}
                if rows is not None:
                    figures["kickstart_share"] = rows.float().mean()
                loss = loss + self.kick * kick_loss
            return loss, figures

        return self.optimise(batch, c.epochs, c.minibatches, step_loss)

    # -- evaluation, curves and checkpoints ------------------------------------------

    def greedy_agent(self) -> Agent:
        policy = copy.deepcopy(self.policy).requires_grad_(False).eval()
        return PPOGreedy(policy, self.device, self.config.action_filter, self.config.shaping)

    def curves(self) -> dict[str, list[dict]]:
        return {"losses": list(self.history)}

    CHECKPOINT_PARTS = ("policy", "critic", "optimizer", "act_gen", "update_gen")

    def state_dict(self) -> dict:
        """Between rounds only: a rollout in progress is not saved (a checkpoint mid-round could not resume)."""
        if self.rollout is not None and not self.rollout.over():
            raise RuntimeError("PPO is checkpointed between rounds; this one is in the middle of a round")
        return checkpoint_parts(self, self.CHECKPOINT_PARTS) | {
            "counters": {"updates": self.updates, "gradient_steps": self.gradient_steps, "episodes": self.episodes},
            "training": self.training,
            "history": copy.deepcopy(self.history),
        }

    def load_state_dict(self, state: dict) -> None:
        restore_parts(self, state, self.CHECKPOINT_PARTS, "PPO")
        counters = state["counters"]
        self.updates, self.gradient_steps = int(counters["updates"]), int(counters["gradient_steps"])
        self.episodes = int(counters["episodes"])
        self.training = bool(state["training"])
        self.history = copy.deepcopy(state["history"])
        self.rollout, self.games = None, None
