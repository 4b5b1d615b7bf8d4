"""Aggregates over runs (magnet.aggregates) against rliable on the same score matrices, their bootstrap's
determinism and strata, and Table 1's IQM column from real runs on disk."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import run_suite_file, untrained_dqn_suite
from scipy import stats as scipy_stats

from magnet import aggregates
from magnet.report import write_products
from magnet.report.figures import final_iqm
from magnet.report.runs import load_runs
from magnet.report.tables import improvement, table1_frame
from magnet.stats import stratified_bootstrap, wilson
from magnet.suite import train_units

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _matrix(seed: int, runs: int, tasks: int, a: float = 2.0, b: float = 5.0) -> np.ndarray:
    """A runs x tasks score matrix (rliable's layout) of normalised scores in (0, 1)."""
    return np.random.default_rng(seed).beta(a, b, size=(runs, tasks))


def _columns(matrix: np.ndarray) -> list[np.ndarray]:
    """The matrix as strata: one array of run scores per task."""
    return [matrix[:, j] for j in range(matrix.shape[1])]


# Score matrices: continuous scores; win % of 100-game evaluations with ties between runs; 3 runs, one at 0 wins.
MATRICES = {
    "beta 10 x 3": _matrix(1, 10, 3),
    "win % 6 x 4": np.random.default_rng(2).binomial(100, 0.3, size=(6, 4)).astype(float),
    "three runs": np.array([[0.0], [10.0], [20.0]]),
}
PAIRS = {
    "beta 10 v 8 runs x 3": (_matrix(3, 10, 3), _matrix(4, 8, 3, 2.0, 4.0)),
    "win % 6 v 6 x 4, ties": tuple(
        np.random.default_rng(5).binomial(20, p, size=(6, 4)).astype(float) for p in (0.4, 0.3)
    ),  # fmt: skip
    "identical": (np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[1.0, 2.0], [3.0, 4.0]])),
}


@pytest.fixture(scope="module")
def rliable_library():
    """rliable's `library`, run as it is. rliable 1.2.0 hands `arch` the keyword `random_state`, which arch 8 (the
    arch that imports beside pandas 3) renamed `seed`; the keyword is passed on under its new name, nothing else
    changes. rliable draws its resamples from numpy's global generator, so it is seeded before each call."""
    library = pytest.importorskip("rliable.library")
    import arch.bootstrap as arch_bootstrap

    original = arch_bootstrap.IIDBootstrap.__init__
    if "random_state" in inspect.signature(original).parameters:
        yield library
        return

    def renamed(self, *args, random_state=None, seed=None, **kwargs):
        original(self, *args, seed=random_state if seed is None else seed, **kwargs)

    arch_bootstrap.IIDBootstrap.__init__ = renamed
    try:
        yield library
    finally:
        arch_bootstrap.IIDBootstrap.__init__ = original


@pytest.mark.parametrize("name", MATRICES)
def test_iqm_mean_and_profile_equal_rliables(name):
    metrics = pytest.importorskip("rliable.metrics")
    scores = MATRICES[name]
    strata = _columns(scores)
    assert aggregates.iqm(strata) == pytest.approx(metrics.aggregate_iqm(scores), abs=1e-9)
    assert aggregates.mean(strata) == pytest.approx(metrics.aggregate_mean(scores), abs=1e-9)
    taus = np.linspace(scores.min() - 1, scores.max() + 1, 17)
    # rliable's run-score distribution (library.run_score_deviation) is np.mean(scores > tau) over the matrix
    expected = [float(np.mean(scores > tau)) for tau in taus]
    assert aggregates.run_score_distribution(strata, taus) == pytest.approx(expected, abs=1e-9)
    assert aggregates.iqm_over_runs(strata, n_resamples=200)["estimate"] == pytest.approx(aggregates.iqm(strata))


