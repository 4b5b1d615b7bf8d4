"""Heuristic speed: game-steps/s of four heuristic seats and the engine, outside the harness, on one core.

The agent is called one seat at a time in seat order, as the harness calls agents that draw from the game's own
stream, on games that restart as they end (the agent's memory of an ended game is cleared). The figure is CPU
time, so it is per core whatever else runs on the machine. `mid_game` gives the other benchmarks the same games
some steps in, with bombs on the board.
"""

from __future__ import annotations

import time

import numpy as np

from baselines.heuristic import HeuristicAgent

from ..pommerman import BatchedPommerman

BATCHES = (64, 1024)


def play_heuristics(env: BatchedPommerman, agent: HeuristicAgent, steps: int) -> None:
    """`steps` steps of `env` (auto-reset) with `agent` in all four seats, one seat at a time in seat order."""
    B = env.num_games
    all_seats = np.tile(np.arange(4), (B, 1))
    acting = np.zeros((B, 4), dtype=np.bool_)
    actions = np.zeros((B, 4), dtype=np.int64)
    for _ in range(steps):
        obs = env.observations
        for s in range(4):
            acting[:] = False
            acting[:, s] = obs.alive[:, s] == 1
            actions[:, s] = agent.act(obs, all_seats, acting, env.streams)[:, s]
        done = env.step(actions).done
        if done.any():
            agent.reset(done)


def mid_game(num_games: int, steps: int, seed: int = 0) -> BatchedPommerman:
    """A batch of games `steps` steps in, heuristic against heuristic (games that ended are dealt again)."""
    env = BatchedPommerman(num_games, seed=seed, auto_reset=True)
    env.reset()
    play_heuristics(env, HeuristicAgent(num_games), steps)
    return env


def speed(num_games: int = 1024, seconds: float = 3.0) -> float:
    """Game-steps/s of num_games games played by four heuristic seats, engine included (CPU time, one core)."""
    env = BatchedPommerman(num_games, seed=0)
    env.reset()
    agent = HeuristicAgent(num_games)
    play_heuristics(env, agent, 1)  # compile / warm up
    steps = 0
    start = time.process_time()
    while time.process_time() - start < seconds:
        play_heuristics(env, agent, 1)
        steps += num_games
    return steps / (time.process_time() - start)


def run(quick: bool = False) -> dict:
    seconds = 0.5 if quick else 3.0
    return {"game_steps_per_s": {str(b): speed(b, seconds) for b in BATCHES}, "seconds": seconds}


def table(f: dict) -> str:
    lines = ["Heuristic speed: 4 heuristic seats + engine, no harness (CPU time, one core)"]
    lines += [f"  B={b:<6} {rate:>12,.0f} game-steps/s" for b, rate in f["game_steps_per_s"].items()]
    return "\n".join(lines)
