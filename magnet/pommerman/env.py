"""`PommermanParallelEnv`: one team-mode game as a PettingZoo ParallelEnv.

The env is a thin adapter over `BatchedPommerman` with one slot and no
auto-reset; the rules, the boards and the observations all come from the
engine, so an env game and the same game in a batch are the same game.

API decisions (the places where PettingZoo leaves a choice):

* Agents are `agent_0`..`agent_3`, agent_i being seat i; team 0 is agents 0
  and 2, team 1 agents 1 and 3.
* `reset(seed=s)` seeds the game's stream exactly as `random.seed(s)` seeds
  the reference's, so seed s deals the reference's board for game seed s
  (and the board of `BatchedPommerman(1, seeds=[s])`). `reset()` without a
  seed deals the next board of the stream; before any seeded reset that
  stream is seeded from OS entropy, as gymnasium does.
* Rewards are the game's (docs/PROTOCOL.md#end-and-rewards) as ints: 0 while it runs, +1 / -1 at the end.
* When the game ends every agent gets terminated=True and `agents` becomes
  []. The 800-step time-out is a termination too, not a truncation: it is a
  rule of the game with its own result (a tie, -1 for all, unless a team won
  on that step) and the step count is part of every observation, so nothing
  is cut off that a value function should bootstrap over. Truncations are
  always False.
* An agent that dies while the game goes on stays in `agents` (team mode:
  its team can still win): it keeps receiving observations (centred on where
  it died) and reward 0, `infos[agent]["alive"]` is False, and its actions
  are ignored by the engine. Its action may be left out or be None; a value
  that is given is still checked.
* Every live agent must have an action: a missing one raises ValueError
  naming the agent (silently standing still would hide a bug in the caller),
  as do actions outside 0..5, non-integers and unknown agent names.
* infos: `{"result": "Win" | "Tie" | "Incomplete", "alive": bool}` plus
  `"winners": ["agent_0", "agent_2"]` (or agents 1 and 3) when a team won.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import logger, spaces
from pettingzoo import ParallelEnv

from .batch import BatchedPommerman
from .constants import (
    A_ALIVE,
    A_AMMO,
    A_BLAST,
    A_COL,
    A_KICK,
    A_ROW,
    AGENT0,
    AGENT_DUMMY,
    AGENT_FIELDS,
    BOARD_SIZE,
    BOMB_LIFE,
    FLAME_LIFE,
    MAX_AMMO,
    MAX_STEPS,
    NUM_ACTIONS,
    RESULT_INCOMPLETE,
    RESULT_NAMES,
    RESULT_WIN,
)
from .render import render_ansi, render_rgb
from .rng import game_seed

AGENTS = ("agent_0", "agent_1", "agent_2", "agent_3")
TEAMMATE = tuple(AGENT0 + (i + 2) % 4 for i in range(4))
ENEMIES = np.array([[AGENT0 + e for e in range(4) if e % 2 != i % 2] + [AGENT_DUMMY] for i in range(4)], dtype=np.int8)
# Flat indices into the int8[1, 4, AGENT_FIELDS] agent table: each agent's (row, col), and the
# four alive flags once per agent, so that one fancy index gives every agent fresh arrays.
_POSITION_INDEX = np.array([[i * AGENT_FIELDS + A_ROW, i * AGENT_FIELDS + A_COL] for i in range(4)], dtype=np.intp)
_ALIVE_INDEX = np.array([[a * AGENT_FIELDS + A_ALIVE for a in range(4)]] * 4, dtype=np.intp)
_INCOMPLETE = RESULT_NAMES[RESULT_INCOMPLETE]
_NO_ACTION = object()


class PommermanParallelEnv(ParallelEnv):
    """PommeTeamCompetition-v0 (or PommeTeam-v0 with `full_observability`) for four agents.

    Observations are dicts with the reference's keys (docs/PROTOCOL.md#observations) as arrays and ints:
    the five 11x11 int8 maps, `position` int8[2], `alive` int8[4] (1 = alive,
    by agent id), `enemies` int8[3] (codes, as the reference lists them),
    `blast_strength`, `can_kick`, `teammate`, `ammo`, `step_count` ints. Every
    step returns fresh arrays, so they may be kept. See the module docstring
    for seeding, termination and dead agents.
    """

    metadata = {
        "name": "pommerman_team_v0",
        "render_modes": ["ansi", "rgb_array"],
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(self, render_mode: str | None = None, full_observability: bool = False) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.full_observability = bool(full_observability)
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        seed = game_seed(np.random.SeedSequence().entropy)
        self._game = BatchedPommerman(1, full_observability=self.full_observability, auto_reset=False, seeds=[seed])
        self._actions = np.zeros((1, 4), dtype=np.int64)  # the batch's own dtype, so it is used without a copy
        self._started = False
        self.observation_spaces = {a: self._make_observation_space(self._game.max_blast) for a in AGENTS}
        self.action_spaces = {a: spaces.Discrete(NUM_ACTIONS) for a in AGENTS}
        # The batch's arrays live as long as the batch and are overwritten in
        # place, so views of slot 0 taken once stay valid.
        self._maps = self._game.observations.maps[0]  # int8[4, 5, 11, 11], MAP_NAMES order
        self._agent_table = self._game.agents[0]  # int8[4, AGENT_FIELDS]
        self._agent_flat = self._game.agents.reshape(-1)
        if not np.shares_memory(self._agent_flat, self._game.agents):
            raise RuntimeError("the batch's agent table is not contiguous; the env needs a flat view of it")
        self._alive = self._game.agents[0, :, A_ALIVE]
        self._step_count = self._game.step_count

    @staticmethod
    def _make_observation_space(max_blast: int) -> spaces.Dict:
        n = BOARD_SIZE

        def grid(high: int) -> spaces.Box:
            return spaces.Box(0, high, (n, n), np.int8)

        return spaces.Dict(
            {
                "alive": spaces.MultiBinary(4),
                "board": grid(AGENT0 + 3),
                "bomb_blast_strength": grid(max_blast),
                "bomb_life": grid(BOMB_LIFE - 1),  # laid at 10 and decremented in the same step (Q2)
                "bomb_moving_direction": grid(4),
                "flame_life": grid(FLAME_LIFE + 1),
                "position": spaces.Box(0, n - 1, (2,), np.int8),
                "blast_strength": spaces.Discrete(max_blast + 1),
                "can_kick": spaces.Discrete(2),
                "teammate": spaces.Discrete(4, start=AGENT0),
                "ammo": spaces.Discrete(MAX_AMMO + 1),
                "enemies": spaces.Box(
                    np.array([AGENT0, AGENT0, AGENT_DUMMY], dtype=np.int8),
                    np.array([AGENT0 + 3, AGENT0 + 3, AGENT_DUMMY], dtype=np.int8),
                    (3,),
                    np.int8,
                ),
                "step_count": spaces.Discrete(MAX_STEPS + 1),
            },
            sort_keys=False,
        )

    def observation_space(self, agent: str) -> spaces.Dict:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    # -- the game -----------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Deal a new game: from `seed` (reference `random.seed` semantics) or the stream's next board.

        `options` is accepted for the API and ignored.
        """
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
            self._game.reset(seeds=[int(seed)])
        else:
            self._game.reset()
        self._started = True
        self.agents = list(AGENTS)
        observations, _ = self._observations()
        return observations, {a: {"result": _INCOMPLETE, "alive": True} for a in AGENTS}

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Play one step with one action (0..5) per agent; see the module docstring for the rules of the dicts."""
        if not self.agents:
            raise RuntimeError("the game has ended (or was never started): call reset()")
        buffer = self._actions
        found = 0
        for i, name in enumerate(AGENTS):
            a = actions.get(name, _NO_ACTION)
            if a is _NO_ACTION or a is None:
                if self._alive[i]:
                    raise ValueError(f"{name} is alive and has no action")
                buffer[0, i] = 0
                found += a is None
                continue
            found += 1
            if type(a) is not int and not isinstance(a, np.integer):
                a = _as_int(name, a)
            if not 0 <= a < NUM_ACTIONS:
                raise ValueError(f"{name}: action {a!r} is not in 0..{NUM_ACTIONS - 1}")
            buffer[0, i] = a
        if found != len(actions):
            unknown = sorted(str(k) for k in actions if k not in AGENTS)
            raise ValueError(f"actions for unknown agents {unknown}; the agents are {list(AGENTS)}")

        result = self._game.step(buffer)
        observations, alive = self._observations()
        rewards = dict(zip(AGENTS, result.rewards[0].tolist(), strict=True))
        truncations = dict.fromkeys(AGENTS, False)
        if not result.done[0]:
            terminations = dict.fromkeys(AGENTS, False)
            infos = {a: {"result": _INCOMPLETE, "alive": al} for a, al in zip(AGENTS, alive, strict=True)}
            return observations, rewards, terminations, truncations, infos
        self.agents = []
        terminations = dict.fromkeys(AGENTS, True)
        outcome = int(result.result[0])
        infos = {a: {"result": RESULT_NAMES[outcome], "alive": al} for a, al in zip(AGENTS, alive, strict=True)}
        if outcome == RESULT_WIN:
            team = int(result.winner[0])
            for info in infos.values():
                info["winners"] = [AGENTS[team], AGENTS[team + 2]]
        return observations, rewards, terminations, truncations, infos

    def _observations(self) -> tuple[dict[str, dict[str, Any]], list[bool]]:
        """Every agent's observation (and who is alive).

        The arrays are views into three blocks copied fresh from the batch, one
        copy per block rather than one per key, since the step is short enough
        for per-array overhead to dominate.
        """
        maps = list(self._maps.copy().reshape(20, BOARD_SIZE, BOARD_SIZE))  # 4 agents x 5 maps, one copy
        positions = list(self._agent_flat[_POSITION_INDEX])  # int8[2] each
        alive_flags = list(self._agent_flat[_ALIVE_INDEX])  # int8[4] each: every agent its own copy
        enemies = list(ENEMIES.copy())
        table = self._agent_table.tolist()
        step_count = self._step_count.item()
        obs = {}
        for i, name in enumerate(AGENTS):
            row = table[i]
            k = 5 * i
            obs[name] = {
                "alive": alive_flags[i],
                "board": maps[k],
                "bomb_blast_strength": maps[k + 1],
                "bomb_life": maps[k + 2],
                "bomb_moving_direction": maps[k + 3],
                "flame_life": maps[k + 4],
                "position": positions[i],
                "blast_strength": row[A_BLAST],
                "can_kick": row[A_KICK],
                "teammate": TEAMMATE[i],
                "ammo": row[A_AMMO],
                "enemies": enemies[i],
                "step_count": step_count,
            }
        return obs, [row[A_ALIVE] == 1 for row in table]

    # -- extras -------------------------------------------------------------

    def get_state(self) -> dict:
        """The game's full state in the conformance JSON format (for replays and debugging)."""
        return self._game.get_state(0)

    def render(self) -> str | np.ndarray | None:
        """The true board (no fog): text for "ansi", an RGB image for "rgb_array"."""
        if self.render_mode is None:
            logger.warn("render() called with render_mode None; pass render_mode='ansi' or 'rgb_array'")
            return None
        if not self._started:
            raise RuntimeError("nothing to render before the first reset()")
        board = self._game.board[0]
        if self.render_mode == "ansi":
            state = self._game.get_state(0)
            return f"step {state['step_count']}\n" + render_ansi(board, state["agents"])
        return render_rgb(board)

    def close(self) -> None:
        """Nothing to release: the game is a few numpy arrays."""


def _as_int(name: str, action: Any) -> int:
    """An action given as a 0-d integer array (or similar) as an int; anything else is the caller's bug."""
    a = np.asarray(action)
    if a.shape != () or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name}: action {action!r} is not an integer in 0..{NUM_ACTIONS - 1}")
    return int(a)
