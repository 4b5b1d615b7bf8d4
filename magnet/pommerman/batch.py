"""`BatchedPommerman`: B team-mode games as a handful of numpy arrays.

Python touches the batch only between steps; stepping, dealing boards and
computing observations are one compiled call each over the whole batch. Each
game owns its random stream, seeded from its own seed, so game i's trajectory
depends only on its seed and its actions, never on B or its slot.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from . import state as state_json
from .constants import (
    A_ALIVE,
    A_AMMO,
    A_BLAST,
    A_COL,
    A_KICK,
    A_ROW,
    AGENT_FIELDS,
    BOARD_SIZE,
    BOMB_FIELDS,
    FLAME_FIELDS,
    MAX_BLAST_FULL,
    MAX_BLAST_PARTIAL,
    MAX_BOMBS,
    MAX_FLAMES,
    MT_N,
    NUM_CELLS,
    NUM_EVENTS,
)
from .engine import first_bad_action, reset_batch, step_batch
from .observe import NUM_MAPS, observe_batch
from .rng import GameStreams, game_seed, mt_seed, seed_words


@dataclass(frozen=True)
class Observations:
    """Every agent's observation of every game, as arrays (reference keys, docs/PROTOCOL.md#observations).

    `maps` is int8[B, 4, 5, 11, 11] (the five maps in `MAP_NAMES` order); the
    named maps are views of it, int8[B, 4, 11, 11]. `position` int8[B, 4, 2]; `ammo`,
    `blast_strength`, `can_kick` int8[B, 4]; `alive` int8[B, 4] (1 = alive);
    `step_count` int16[B]. The arrays are read-only views of the env's state,
    updated by every step and reset: copy what you keep.
    """

    maps: np.ndarray
    board: np.ndarray
    bomb_blast_strength: np.ndarray
    bomb_life: np.ndarray
    bomb_moving_direction: np.ndarray
    flame_life: np.ndarray
    position: np.ndarray
    ammo: np.ndarray
    blast_strength: np.ndarray
    can_kick: np.ndarray
    alive: np.ndarray
    step_count: np.ndarray


@dataclass(frozen=True)
class StepResult:
    """What one step returns, per game; fresh arrays owned by the caller.

    `done[g]` is True when game g ended at this step (rewards, result and
    winning team are then final; `length` is its number of steps). With
    auto_reset the game has already been dealt a new board, and the
    observations show the new game.
    """

    rewards: np.ndarray  # int8[B, 4]
    done: np.ndarray  # bool[B]
    result: np.ndarray  # int8[B]: RESULT_WIN / RESULT_TIE / RESULT_INCOMPLETE
    winner: np.ndarray  # int8[B]: winning team 0 or 1, NO_WINNER otherwise
    length: np.ndarray  # int16[B]: steps played in the game after this step
    events: np.ndarray  # int8[B, 4, NUM_EVENTS]: what each agent did in this step (constants.EV_*)
    killed_by: np.ndarray  # int8[B, 4]: in the step an agent dies in a blast, bit s = agent s's bomb hit it (engine)


class BatchedPommerman:
    """B games of PommeTeamCompetition-v0, stepped together.

    `seed` is a root seed: game i gets the stream seeded with
    `game_seed(seed, i)` (numpy SeedSequence). `seeds` instead gives each game
    its stream seed directly; a seed means what `random.seed(seed)` means to the
    reference, so the reference's game seeds deal the reference's boards.
    `full_observability` selects PommeTeam-v0's settings (no fog, blast cap 10).
    With `auto_reset` a finished game is dealt its next board (from its own
    stream) inside `step`; without, it waits, finished, for `reset_games`.
    """

    def __init__(
        self,
        num_games: int,
        seed: int = 0,
        full_observability: bool = False,
        auto_reset: bool = True,
        seeds: Sequence[int] | None = None,
    ) -> None:
        if int(num_games) < 1:
            raise ValueError(f"num_games must be at least 1, got {num_games}")
        self.num_games = B = int(num_games)
        self.full_observability = bool(full_observability)
        self.auto_reset = bool(auto_reset)
        self.max_blast = MAX_BLAST_FULL if full_observability else MAX_BLAST_PARTIAL
        n = BOARD_SIZE
        self.board = np.zeros((B, n, n), dtype=np.int8)
        self.items = np.zeros((B, n, n), dtype=np.int8)
        self.flames = np.zeros((B, MAX_FLAMES, FLAME_FIELDS), dtype=np.int8)
        self.num_flames = np.zeros(B, dtype=np.int64)
        self.agents = np.zeros((B, 4, AGENT_FIELDS), dtype=np.int8)
        self.bombs = np.zeros((B, MAX_BOMBS, BOMB_FIELDS), dtype=np.int8)
        self.num_bombs = np.zeros(B, dtype=np.int64)
        self.step_count = np.zeros(B, dtype=np.int16)
        self.finished = np.ones(B, dtype=np.bool_)  # nothing dealt yet
        self.mt = np.zeros((B, MT_N), dtype=np.uint32)
        self.mt_pos = np.zeros(B, dtype=np.int32)
        self.streams = GameStreams(self.mt, self.mt_pos)
        self._obs = np.zeros((B, 4 * NUM_MAPS * NUM_CELLS), dtype=np.int8)
        maps = self._obs.reshape(B, 4, NUM_MAPS, n, n)
        self.observations = Observations(
            maps,
            *(maps[:, :, k] for k in range(NUM_MAPS)),
            position=self.agents[:, :, A_ROW : A_COL + 1],
            ammo=self.agents[:, :, A_AMMO],
            blast_strength=self.agents[:, :, A_BLAST],
            can_kick=self.agents[:, :, A_KICK],
            alive=self.agents[:, :, A_ALIVE],
            step_count=self.step_count[:],
        )
        for view in vars(self.observations).values():  # the kernels update the maps in place
            view.flags.writeable = False
        if seeds is None:
            seeds = [game_seed(seed, i) for i in range(B)]
        self.seed_games(np.arange(B), seeds)

    # -- seeding and dealing ------------------------------------------------

    def seed_games(self, games: Sequence[int], seeds: Sequence[int]) -> None:
        """Seed the streams of the given games (`random.seed(s)` semantics)."""
        games = self._game_indices(games)
        seeds = list(seeds)
        if len(seeds) != len(games):
            raise ValueError(f"got {len(seeds)} seeds for {len(games)} games")
        for g, s in zip(games, seeds, strict=True):
            mt_seed(self.mt[g], seed_words(s))
            self.mt_pos[g] = MT_N

    def reset(self, seeds: Sequence[int] | None = None) -> Observations:
        """Deal a new game into every slot (re-seeding first if `seeds` is given)."""
        return self.reset_games(np.arange(self.num_games), seeds)

    def reset_games(self, games: Sequence[int], seeds: Sequence[int] | None = None) -> Observations:
        """Deal new games into the given slots, from their streams or from `seeds`."""
        games = self._game_indices(games)
        if seeds is not None:
            self.seed_games(games, seeds)
        mask = np.zeros(self.num_games, dtype=np.bool_)
        mask[games] = True
        reset_batch(
            mask, self.board, self.items, self.num_flames, self.agents, self.num_bombs, self.step_count,
            self.mt, self.mt_pos,
        )  # fmt: skip
        self.finished[mask] = False
        return self.observe(games)

    def end_games(self, games: Sequence[int]) -> None:
        """Stop the given games where they stand (e.g. forfeited); they wait for `reset_games`."""
        self.finished[self._game_indices(games)] = True

    # -- stepping -----------------------------------------------------------

    def step(self, actions: Any, games: Sequence[int] | None = None) -> StepResult:
        """Play one step of every unfinished game with actions int[B, 4] (0..5); of the given ones only when
        `games` is given (the others stay frozen, as if finished, and report nothing)."""
        actions = self._check_actions(actions)
        B = self.num_games
        finished = self.finished
        if games is not None:
            finished = np.ones(B, dtype=np.bool_)
            finished[self._game_indices(games)] = False
            finished |= self.finished
        rewards = np.empty((B, 4), dtype=np.int8)  # the kernel writes every entry
        done = np.empty(B, dtype=np.bool_)
        result = np.empty(B, dtype=np.int8)
        winner = np.empty(B, dtype=np.int8)
        length = np.empty(B, dtype=np.int16)
        events = np.empty((B, 4, NUM_EVENTS), dtype=np.int8)
        killed_by = np.empty((B, 4), dtype=np.int8)
        stepped = step_batch(
            actions, self.board, self.board.reshape(B, NUM_CELLS), self.items, self.flames, self.num_flames,
            self.agents, self.bombs, self.num_bombs, self.step_count, finished, self.max_blast,
            self.full_observability, self.auto_reset, self.mt, self.mt_pos, self._obs,
            rewards, done, result, winner, length, events, killed_by,
        )  # fmt: skip
        if games is not None and not self.auto_reset:
            self.finished |= done  # the kernel marked the games it ended in the stand-in mask
        if stepped == 0:
            raise RuntimeError("every game of the batch has finished: call reset() or reset_games()")
        return StepResult(rewards, done, result, winner, length, events, killed_by)

    def observe(self, games: Sequence[int] | None = None) -> Observations:
        """Recompute the observations (of all games, or of the given ones)."""
        B = self.num_games
        mask = np.ones(B, dtype=np.bool_)
        if games is not None:
            mask[:] = False
            mask[self._game_indices(games)] = True
        observe_batch(
            mask, self.board.reshape(B, NUM_CELLS), self.flames, self.num_flames, self.agents,
            self.bombs, self.num_bombs, self.full_observability, self._obs,
        )  # fmt: skip
        return self.observations

    # -- one game's state ---------------------------------------------------

    def get_state(self, game: int) -> dict:
        """Game `game`'s state in the conformance JSON format."""
        g = self._game_indices([game])[0]
        return state_json.to_json(
            self.board[g], self.items[g], self.flames[g, : self.num_flames[g]], self.agents[g],
            self.bombs[g, : self.num_bombs[g]], int(self.step_count[g]),
        )  # fmt: skip

    def set_state(self, game: int, state: dict, where: str | None = None) -> None:
        """Load a conformance-format state into slot `game` (validated first).

        The game's random stream is kept; the slot counts as unfinished.
        Errors name `where` (default "game <slot>: state") and the field.
        """
        g = self._game_indices([game])[0]
        arrays = state_json.from_json(state, max_blast=self.max_blast, where=where or f"game {g}: state")
        self.board[g], self.items[g], self.agents[g] = arrays.board, arrays.items, arrays.agents
        nb = arrays.bombs.shape[0]
        self.bombs[g, :nb] = arrays.bombs
        self.num_bombs[g] = nb
        nf = arrays.flames.shape[0]
        self.flames[g, :nf] = arrays.flames
        self.num_flames[g] = nf
        self.step_count[g] = arrays.step_count
        self.finished[g] = False
        self.observe([g])

    def copy_games(self, src: BatchedPommerman, src_idx: Sequence[int], dst_idx: Sequence[int]) -> None:
        """Copy games src_idx of `src` (another batch or this one) into slots dst_idx, everything per game.

        Board, hidden items, flames, agents, bombs, step count, finished flag,
        random stream and observations are copied, so a copy steps exactly as
        its source would (search trees clone states this way). Copies run in
        order, each reading the source as the earlier copies left it.
        """
        if src.full_observability != self.full_observability:
            raise ValueError("cannot copy games between batches of different observability settings")
        s = src._game_indices(src_idx)
        d = self._game_indices(dst_idx)
        if s.shape != d.shape:
            raise ValueError(f"got {s.size} source games for {d.size} destination slots")
        _copy_games(
            s, d, src.board, src.items, src.flames, src.num_flames, src.agents, src.bombs, src.num_bombs,
            src.step_count, src.finished, src.mt, src.mt_pos, src._obs, self.board, self.items, self.flames,
            self.num_flames, self.agents, self.bombs, self.num_bombs, self.step_count, self.finished, self.mt,
            self.mt_pos, self._obs,
        )  # fmt: skip

    # -- checks -------------------------------------------------------------

    def _game_indices(self, games: Sequence[int]) -> np.ndarray:
        idx = np.asarray(games)
        if idx.dtype == np.bool_:
            if idx.shape != (self.num_games,):
                raise ValueError(f"a game mask must have shape ({self.num_games},), got {idx.shape}")
            return np.flatnonzero(idx)
        idx = np.atleast_1d(idx)
        if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
            raise ValueError(f"games must be integer indices, got {games!r}")
        bad = idx[(idx < 0) | (idx >= self.num_games)]
        if bad.size:
            raise ValueError(f"game {int(bad[0])} is out of range for a batch of {self.num_games}")
        return idx.astype(np.int64)

    def _check_actions(self, actions: Any) -> np.ndarray:
        a = actions if isinstance(actions, np.ndarray) else np.asarray(actions)
        shape = (self.num_games, 4)
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {a.shape}")
        if a.dtype != np.int64:
            if a.dtype.kind not in "iu":
                raise ValueError(f"actions must be integers 0..5, got dtype {a.dtype}")
            a = a.astype(np.int64)
        elif not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        bad = first_bad_action(a)
        if bad >= 0:
            g, agent = divmod(bad, 4)
            raise ValueError(f"game {g}, agent {agent}: action {a[g, agent]} is not in 0..5")
        return a


