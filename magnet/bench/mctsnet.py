"""MCTSNet speed: decisions per second for one searcher and for a batch of 64 games, and where the time goes.

Each decision is a search of M simulations (docs/PROTOCOL.md#mctsnet-search) from mid-game
states (four heuristic agents played 30 steps). The split comes from the
search's own clocks: engine (state copies, stream seeding, the engine step,
node inputs), heuristic (the teammate and opponent models, three per
simulated step), network (embedding, simulation policy, backups, readout)
and the rest (descent, draws, bookkeeping). "Simulated step" figures are
per expansion, engine and heuristic models together: the cost of cloning a
state and stepping it, which must stay well under the network time. Torch
runs on one thread and numba on one core, and every figure counts the
thread's CPU time (not wall time), so it is for one core and holds on a
machine shared with other work. The training figure is the tree
recomputation with gradients (docs/PROTOCOL.md#mctsnet-training).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from baselines.mctsnet import MCTSNetLearner, Search, search_draws

from ..pommerman import BatchedPommerman
from .heuristic import mid_game

TARGETS = {"simulated_step_us": 20.0}
MID_GAME_STEPS = 30  # the searches start from games this many heuristic steps in


def learner_searchers(env: BatchedPommerman) -> tuple[np.ndarray, np.ndarray]:
    """Every living (game, seat) of team {0, 2}: the trees of one learners' call."""
    games = np.repeat(np.arange(env.num_games), 2)
    seats = np.tile(np.array([0, 2]), env.num_games)
    alive = env.agents[games, seats, 2] == 1
    return games[alive], seats[alive]


def decision_rate(simulations: int, num_games: int, seconds: float) -> dict:
    """Decisions/s of searches over all living learner seats of num_games games, and the time split."""
    learner = MCTSNetLearner(seed=0, simulations=simulations)
    env = mid_game(num_games, MID_GAME_STEPS)
    games, seats = learner_searchers(env)
    if num_games == 1:
        games, seats = games[:1], seats[:1]
    search = Search(learner.net, simulations, learner.device)
    keys = np.column_stack([np.ones(len(games), np.int64), games, np.zeros(len(games), np.int64), seats])
    prev = np.full(len(games), -1)
    draws = search_draws(0, keys, simulations)[:2]
    search.run(env, games, seats, prev, draws)  # sizes the node batch, loads the kernels
    search.clock = time.thread_time
    for k in search.timing:
        search.timing[k] = 0
    calls, start = 0, time.thread_time()
    while calls < 2 or time.thread_time() - start < seconds:
        keys[:, 2] = calls + 1  # fresh draws each call
        search.run(env, games, seats, prev, search_draws(0, keys, simulations)[:2])
        calls += 1
    cpu = time.thread_time() - start
    t = search.timing
    decisions = calls * len(games)
    other = t["search"] - t["engine"] - t["heuristic"] - t["network"]
    per = 1e3 / decisions  # ms per decision
    return {
        "trees_per_call": int(len(games)),
        "decisions_per_s": decisions / cpu,
        "ms_per_decision": {
            "engine": t["engine"] * per,
            "heuristic": t["heuristic"] * per,
            "network": t["network"] * per,
            "other": other * per,
        },
        "simulated_steps_per_decision": t["expansions"] / decisions,
        "simulated_step_us": 1e6 * (t["engine"] + t["heuristic"]) / max(t["expansions"], 1),
    }


def training_rate(simulations: int, trees: int, seconds: float) -> float:
    """Stored decisions per second through the recomputation with gradients (forward, backward, no step)."""
    learner = MCTSNetLearner(seed=0, simulations=simulations)
    env = mid_game(max(trees // 2, 1), MID_GAME_STEPS)
    games, seats = learner_searchers(env)
    keys = np.column_stack([np.ones(len(games), np.int64), games, np.zeros(len(games), np.int64), seats])
    search = Search(learner.net, simulations, learner.device)
    res = search.run(env, games, seats, np.full(len(games), -1), search_draws(0, keys, simulations)[:2])
    executed = np.zeros(len(games), np.int64)
    G = np.ones(len(games))
    learner.net.train()
    calls, start = 0, time.thread_time()
    while calls < 1 or time.thread_time() - start < seconds:
        loss, _ = learner.losses(res.tree, executed, G)
        loss.backward()
        calls += 1
    learner.net.eval()
    return calls * len(games) / (time.thread_time() - start)


def run(quick: bool = False) -> dict:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        seconds = 0.5 if quick else 3.0
        decisions = {
            f"M={m}": {str(b): decision_rate(m, b, seconds) for b in (1, 64)} for m in ((4,) if quick else (4, 10))
        }
        train = {f"M={m}": training_rate(m, 128, seconds) for m in ((4,) if quick else (4, 10))}
    finally:
        torch.set_num_threads(threads)
    return {"torch_threads": 1, "decisions": decisions, "training_decisions_per_s_b128": train, "targets": TARGETS}


def table(f: dict) -> str:
    lines = [
        "MCTSNet search, one core (torch 1 thread, thread CPU time): decisions/s and ms per decision",
        f"{'':<30}{'dec/s':>9}{'engine':>9}{'heur.':>9}{'network':>9}{'other':>9}{'sim. step us':>14}",
    ]
    for m, rows in f["decisions"].items():
        for b, r in rows.items():
            who = "one searcher" if b == "1" else f"64 games ({r['trees_per_call']} trees)"
            ms = r["ms_per_decision"]
            lines.append(
                f"{m + ', ' + who:<30}{r['decisions_per_s']:>9.1f}{ms['engine']:>9.2f}{ms['heuristic']:>9.2f}"
                f"{ms['network']:>9.2f}{ms['other']:>9.2f}{r['simulated_step_us']:>14.1f}"
            )
    for m, rate in f["training_decisions_per_s_b128"].items():
        lines.append(f"training recomputation, {m}: {rate:.1f} decisions/s (forward + backward, 128 trees)")
    lines.append(
        f"target: simulated step (clone + step + 3 heuristic models) under {TARGETS['simulated_step_us']:.0f} us"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    print(table(run(quick="--quick" in sys.argv[1:])))
