"""Statistics with stated intervals: every number the benchmark reports comes with its 95% interval.

Which unit is replicated decides which interval applies:

- **fixed agents** (heuristic, random, a frozen checkpoint): the *game* is the
  unit. Games with distinct seeds are independent trials, so win, tie and loss
  rates get Wilson score intervals over games (`wilson`, `proportion`,
  `summarize`).
- **learners**: the *training seed* is the unit. Games played by one trained
  agent are not independent draws of the algorithm's performance (they share
  one training run), so a learner's figure is first reduced to one number per
  seed, then a Student-t interval is taken over seeds (`t_interval`; for a
  rate, on the logit scale so it stays inside [0, 1]: `rate_over_runs`), or, for
  aggregates over several strata (tasks, opponents) with few seeds each, a
  stratified bootstrap that resamples seeds within each stratum
  (`stratified_bootstrap`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence

import numpy as np
import pandas as pd
from scipy import stats as _stats

from .pommerman.constants import NUM_ACTIONS

CONFIDENCE = 0.95


def wilson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval for k successes in n independent trials (games of fixed agents)."""
    k, n = int(k), int(n)
    if n <= 0:
        raise ValueError("a proportion needs at least one trial")
    if not 0 <= k <= n:
        raise ValueError(f"k must be in 0..{n}, got {k}")
    ci = _stats.binomtest(k, n).proportion_ci(confidence, method="wilson")
    return float(ci.low), float(ci.high)


def proportion(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float | None, list[float] | None]:
    """(k / n, [low, high]) with the Wilson interval; (None, None) when there are no trials."""
    if int(n) == 0:
        return None, None
    return int(k) / int(n), list(wilson(k, n, confidence))


def t_interval(values: Iterable[float], confidence: float = CONFIDENCE) -> dict:
    """Mean and Student-t interval over independent runs (one value per training seed for learners).

    Returns `mean`, `ci` ([low, high]; None with fewer than two runs), `sd`
    (sample standard deviation) and `n`.
    """
    x = np.asarray(list(values), dtype=np.float64)
    n = x.size
    if n == 0:
        raise ValueError("a t interval needs at least one value")
    mean = float(x.mean())
    if n < 2:
        return {"mean": mean, "ci": None, "sd": None, "n": 1}
    sd = float(x.std(ddof=1))
    half = float(_stats.t.ppf(0.5 + confidence / 2, n - 1)) * sd / math.sqrt(n)
    return {"mean": mean, "ci": [mean - half, mean + half], "sd": sd, "n": n}


RATE_INTERVAL_METHOD = (
    "logit-scale Student-t over runs (each run's rate smoothed by +0.5 / +1); Wilson over games with one run"
)


def rate_over_runs(wins: Iterable[int], games: Iterable[int], confidence: float = CONFIDENCE) -> dict:
    """Mean of the runs' win (or tie, loss) rates with a 95% interval over runs that stays inside [0, 1].

    A Student-t interval on the rate scale leaves [0, 1] with three runs near 0% (0, 0 and 13% give
    [-0.14, 0.23]); on the logit scale it cannot. Each run's rate is smoothed as (wins + 0.5) / (games + 1), so
    a run at 0% or 100% has a finite logit; the t interval (runs - 1 degrees of freedom) of the mean logit is
    mapped back. The point estimate stays the plain mean of the runs' rates, and the interval is widened to
    contain it where the back-transform (a geometric-type mean) would not. With one run the interval is Wilson
    over its games. Returns `mean`, `ci` ([low, high]), `runs` (each run's rate) and `n`.
    """
    k, n = np.asarray(list(wins), dtype=np.int64), np.asarray(list(games), dtype=np.int64)
    if k.size == 0 or k.shape != n.shape or (n <= 0).any() or (k < 0).any() or (k > n).any():
        raise ValueError("every run needs 0 <= wins <= games and a positive number of games")
    rates = k / n
    mean = float(rates.mean())
    if k.size == 1:
        return {"mean": mean, "ci": list(wilson(int(k[0]), int(n[0]), confidence)), "runs": rates.tolist(), "n": 1}
    smoothed = (k + 0.5) / (n + 1)
    ti = t_interval(np.log(smoothed / (1 - smoothed)), confidence)
    low, high = (float(1 / (1 + math.exp(-z))) for z in ti["ci"])
    return {"mean": mean, "ci": [min(low, mean), max(high, mean)], "runs": rates.tolist(), "n": int(k.size)}


