"""The `magnet-bench` command line, run as a subprocess the way a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "magnet.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def test_agents_lists_every_registered_name_with_its_description():
    import magnet.harness  # noqa: F401 - the harness registers its own agent (checkpoint), as the command line does
    from magnet.agents import describe, names

    r = _cli("agents")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    listed = [line.split()[0] for line in lines]
    # Other test modules register test-* agents in this process; the command line sees only the real ones.
    assert listed == [n for n in names() if not n.startswith("test-")]
    assert {"heuristic", "random", "checkpoint"} <= set(listed)
    for line, name in zip(lines, listed, strict=True):
        assert line.split(None, 1)[1].strip() == describe(name)


def test_tournament_json(tmp_path):
    out = tmp_path / "t"
    r = _cli("tournament", "random", "random", "--games", "30", "--seed", "3", "--workers", "2", "--batch", "8",
             "--out", str(out), "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    keys = {"games", "wins", "ties", "losses", "win_rate", "win_ci", "tie_rate", "tie_ci", "loss_rate", "loss_ci",
            "mean_length", "errors"}  # fmt: skip
    assert keys | {"by_seats", "records"} <= set(s)
    assert s["games"] == 30 and s["wins"] + s["ties"] + s["losses"] == 30
    assert len(s["win_ci"]) == 2 and s["win_ci"][0] <= s["win_rate"] <= s["win_ci"][1]
    for seats in ("02", "13"):
        assert keys <= set(s["by_seats"][seats]) and s["by_seats"][seats]["games"] == 15
    assert Path(s["records"]) == out / "games.parquet" and (out / "manifest.json").is_file()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["runs"][0]["command"].startswith("magnet-bench tournament random random --games 30")

    # The same tournament resumed: nothing left to play, same summary; refused without --resume.
    again = _cli("tournament", "random", "random", "--games", "30", "--seed", "3", "--out", str(out), "--resume",
                 "--json")  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert {k: v for k, v in json.loads(again.stdout).items() if k != "played"} == {
        k: v for k, v in s.items() if k != "played"
    }
    refused = _cli("tournament", "random", "random", "--games", "30", "--seed", "3", "--out", str(out))
    assert refused.returncode == 1 and str(out / "manifest.json") in refused.stderr and "--resume" in refused.stderr
    other = _cli("tournament", "random", "random", "--games", "30", "--seed", "4", "--out", str(out), "--resume")
    assert other.returncode == 1 and "manifest.json" in other.stderr and "'seed'" in other.stderr


def test_tournament_table_and_fixed_seats(tmp_path):
    r = _cli("tournament", "random", "random", "--games", "12", "--workers", "1", "--seats", "13", "--no-progress",
             cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "win %" in r.stdout and "0 and 2" in r.stdout and "1 and 3" in r.stdout and "mean length" in r.stdout
    default = Path("results") / "tournaments" / "random-vs-random-seed0" / "games.parquet"
    assert f"records: {default}" in r.stdout
    assert (tmp_path / default).is_dir()
    assert r.stderr == ""  # --no-progress: no bar


def test_unknown_agent_exits_2_with_the_known_names(tmp_path):
    r = _cli("tournament", "heuristic", "nobody", "--games", "10", cwd=tmp_path)
    assert r.returncode == 2
    assert "unknown agent 'nobody'" in r.stderr and "heuristic" in r.stderr and "random" in r.stderr
    assert not (tmp_path / "results").exists()  # nothing ran, nothing was written


def test_cli_default_batch_is_the_harness_default():
    from magnet import cli
    from magnet.harness.tournament import DEFAULT_ACT_TIMEOUT_S, DEFAULT_BATCH

    assert cli.DEFAULT_BATCH == DEFAULT_BATCH
    assert cli.DEFAULT_ACT_TIMEOUT_S == DEFAULT_ACT_TIMEOUT_S


def test_train_runs_on_one_torch_thread_unless_told_and_the_manifest_says_how_many(tmp_path):
    """A suite runs each unit on one thread; `train` does the same by default, so one run gives one set of numbers
    from either command (the reductions' order follows the thread count)."""
    tiny = ["train", "dqn", "--episodes", "2", "--batch-games", "2", "--eval-games", "2", "--no-progress"]
    for extra, threads in (([], 1), (["--threads", "2"], 2)):
        out = tmp_path / f"threads-{threads}"
        r = _cli(*tiny, "--out", str(out), *extra)
        assert r.returncode == 0, r.stderr
        assert json.loads((out / "manifest.json").read_text())["torch_threads"] == threads
    r = _cli(*tiny, "--out", str(tmp_path / "none"), "--threads", "0")
    assert r.returncode == 2 and "--threads must be at least 1, got 0" in r.stderr


def test_train_says_how_often_each_entry_of_its_pool_and_each_further_team_played(tmp_path):
    r = _cli("train", "ppo", "--episodes", "32", "--batch-games", "8", "--eval-every", "16", "--eval-games", "4",
             "--task", "escape", "--opponent", "static", "--pool", "static,self", "--eval-also", "mover",
             "--out", str(tmp_path / "run"), "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr
    episodes = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    played = episodes["opponent"].str.partition("@")[0].value_counts()
    want = ", ".join(f"{name} in {n:,} games" for name, n in played.items())
    assert f"pool static, self: trained against {want}" in r.stdout
    assert "the same games vs mover: win %" in r.stdout
    r = _cli("train", "ppo", "--episodes", "8", "--pool", "static,heuristc", "--out", str(tmp_path / "bad"))
    assert r.returncode != 0 and "unknown agent(s) in the pool: 'heuristc'" in r.stderr
    assert not (tmp_path / "bad").exists()


def test_team_lists_on_the_command_line_keep_each_specs_config_items_together():
    """A comma inside a team spec's config (`name:key=value,key=value`) does not start another team."""
    import argparse

    from magnet.harness.settings import add_arguments, from_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    two = "checkpoint:path=results/cpu/ppo-best.pt,device=cpu,filtered:agent=dodger"
    args = parser.parse_args(["ppo", "--episodes", "8", "--eval-also", two, "--pool", f"{two},self,heuristic"])
    settings = from_arguments(args)
    assert settings.eval_also == ("checkpoint:path=results/cpu/ppo-best.pt,device=cpu", "filtered:agent=dodger")
    assert settings.pool == (*settings.eval_also, "self", "heuristic")
