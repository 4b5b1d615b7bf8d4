"""The leaderboard's products: the win / tie / loss matrix of a round robin, a rating per team, and a heat map.

`write_leaderboard` turns the pairs' counts (`magnet.harness.leaderboard.LeaderboardResult.frame`: team A's wins,
ties and losses against team B, overall and per seat assignment) into results/<scale>/leaderboard.md, leaderboard.csv
(one row per team: rating, its standard error and interval, totals), leaderboard-pairs.csv (one row per ordered pair,
with Wilson 95% intervals and the counts on each seat assignment) and leaderboard.png (the heat map, teams ordered by
rating, coloured by score %). It plays no game.

The rating is the Davidson (1970) extension of Bradley-Terry to ties, fitted by maximum likelihood. Team i has
strength exp(r_i) and the games have one tie parameter nu; between i and j

    P(i wins) : P(tie) : P(j wins) = exp(r_i) : nu * exp((r_i + r_j) / 2) : exp(r_j),

so r_i - r_j is the log-odds of a win over a loss between them, and a tie counts half for each side, as a drawn
game does in a score. It is chosen over OpenSkill because every pair here plays a fixed number of games on fixed
seeds: the counts are the whole data, their order carries nothing, and a batch maximum-likelihood fit of them gives
the same ratings whatever order the games were played or recorded in, with standard errors from the observed
information (the inverse Hessian of the negative log-likelihood at the maximum), where an online rating would
depend on the order and give no standard error of this kind. Ties are a large share of Pommerman games between
cautious teams (800 steps without a death), so the model gives them their own probability rather than dropping
them (plain Bradley-Terry) and so losing what they say about two teams being close. The price: the model ties a
pair's share of ties to the two strengths, so a team that never ties (one whose games end in a few dozen steps) is
placed further below the others than its wins alone would place it.

Ratings are anchored on the always-stop team (`static` = 0), the bottom reference level
(docs/PROTOCOL.md#reference-levels), so a rating reads as strength above standing still, whoever else plays;
without `static` among the teams, the ratings have mean 0. Each standard error is that of the difference to the
anchor (the anchor's own is 0).
The maximum exists only when no group of teams won every game against all the others (the "got a win or a tie
against" graph is strongly connected) and the games hold both ties and decided games; otherwise `fit_ratings`
raises a RatingError naming the group, and the leaderboard is written with the matrix and without ratings.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy import optimize, sparse  # noqa: E402
from scipy.sparse import csgraph  # noqa: E402
from scipy.special import logsumexp  # noqa: E402
from scipy.stats import norm  # noqa: E402

from ..stats import CONFIDENCE, wilson  # noqa: E402
from ..suite import load_suite  # noqa: E402
from .figures import caption_title  # noqa: E402
from .kept import KEPT_AGENTS, kept_path  # noqa: E402

GAMES_PER_PAIR = {"smoke": 20, "cpu": 200, "paper": 1000}  # games per pair at each scale, half on each seating
ANCHOR = "static"  # the team whose rating is 0 when it plays (always stop)
SEATINGS = ("02", "13")
RATE = {"wins": "win", "ties": "tie", "losses": "loss"}  # a count's column -> its rate's prefix


# -- which teams ---------------------------------------------------------------------


def default_teams() -> tuple[list[str], list[str]]:
    """The default round robin: the levels suite's teams (the five fixed levels and their filtered forms, in the
    suite's order), then each kept learned agent whose checkpoint is on disk; and a line per kept agent left out."""
    teams = list(dict.fromkeys(m.team_a for m in load_suite("levels").tournaments))
    skipped = []
    for name, kept in KEPT_AGENTS.items():
        if kept_path(name).is_file():
            teams.append(name)
        else:
            skipped.append(f"`{name}` is left out: its checkpoint {kept.path} is missing (`{kept.make}` keeps it).")
    return teams, skipped


# -- the rating ----------------------------------------------------------------------


class RatingError(ValueError):
    """The counts have no maximum-likelihood rating (a group won every game, or no game was tied or decided)."""


