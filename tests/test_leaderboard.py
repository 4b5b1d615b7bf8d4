"""The leaderboard: a round robin of real agents on the real engine, stored per pair, resumable and incremental, and
the Davidson-Bradley-Terry rating behind it.

The round robin tests share one leaderboard of three fixed teams (static, random, heuristic), 20 games per pair
(10 on each seat assignment) on one worker, played once per module; the others play into their own folders and are
compared with it record by record.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from magnet.harness.leaderboard import PAIRS, leaderboard_pairs, pair_folder, play_leaderboard, team_label
from magnet.harness.store import FAULT_ENV, TournamentStore
from magnet.report.kept import KEPT_AGENTS, KeptAgent
from magnet.report.leaderboard import (
    RatingError,
    default_teams,
    fit_ratings,
    ordered_pairs,
    write_leaderboard,
)

ROOT = Path(__file__).resolve().parent.parent
TEAMS = ["static", "random", "heuristic"]
GAMES = 20
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
ENV.pop(FAULT_ENV, None)


def pair_records(folder: Path) -> dict[str, pd.DataFrame]:
    """Every pair's records under a leaderboard folder, by pair folder name."""
    return {p.name: TournamentStore(p).load() for p in sorted((folder / PAIRS).iterdir())}


def file_bytes(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` (the lock file aside), by relative path: what must stay bit-identical."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != ".lock"}  # fmt: skip


def assert_same_records(left: dict[str, pd.DataFrame], right: dict[str, pd.DataFrame]) -> None:
    assert sorted(left) == sorted(right)
    for name in left:
        pd.testing.assert_frame_equal(left[name], right[name], obj=name)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The three teams' leaderboard, uninterrupted, on one worker: (folder, result)."""
    folder = tmp_path_factory.mktemp("reference") / "leaderboard"
    result = play_leaderboard(TEAMS, GAMES, folder, workers=1, progress=False)
    return folder, result


# -- the round robin -------------------------------------------------------------------


def test_every_pair_once_and_the_matrix_reads_the_same_both_ways(reference):
    folder, result = reference
    assert result.played == 3 * GAMES and result.complete
    frame = result.frame()
    assert sorted(zip(frame["team_a"], frame["team_b"], strict=True)) == [
        ("heuristic", "random"), ("heuristic", "static"), ("random", "static")]  # fmt: skip
    pairs = ordered_pairs(frame)
    assert len(pairs) == 6
    for r in pairs.to_dict("records"):
        back = pairs[(pairs["agent"] == r["opponent"]) & (pairs["opponent"] == r["agent"])].iloc[0]
        assert (r["wins"], r["ties"], r["losses"]) == (back["losses"], back["ties"], back["wins"])
        assert r["wins"] + r["ties"] + r["losses"] == r["games"] == GAMES
        # both seatings: each agent played half its games on seats 0/2 and half on 1/3, and they add up
        assert r["games_02"] == r["games_13"] == GAMES // 2
        for key in ("wins", "ties", "losses"):
            assert r[f"{key}_02"] + r[f"{key}_13"] == r[key]
        # the agent's seats 0/2 are the opponent's seats 1/3
        assert (r["wins_02"], r["losses_02"]) == (back["losses_13"], back["wins_13"])
        assert r["wins_lo"] <= r["win_rate"] <= r["wins_hi"]
    for records in pair_records(folder).values():
        assert records["seats_a"].value_counts().to_dict() == {"02": GAMES // 2, "13": GAMES // 2}
        assert list(records["game"]) == list(range(GAMES))


def test_the_pairs_are_the_tournaments_on_the_same_boards(reference):
    """Every pair plays games 0..N-1 of root seed 0: the same game seeds in every pair (common random numbers)."""
    folder, _ = reference
    seeds = [tuple(r["game_seed"]) for r in pair_records(folder).values()]
    assert len(set(seeds)) == 1 and len(set(seeds[0])) == GAMES


def test_the_order_the_teams_are_given_in_changes_nothing():
    forward = [tuple(map(team_label, p)) for p in leaderboard_pairs([parse(t) for t in TEAMS])]
    backward = [tuple(map(team_label, p)) for p in leaderboard_pairs([parse(t) for t in reversed(TEAMS)])]
    assert forward == backward
    a, b = parse("random"), parse("heuristic")
    assert pair_folder("x", *sorted((a, b), key=team_label), 0).name == "heuristic-vs-random-seed0"


def parse(spec: str):
    from magnet.agents.registry import parse_team

    return parse_team(spec)


def test_two_workers_record_what_one_worker_records(reference, tmp_path):
    folder, result = reference
    two = play_leaderboard(TEAMS, GAMES, tmp_path / "leaderboard", workers=2, batch_size=4, progress=False)
    assert two.played == 3 * GAMES
    assert_same_records(pair_records(folder), pair_records(tmp_path / "leaderboard"))
    pd.testing.assert_frame_equal(result.frame(), two.frame())


def test_a_leaderboard_in_sittings_ends_as_the_uninterrupted_one_and_a_rerun_plays_nothing(reference, tmp_path):
    folder, result = reference
    ours = tmp_path / "leaderboard"
    first = play_leaderboard(TEAMS, GAMES, ours, workers=1, progress=False, max_new_games=25)
    assert first.played == 25 and not first.complete  # the first pair whole, 5 games of the second
    assert sorted(r.summary["games"] for r in first.pairs) == [0, 5, GAMES]
    rest = play_leaderboard(TEAMS, GAMES, ours, workers=2, progress=False)
    assert rest.played == 3 * GAMES - 25 and rest.complete
    assert_same_records(pair_records(folder), pair_records(ours))
    pd.testing.assert_frame_equal(result.frame(), rest.frame())
    before = file_bytes(ours)
    again = play_leaderboard(list(reversed(TEAMS)), GAMES, ours, workers=2, progress=False)
    assert again.played == 0
    assert file_bytes(ours) == before  # a finished pair is read, never written to


def test_adding_a_team_plays_only_its_pairs_and_keeps_every_record(reference, tmp_path):
    folder, _ = reference
    ours = tmp_path / "leaderboard"
    shutil.copytree(folder, ours)
    before = file_bytes(ours)
    grown = play_leaderboard(["mover", *TEAMS], GAMES, ours, workers=1, progress=False)
    assert grown.played == 3 * GAMES  # mover against each of the three, nothing else
    assert sorted(r.played for r in grown.pairs) == [0, 0, 0, GAMES, GAMES, GAMES]
    assert all(r.played == GAMES for r in grown.pairs if "mover" in (r.team_a.name, r.team_b.name))
    after = file_bytes(ours)
    assert {k: after[k] for k in before} == before  # every earlier file, manifests included, bit for bit
    assert len(list((ours / PAIRS).iterdir())) == 6


def test_a_pair_played_with_another_number_of_games_is_refused_before_any_game(reference, tmp_path):
    from magnet.harness.store import StoreError

    folder, _ = reference
    ours = tmp_path / "leaderboard"
    shutil.copytree(folder, ours)
    before = file_bytes(ours)
    with pytest.raises(StoreError, match="games = 20, not 40"):
        play_leaderboard(["mover", *TEAMS], 40, ours, workers=1, progress=False)
    assert file_bytes(ours) == before and len(list((ours / PAIRS).iterdir())) == 3  # no new pair was started


@pytest.mark.parametrize(
    ("teams", "named"),
    [(["static", "nosuch"], "unknown agent 'nosuch'"), (["static", "filtered:agent=nosuch"], "unknown agent 'nosuch'"),
     (["static", "heuristic:speed=3"], "team 'heuristic:speed=3': cannot build"),
     (["static", "static"], "'static' is given twice"), (["static"], "at least two teams")],
)  # fmt: skip
def test_a_bad_team_is_named_before_any_game(tmp_path, teams, named):
    with pytest.raises(ValueError, match=named):
        play_leaderboard(teams, GAMES, tmp_path / "leaderboard", workers=1, progress=False)
    assert not (tmp_path / "leaderboard").exists()


def test_an_odd_number_of_games_is_refused(tmp_path):
    with pytest.raises(ValueError, match="even number"):
        play_leaderboard(TEAMS, 21, tmp_path / "leaderboard", workers=1, progress=False)


def test_the_heuristic_rates_above_always_stop(tmp_path):
    """100 games (50 per seat assignment): the heuristic team above the always-stop team, the 95% interval of its
    rating (the difference to static, the anchor) above 0, and its win % interval above 50%."""
    result = play_leaderboard(["heuristic", "static"], 100, tmp_path / "leaderboard", workers=1, progress=False)
    frame = result.frame()
    ratings = fit_ratings(frame)
    lo, hi = ratings.interval()
    k = ratings.teams.index("heuristic")
    assert ratings.anchor == "static" and ratings.rating[ratings.teams.index("static")] == 0
    assert lo[k] > 0, (ratings.rating[k], lo[k], hi[k])
    pairs = ordered_pairs(frame)
    row = pairs[pairs["agent"] == "heuristic"].iloc[0]
    assert row["wins_lo"] > 0.5, (row["wins"], row["ties"], row["losses"])


# -- the products --------------------------------------------------------------------


def test_the_leaderboard_files(reference, tmp_path):
    _, result = reference
    labels = [team_label(t) for t in result.teams]
    paths = write_leaderboard(result.frame(), labels, tmp_path, "smoke", GAMES, 0, ["a note on a team left out."])
    assert [p.name for p in paths] == ["leaderboard.md", "leaderboard.csv", "leaderboard-pairs.csv", "leaderboard.png"]
    table = pd.read_csv(tmp_path / "leaderboard.csv")
    assert sorted(table["agent"]) == sorted(TEAMS) and list(table["rank"]) == [1, 2, 3]
    assert list(table["rating"]) == sorted(table["rating"], reverse=True)  # best first
    assert table.set_index("agent").loc["static", "rating"] == 0
    assert (table["games"] == 2 * GAMES).all()
    md = (tmp_path / "leaderboard.md").read_text()
    assert "Davidson" in md and "- a note on a team left out." in md
    assert md.index(f"| 1 | `{table['agent'][0]}`") < md.index(f"| 3 | `{table['agent'][2]}`")
    assert (tmp_path / "leaderboard.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(pd.read_csv(tmp_path / "leaderboard-pairs.csv")) == 6


def test_a_leaderboard_without_a_rating_still_writes_its_matrix(tmp_path):
    counts = pd.DataFrame([dict(team_a="a", team_b="b", games=10, wins=10, ties=0, losses=0, errors=0,
                                games_02=5, wins_02=5, ties_02=0, losses_02=0, games_13=5, wins_13=5, ties_13=0,
                                losses_13=0)])  # fmt: skip
    write_leaderboard(counts, ["a", "b"], tmp_path, "smoke", 10, 0)
    md = (tmp_path / "leaderboard.md").read_text()
    assert "No rating: no maximum-likelihood rating: a won every game" in md and "10–0–0" in md


def test_default_teams_are_the_levels_and_the_kept_agents_on_disk(monkeypatch):
    teams, skipped = default_teams()
    levels = ["static", "mover", "random", "dodger", "heuristic"]
    assert teams[:10] == levels + [f"filtered:agent={name}" for name in levels]
    kept = (ROOT / KEPT_AGENTS["ppo-best"].path).is_file()
    assert ("ppo-best" in teams) == kept and bool(skipped) == (not kept)
    monkeypatch.setitem(KEPT_AGENTS, "ppo-best", KeptAgent("results/cpu/no-such-file.pt", "make figure-ppo"))
    teams, skipped = default_teams()
    assert "ppo-best" not in teams and len(teams) == 10
    assert skipped == ["`ppo-best` is left out: its checkpoint results/cpu/no-such-file.pt is missing "
                       "(`make figure-ppo` keeps it)."]  # fmt: skip


# -- the rating ----------------------------------------------------------------------

STRENGTHS = {"w": -0.8, "x": 0.0, "y": 0.6, "z": 1.5}
NU = 0.7


def synthetic_counts(rng: np.random.Generator, games: int) -> pd.DataFrame:
    """Counts drawn from the Davidson model with STRENGTHS and NU, `games` games for every pair."""
    rows = []
    names = list(STRENGTHS)
    for a, name_a in enumerate(names):
        for name_b in names[a + 1 :]:
            ra, rb = STRENGTHS[name_a], STRENGTHS[name_b]
            weights = np.array([np.exp(ra), NU * np.exp((ra + rb) / 2), np.exp(rb)])
            wins, ties, losses = rng.multinomial(games, weights / weights.sum())
            rows.append(dict(team_a=name_a, team_b=name_b, games=games, wins=wins, ties=ties, losses=losses))
    return pd.DataFrame(rows)


def test_the_fit_recovers_known_strengths():
    """20,000 games per pair: every difference to the anchor within 4 standard errors (and 0.1) of the truth."""
    rng = np.random.default_rng(np.random.SeedSequence(7))
    ratings = fit_ratings(synthetic_counts(rng, 20_000), anchor="x")
    truth = np.array([STRENGTHS[t] for t in ratings.teams])
    assert ratings.anchor == "x" and ratings.se[ratings.teams.index("x")] == 0
    assert np.all(np.abs(ratings.rating - truth) <= np.minimum(4 * ratings.se + 1e-12, 0.1) + 1e-12)
    assert abs(ratings.nu - NU) < 0.05
    centred = fit_ratings(synthetic_counts(np.random.default_rng(np.random.SeedSequence(7)), 20_000), anchor=None)
    assert abs(centred.rating.mean()) < 1e-9
    np.testing.assert_allclose(centred.rating - centred.rating[ratings.teams.index("x")], ratings.rating, atol=1e-6)


def test_the_standard_errors_cover_the_truth():
    """250 synthetic round robins of 300 games per pair: the 95% intervals of the three differences to the anchor
    cover the truth in 750 tries at a rate within [0.93, 0.97] (0.95 +- 2.5 binomial standard deviations)."""
    rng = np.random.default_rng(np.random.SeedSequence(11))
    covered = []
    for _ in range(250):
        ratings = fit_ratings(synthetic_counts(rng, 300), anchor="x")
        lo, hi = ratings.interval()
        for k, team in enumerate(ratings.teams):
            if team != "x":
                covered.append(lo[k] <= STRENGTHS[team] <= hi[k])
    assert 0.93 <= np.mean(covered) <= 0.97, np.mean(covered)


def test_no_rating_when_a_group_won_every_game():
    counts = pd.DataFrame([dict(team_a="a", team_b="b", wins=5, ties=2, losses=3),
                           dict(team_a="a", team_b="c", wins=4, ties=0, losses=0),
                           dict(team_a="b", team_b="c", wins=6, ties=0, losses=0)])  # fmt: skip
    with pytest.raises(RatingError, match="a, b won every game"):
        fit_ratings(counts)
    with pytest.raises(RatingError, match="every game was tied"):
        fit_ratings(pd.DataFrame([dict(team_a="a", team_b="b", wins=0, ties=5, losses=0)]))


# -- the command line ----------------------------------------------------------------


def cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "magnet.cli", "leaderboard", *args], capture_output=True, text=True,
                          env=env or ENV, cwd=ROOT, timeout=600)  # fmt: skip


def test_the_command_killed_mid_write_resumes_to_the_same_records(reference, tmp_path):
    """The real command, SIGKILLed half way through writing its second block of records, then run again: the
    records equal the uninterrupted run's, and `--add mover` then plays only mover's three pairs.
    A bad name fails first, naming it."""
    folder, _ = reference
    args = [*TEAMS, "--scale", "smoke", "--games", str(GAMES), "--workers", "1", "--results", str(tmp_path),
            "--no-progress"]  # fmt: skip
    bad = cli("static", "nosuch", "--results", str(tmp_path))
    assert bad.returncode == 2 and "unknown agent 'nosuch'" in bad.stderr
    assert not (tmp_path / "smoke").exists()
    killed = cli(*args, env={**ENV, FAULT_ENV: "record:2"})
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert sum(len(r) for r in pair_records(tmp_path / "smoke" / "leaderboard").values()) == GAMES  # one pair kept
    resumed = cli(*args)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{2 * GAMES} games played now" in resumed.stdout
    assert_same_records(pair_records(folder), pair_records(tmp_path / "smoke" / "leaderboard"))
    grown = cli(*args, "--add", "mover")
    assert grown.returncode == 0 and f"{3 * GAMES} games played now, 6 pairs" in grown.stdout, grown.stderr
    assert {"leaderboard.md", "leaderboard.csv", "leaderboard-pairs.csv", "leaderboard.png"} <= {
        p.name for p in (tmp_path / "smoke").iterdir()}  # fmt: skip


# -- Ray --------------------------------------------------------------------------------


@pytest.mark.xdist_group("ray")
def test_the_ray_backend_records_what_local_workers_record(reference, tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'magnet-bench[ray]')")
    folder, _ = reference
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    try:
        result = play_leaderboard(TEAMS, GAMES, tmp_path / "leaderboard", workers=2, backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert result.played == 3 * GAMES
    assert_same_records(pair_records(folder), pair_records(tmp_path / "leaderboard"))