@pytest.mark.parametrize("name", PAIRS)
def test_probability_of_improvement_equals_rliables(name):
    metrics = pytest.importorskip("rliable.metrics")
    x, y = PAIRS[name]
    ours = aggregates.probability_of_improvement(_columns(x), _columns(y))
    assert ours == pytest.approx(metrics.probability_of_improvement(x, y), abs=1e-9)
    assert aggregates.probability_of_improvement(_columns(y), _columns(x)) == pytest.approx(1 - ours, abs=1e-12)
    if name == "identical":
        assert ours == 0.5


def test_profile_equals_rliables_run_score_deviation(rliable_library):
    scores = MATRICES["beta 10 x 3"]
    taus = np.linspace(0, 1, 21)
    expected = [rliable_library.run_score_deviation(scores, tau) for tau in taus]
    assert aggregates.run_score_distribution(_columns(scores), taus) == pytest.approx(expected, abs=1e-9)


def test_bootstrap_intervals_agree_with_rliables(rliable_library):
    """Our intervals and rliable's on the same 10 runs x 3 tasks (and 10 v 8 runs for P(X > Y)). The resamples
    differ, so the ends agree up to Monte Carlo error: ours use 10,000 resamples, rliable's 5,000 (2,000 for
    P(X > Y) and the profile). Tolerances: 0.01 for IQM and mean (scores in (0, 1), bootstrap sd about 0.02, so
    a 2.5% quantile's Monte Carlo sd is below 0.003); 0.03 for P(X > Y) (bootstrap sd about 0.08); two steps of
    the profile's fraction of 30 runs (2 / 30) for its band, whose resampled values move in steps of 1 / 30."""
    metrics = pytest.importorskip("rliable.metrics")
    scores = MATRICES["beta 10 x 3"]
    strata = _columns(scores)
    np.random.seed(0)
    points, intervals = rliable_library.get_interval_estimates(
        {"x": scores}, lambda s: np.array([metrics.aggregate_iqm(s), metrics.aggregate_mean(s)]), reps=5000
    )
    ours = [aggregates.iqm_over_runs(strata), aggregates.mean_over_runs(strata)]
    for k, boot in enumerate(ours):
        assert boot["estimate"] == pytest.approx(points["x"][k], abs=1e-9)
        assert boot["ci"] == pytest.approx(intervals["x"][:, k].tolist(), abs=0.01)
        assert boot["ci"][1] - boot["ci"][0] > 0.03  # a real interval, not a point

    x, y = PAIRS["beta 10 v 8 runs x 3"]
    np.random.seed(0)
    points, intervals = rliable_library.get_interval_estimates(
        {"xy": [x, y]}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=2000
    )
    boot = aggregates.improvement_over_runs(_columns(x), _columns(y))
    assert boot["estimate"] == pytest.approx(points["xy"][0], abs=1e-9)
    assert boot["ci"] == pytest.approx(intervals["xy"][:, 0].tolist(), abs=0.03)
    assert boot["runs"] == [[10, 8]] * 3

    taus = np.linspace(0, 1, 21)
    np.random.seed(0)
    profiles, bands = rliable_library.create_performance_profile({"x": scores}, taus, reps=2000)
    profile = aggregates.performance_profile(strata, taus)
    assert profile["profile"] == pytest.approx(profiles["x"].tolist(), abs=1e-9)
    assert profile["lo"] == pytest.approx(bands["x"][0].tolist(), abs=2 / 30 + 1e-9)
    assert profile["hi"] == pytest.approx(bands["x"][1].tolist(), abs=2 / 30 + 1e-9)
    assert all(lo <= p <= hi for lo, p, hi in zip(profile["lo"], profile["profile"], profile["hi"], strict=True))


