"""Check a replay step by step against the engine.

Every recorded state k is loaded into its own slot of one batch, all slots are
stepped at once with the recorded actions, and each result is compared with
recorded state k+1: board, agents, the bomb list in order, flames (as a
multiset), hidden items and step count. The last step must end the game with
the recorded result and winners, and no earlier step may end it. A replay that
carries its game seed is also checked to start on the board that seed deals.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..pommerman import BatchedPommerman
from ..pommerman import state as state_json
from ..pommerman.constants import (
    A_ALIVE,
    A_AMMO,
    A_BLAST,
    A_COL,
    A_KICK,
    A_ROW,
    ACTION_NAMES,
    RESULT_NAMES,
    RESULT_WIN,
)
from .record import Replay

# Reference configs the engine plays: id -> full observability (PommeTeam*-v0 has no fog and caps blast at 10).
TEAM_CONFIGS = {
    "PommeTeamCompetition-v0": False,
    "PommeTeamCompetitionFast-v0": False,
    "PommeTeam-v0": True,
    "PommeTeamFast-v0": True,
}
AGENT_COLUMNS = {"position": None, "is_alive": A_ALIVE, "ammo": A_AMMO, "blast_strength": A_BLAST, "can_kick": A_KICK}


@dataclass
class Difference:
    step: int  # the step whose transition (state step -> step + 1) differs; -1 for the starting board
    field: str
    detail: str

    def __str__(self) -> str:
        where = "start" if self.step < 0 else f"step {self.step}"
        return f"{where}: {self.field}: {self.detail}"


@dataclass
class CheckReport:
    source: str
    steps: int  # transitions checked
    differences: list[Difference] = field(default_factory=list)
    seed_checked: bool = False

    @property
    def ok(self) -> bool:
        return not self.differences

    @property
    def first_bad_step(self) -> int | None:
        return min((d.step for d in self.differences), default=None)

    def summary(self, show: int = 10) -> str:
        """What a person reads: all good, or the first step that disagrees and its differences."""
        if self.ok:
            seed = ", and the starting board is the one its seed deals" if self.seed_checked else ""
            return f"{self.source}: all {self.steps} steps match the engine, result included{seed}"
        first = self.first_bad_step
        at = [d for d in self.differences if d.step == first]
        head = "the starting board" if first < 0 else f"step {first} (state {first} -> {first + 1})"
        lines = [f"{self.source}: the engine and the replay disagree first at {head}:"]
        lines += [f"  {d.field}: {d.detail}" for d in at[:show]]
        if len(at) > show:
            lines.append(f"  ... and {len(at) - show} more differences at that step")
        later = sorted({d.step for d in self.differences if d.step != first})
        if later:
            shown = ", ".join(map(str, later[:10])) + (" ..." if len(later) > 10 else "")
            lines.append(f"  {len(later)} later steps differ too: {shown}")
        return "\n".join(lines)


def _load(env: BatchedPommerman, g: int, s: state_json.StateArrays) -> None:
    """State arrays (already validated by the replay's loader) into slot g."""
    env.board[g], env.items[g], env.agents[g] = s.board, s.items, s.agents
    env.bombs[g, : len(s.bombs)] = s.bombs
    env.num_bombs[g] = len(s.bombs)
    env.flames[g, : len(s.flames)] = s.flames
    env.num_flames[g] = len(s.flames)
    env.step_count[g] = s.step_count
    env.finished[g] = False


def _snapshot(env: BatchedPommerman, g: int) -> state_json.StateArrays:
    return state_json.StateArrays(
        env.board[g], env.items[g], env.flames[g, : env.num_flames[g]], env.agents[g],
        env.bombs[g, : env.num_bombs[g]], int(env.step_count[g]),
    )  # fmt: skip


def _bombs(b: np.ndarray) -> list[dict]:
    return [
        {"position": [int(x[0]), int(x[1])], "bomber_id": int(x[2]), "life": int(x[3]), "blast_strength": int(x[4]),
         "moving_direction": int(x[5]) or None}
        for x in b
    ]  # fmt: skip


def compare(got: state_json.StateArrays, want: state_json.StateArrays) -> list[tuple[str, str]]:
    """(field, "engine X, replay Y") for every difference between two states."""
    out = []
    for r, c in np.argwhere(got.board != want.board):
        out.append((f"board[{r}][{c}]", f"engine {got.board[r, c]}, replay {want.board[r, c]}"))
    for i in range(4):
        for key, col in AGENT_COLUMNS.items():
            if col is None:
                g, w = [int(got.agents[i, A_ROW]), int(got.agents[i, A_COL])], [
                    int(want.agents[i, A_ROW]), int(want.agents[i, A_COL])]  # fmt: skip
            else:
                g, w = int(got.agents[i, col]), int(want.agents[i, col])
                if key in ("is_alive", "can_kick"):
                    g, w = bool(g), bool(w)
            if g != w:
                out.append((f"agents[{i}].{key}", f"engine {g}, replay {w}"))
    if got.bombs.shape != want.bombs.shape or not np.array_equal(got.bombs, want.bombs):
        out.append(("bombs", f"engine {_bombs(got.bombs)}, replay {_bombs(want.bombs)}"))
    gf = Counter(map(tuple, got.flames.tolist()))
    wf = Counter(map(tuple, want.flames.tolist()))
    if gf != wf:
        out.append(("flames", f"engine {sorted(gf.elements())}, replay {sorted(wf.elements())} ((row, col, life))"))
    for r, c in np.argwhere(got.items != want.items):
        out.append((f"items[{r}][{c}]", f"engine {got.items[r, c]}, replay {want.items[r, c]} (hidden item)"))
    if got.step_count != want.step_count:
        out.append(("step_count", f"engine {got.step_count}, replay {want.step_count}"))
    return out


def check_replay(replay: Replay) -> CheckReport:
    """Step every recorded state with its recorded actions and compare (see the module docstring).

    Raises ValueError when the replay's config is not a team game the engine plays.
    """
    config = replay.header.get("config", "?")
    if config not in TEAM_CONFIGS:
        raise ValueError(
            f"{replay.source}: config {config!r} is not a game the engine plays (team games: {', '.join(TEAM_CONFIGS)})"
        )
    full = TEAM_CONFIGS[config]
    T = replay.steps
    report = CheckReport(replay.source, T)
    seed = replay.header.get("game", {}).get("game_seed")
    if seed is not None:
        env = BatchedPommerman(1, full_observability=full, auto_reset=False, seeds=[int(seed)])
        env.reset()
        report.seed_checked = True
        for name, detail in compare(_snapshot(env, 0), replay.states[0]):
            report.differences.append(Difference(-1, name, f"{detail} (dealt from game seed {seed})"))
    if T == 0:
        return report
    env = BatchedPommerman(T, full_observability=full, auto_reset=False, seeds=[0] * T)
    for k in range(T):
        _load(env, k, replay.states[k])
    env.observe()
    res = env.step(replay.actions)
    ended_by_error = bool(replay.header.get("error"))
    for k in range(T):
        acts = ", ".join(ACTION_NAMES[a] for a in replay.actions[k])
        for name, detail in compare(_snapshot(env, k), replay.states[k + 1]):
            report.differences.append(Difference(k, name, f"{detail} (actions {acts})"))
        done = bool(res.done[k])
        if k < T - 1 and done:
            report.differences.append(Difference(k, "done", "the engine ends the game here, the replay goes on"))
    last = T - 1
    want = replay.result
    if ended_by_error:
        if bool(res.done[last]):
            report.differences.append(Difference(last, "done", "the engine ends the game, the replay says an agent "
                                                  "error ended it"))  # fmt: skip
    elif want is not None:
        if not bool(res.done[last]):
            report.differences.append(Difference(last, "done", "the replay ends here but the engine goes on"))
        else:
            got = int(res.result[last])
            if got != want:
                report.differences.append(
                    Difference(last, "result", f"engine {RESULT_NAMES[got]}, replay {RESULT_NAMES[want]}")
                )
            elif got == RESULT_WIN:
                team = int(res.winner[last])
                winners = [team, team + 2]
                if sorted(replay.winners) != winners:
                    report.differences.append(Difference(last, "winners", f"engine {winners}, replay {replay.winners}"))
    report.differences.sort(key=lambda d: d.step)
    return report