def welch(a: Iterable[float], b: Iterable[float]) -> dict:
    """Welch's t-test of mean(a) - mean(b) over runs (unequal variances, two-sided); p is None below 2 runs a side."""
    x, y = np.asarray(list(a), np.float64), np.asarray(list(b), np.float64)
    diff = float(x.mean() - y.mean()) if x.size and y.size else float("nan")
    if x.size < 2 or y.size < 2 or (x.std(ddof=1) == 0 and y.std(ddof=1) == 0):
        return {"test": "Welch t over runs", "difference": diff, "p": None, "n": [int(x.size), int(y.size)]}
    res = _stats.ttest_ind(x, y, equal_var=False)
    return {"test": "Welch t over runs", "difference": diff, "p": float(res.pvalue), "n": [int(x.size), int(y.size)]}


def contrast(groups: Sequence[Iterable[float]], weights: Sequence[float], confidence: float = CONFIDENCE) -> dict:
    """A linear contrast sum_g w_g mean_g over independent groups of runs, with a Welch-Satterthwaite t interval.

    A 2 x 2 design's main effect (the difference a module makes, averaged over the other switch) is the contrast
    (+1/2, +1/2, -1/2, -1/2) of the four cells: each cell keeps its own variance, and the other switch's effect
    stays out of the noise, which pooling the two cells of a side into one Welch test would put in. With two
    groups and weights (1, -1) it is Welch's t. `se` and `df` are returned for power calculations."""
    cells = [np.asarray(list(g), np.float64) for g in groups]
    w = np.asarray(weights, np.float64)
    if len(cells) != w.size or any(c.size == 0 for c in cells):
        raise ValueError("a contrast needs one weight per group and at least one run in every group")
    n = [int(c.size) for c in cells]
    estimate = float(sum(wi * c.mean() for wi, c in zip(w, cells, strict=True)))
    out = {"test": "Welch-Satterthwaite contrast over runs", "difference": estimate, "p": None, "ci": None,
           "se": None, "df": None, "n": n}  # fmt: skip
    if min(n) < 2:
        return out
    parts = np.array([wi**2 * c.var(ddof=1) / c.size for wi, c in zip(w, cells, strict=True)])
    se2 = float(parts.sum())
    if se2 == 0:
        return out
    df = se2**2 / float(sum(q**2 / (k - 1) for q, k in zip(parts, n, strict=True) if q > 0))
    se = math.sqrt(se2)
    half = float(_stats.t.ppf(0.5 + confidence / 2, df)) * se
    p = float(2 * _stats.t.sf(abs(estimate) / se, df))
    return out | {"p": p, "ci": [estimate - half, estimate + half], "se": se, "df": df}


def contrast_power(sd: float, runs: int, weights: Sequence[float], delta: float, alpha: float = 0.05) -> float:
    """The power of the two-sided contrast test (`contrast`) to detect a true contrast `delta`, with `runs` runs
    per group of standard deviation `sd` (equal in every group), from the noncentral t distribution."""
    if runs < 2:
        return float("nan")
    w2 = float(np.sum(np.square(weights)))
    if sd <= 0:
        return 1.0
    se = sd * math.sqrt(w2 / runs)
    df = len(weights) * (runs - 1)
    crit = float(_stats.t.ppf(1 - alpha / 2, df))
    shift = abs(delta) / se
    upper = float(_stats.nct.sf(crit, df, shift))
    lower = float(_stats.nct.cdf(-crit, df, shift))  # the wrong tail: NaN in scipy far out, where it is ~0
    return min(1.0, upper + (0.0 if math.isnan(lower) else lower))


def runs_for_power(sd: float, weights: Sequence[float], delta: float, power: float = 0.8, alpha: float = 0.05,
                   most: int = 1000) -> int | None:  # fmt: skip
    """The fewest runs per group for which `contrast_power` reaches `power` (None: more than `most`)."""
    for runs in range(2, most + 1):
        if contrast_power(sd, runs, weights, delta, alpha) >= power:
            return runs
    return None