@dataclass
class Ratings:
    """The fitted ratings: per team its rating and standard error (anchored), and the tie parameter nu."""

    teams: list[str]
    rating: np.ndarray
    se: np.ndarray
    nu: float  # the tie parameter (0: no game was tied, plain Bradley-Terry)
    anchor: str | None  # the team held at 0; None: mean 0
    log_likelihood: float

    def interval(self, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
        """The normal interval rating +- z * se (z = 1.96 at 95%)."""
        z = float(norm.ppf(0.5 + confidence / 2))
        return self.rating - z * self.se, self.rating + z * self.se

    def frame(self) -> pd.DataFrame:
        lo, hi = self.interval()
        return pd.DataFrame({"agent": self.teams, "rating": self.rating, "se": self.se, "rating_lo": lo,
                             "rating_hi": hi})  # fmt: skip


def _pair_arrays(counts: pd.DataFrame, teams: list[str]) -> tuple[np.ndarray, ...]:
    index = {t: k for k, t in enumerate(teams)}
    unknown = sorted(set(counts["team_a"]) - set(index) | set(counts["team_b"]) - set(index))
    if unknown:
        raise ValueError(f"counts name teams outside the teams given: {unknown}")
    i = counts["team_a"].map(index).to_numpy(int)
    j = counts["team_b"].map(index).to_numpy(int)
    w, t, l_ = (counts[c].to_numpy(float) for c in ("wins", "ties", "losses"))
    if (np.concatenate([w, t, l_]) < 0).any():
        raise ValueError("counts must be >= 0")
    if (i == j).any():
        raise ValueError("a team cannot play itself in the rating's counts")
    return i, j, w, t, l_


def _check_estimable(teams: list[str], i, j, w, t, l_) -> None:
    """A RatingError unless every team got a win or a tie, directly or through others, against every other team,
    and the games hold both ties and decided games."""
    n = len(teams)
    got = np.zeros((n, n), dtype=bool)  # got[x, y]: x won or tied at least one game against y
    np.logical_or.at(got, (i, j), (w + t) > 0)
    np.logical_or.at(got, (j, i), (l_ + t) > 0)
    count, label = csgraph.connected_components(sparse.csr_matrix(got), directed=True, connection="strong")
    if count > 1:
        groups = [[teams[k] for k in range(n) if label[k] == c] for c in range(count)]
        above = [g for g in groups if not any(got[teams.index(y), teams.index(x)] for x in g for y in teams
                                              if y not in g)]  # fmt: skip
        group = above[0] if above else groups[0]
        raise RatingError(f"no maximum-likelihood rating: {', '.join(group)} won every game against the other "
                          "teams (directly or through each other), so their rating is unbounded")  # fmt: skip
    if t.sum() > 0 and (w + l_).sum() == 0:
        raise RatingError("no maximum-likelihood rating: every game was tied")
    if (w + t + l_).sum() == 0:
        raise RatingError("no maximum-likelihood rating: no game was played")


def _negative_log_likelihood(x: np.ndarray, n: int, ties: bool, i, j, w, t, l_):
    """The Davidson model's negative log-likelihood, its gradient and Hessian in (r_1..r_{n-1}, log nu), r_0 = 0."""
    r = np.concatenate([[0.0], x[: n - 1]])
    lam = x[n - 1] if ties else -np.inf
    games = w + t + l_
    z = np.stack([r[i], r[j], lam + (r[i] + r[j]) / 2], axis=1)
    log_d = logsumexp(z, axis=1)
    p = np.exp(z - log_d[:, None])
    pa, pb, pc = p[:, 0], p[:, 1], p[:, 2]
    tie_term = t * z[:, 2] if ties else 0.0
    value = float(np.sum(games * log_d - w * z[:, 0] - l_ * z[:, 1] - tie_term))
    size = n + 1  # r_0..r_{n-1}, log nu
    grad = np.zeros(size)
    g = np.stack([pa + pc / 2, pb + pc / 2, pc], axis=1)  # d log D / d (r_i, r_j, log nu)
    np.add.at(grad, i, games * g[:, 0] - w - t / 2)
    np.add.at(grad, j, games * g[:, 1] - l_ - t / 2)
    grad[n] = float(np.sum(games * g[:, 2] - t))
    second = np.empty((len(i), 3, 3))  # d2 D / D
    second[:, 0, 0], second[:, 1, 1], second[:, 2, 2] = pa + pc / 4, pb + pc / 4, pc
    second[:, 0, 1] = second[:, 1, 0] = pc / 4
    second[:, 0, 2] = second[:, 2, 0] = second[:, 1, 2] = second[:, 2, 1] = pc / 2
    block = games[:, None, None] * (second - g[:, :, None] * g[:, None, :])
    hess = np.zeros((size, size))
    where = np.stack([i, j, np.full_like(i, n)], axis=1)
    for a in range(3):
        for b in range(3):
            np.add.at(hess, (where[:, a], where[:, b]), block[:, a, b])
    free = list(range(1, n)) + ([n] if ties else [])
    return value, grad[free], hess[np.ix_(free, free)]


def fit_ratings(counts: pd.DataFrame, teams: list[str] | None = None, anchor: str | None = ANCHOR) -> Ratings:
    """Davidson-Bradley-Terry ratings by maximum likelihood from per-pair counts (`team_a`, `team_b`, `wins`, `ties`,
    `losses`, for team A), with standard errors from the observed information, anchored on `anchor` (0) when it is
    among the teams, else mean 0. A pair may appear in several rows; its counts add up."""
    teams = list(teams) if teams is not None else list(dict.fromkeys([*counts["team_a"], *counts["team_b"]]))
    if len(teams) < 2:
        raise ValueError(f"a rating needs at least two teams, got {teams}")
    n = len(teams)
    i, j, w, t, l_ = _pair_arrays(counts, teams)
    _check_estimable(teams, i, j, w, t, l_)
    ties = bool(t.sum() > 0)
    start = np.zeros(n - 1 + int(ties))
    fit = optimize.minimize(lambda x: _negative_log_likelihood(x, n, ties, i, j, w, t, l_)[:2], start, jac=True,
                            hess=lambda x: _negative_log_likelihood(x, n, ties, i, j, w, t, l_)[2],
                            method="trust-exact", options={"gtol": 1e-10, "maxiter": 500})  # fmt: skip
    value, grad, hess = _negative_log_likelihood(fit.x, n, ties, i, j, w, t, l_)
    if not np.all(np.abs(grad) < 1e-5 * max(1.0, float((w + t + l_).sum()))):
        raise RatingError(f"the rating fit did not converge ({fit.message}; gradient {np.abs(grad).max():.3g})")
    covariance = np.zeros((n, n))
    covariance[1:, 1:] = np.linalg.inv(hess)[: n - 1, : n - 1]
    rating = np.concatenate([[0.0], fit.x[: n - 1]])
    held = anchor if anchor in teams else None
    shift = np.eye(n) - (np.outer(np.ones(n), np.eye(n)[teams.index(held)]) if held else np.full((n, n), 1 / n))
    rating, covariance = shift @ rating, shift @ covariance @ shift.T
    se = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    nu = float(np.exp(fit.x[n - 1])) if ties else 0.0
    return Ratings(teams, rating, se, nu, held, -value)


# -- the tables ----------------------------------------------------------------------


def ordered_pairs(counts: pd.DataFrame) -> pd.DataFrame:
    """One row per ordered pair (agent, opponent): the agent's games, wins, ties, losses with Wilson 95% intervals,
    and its wins / ties / losses on each of its seat assignments (`*_02`: the agent on seats 0 and 2)."""
    rows = []
    for r in counts.to_dict("records"):
        for agent, opponent, win, loss, flip in ((r["team_a"], r["team_b"], "wins", "losses", False),
                                                 (r["team_b"], r["team_a"], "losses", "wins", True)):  # fmt: skip
            row = {"agent": agent, "opponent": opponent, "games": r["games"], "wins": r[win], "ties": r["ties"],
                   "losses": r[loss]}  # fmt: skip
            for key, prefix in RATE.items():
                lo, hi = wilson(row[key], row["games"]) if row["games"] else (np.nan, np.nan)
                row |= {f"{prefix}_rate": row[key] / row["games"] if row["games"] else np.nan, f"{key}_lo": lo,
                        f"{key}_hi": hi}  # fmt: skip
            for own in SEATINGS:  # team A's seats are the agent's when it is team A, the other pair's when it is B
                seats_a = own if not flip else SEATINGS[1 - SEATINGS.index(own)]
                row |= {f"games_{own}": r[f"games_{seats_a}"], f"wins_{own}": r[f"{win}_{seats_a}"],
                        f"ties_{own}": r[f"ties_{seats_a}"], f"losses_{own}": r[f"{loss}_{seats_a}"]}  # fmt: skip
            rows.append(row)
    return pd.DataFrame(rows)


def standings(counts: pd.DataFrame, teams: list[str], ratings: Ratings | None) -> pd.DataFrame:
    """One row per team, best first: rating and interval (when estimable), games, wins, ties, losses and score %
    ((wins + ties / 2) / games); without ratings, ordered by score."""
    pairs = ordered_pairs(counts)
    totals = pairs.groupby("agent")[["games", "wins", "ties", "losses"]].sum().reindex(teams).fillna(0).astype(int)
    frame = totals.rename_axis("agent").reset_index()
    frame["score"] = 100 * (frame["wins"] + frame["ties"] / 2) / frame["games"].where(frame["games"] > 0)
    if ratings is not None:
        frame = frame.merge(ratings.frame(), on="agent")
        frame = frame.sort_values(["rating", "agent"], ascending=[False, True], kind="stable")
    else:
        frame = frame.sort_values(["score", "agent"], ascending=[False, True], kind="stable")
    frame.insert(0, "rank", range(1, len(frame) + 1))
    return frame.reset_index(drop=True)


def _cell(pairs: pd.DataFrame, agent: str, opponent: str, key: str) -> str:
    if agent == opponent:
        return "·"
    row = pairs[(pairs["agent"] == agent) & (pairs["opponent"] == opponent)]
    if row.empty or not row["games"].iloc[0]:
        return "-"
    r = row.iloc[0]
    if key == "counts":
        return f"{r['wins']}–{r['ties']}–{r['losses']}"
    rate, lo, hi = r[f"{RATE[key]}_rate"], r[f"{key}_lo"], r[f"{key}_hi"]
    return f"{100 * rate:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def _matrix(pairs: pd.DataFrame, order: list[str], key: str) -> list[str]:
    lines = ["| agent \\ opponent | " + " | ".join(f"`{t}`" for t in order) + " |", "|---" * (len(order) + 1) + "|"]
    for agent in order:
        lines.append(f"| `{agent}` | " + " | ".join(_cell(pairs, agent, o, key) for o in order) + " |")
    return lines


def _heat_map(pairs: pd.DataFrame, order: list[str], labels: list[str], caption: str, path: Path) -> None:
    """Score % (wins + ties / 2) of each row team against each column team, each cell written as its win % / tie %,
    teams ordered by rating (best at the top and left): a pair of passive teams that tie every game reads as even,
    not as two losses."""
    n = len(order)
    score, win, tie = (np.full((n, n), np.nan) for _ in range(3))
    lookup = pairs.set_index(["agent", "opponent"])
    for a, agent in enumerate(order):
        for b, opponent in enumerate(order):
            if (agent, opponent) in lookup.index and lookup.loc[(agent, opponent), "games"]:
                row = lookup.loc[(agent, opponent)]
                win[a, b], tie[a, b] = 100 * row["win_rate"], 100 * row["tie_rate"]
                score[a, b] = win[a, b] + tie[a, b] / 2
    size = max(5.0, 0.62 * n + 2.5)
    fig, ax = plt.subplots(figsize=(size + 1.2, size))
    image = ax.imshow(np.ma.masked_invalid(score), cmap="RdYlGn", vmin=0, vmax=100)
    for a in range(n):
        for b in range(n):
            if not np.isnan(score[a, b]):
                ax.text(b, a, f"{win[a, b]:.0f}/{tie[a, b]:.0f}", ha="center", va="center", fontsize=6.5)
    ax.set_xticks(range(n), order, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(n), labels, fontsize=8)
    ax.set_xlabel("opponent")
    ax.set_ylabel("agent (rating)")
    fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04, label="score % of the row against the column (wins + ties/2)")
    caption_title(fig, caption + " Cells: the row's win % / tie %; colour: its score %.")
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def write_leaderboard(
    counts: pd.DataFrame, teams: list[str], out: Path, scale: str, games: int, seed: int, notes: list[str] = ()
) -> list[Path]:
    """leaderboard.md, leaderboard.csv, leaderboard-pairs.csv and leaderboard.png under `out` from the pairs'
    counts (`LeaderboardResult.frame`) of `teams`, `games` games per pair from root seed `seed`; `notes` are
    written under the caption (teams left out)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pairs = ordered_pairs(counts)
    try:
        ratings, why = fit_ratings(counts[counts["games"] > 0], teams), None
    except RatingError as e:
        ratings, why = None, str(e)
    table = standings(counts, teams, ratings)
    order = list(table["agent"])
    short = int((counts["games"] < games).sum())
    caption = (
        f"Leaderboard at scale `{scale}`: a round robin of {len(teams)} teams, {games:,} games per pair "
        f"({games // 2:,} with each team on seats 0 and 2, {games // 2:,} on seats 1 and 3), every pair on the same "
        f"boards (game i seeded by SeedSequence({seed}, spawn_key=(tournament, 0, i)))."
    )
    notes = list(notes)
    errors = int(counts["errors"].sum()) if "errors" in counts else 0
    if errors:
        notes.append(f"{errors:,} games ended by an agent error, each counted as a loss of the team that failed "
                     "(the `error` column of the pairs' records).")  # fmt: skip
    if short:
        notes.append(f"Not complete: {short} of {len(counts)} pairs have fewer than {games:,} games; the same command "
                     "plays the rest.")  # fmt: skip
    lines = [caption, "", *(f"- {note}" for note in notes), *([""] if notes else []), "## Ratings", ""]
    if ratings is not None:
        anchor = f"`{ratings.anchor}` = 0" if ratings.anchor else "mean 0"
        lines += [
            "Davidson-Bradley-Terry ratings with ties, fitted by maximum likelihood: between teams i and j, P(i wins) "
            ": P(tie) : P(j wins) = exp(r_i) : ν·exp((r_i + r_j)/2) : exp(r_j), so a difference of ratings is the "
            "log-odds of a win over a loss. Standard errors from the observed information, anchored on "
            f"{anchor}; the interval is rating ± 1.96 SE. Fitted tie parameter ν = {ratings.nu:.3f}. Score % counts "
            "a tie as half a win. The model and why it was chosen: [docs/leaderboard.md](../../docs/leaderboard.md).",
            "",
            "| rank | agent | rating | SE | 95% CI | games | wins | ties | losses | score % |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in table.to_dict("records"):
            lines.append(f"| {r['rank']} | `{r['agent']}` | {r['rating']:.2f} | {r['se']:.2f} | "
                         f"[{r['rating_lo']:.2f}, {r['rating_hi']:.2f}] | {r['games']:,} | {r['wins']:,} | "
                         f"{r['ties']:,} | {r['losses']:,} | {r['score']:.1f} |")  # fmt: skip
    else:
        lines += [f"No rating: {why}. Teams are ordered by score % (a tie counts as half a win).", "",
                  "| rank | agent | games | wins | ties | losses | score % |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in table.to_dict("records"):
            lines.append(f"| {r['rank']} | `{r['agent']}` | {r['games']:,} | {r['wins']:,} | {r['ties']:,} | "
                         f"{r['losses']:,} | {r['score']:.1f} |")  # fmt: skip
    lines += ["", "## Wins, ties and losses", "",
              "The row team's wins–ties–losses against the column team (so the column team's are read the other way "
              "round, across the diagonal).", "", *_matrix(pairs, order, "counts"), "",
              "Win % of the row team against the column team, with its Wilson 95% interval over games; the row's loss "
              "% is the column's win % (across the diagonal).", "", *_matrix(pairs, order, "wins"), "",
              "Tie % with its Wilson 95% interval (the same both ways).", "", *_matrix(pairs, order, "ties"), "",
              "Per pair and per seat assignment: [leaderboard-pairs.csv](leaderboard-pairs.csv); per team: "
              "[leaderboard.csv](leaderboard.csv); heat map of score % with win % / tie % in each cell: "
              "[leaderboard.png](leaderboard.png)."]  # fmt: skip
    md, csv, pairs_csv, png = (out / name for name in ("leaderboard.md", "leaderboard.csv", "leaderboard-pairs.csv",
                                                       "leaderboard.png"))  # fmt: skip
    md.write_text("\n".join(lines) + "\n")
    csv.write_text(table.to_csv(index=False))
    pairs.to_csv(pairs_csv, index=False)
    if ratings is not None:
        labels = [f"{t} ({r:.2f})" for t, r in zip(table["agent"], table["rating"], strict=True)]
    else:
        labels = list(order)
    _heat_map(pairs, order, labels, caption, png)
    return [md, csv, pairs_csv, png]
