"""The tournament harness: seeds, the batched loop, workers, faults, the results store, resume.

Real engine, real agents, real files and real worker processes throughout.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from magnet import agents
from magnet.agents import Agent, register
from magnet.agents.random import RandomAgent
from magnet.harness import TOURNAMENT, GameSpec, game_seeds, play_games
from magnet.harness.seeding import EVALUATION_ROOT
from magnet.harness.store import StoreError, TournamentStore
from magnet.harness.tournament import parse_team, tournament, tournament_games
from magnet.harness.training import evaluation_games
from magnet.pommerman import game_seed
from magnet.stats import wilson

ROOT = Path(__file__).resolve().parents[1]


class FailingAgent(Agent):
    """Raises on its first action at or after step `at_step` of any game it acts in (0: at once)."""

    description = "test agent that raises"
    uses_game_stream = False

    def __init__(self, at_step: int = 0) -> None:
        self.at_step = at_step

    def act(self, obs, seats, acting, streams):
        if (obs.step_count[acting.any(axis=1)] >= self.at_step).any():
            raise RuntimeError(f"boom at step {self.at_step}")
        return np.zeros(seats.shape, dtype=np.int64)


class SlowRandomAgent(RandomAgent):
    """The random agent, slowed down (`delay` seconds per call) so a test can interrupt a tournament."""

    description = "test agent: random, slowly"

    def __init__(self, delay: float = 0.0) -> None:
        self.delay = delay

    def act(self, obs, seats, acting, streams):
        time.sleep(self.delay)
        return super().act(obs, seats, acting, streams)


class FailingResetAgent(RandomAgent):
    """Random, except that `reset` raises for game slots >= `from_slot`."""

    description = "test agent whose reset raises"

    def __init__(self, from_slot: int = 0) -> None:
        self.from_slot = from_slot

    def reset(self, games):
        if (np.asarray(games) >= self.from_slot).any():
            raise KeyError("no memory for this slot")


register("test-failing", FailingAgent)
register("test-failing-reset", FailingResetAgent)
register("test-slow-random", SlowRandomAgent)

HEURISTIC = "heuristic" in agents.names()


def _records_equal(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True))


# -- seeds -------------------------------------------------------------------------


def test_game_seeds_depend_only_on_root_pairing_and_index():
    ten = tournament_games(7, 10)
    many = tournament_games(7, 500, seats="13")
    assert [g.seed for g in ten] == [g.seed for g in many[:10]]  # neither length nor seats matter
    want = [
        int(np.random.SeedSequence(7, spawn_key=(TOURNAMENT, 0, i)).generate_state(1, np.uint64)[0]) for i in range(10)
    ]
    assert [g.seed for g in ten] == want == game_seeds(7, TOURNAMENT, 0, range(10))
    assert [g.seed for g in ten] == [game_seed(7, TOURNAMENT, 0, i) for i in range(10)]
    assert [g.seed for g in tournament_games(7, 10, pairing=1)] != want
    assert [g.seed for g in tournament_games(8, 10)] != want
    assert len(set(g.seed for g in many)) == 500
    with pytest.raises(ValueError, match="purpose"):
        game_seeds(0, 99, 0, [0])


def test_seats_alternate_by_default_and_can_be_fixed():
    result = tournament("random", "random", 40, 3, workers=1, progress=False)
    assert list(result.records["seats_a"]) == ["02", "13"] * 20
    s = result.summary
    assert s["by_seats"]["02"]["games"] == s["by_seats"]["13"]["games"] == 20
    for key in ("games", "wins", "ties", "losses"):
        assert s["by_seats"]["02"][key] + s["by_seats"]["13"][key] == s[key]
    fixed = tournament("random", "random", 10, 3, workers=1, seats="13", progress=False)
    assert set(fixed.records["seats_a"]) == {"13"}
    assert fixed.summary["by_seats"]["02"]["games"] == 0 and fixed.summary["by_seats"]["02"]["win_rate"] is None
    # Same seeds whatever the seats: game 1 is the same game as before (team A on 1/3 both times).
    _records_equal(fixed.records.iloc[[1]], result.records.iloc[[1]])


# -- the loop ------------------------------------------------------------------------


@pytest.mark.skipif(not HEURISTIC, reason="the heuristic agent is not registered yet")
def test_loop_replays_the_reference_simple_agent_games(conformance_dir):
    """Four heuristic seats called seat by seat replay all 110 recorded SSSS games (length and winner).

    With team A on 1/3, team B holds seat 0, so this also checks the two teams
    are interleaved in seat order.
    """
    rows = [json.loads(line) for line in (conformance_dir / "games.jsonl").read_text().splitlines()]
    games = [r for r in rows if r["matchup"] == "SSSS"]
    for seats in ("02", "13"):
        specs = [GameSpec(i, r["seed"], seats) for i, r in enumerate(games)]
        records = play_games(agents.make("heuristic"), agents.make("heuristic"), specs, 64)
        for r, rec in zip(games, records, strict=True):
            want = None
            if r["result"] == "Win":
                first_team_won = r["winners"] == [0, 2]
                want = "A" if first_team_won == (seats == "02") else "B"
            assert (rec["length"], rec["winner"], rec["result"]) == (r["num_steps"], want, r["result"].lower()), r


def test_records_are_consistent():
    records = tournament("random", "random", 60, 5, workers=1, progress=False).records
    for rec in records.to_dict("records"):
        a = (0, 2) if rec["seats_a"] == "02" else (1, 3)
        b = tuple(s for s in range(4) if s not in a)
        dead = {s for s in range(4) if rec[f"death_step_{s}"] >= 1}
        for s in range(4):
            assert (rec[f"death_step_{s}"] >= 1) == isinstance(rec[f"death_cause_{s}"], str)
            assert rec[f"death_step_{s}"] <= rec["length"]
            if s in dead:
                assert rec[f"death_cause_{s}"] in ("died_in_blast", "died_in_flames")
        if rec["winner"] == "A":
            assert set(b) <= dead and not set(a) <= dead
        elif rec["winner"] == "B":
            assert set(a) <= dead and not set(b) <= dead
        else:
            assert rec["result"] == "tie"
    assert records["bombs_0"].sum() > 0 and (records[[f"powerups_{s}" for s in range(4)]] >= 0).all().all()


@pytest.mark.parametrize("team_b", ["random", "heuristic"])
def test_records_identical_for_any_batch_size_and_workers(team_b):
    """Per-game records do not depend on batch size (1, 7, 64) or the number of worker processes (1, 2)."""
    if team_b == "heuristic" and not HEURISTIC:
        pytest.skip("the heuristic agent is not registered yet")
    team_a = "heuristic" if HEURISTIC else "random"
    games = 60 if team_b == "random" else 16
    runs = {}
    for workers, batch in ((1, 64), (1, 7), (2, 7), (2, 64), (1, 1)):
        if batch == 1 and team_b == "heuristic":
            batch = 3  # long games: batch 1 is slow, batch 3 still mixes seat assignments in odd slots
        runs[workers, batch] = tournament(team_a, team_b, games, 11, workers=workers, batch_size=batch, progress=False)
    base = runs[1, 64].records
    assert len(base) == games and list(base["game"]) == list(range(games))
    for key, result in runs.items():
        _records_equal(result.records, base)
        assert result.summary == runs[1, 64].summary, key


def test_record_fields_are_the_store_schema():
    from magnet.harness.store import SCHEMA

    (record,) = play_games(RandomAgent(), RandomAgent(), tournament_games(0, 1), 1)
    assert list(record) == SCHEMA.names


def test_each_game_carries_the_root_its_seed_came_from():
    """The record's root seed is the game's own: a tournament's games name their root, a bare game none."""
    (spec,) = tournament_games(9, 1)
    assert spec.root == 9
    (tour,) = play_games(RandomAgent(), RandomAgent(), [spec], 1)
    (bare,) = play_games(RandomAgent(), RandomAgent(), [dataclasses.replace(spec, root=None)], 1)
    assert (tour["root_seed"], tour["game_seed"]) == (9, spec.seed) and bare["root_seed"] is None
    assert {k: v for k, v in tour.items() if k != "root_seed"} == {k: v for k, v in bare.items() if k != "root_seed"}
    (evaluation,) = evaluation_games(EVALUATION_ROOT, 1)
    assert evaluation.root == EVALUATION_ROOT


