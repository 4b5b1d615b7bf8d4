"""The PPO side-by-side benchmark's own measurement script and arithmetic, and its refusal of a base it cannot check
out (the timed comparison itself is `make bench`'s, never a test's)."""

from __future__ import annotations

import pytest

from magnet.bench import ppo_compare


def test_the_measurement_runs_in_a_fresh_process_and_its_parts_add_up():
    """The script each tree runs (here: this checkout, 4 games a round, one timed round): a real PPO loop with the
    filter, each part in us per team step summing to the loop's total, and the seeded run's weights digest."""
    got = ppo_compare.measure(ppo_compare.ROOT, 4, 1)
    parts = ppo_compare.per_step(got["timed"])
    total = parts.pop("total")
    assert {"engine", "heuristic", "encoding", "action_filter", "forward", "learn", "loop_rest"} <= set(parts)
    assert total > 0 and sum(parts.values()) == pytest.approx(total, rel=1e-3, abs=0.05)
    assert len(got["digest"]) == 64 and len(got["history"]) == 2  # two rounds, one update each


def test_the_chosen_configuration_is_what_the_measured_loop_trains():
    """The fast configuration the benchmark claims the target for reaches the learner the loop times."""
    got = ppo_compare.measure(ppo_compare.ROOT, 4, 1, ppo_compare.CHOSEN)
    assert got["timed"]["overrides"] == {"action_filter": True} | ppo_compare.CHOSEN
    parts = ppo_compare.per_step(got["timed"])
    assert sum(v for k, v in parts.items() if k != "total") == pytest.approx(parts["total"], rel=1e-3, abs=0.05)


def test_a_base_outside_the_history_is_named_and_nothing_is_measured(monkeypatch):
    monkeypatch.setenv("MAGNET_BENCH_BASE", "no-such-commit-0123")
    figures = ppo_compare.run(quick=True)
    assert "no-such-commit-0123" in figures["skipped"]
    assert ppo_compare.table(figures).startswith("PPO beside its base commit: not measured (base commit")
