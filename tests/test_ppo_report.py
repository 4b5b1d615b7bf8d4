"""The PPO suite's report: two groups of one agent keep their runs apart, every run is judged against its own
untrained point, and the best run's final agent is kept and plays."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import pytest
from conftest import one_group_suite, run_suite_file

from magnet.agents import make
from magnet.harness.training import evaluate_agent
from magnet.report import write_products
from magnet.report.figures import ppo_lines
from magnet.report.kept import KEPT_AGENTS, kept_path
from magnet.report.ppo import fight_panel, versus_filtered
from magnet.stats import wilson
from magnet.suite import SuiteError, load_suite, train_units

PPO_BEST = Path(KEPT_AGENTS["ppo-best"].path).name  # the file the report writes and the registry reads

TWO_GROUPS = """
[suite]
name = "tinyppo"
produces = ["figure-ppo"]
seed = 3

[[train]]
label = "PPO + action filter"
agents = ["ppo"]
opponent = "mover"
config = {action_filter = true}

[[train]]
label = "PPO"
agents = ["ppo"]
opponent = "mover"

[scale.smoke]
episodes = 8
seeds = 2
eval_games = 8
eval_every = 4
batch_games = 4
"""


def test_the_ppo_report_judges_each_run_against_its_untrained_self_and_keeps_the_best(tmp_path):
    suite, results = run_suite_file(tmp_path, "tinyppo", TWO_GROUPS)
    units = train_units(suite, "smoke", results)
    assert len({u.out for u in units}) == 4  # the groups' runs are apart: a tag from each label in the key
    assert {u.key for u in units} == {f"ppo-vs-mover-{tag}-seed{k}" for tag in ("ppo-action-filter", "ppo")
                                         for k in (0, 1)}  # fmt: skip
    out = results / "smoke"
    assert (out / PPO_BEST).is_file()  # kept by the suite's run, where none was kept before
    written = write_products(suite, "smoke", results)["written"]["figure-ppo"]
    assert {p.rsplit("/", 1)[1] for p in written} == {"figure-ppo.png", "figure-ppo.pdf", "ppo.md", "ppo.csv"}
    rows = pd.read_csv(out / "ppo.csv")
    assert sorted(zip(rows["group"], rows["seed"], strict=True)) == sorted(
        (g, s) for g in ("PPO", "PPO + action filter") for s in (3, 4)
    )
    for unit, group in zip(units, ["PPO + action filter"] * 2 + ["PPO"] * 2, strict=True):
        curve = pd.read_parquet(f"{unit.out}/curve.parquet").sort_values("episodes")
        first, last = curve.iloc[0], curve.iloc[-1]
        row = rows[(rows["group"] == group) & (rows["seed"] == unit.settings.seed)].iloc[0]
        assert row["untrained"] == pytest.approx(100 * first["wins"] / first["games"])
        assert row["final"] == pytest.approx(100 * last["wins"] / last["games"]) and row["episodes"] == 8
        learned = wilson(int(last["wins"]), 8)[0] > wilson(int(first["wins"]), 8)[1]
        assert bool(row["learned"]) == learned
    best = rows.sort_values(["final", "seed"], ascending=[False, True]).iloc[0]
    table = (out / "ppo.md").read_text()
    assert f'run seed {best["seed"]} of "{best["group"]}"' in table
    # Fig. 2a draws each group's final win %, pooled over its runs, as a labelled line
    fig, ax = plt.subplots()
    assert "an addition" in ppo_lines(ax, "smoke", results, suite)
    for group in ("PPO + action filter", "PPO"):
        last = rows[rows["group"] == group]
        rate = 100 * (last["final"] / 100 * last["games"]).sum() / last["games"].sum()
        assert f"{group} (an addition), 8 episodes: {rate:.1f}%" in [line.get_label() for line in ax.get_lines()]
    plt.close(fig)
    # the kept agent is a working player: the checkpoint registry entry plays it
    kept = make("checkpoint", path=str(out / PPO_BEST))
    summary = evaluate_agent(kept, make("mover"), games=4, batch=4)
    assert summary["games"] == 4


def test_twin_groups_need_distinct_labels(tmp_path):
    text = TWO_GROUPS.replace('label = "PPO"\n', 'label = "PPO + action filter"\n')
    (tmp_path / "twins.toml").write_text(text)
    with pytest.raises(SuiteError, match="need distinct labels"):
        train_units(load_suite(tmp_path / "twins.toml"), "smoke", tmp_path)


def test_ppo_best_names_the_missing_file(tmp_path, monkeypatch):
    from magnet.harness.checkpoint import CheckpointError
    from magnet.report import kept

    monkeypatch.setattr(kept, "REPOSITORY", tmp_path)
    with pytest.raises(CheckpointError, match=r"ppo-best: .*ppo-best\.pt is missing; `make figure-ppo SCALE=cpu`"):
        make("ppo-best")


def test_ppo_best_is_the_kept_file_and_plays_from_any_folder(tmp_path, monkeypatch):
    """The registry reads the kept file where the table says, relative to the repository, not the working folder."""
    root = Path(__file__).resolve().parent.parent
    assert kept_path("ppo-best") == root / "results" / "cpu" / PPO_BEST
    monkeypatch.chdir(tmp_path)
    summary = evaluate_agent(make("ppo-best"), make("static"), games=2, batch=2)
    assert summary["games"] == 2


LONG = one_group_suite(
    'label = "PPO kickstarted"\nagents = ["ppo"]\nopponent = "mover"\neval_also = ["filtered:agent=heuristic"]\n'
    'config = {action_filter = true, hidden = [16, 16], kickstart = "filtered:agent=heuristic", kickstart_episodes = 8}'
).replace('name = "one-group"', 'name = "one-group"\nproduces = ["figure-ppo-long"]')


def test_the_long_runs_report_shows_the_filtered_opponent_and_keeps_ppo_best_only_when_beaten(tmp_path):
    """The long runs' table carries the final win % against the filtered heuristic; the best run is kept as
    `ppo-best` where none is, and where one is kept already the run must lie wholly above it on the same games."""
    suite, results = run_suite_file(tmp_path, "one-group", LONG)  # its products written once, ppo-best kept
    out = results / "smoke"
    assert "`ppo-best` (`results/smoke/ppo-best.pt`" in (out / "ppo-long.md").read_text()
    kept = (out / PPO_BEST).read_bytes()
    (unit,) = train_units(suite, "smoke", results)
    last = pd.read_parquet(f"{unit.out}/curve.parquet").sort_values("episodes").iloc[-1]
    row = pd.read_csv(out / "ppo-long.csv").iloc[0]
    assert row["final_vs_filtered"] == pytest.approx(100 * last["vs_filtered_agent_heuristic_win_rate"])
    assert row["opponent_kills"] == pytest.approx(last["opponent_kills"])
    # again: the kept agent is this very run's checkpoint, measured now on the same 4 games at the same win %
    written = write_products(suite, "smoke", results)["written"]["figure-ppo-long"]
    assert {p.rsplit("/", 1)[1] for p in written} == {"figure-ppo-long.png", "figure-ppo-long.pdf", "ppo-long.md",
                                                     "ppo-long.csv"}  # fmt: skip
    assert (out / PPO_BEST).read_bytes() == kept
    table = (out / "ppo-long.md").read_text()
    assert f"is kept as it was, {100 * last['wins'] / last['games']:.1f}% [" in table
    assert "does not lie wholly above it" in table
    # the figure's second row: how the run fights at each point, and its win % against the filtered heuristic
    curve = pd.read_parquet(f"{unit.out}/curve.parquet").sort_values("episodes").assign(seed=1)
    fig, (top, bottom) = plt.subplots(2)
    fight_panel(bottom, curve)
    versus_filtered(top, curve)
    drawn = {line.get_label(): list(line.get_ydata()) for ax in (top, bottom) for line in ax.get_lines()}
    assert drawn["kills per game"] == pytest.approx(list(curve["opponent_kills"]))
    assert drawn["own-bomb deaths per game"] == pytest.approx(list(curve["own_bomb_deaths"]))
    assert drawn["bombs laid per agent"] == pytest.approx(list(curve["bombs_per_agent"]))
    versus = drawn["win % against the filtered heuristic team, same games"]
    assert versus == pytest.approx(list(100 * curve["vs_filtered_agent_heuristic_win_rate"]))
    plt.close(fig)