def test_intervals_contain_their_estimate_and_shrink_with_more_runs():
    """Two strata of beta(2, 5) scores, 5 runs each against 80 runs each: with 16 times the runs the interval is
    about a quarter as wide; it is asked to be under half."""
    few = [_matrix(10, 5, 1)[:, 0], _matrix(11, 5, 1)[:, 0]]
    many = [_matrix(12, 80, 1)[:, 0], _matrix(13, 80, 1)[:, 0]]
    for aggregate in (aggregates.iqm_over_runs, aggregates.mean_over_runs):
        small, large = aggregate(few), aggregate(many)
        for boot in (small, large):
            assert boot["ci"][0] <= boot["estimate"] <= boot["ci"][1]
        assert large["ci"][1] - large["ci"][0] < 0.5 * (small["ci"][1] - small["ci"][0])
    worse = [s * 0.8 for s in many]
    boot = aggregates.improvement_over_runs(many, worse)
    assert 0.5 < boot["ci"][0] <= boot["estimate"] <= boot["ci"][1] <= 1.0  # 80 runs a side tell them apart
    one = aggregates.iqm_over_runs([[42.0]])
    assert one["estimate"] == 42.0 and one["ci"] == [42.0, 42.0]  # one run: nothing to resample


def test_the_same_seed_gives_the_same_interval_however_the_statistic_is_computed():
    strata = [_matrix(20, 7, 1)[:, 0], _matrix(21, 4, 1)[:, 0], _matrix(22, 9, 1)[:, 0]]
    first = aggregates.iqm_over_runs(strata, seed=3)
    assert first == aggregates.iqm_over_runs(strata, seed=3)
    assert first["ci"] != aggregates.iqm_over_runs(strata, seed=4)["ci"]
    assert first["n_resamples"] == aggregates.N_RESAMPLES and first["seed"] == 3 and first["runs"] == [7, 4, 9]
    # one resample at a time, through the same bootstrap: the same draws, the same interval
    pooled_iqm = lambda s: float(scipy_stats.trim_mean(np.concatenate(s), 0.25))  # noqa: E731
    looped = stratified_bootstrap(strata, pooled_iqm, n_resamples=2000, seed=3)
    batched = aggregates.iqm_over_runs(strata, n_resamples=2000, seed=3)
    assert looped["estimate"] == pytest.approx(batched["estimate"], abs=1e-12)
    assert looped["ci"] == pytest.approx(batched["ci"], abs=1e-12)
    mean_of_means = lambda s: float(np.mean([x.mean() for x in s]))  # noqa: E731
    assert stratified_bootstrap(strata, mean_of_means, n_resamples=500, seed=1)["ci"] == pytest.approx(
        stratified_bootstrap(strata, n_resamples=500, seed=1)["ci"], abs=1e-12
    )


def test_resampling_stays_within_each_stratum():
    strata = [[0.0, 1.0, 2.0], [100.0, 101.0], [50.0, 51.0, 52.0, 53.0]]
    seen: list[list[np.ndarray]] = []

    def record(samples):
        seen.append([np.array(s) for s in samples])
        return 0.0

    stratified_bootstrap(strata, record, n_resamples=300, seed=7)
    resamples = seen[1:]  # the first call is the statistic of the data
    assert len(resamples) == 300
    for sample in resamples:
        for drawn, stratum in zip(sample, strata, strict=True):
            assert drawn.shape == (len(stratum),) and set(drawn) <= set(stratum)
    # a stratum's draws are its own: adding a stratum leaves the others' resamples as they were
    before = [s[0].copy() for s in resamples]
    seen.clear()
    stratified_bootstrap([*strata, [7.0, 8.0]], record, n_resamples=300, seed=7)
    assert all(np.array_equal(a, s[0]) for a, s in zip(before, seen[1:], strict=True))
    # constant strata leave nothing to vary, however far apart
    flat = aggregates.mean_over_runs([[0.0, 0.0, 0.0], [100.0, 100.0]])
    assert flat["estimate"] == 50.0 and flat["ci"] == [50.0, 50.0]


