"""Statistics: Wilson intervals against known values, t intervals, the stratified bootstrap, summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from magnet.stats import (
    contrast,
    contrast_power,
    proportion,
    runs_for_power,
    stratified_bootstrap,
    summarize,
    t_interval,
    welch,
    wilson,
)

Z95 = 1.959963984540054


def _wilson_formula(k: int, n: int) -> tuple[float, float]:
    p = k / n
    centre = (p + Z95**2 / (2 * n)) / (1 + Z95**2 / n)
    half = Z95 / (1 + Z95**2 / n) * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n**2))
    return centre - half, centre + half


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        (0, 10, 0.0, 0.2775),  # textbook values (Newcombe 1998; Agresti & Coull 1998), 4 decimals
        (5, 10, 0.2366, 0.7634),
        (10, 10, 0.7225, 1.0),
        (81, 263, 0.2553, 0.3662),  # Newcombe 1998, table I (method 3)
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (1, 29, 0.0061, 0.1718),
        (29, 29, 0.8830, 1.0),
    ],
)
def test_wilson_known_values(k, n, low, high):
    got = wilson(k, n)
    assert got == pytest.approx((low, high), abs=1e-4)
    assert got == pytest.approx(_wilson_formula(k, n), abs=1e-12)


def test_proportion_and_bad_input():
    assert proportion(3, 4)[0] == 0.75 and proportion(3, 4)[1] == list(wilson(3, 4))
    assert proportion(0, 0) == (None, None)
    with pytest.raises(ValueError):
        wilson(5, 4)
    with pytest.raises(ValueError):
        wilson(0, 0)


def test_t_interval():
    r = t_interval([1, 2, 3, 4, 5])
    half = 2.7764451051977987 * math.sqrt(2.5) / math.sqrt(5)  # t(0.975, 4) * s / sqrt(n)
    assert r["mean"] == 3 and r["n"] == 5 and r["sd"] == pytest.approx(math.sqrt(2.5))
    assert r["ci"] == pytest.approx([3 - half, 3 + half], abs=1e-12)
    assert t_interval([2.0])["ci"] is None
    assert t_interval([4.0, 4.0, 4.0])["ci"] == [4.0, 4.0]
    with pytest.raises(ValueError):
        t_interval([])


def test_stratified_bootstrap_is_deterministic_and_stratified():
    rng = np.random.default_rng(0)
    strata = [rng.normal(0, 1, 5), rng.normal(3, 1, 8), rng.normal(1, 2, 3)]
    a = stratified_bootstrap(strata, seed=4, n_resamples=2000)
    assert a == stratified_bootstrap(strata, seed=4, n_resamples=2000)
    assert a != stratified_bootstrap(strata, seed=5, n_resamples=2000)
    assert a["estimate"] == pytest.approx(np.mean([s.mean() for s in strata]))
    assert a["ci"][0] < a["estimate"] < a["ci"][1]
    # Resampling stays inside each stratum: constant strata leave nothing to vary.
    flat = stratified_bootstrap([[0, 0, 0], [1, 1, 1]], seed=0, n_resamples=500)
    assert flat["estimate"] == 0.5 and flat["ci"] == [0.5, 0.5]
    # A custom statistic (median of stratum means) takes the same resamples' route.
    med = stratified_bootstrap(strata, statistic=lambda s: float(np.median([x.mean() for x in s])), seed=1,
                               n_resamples=300)  # fmt: skip
    assert med == stratified_bootstrap(strata, statistic=lambda s: float(np.median([x.mean() for x in s])), seed=1,
                                       n_resamples=300)  # fmt: skip
    with pytest.raises(ValueError):
        stratified_bootstrap([[1.0], []])


def _rec(seats, winner, length, error=None):
    return {"seats_a": seats, "winner": winner, "result": "tie" if winner is None else "win", "length": length,
            "error": error}  # fmt: skip


def test_summarize_counts_for_team_a_overall_and_by_seats():
    records = [_rec("02", "A", 10), _rec("02", "A", 20), _rec("02", None, 800), _rec("13", "B", 30),
               _rec("13", "A", 40, None), _rec("13", "B", 5, "RuntimeError: x")]  # fmt: skip
    s = summarize(records)
    assert (s["games"], s["wins"], s["ties"], s["losses"], s["errors"]) == (6, 3, 1, 2, 1)
    assert s["win_rate"] == 0.5 and s["win_ci"] == list(wilson(3, 6))
    assert s["tie_ci"] == list(wilson(1, 6)) and s["loss_ci"] == list(wilson(2, 6))
    assert s["mean_length"] == pytest.approx(905 / 6)
    a, b = s["by_seats"]["02"], s["by_seats"]["13"]
    assert (a["games"], a["wins"], a["ties"], a["losses"], a["errors"]) == (3, 2, 1, 0, 0)
    assert (b["games"], b["wins"], b["ties"], b["losses"], b["errors"]) == (3, 1, 0, 2, 1)
    assert a["mean_length"] == pytest.approx(830 / 3)
    empty = summarize([])
    assert empty["games"] == 0 and empty["win_rate"] is None and empty["by_seats"]["13"]["mean_length"] is None


def test_a_two_group_contrast_is_welchs_t_and_a_main_effect_keeps_the_other_switch_out_of_the_noise():
    rng = np.random.default_rng(5)
    a, b = rng.normal(1.0, 1.0, 5), rng.normal(0.0, 2.0, 7)
    two = contrast([a, b], [1, -1])
    assert two["difference"] == pytest.approx(a.mean() - b.mean())
    assert two["p"] == pytest.approx(welch(a, b)["p"], rel=1e-9)
    assert two["ci"][0] < two["difference"] < two["ci"][1]
    # 2 x 2: the module lowers the loss by 1 in both strata; the other switch shifts it by 10. Pooling each side's
    # two cells into one Welch test buries the effect under the other switch's 10; the contrast finds it.
    on_x, off_x = rng.normal(0.0, 0.3, 6), rng.normal(1.0, 0.3, 6)
    on_y, off_y = rng.normal(10.0, 0.3, 6), rng.normal(11.0, 0.3, 6)
    main = contrast([off_x, off_y, on_x, on_y], [0.5, 0.5, -0.5, -0.5])
    assert main["difference"] == pytest.approx(1.0, abs=0.3) and main["p"] < 1e-4
    assert welch(np.r_[off_x, off_y], np.r_[on_x, on_y])["p"] > 0.05
    with pytest.raises(ValueError, match="one weight per group"):
        contrast([a], [1, -1])


def test_power_of_a_contrast_agrees_with_simulation_and_the_textbook_sample_size():
    # two groups, effect one standard deviation, 80% power at alpha 0.05: 17 runs a group (noncentral t)
    assert runs_for_power(1.0, [1, -1], 1.0) == 17
    assert runs_for_power(1.0, [0.5, 0.5, -0.5, -0.5], 1.0) == 9  # the four cells' main effect needs fewer
    rng = np.random.default_rng(11)
    weights, runs, delta = [0.5, 0.5, -0.5, -0.5], 6, 0.8
    hits = 0
    for _ in range(2000):
        cells = [rng.normal(delta if w > 0 else 0.0, 1.0, runs) for w in weights]
        hits += contrast(cells, weights)["p"] < 0.05
    want = contrast_power(1.0, runs, weights, delta)
    assert abs(hits / 2000 - want) < 0.04, (hits / 2000, want)  # 2,000 draws: binomial sd about 0.011
