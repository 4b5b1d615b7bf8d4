"""The PPO side-by-side benchmark's own arithmetic and its refusal of a base it cannot check out (the timed runs
themselves are `make bench`'s, never a test's)."""

from __future__ import annotations

import pytest

from magnet.bench import ppo_compare
from magnet.bench.training import _ppo_training, one_thread


def test_parts_per_team_step_add_up_to_the_loop():
    """Each part of a real PPO loop (4 games a round, the filter on) in us per team step, and the parts sum to the
    loop's own total."""
    with one_thread():
        timed = _ppo_training(4, 1, True)
    parts = ppo_compare.per_step(timed)
    total = parts.pop("total")
    assert {"engine", "heuristic", "encoding", "action_filter", "forward", "learn", "loop_rest"} <= set(parts)
    assert total > 0 and sum(parts.values()) == pytest.approx(total, rel=1e-3, abs=0.05)


def test_a_base_outside_the_history_is_named_and_nothing_is_measured(monkeypatch):
    monkeypatch.setenv("MAGNET_BENCH_BASE", "no-such-commit-0123")
    figures = ppo_compare.run(quick=True)
    assert "no-such-commit-0123" in figures["skipped"]
    assert ppo_compare.table(figures).startswith("PPO beside its base commit: not measured (base commit")
