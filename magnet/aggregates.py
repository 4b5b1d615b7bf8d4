"""Aggregates over runs as the field reads them: IQM, mean, probability of improvement, performance profiles.

MARL results are usually read with rliable's figures (Agarwal et al., "Deep Reinforcement Learning at the Edge
of the Statistical Precipice", 2021; marl-eval uses the same ones): the interquartile mean (IQM) and the mean of
the run scores with stratified bootstrap 95% intervals, the probability of improvement P(X > Y) between two
agents with its interval, and performance profiles (the fraction of runs whose score exceeds tau, with bands).
Here a score is one number per run (training seed), and the runs are grouped into strata: the suite's tasks and
opponents, i.e. what rliable calls tasks (docs/statistics.md#aggregates-over-runs).

- `iqm`: the 25% trimmed mean of every run's score pooled over the strata (rliable's `aggregate_iqm`).
- `mean`: the mean over strata of each stratum's mean run score (rliable's `aggregate_mean`).
- `probability_of_improvement`: per stratum, the Mann-Whitney form P(X > Y) + P(X = Y) / 2 over every pair of
  an X run and a Y run, averaged over the strata (rliable's `probability_of_improvement`).
- `run_score_distribution`: per tau, the fraction of a stratum's runs scoring above tau, averaged over the strata
  (rliable's `run_score_distribution`, the default performance profile).

With the same number of runs in every stratum (rliable's runs x tasks matrix) each of these equals rliable's
figure; strata may also hold different numbers of runs, where the IQM weighs each run equally and the others
each stratum equally. Every interval is `magnet.stats.stratified_bootstrap` (one bootstrap for the whole
project): `N_RESAMPLES` percentile resamples drawing each stratum's runs with replacement within that stratum
only, from `SeedSequence(SEED, spawn_key=(stratum,))`, so the same scores give the same interval. For P(X > Y)
the X and the Y runs of each stratum are resampled independently (rliable's `StratifiedIndependentBootstrap`).

These are computed here, not by rliable, for three reasons. Its bootstrap draws its indices from numpy's global
generator (whatever `random_state` it is given), where every random choice of the project flows from one seed
through `numpy.random.SeedSequence` (docs/PROTOCOL.md#seeds). It wants a rectangular runs x tasks matrix, where
a suite's strata can hold different numbers of runs. And it would bring `arch` and its dependencies to run time
for four short statistics. tests/test_aggregates.py checks every point estimate against rliable's on the same
score matrices (to 1e-9) and every interval against rliable's within a stated tolerance (the resamples differ).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from scipy import stats as _stats

from .stats import CONFIDENCE, stratified_bootstrap

N_RESAMPLES = 10_000
SEED = 0
TRIM = 0.25  # the fraction cut from each end for the interquartile mean
INTERVAL_METHOD = f"95% stratified percentile bootstrap over runs ({N_RESAMPLES:,} resamples, seed {SEED})"

Strata = Sequence[Iterable[float]]


def _checked(strata: Strata, what: str = "scores") -> list[np.ndarray]:
    """The strata as float arrays; an aggregate over runs needs at least one run in every stratum, all finite."""
    data = [np.asarray(list(s), dtype=np.float64) for s in strata]
    if not data:
        raise ValueError(f"{what}: an aggregate over runs needs at least one stratum")
    for i, d in enumerate(data):
        if d.ndim != 1 or d.size == 0:
            raise ValueError(f"{what}: stratum {i} needs one score per run (a flat list of at least one), got {d!r}")
        if not np.isfinite(d).all():
            raise ValueError(f"{what}: stratum {i} holds a score that is not finite: {d.tolist()}")
    return data


def _iqm_of(samples: Sequence[np.ndarray]) -> np.ndarray:
    """The IQM of the runs pooled over strata; the runs are on the last axis (one call takes a batch)."""
    return _stats.trim_mean(np.concatenate(samples, axis=-1), TRIM, axis=-1)


def _improvement_of(samples: Sequence[np.ndarray]) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 per stratum, averaged; `samples` alternates each stratum's X and Y runs."""
    xs, ys = samples[0::2], samples[1::2]
    per_stratum = [
        (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
        + 0.5 * (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
        for x, y in zip(xs, ys, strict=True)
    ]
    return np.mean(per_stratum, axis=0)


def _profile_of(taus: np.ndarray):
    """The run-score distribution at `taus`: per stratum the fraction of runs above each tau, averaged."""

    def profile(samples: Sequence[np.ndarray]) -> np.ndarray:
        return np.mean([(s[..., None] > taus).mean(axis=-2) for s in samples], axis=0)

    return profile


def _interval(strata: list[np.ndarray], statistic, n_resamples: int, seed: int, confidence: float) -> dict:
    boot = stratified_bootstrap(strata, statistic, n_resamples=n_resamples, confidence=confidence, seed=seed,
                                batched=True)  # fmt: skip
    return boot | {"seed": int(seed), "runs": [int(s.size) for s in strata]}


def iqm(strata: Strata) -> float:
    """The interquartile mean of the run scores pooled over strata: robust to one run far out, unlike the mean, and
    less noisy than the median."""
    return float(_iqm_of(_checked(strata)))


def mean(strata: Strata) -> float:
    """The mean over strata of each stratum's mean run score."""
    return float(np.mean([s.mean() for s in _checked(strata)]))


def iqm_over_runs(strata: Strata, n_resamples: int = N_RESAMPLES, seed: int = SEED,
                  confidence: float = CONFIDENCE) -> dict:  # fmt: skip
    """The IQM with its stratified bootstrap interval: `estimate`, `ci`, `n_resamples`, `seed`, `runs` (per
    stratum)."""
    return _interval(_checked(strata), _iqm_of, n_resamples, seed, confidence)


def mean_over_runs(strata: Strata, n_resamples: int = N_RESAMPLES, seed: int = SEED,
                   confidence: float = CONFIDENCE) -> dict:  # fmt: skip
    """The mean (`mean`) with its stratified bootstrap interval; the same keys as `iqm_over_runs`."""
    return _interval(_checked(strata), None, n_resamples, seed, confidence)


def _pairs(x_strata: Strata, y_strata: Strata) -> list[np.ndarray]:
    x, y = _checked(x_strata, "X scores"), _checked(y_strata, "Y scores")
    if len(x) != len(y):
        raise ValueError(f"P(X > Y) compares stratum by stratum: X has {len(x)} strata, Y has {len(y)}")
    return [a for pair in zip(x, y, strict=True) for a in pair]


def probability_of_improvement(x_strata: Strata, y_strata: Strata) -> float:
    """P(X > Y): the chance that a run of X scores above a run of Y on the same stratum, ties counted half,
    averaged over strata (the Mann-Whitney U over the product of the runs' numbers). 0.5 means no difference."""
    return float(_improvement_of(_pairs(x_strata, y_strata)))


def improvement_over_runs(x_strata: Strata, y_strata: Strata, n_resamples: int = N_RESAMPLES, seed: int = SEED,
                          confidence: float = CONFIDENCE) -> dict:  # fmt: skip
    """P(X > Y) with its stratified bootstrap interval (each stratum's X and Y runs resampled independently):
    `estimate`, `ci`, `n_resamples`, `seed`, `runs` ([X runs, Y runs] per stratum)."""
    pairs = _pairs(x_strata, y_strata)
    out = _interval(pairs, _improvement_of, n_resamples, seed, confidence)
    return out | {"runs": [out["runs"][i : i + 2] for i in range(0, len(pairs), 2)]}


def run_score_distribution(strata: Strata, taus: Iterable[float]) -> np.ndarray:
    """The performance profile at each tau: the fraction of runs whose score exceeds tau (per stratum, averaged)."""
    return np.asarray(_profile_of(_taus(taus))(_checked(strata)), dtype=np.float64)


def _taus(taus: Iterable[float]) -> np.ndarray:
    t = np.asarray(list(taus), dtype=np.float64)
    if t.ndim != 1 or t.size == 0 or not np.isfinite(t).all():
        raise ValueError(f"a performance profile needs a flat list of finite thresholds, got {t!r}")
    return t


def performance_profile(strata: Strata, taus: Iterable[float], n_resamples: int = N_RESAMPLES, seed: int = SEED,
                        confidence: float = CONFIDENCE) -> dict:  # fmt: skip
    """The run-score distribution with a bootstrap band at each tau: `taus`, `profile`, `lo`, `hi` (lists, one entry
    per tau), `n_resamples`, `seed`, `runs`."""
    t = _taus(taus)
    out = _interval(_checked(strata), _profile_of(t), n_resamples, seed, confidence)
    return {"taus": t.tolist(), "profile": out["estimate"], "lo": out["ci"][0], "hi": out["ci"][1],
            "n_resamples": out["n_resamples"], "seed": out["seed"], "runs": out["runs"]}  # fmt: skip
