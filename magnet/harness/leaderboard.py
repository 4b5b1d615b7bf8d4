"""A round robin: every pair of the given teams plays one fixed-seed tournament, stored, resumable and incremental.

Each unordered pair of distinct teams is one tournament (`magnet.harness.tournament.tournament`) of `games` games
from root seed `seed` with alternating seats: team A on seats 0 and 2 in even games and on 1 and 3 in odd ones, so
each side of a pair plays half its games on each seat assignment. Every pair plays the same boards (game i seeded by
`SeedSequence(seed, spawn_key=(TOURNAMENT, 0, i))`, common random numbers across pairs, docs/PROTOCOL.md#seeds),
and a pair's team A is the one whose label sorts first, so the order the teams are given in changes nothing.

A pair's games live in their own tournament folder, `<folder>/pairs/<A>-vs-<B>-seed<seed>/`, keyed by the pair
and the root seed only. So:

- a killed leaderboard continues where it stopped (each pair resumes from its committed blocks, as any tournament);
- a finished pair is read, never played again and never written to, so a finished leaderboard re-run plays nothing;
- adding a team plays only the pairs it is in and leaves every earlier record as it was on disk.

The records are those of the tournaments, so they are the same for any number of workers and on either backend.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..agents.registry import TeamSpec, parse_team
from ..stats import summarize
from ..workers import DEFAULT_STALL_S
from .seeding import TOURNAMENT
from .store import StoreError, TournamentStore, records_frame
from .tournament import DEFAULT_ACT_TIMEOUT_S, DEFAULT_BATCH, default_name, tournament, tournament_games

PAIRS = "pairs"  # the pairs' tournament folders, under the leaderboard's folder
SEATINGS = ("02", "13")  # team A's seats


def team_label(team: TeamSpec) -> str:
    """A team as the leaderboard names it: `name` or `name:key=value,...`, plain strings unquoted (parses back
    to the same team)."""
    if not team.config:
        return team.name
    return team.name + ":" + ",".join(f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in team.config)


def checked_teams(specs: Iterable[str | TeamSpec]) -> list[TeamSpec]:
    """The teams, parsed and each built once, so a bad name or config fails here, naming it, before any game.

    Unknown agent names are a ValueError listing the registered ones (the registry's); a config the agent does not
    take is a ValueError naming the team; a team given twice is refused.
    """
    teams: list[TeamSpec] = []
    for spec in specs:
        team = parse_team(spec)
        if team in teams:
            raise ValueError(f"team {team_label(team)!r} is given twice")
        try:
            team.build()  # an inner name (`filtered:agent=NAME`) or a config the agent does not take fails here
        except TypeError as e:
            raise ValueError(f"team {team_label(team)!r}: cannot build the agent ({e})") from e
        teams.append(team)
    if len(teams) < 2:
        raise ValueError(f"a leaderboard needs at least two teams, got {len(teams)}")
    return teams


def leaderboard_pairs(teams: Sequence[TeamSpec]) -> list[tuple[TeamSpec, TeamSpec]]:
    """Every unordered pair of distinct teams once, team A the one whose label sorts first, in label order."""
    ordered = sorted(teams, key=team_label)
    return list(itertools.combinations(ordered, 2))


def pair_folder(folder: str | Path, team_a: TeamSpec, team_b: TeamSpec, seed: int) -> Path:
    """The tournament folder of a pair: keyed by the pair and the root seed, never by the other teams."""
    return Path(folder) / PAIRS / default_name(team_a, team_b, seed)


@dataclass
class PairResult:
    """One pair's tournament: its teams, team A's summary (`magnet.stats.summarize`), the games this call played."""

    team_a: TeamSpec
    team_b: TeamSpec
    summary: dict
    played: int
    path: Path


@dataclass
class LeaderboardResult:
    """Every pair of a leaderboard, the games this call played, and how many pairs are still short of games."""

    teams: list[TeamSpec]
    pairs: list[PairResult]
    games: int
    played: int

    @property
    def complete(self) -> bool:
        """Every pair has all its games."""
        return all(p.summary["games"] == self.games for p in self.pairs)

    def frame(self) -> pd.DataFrame:
        """One row per pair: team A's wins, ties and losses against team B, overall and per seat assignment."""
        rows = []
        for p in self.pairs:
            s = p.summary
            row = {"team_a": team_label(p.team_a), "team_b": team_label(p.team_b), "games": s["games"],
                   "wins": s["wins"], "ties": s["ties"], "losses": s["losses"], "errors": s["errors"]}  # fmt: skip
            for seats in SEATINGS:
                by = s["by_seats"][seats]
                row |= {f"games_{seats}": by["games"], f"wins_{seats}": by["wins"], f"ties_{seats}": by["ties"],
                        f"losses_{seats}": by["losses"]}  # fmt: skip
            rows.append(row)
        return pd.DataFrame(rows)


def _check_recorded(path: Path, team_a: TeamSpec, team_b: TeamSpec, games: int, seed: int) -> None:
    """Refuse, before any game is played, a pair folder that holds a different tournament (another number of
    games, seats or teams), naming the folder and what differs."""
    store = TournamentStore(path)
    if not store.manifest_path.exists():
        return
    config = store.read_manifest()["config"]
    asked = {"team_a": team_a.to_json(), "team_b": team_b.to_json(), "games": games, "seed": seed,
             "seats": "alternate", "pairing": 0, "seed_purpose": TOURNAMENT}  # fmt: skip
    for key, value in asked.items():
        if config.get(key) != value:
            raise StoreError(
                f"{store.manifest_path}: this pair was played with {key} = {config.get(key)!r}, "
                f"not {value!r}; another budget needs another results folder (--results, --scale)"
            )


def _recorded(path: Path, games: int, seed: int) -> pd.DataFrame:
    """A pair's recorded games, read and checked against the pair's games (nothing written; none: no folder)."""
    store = TournamentStore(path)
    if not store.manifest_path.exists():
        return records_frame([])
    return store.load(tournament_games(seed, games), seed)


def play_leaderboard(
    teams: Iterable[str | TeamSpec],
    games: int,
    folder: str | Path,
    seed: int = 0,
    workers: int | None = None,
    batch_size: int = DEFAULT_BATCH,
    *,
    backend: str = "local",
    ray_address: str | None = None,
    progress: bool = True,
    command: str | None = None,
    max_new_games: int | None = None,
    act_timeout_s: float | None = DEFAULT_ACT_TIMEOUT_S,
    stall_s: float | None = DEFAULT_STALL_S,
) -> LeaderboardResult:
    """Play every pair of `teams` that is short of games, `games` games per pair, and return every pair's summary.

    The teams are checked and every recorded pair folder is checked against this leaderboard before any game is
    played. A pair with all its games is only read; the others resume as tournaments do (`resume=True`), with
    `workers`, `batch_size`, `backend`, `ray_address` and the limits passed on. `max_new_games` plays at most that
    many games in this call, over all pairs (a long leaderboard in several sittings).
    """
    games, seed = int(games), int(seed)
    if games < 2 or games % 2:
        raise ValueError(f"games per pair must be an even number >= 2 (half on each seat assignment), got {games}")
    if max_new_games is not None and int(max_new_games) < 0:
        raise ValueError(f"max_new_games must be >= 0, got {max_new_games}")
    checked = checked_teams(teams)
    pairs = leaderboard_pairs(checked)
    for a, b in pairs:
        _check_recorded(pair_folder(folder, a, b, seed), a, b, games, seed)
    left = None if max_new_games is None else int(max_new_games)
    results, played = [], 0
    for a, b in pairs:
        path = pair_folder(folder, a, b, seed)
        recorded = _recorded(path, games, seed)
        if len(recorded) == games or left == 0:  # finished (or this call's budget is spent): read, not touched
            results.append(PairResult(a, b, summarize(recorded), 0, path))
            continue
        result = tournament(a, b, games, seed, workers=workers, batch_size=batch_size, seats="alternate", out=path,
                            resume=True, progress=progress, command=command, max_new_games=left, backend=backend,
                            ray_address=ray_address, act_timeout_s=act_timeout_s, stall_s=stall_s)  # fmt: skip
        played += result.played
        if left is not None:
            left -= result.played
        results.append(PairResult(a, b, result.summary, result.played, path))
    return LeaderboardResult(checked, results, games, played)