@njit(cache=True)
def _copy_games(
    s, d, board, items, flames, nflames, agents, bombs, nbombs, step_count, finished, mt, mt_pos, obs,
    board2, items2, flames2, nflames2, agents2, bombs2, nbombs2, step_count2, finished2, mt2, mt_pos2, obs2,
):  # fmt: skip
    """Game s[i] of the first set of arrays into slot d[i] of the second, for each i in order (live rows only).

    Element loops, not slice assignments: those would check for overlap and copy through a temporary."""
    for i in range(s.shape[0]):
        a = s[i]
        b = d[i]
        for r in range(BOARD_SIZE):
            for c in range(BOARD_SIZE):
                board2[b, r, c] = board[a, r, c]
                items2[b, r, c] = items[a, r, c]
        nf = nflames[a]
        for f in range(nf):
            for k in range(FLAME_FIELDS):
                flames2[b, f, k] = flames[a, f, k]
        nflames2[b] = nf
        for j in range(4):
            for k in range(AGENT_FIELDS):
                agents2[b, j, k] = agents[a, j, k]
        nb = nbombs[a]
        for j in range(nb):
            for k in range(BOMB_FIELDS):
                bombs2[b, j, k] = bombs[a, j, k]
        nbombs2[b] = nb
        step_count2[b] = step_count[a]
        finished2[b] = finished[a]
        for k in range(MT_N):
            mt2[b, k] = mt[a, k]
        mt_pos2[b] = mt_pos[a]
        for k in range(obs.shape[1]):
            obs2[b, k] = obs[a, k]