def test_play_games_any_order_of_games():
    """Refilling slots with the games in another order changes nothing per game."""
    specs = tournament_games(2, 30)
    forward = play_games(RandomAgent(), RandomAgent(), specs, 4)
    backward = play_games(RandomAgent(), RandomAgent(), specs[::-1], 5)
    assert forward == backward


# -- faults ------------------------------------------------------------------------------


def test_an_agent_that_raises_loses_and_the_tournament_completes():
    result = tournament("random", "test-failing", 30, 1, workers=2, batch_size=4, progress=False)
    rec, s = result.records, result.summary
    assert len(rec) == 30 and s["wins"] == 30 and s["errors"] == 30
    assert (rec["winner"] == "A").all() and (rec["error_team"] == "B").all()
    assert rec["error"].str.contains("RuntimeError: boom").all()
    # An agent that fails at once fails the same way in every batch.
    _records_equal(tournament("random", "test-failing", 30, 1, workers=1, batch_size=7, progress=False).records, rec)


def test_an_agent_that_raises_mid_game_loses_only_the_games_in_progress():
    result = tournament("test-failing:at_step=15", "random", 40, 2, workers=1, batch_size=4, progress=False)
    rec, s = result.records, result.summary
    errors = rec[rec["error"].notna()]
    assert len(rec) == 40 and 0 < len(errors) < 40 and s["errors"] == len(errors)
    assert (errors["winner"] == "B").all() and (errors["error_team"] == "A").all()
    # The fault comes at step 15 of the oldest game in the batch; the younger games in progress end with it.
    assert (errors["length"] <= 15).all() and (errors["length"] == 15).any()
    assert rec[rec["error"].isna()]["length"].lt(16).all()  # games that ended before a fault are normal