def test_bad_scores_get_an_error_that_names_the_problem():
    with pytest.raises(ValueError, match="at least one stratum"):
        aggregates.iqm([])
    with pytest.raises(ValueError, match="stratum 1 needs one score per run"):
        aggregates.iqm_over_runs([[1.0], []])
    with pytest.raises(ValueError, match="stratum 0 holds a score that is not finite"):
        aggregates.mean([[1.0, float("nan")]])
    with pytest.raises(ValueError, match="X has 2 strata, Y has 1"):
        aggregates.probability_of_improvement([[1.0], [2.0]], [[1.0]])
    with pytest.raises(ValueError, match="finite thresholds"):
        aggregates.run_score_distribution([[1.0]], [])
    with pytest.raises(ValueError, match="at least one resample"):
        aggregates.iqm_over_runs([[1.0, 2.0]], n_resamples=0)
    with pytest.raises(ValueError, match="the statistic gave shape"):
        stratified_bootstrap([[1.0, 2.0]], lambda s: 0.0, n_resamples=10, batched=True)


# Four runs of an untrained learner against the heuristic team: real engine, real torch, real files.
FOUR_RUNS = untrained_dqn_suite("tiny-table1", ["table1", "figure-baselines"], seeds=4)


def _set_last_point(out: Path, wins: int) -> None:
    """The run's last curve point rewritten on disk as `wins` of its games (untrained runs win nothing, so the
    runs are given different final counts to aggregate), with the Wilson interval the harness stores."""
    path = out / "curve.parquet"
    curve = pd.read_parquet(path)
    i = curve["episodes"].idxmax()
    games = int(curve.loc[i, "games"])
    lo, hi = wilson(wins, games)
    curve.loc[i, ["wins", "ties", "losses"]] = [wins, 0, games - wins]
    curve.loc[i, ["win_rate", "win_lo", "win_hi", "tie_rate", "loss_rate"]] = [wins / games, lo, hi, 0.0,
                                                                                (games - wins) / games]  # fmt: skip
    curve.to_parquet(path)


def test_table1_shows_the_runs_iqm_with_its_bootstrap_interval(tmp_path):
    suite, results = run_suite_file(tmp_path, "tiny-table1", FOUR_RUNS)
    units = sorted(train_units(suite, "smoke", results), key=lambda u: u.settings.seed)
    assert len(units) == 4
    for unit, wins in zip(units, (0, 2, 4, 3), strict=True):  # 0, 50, 100 and 75% of 4 games
        _set_last_point(Path(unit.out), wins)
    runs = load_runs(suite, "smoke", results)
    frame = table1_frame(runs, ["dqn"])
    row = frame[frame["agent"] == "dqn"].iloc[0]
    each = [0.0, 50.0, 100.0, 75.0]
    assert row["iqm"] == round(float(scipy_stats.trim_mean(each, 0.25)), 1) == 62.5  # the middle two: 50, 75
    boot = aggregates.iqm_over_runs([each])
    assert (row["iqm_lo"], row["iqm_hi"]) == (round(boot["ci"][0], 1), round(boot["ci"][1], 1))
    assert row["iqm_lo"] <= row["iqm"] <= row["iqm_hi"] and row["iqm_hi"] - row["iqm_lo"] > 10
    # today's columns stay beside it
    assert row["win"] == round(float(np.mean(each)), 1) and row["runs"] == "0.0, 50.0, 100.0, 75.0"
    assert final_iqm(runs.curves, "dqn")["iqm"] == 62.5 and final_iqm(runs.curves, "dqn")["episodes"] == 2
    same = improvement(runs.curves, ["dqn"], ["dqn"])
    assert same["estimate"] == 0.5 and same["runs"] == [[4, 4]]

    written = write_products(suite, "smoke", results)["written"]
    assert any(p.endswith("figure-baselines.png") for p in written["figure-baselines"])
    md = (results / "smoke" / "table1.md").read_text()
    assert "| IQM win % [95% bootstrap CI] |" in md and aggregates.INTERVAL_METHOD in md
    (line,) = [x for x in md.splitlines() if x.startswith("| `dqn` |")]
    assert f"| 62.5 [{row['iqm_lo']:.1f}, {row['iqm_hi']:.1f}] |" in line
    csv = pd.read_csv(results / "smoke" / "table1.csv").set_index("agent")
    assert csv.loc["dqn", ["iqm", "iqm_lo", "iqm_hi"]].tolist() == [row["iqm"], row["iqm_lo"], row["iqm_hi"]]