def two_proportions(k1: int, n1: int, k2: int, n2: int) -> dict:
    """Two-sided z-test of k1/n1 - k2/n2 with the pooled proportion (games as trials)."""
    p1, p2 = k1 / n1, k2 / n2
    pooled = (k1 + k2) / (n1 + n2)
    se = math.sqrt(pooled * (1 - pooled) * (1 / n1 + 1 / n2))
    p = 1.0 if se == 0 else float(2 * _stats.norm.sf(abs(p1 - p2) / se))
    return {"test": "two-proportion z over games", "difference": p1 - p2, "p": p, "n": [int(n1), int(n2)]}


def binomial_vs_half(k: int, n: int) -> dict:
    """Exact two-sided binomial test of a win rate against 50% (games as trials)."""
    p = float(_stats.binomtest(int(k), int(n), 0.5).pvalue) if n else None
    return {"test": "exact binomial vs 50% over games", "difference": k / n - 0.5 if n else float("nan"), "p": p,
            "n": [int(n)]}  # fmt: skip


def verdict(test: dict, alpha: float = 0.05) -> str:
    """'holds' (significant in the claimed direction), 'does not hold' (significant against it) or 'undecided'."""
    if test.get("p") is None or test["p"] >= alpha:
        return "undecided"
    return "holds" if test["difference"] > 0 else "does not hold"


def _mean_of_means(samples: Sequence[np.ndarray]) -> np.ndarray:
    """The mean over strata of each stratum's mean. Each array's last axis holds its runs, so one call reduces
    the data (one array of runs per stratum) or a whole batch of resamples (resamples x runs) alike."""
    return np.mean([s.mean(axis=-1) for s in samples], axis=0)


def stratified_bootstrap(
    strata: Sequence[Iterable[float]],
    statistic: Callable[[Sequence[np.ndarray]], float | np.ndarray] | None = None,
    n_resamples: int = 10_000,
    confidence: float = CONFIDENCE,
    seed: int = 0,
    batched: bool = False,
) -> dict:
    """Percentile bootstrap interval of an aggregate over strata, resampling seeds within each stratum.

    `strata[i]` holds one value per training seed for stratum i (a task, an
    opponent): seeds are the unit of replication, so each resample draws, for
    every stratum independently, as many seeds as it has, with replacement.
    `statistic(samples)` maps one list of per-stratum arrays to a number, or to
    a fixed-length vector whose every entry gets its own interval (default: the
    mean over strata of each stratum's mean). With `batched`, it is called once
    on the whole batch: each stratum's array is then float[n_resamples, runs]
    (the runs on the last axis, as the data are), and it returns one value (or
    vector) per resample. Stratum i's draws come from its own generator,
    `SeedSequence(seed, spawn_key=(i,))`, fixed before the statistic runs, so the
    interval is a function of the inputs and the seed alone: the same for a
    batched or a one-at-a-time statistic, and a stratum's resamples do not
    change when another stratum is added. Returns `estimate` (the statistic of
    the data), `ci` ([low, high]; each a list for a vector statistic) and
    `n_resamples`.
    """
    data = [np.asarray(list(s), dtype=np.float64) for s in strata]
    if not data or any(d.size == 0 for d in data):
        raise ValueError("every stratum needs at least one value")
    if int(n_resamples) < 1:
        raise ValueError(f"a bootstrap needs at least one resample, got n_resamples={n_resamples}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence}")
    n_resamples = int(n_resamples)
    picks = [
        np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(i,))).integers(
            0, d.size, size=(n_resamples, d.size)
        )
        for i, d in enumerate(data)
    ]
    if statistic is None:
        statistic, batched = _mean_of_means, True
    estimate = np.asarray(statistic(data), dtype=np.float64)
    if batched:
        dist = np.asarray(statistic([d[p] for d, p in zip(data, picks, strict=True)]), dtype=np.float64)
    else:
        dist = np.asarray([statistic([d[p[r]] for d, p in zip(data, picks, strict=True)]) for r in range(n_resamples)],
                          dtype=np.float64)  # fmt: skip
    if dist.shape != (n_resamples, *estimate.shape):
        raise ValueError(f"the statistic gave shape {dist.shape[1:]} on a resample but {estimate.shape} on the data "
                         f"({n_resamples} resamples{', batched' if batched else ''})")  # fmt: skip
    alpha = 1.0 - confidence
    low, high = np.quantile(dist, [alpha / 2, 1 - alpha / 2], axis=0)
    return {"estimate": estimate.tolist(), "ci": [low.tolist(), high.tolist()], "n_resamples": n_resamples}


# -- tournament summaries -------------------------------------------------------

SEAT_ASSIGNMENTS = ("02", "13")