def test_an_agent_whose_reset_raises_forfeits_those_games():
    result = tournament("random", "test-failing-reset", 25, 3, workers=1, batch_size=5, progress=False)
    rec = result.records
    assert len(rec) == 25 and result.summary["errors"] == 25 and (rec["winner"] == "A").all()
    assert (rec["length"] == 0).all() and rec["error"].str.startswith("KeyError in reset").all()


def test_unknown_agents_and_bad_config_fail_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="unknown agent 'nope'; known agents: .*random"):
        tournament("random", "nope", 10, 0, out=tmp_path / "t", progress=False)
    with pytest.raises(ValueError, match="cannot build"):
        tournament("random", "random:speed=3", 10, 0, out=tmp_path / "t", progress=False)
    assert not (tmp_path / "t").exists()
    assert parse_team("test-slow-random:delay=0.5").config == (("delay", 0.5),)
    with pytest.raises(ValueError, match="key=value"):
        parse_team("random:oops")


# -- statistical conformance ---------------------------------------------------------------


@pytest.mark.skipif(not HEURISTIC, reason="the heuristic agent is not registered yet")
def test_heuristic_beats_random_as_in_the_reference(conformance_dir):
    """Heuristic vs random over 1,000 games agrees with the reference's recorded games.

    In the reference a team of two SimpleAgents beat two RandomAgents in 58 of
    the 60 recorded games (`SRSR` and `RSRS` in games.jsonl). Agreement means
    the two Wilson 95% intervals of the win rate overlap.
    """
    rows = [json.loads(line) for line in (conformance_dir / "games.jsonl").read_text().splitlines()]
    ref_wins = ref_games = 0
    for r in rows:
        if r["matchup"] in ("SRSR", "RSRS"):
            simple = [0, 2] if r["matchup"] == "SRSR" else [1, 3]
            ref_games += 1
            ref_wins += r["winners"] == simple
    assert (ref_wins, ref_games) == (58, 60)
    s = tournament("heuristic", "random", 1000, 0, workers=2, progress=False).summary
    ours = wilson(s["wins"], s["games"])
    ref = wilson(ref_wins, ref_games)
    assert ours[0] <= ref[1] and ref[0] <= ours[1], (ours, ref)


# -- the store and resume ---------------------------------------------------------------------


def test_results_store_layout(tmp_path):
    out = tmp_path / "t"
    result = tournament("random", "random", 50, 4, workers=2, batch_size=8, out=out, progress=False, command="test")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["games"] == 50 and manifest["config"]["seed"] == 4
    assert manifest["config"]["team_a"] == {"name": "random", "config": {}}
    assert manifest["runs"][0]["command"] == "test" and "commit" in manifest["runs"][0]
    assert set(manifest["runs"][0]) >= {"machine", "versions", "commit", "workers", "batch_size"}
    _records_equal(pd.read_parquet(out / "games.parquet").sort_values("game"), result.records)
    assert json.loads((out / "summary.json").read_text()) == result.summary
    assert not list(out.rglob("*.tmp"))
    with pytest.raises(StoreError, match="manifest.json: this folder already holds a tournament"):
        tournament("random", "random", 50, 4, workers=1, out=out, progress=False)


def test_resume_after_a_partial_run_gives_the_uninterrupted_records(tmp_path):
    whole = tournament("random", "random", 300, 9, workers=1, progress=False).records
    out = tmp_path / "t"
    part = tournament("random", "random", 300, 9, workers=2, out=out, max_new_games=130, progress=False)
    assert part.played == 130 and len(part.records) == 130
    files = {p: p.read_bytes() for p in (out / "games.parquet").iterdir()}
    rest = tournament("random", "random", 300, 9, workers=2, batch_size=16, out=out, resume=True, progress=False)
    assert rest.played == 170
    _records_equal(rest.records, whole)
    assert all(p.read_bytes() == data for p, data in files.items())  # nothing recorded was rewritten
    again = tournament("random", "random", 300, 9, workers=2, out=out, resume=True, progress=False)
    assert again.played == 0
    _records_equal(again.records, whole)
    assert len(json.loads((out / "manifest.json").read_text())["runs"]) == 3