def _team_a(df: pd.DataFrame, column: str) -> np.ndarray | None:
    """Team A's two seats' values of the per-seat `column` (`column_s`), float[games, 2] (NaN where a record
    lacks it); None when the records have no such column."""
    names = [f"{column}_{s}" for s in range(4)]
    if not set(names) <= set(df.columns):
        return None
    values = df[names].astype(np.float64).to_numpy()
    seats = np.where((df["seats_a"] == "13").to_numpy()[:, None], [1, 3], [0, 2])
    return np.take_along_axis(values, seats, axis=1)


def _complete(x: np.ndarray) -> np.ndarray:
    """The games (rows of x) recorded in full: records written before a column existed hold NaN there."""
    return ~np.isnan(x).any(axis=tuple(range(1, x.ndim)))


def _mean(x: np.ndarray | None) -> float | None:
    if x is None or not _complete(x).any():
        return None
    return float(x[_complete(x)].mean())


def _diagnostics(df: pd.DataFrame) -> dict:
    """How team A's agents played (passive, suicidal or fighting) and whether both lived to the end.

    Per agent-game: bombs laid, death, death in a blast of its own bomb; per game: opponents killed by A's
    bombs, both of A's agents alive at the end; and the fractions of the actions A's agents chose while alive,
    Stop..Bomb. Each figure is taken over the records that hold its columns (None if none does), so records
    written before a column existed still summarize.
    """
    death = _team_a(df, "death_step")
    dead = None if death is None else np.where(np.isnan(death), np.nan, death >= 0)
    kills = _team_a(df, "kills")
    out: dict = {
        "bombs_per_agent": _mean(_team_a(df, "bombs")),
        "deaths_per_agent": _mean(dead),
        "own_bomb_deaths": _mean(_team_a(df, "own_bomb_death")),
        "opponent_kills": None if kills is None else _mean(kills.sum(axis=1)),
        "action_hist": None,
        "both_alive": None,
    }
    acts = [_team_a(df, f"act{a}") for a in range(NUM_ACTIONS)]
    if all(a is not None for a in acts):
        counts = np.stack(acts, axis=-1)  # [games, 2, 6]
        total = counts[_complete(counts)].sum(axis=(0, 1))
        out["action_hist"] = (total / total.sum()).tolist() if total.sum() else None
    n = 0 if dead is None else int(_complete(dead).sum())
    if n:
        out["both_alive"] = int((dead[_complete(dead)] == 0).all(axis=1).sum())
    out["both_alive_rate"], out["both_alive_ci"] = proportion(out["both_alive"] or 0, n)
    return out


def _counts(df: pd.DataFrame) -> dict:
    n = len(df)
    wins = int((df["winner"] == "A").sum())
    losses = int((df["winner"] == "B").sum())
    ties = n - wins - losses
    out: dict = {"games": n, "wins": wins, "ties": ties, "losses": losses}
    for key, k in (("win", wins), ("tie", ties), ("loss", losses)):
        out[f"{key}_rate"], out[f"{key}_ci"] = proportion(k, n)
    out["mean_length"] = float(df["length"].mean()) if n else None
    out["errors"] = int(df["error"].notna().sum()) if "error" in df else 0
    out.update(_diagnostics(df))
    return out


def summarize(records: pd.DataFrame | Iterable[dict]) -> dict:
    """Team A's games, wins, ties, losses, rates with Wilson 95% intervals, mean length, errors and diagnostics.

    The unit is the game (fixed agents). The same figures follow per seat
    assignment under `by_seats` ("02": team A on seats 0 and 2; "13": on 1 and
    3), since the game is not symmetric between the two. Games lost through
    an agent error count as losses (or wins) and are also counted in `errors`.
    The diagnostics (`_diagnostics`) say how A's agents played: `bombs_per_agent`,
    `deaths_per_agent`, `own_bomb_deaths`, `opponent_kills`, `action_hist` and
    `both_alive` (games with both of A's agents alive at the end; with its rate
    and Wilson interval).
    """
    df = records if isinstance(records, pd.DataFrame) else pd.DataFrame(list(records))
    if df.empty:
        df = pd.DataFrame({"winner": [], "length": [], "seats_a": [], "error": []})
    out = _counts(df)
    out["by_seats"] = {k: _counts(df[df["seats_a"] == k]) for k in SEAT_ASSIGNMENTS}
    return out