def _live_members(pgid: int) -> list[int]:
    """Processes of process group `pgid` that are still running (zombies count as dead)."""
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] not in "ZX":
            live.append(int(stat.parent.name))
    return live


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc and PR_SET_PDEATHSIG")
def test_killed_tournament_resumes_without_losing_or_repeating_a_game(tmp_path):
    """SIGKILL the tournament's main process mid-way (workers die with it), then resume: same records."""
    out = tmp_path / "t"
    team = "test-slow-random:delay=0.002"
    script = tmp_path / "run.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import sys
            sys.path.insert(0, {str(ROOT / "tests")!r})
            import test_harness  # registers the test agents
            from magnet.harness.tournament import tournament
            if __name__ == "__main__":  # worker processes import this script: they must not start a tournament
                tournament({team!r}, "random", 120, 5, workers=2, batch_size=4, out={str(out)!r},
                           commit_every=4, progress=False)
            """
        )
    )
    proc = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len(list((out / "games.parquet").glob("part-*"))) < 3:
            assert proc.poll() is None, "the tournament ended before it could be interrupted"
            assert time.monotonic() < deadline, "no blocks were committed in time"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        for _ in range(500):  # the workers die with their parent (PR_SET_PDEATHSIG)
            if not _live_members(proc.pid):
                break
            time.sleep(0.01)
        else:
            pytest.fail("worker processes outlived the killed tournament")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    recorded = TournamentStore(out).load()
    assert 0 < len(recorded) < 120
    resumed = tournament(team, "random", 120, 5, workers=2, batch_size=8, out=out, resume=True, progress=False)
    assert resumed.played == 120 - len(recorded)
    whole = tournament(team.replace("0.002", "0.0"), "random", 120, 5, workers=1, progress=False).records
    cols = [c for c in whole.columns if c != "team_a"]
    _records_equal(resumed.records[cols], whole[cols])


def test_resume_refuses_a_different_tournament(tmp_path):
    out = tmp_path / "t"
    tournament("random", "random", 20, 1, workers=1, out=out, progress=False)
    manifest = (out / "manifest.json").read_bytes()
    for kwargs, key in (({"seed": 2}, "'seed'"), ({"games": 21}, "'games'"), ({"seats": "02"}, "'seats'")):
        args = {"games": 20, "seed": 1, **kwargs}
        with pytest.raises(StoreError, match=f"manifest.json: cannot resume, {key} differs"):
            tournament("random", "random", args.pop("games"), args.pop("seed"), out=out, resume=True,
                       progress=False, **args)  # fmt: skip
    with pytest.raises(StoreError, match="'team_b' differs"):
        tournament("random", "test-failing", 20, 1, out=out, resume=True, progress=False)
    assert (out / "manifest.json").read_bytes() == manifest


@pytest.mark.parametrize("damage", ["garbage", "foreign-parquet", "other-tournament", "stray-file", "manifest"])
def test_resume_names_a_corrupt_or_foreign_file_and_leaves_it(tmp_path, damage):
    out = tmp_path / "t"
    tournament("random", "random", 40, 1, workers=1, out=out, max_new_games=30, progress=False)
    parts = sorted((out / "games.parquet").glob("part-*.parquet"))
    if damage == "garbage":
        bad = parts[0]
        bad.write_bytes(b"PAR1 this is not parquet")
    elif damage == "foreign-parquet":
        bad = out / "games.parquet" / "part-000000099-n1.parquet"
        pd.DataFrame({"x": [1]}).to_parquet(bad)
    elif damage == "other-tournament":
        other = tmp_path / "other"
        tournament("random", "random", 40, 2, workers=1, out=other, progress=False)
        bad = out / "games.parquet" / "part-000000500-n40.parquet"
        bad.write_bytes(next((other / "games.parquet").glob("part-*")).read_bytes())
    elif damage == "stray-file":
        bad = out / "games.parquet" / "notes.csv"
        bad.write_text("a,b\n")
    else:
        bad = out / "manifest.json"
        bad.write_text("{not json")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(StoreError) as err:
        tournament("random", "random", 40, 1, workers=1, out=out, resume=True, progress=False)
    assert str(bad) in str(err.value)
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before


def test_one_tournament_per_folder_at_a_time(tmp_path):
    out = tmp_path / "t"
    holder = TournamentStore(out)
    holder.lock()  # as a running tournament holds it
    try:
        with pytest.raises(StoreError, match=r"\.lock: another tournament is running"):
            tournament("random", "random", 10, 0, workers=1, out=out, progress=False)
    finally:
        holder.unlock()
    assert tournament("random", "random", 10, 0, workers=1, out=out, progress=False).played == 10
