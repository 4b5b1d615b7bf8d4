"""Engine speed: batched game-steps/s, the PettingZoo env, observations, memory.

Numba runs the kernels on one thread, so every figure is for one core.
Actions are uniformly random, drawn before the clock starts.
"""

from __future__ import annotations

import numpy as np

from ..pommerman import BatchedPommerman, parallel_env
from . import rate, reference_measured_on, reference_note

# The reference implementations, measured side by side on REFERENCE_MACHINE (random actions).
REFERENCE = {
    "reference forward model (Python)": 4_713,
    "reference env.step with 4 observations (Python)": 865,
    "pomcpp (C++, per thread)": 1_160_000,
}
TARGETS = {"engine_b1024": 500_000, "pettingzoo": 20_000, "memory_b1024_mb": 10.0}


def _random_actions(num_games: int, steps: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 6, size=(steps, num_games, 4), dtype=np.int64)


def engine_rate(num_games: int, seconds: float) -> dict:
    env = BatchedPommerman(num_games, seed=0)
    env.reset()
    actions = _random_actions(num_games, 256, seed=1)
    state = {"t": 0, "ended": 0, "steps": 0}

    def chunk() -> int:
        for _ in range(16):
            result = env.step(actions[state["t"] % 256])
            state["t"] += 1
            state["ended"] += int(result.done.sum())
        return 16 * num_games

    env.step(actions[0])  # compile / warm up
    steps_per_s = rate(chunk, seconds)
    return {"game_steps_per_s": steps_per_s, "mean_game_length": state["t"] * num_games / max(state["ended"], 1)}


def observe_rate(num_games: int, seconds: float) -> float:
    env = BatchedPommerman(num_games, seed=0)
    env.reset()
    actions = _random_actions(num_games, 32, seed=2)
    for a in actions:  # a mid-game position with bombs and flames
        env.step(a)

    def chunk() -> int:
        for _ in range(16):
            env.observe()
        return 16 * num_games

    return rate(chunk, seconds)


def pettingzoo_rate(seconds: float) -> float:
    env = parallel_env()
    env.reset(seed=0)
    rng = np.random.default_rng(3)
    table = rng.integers(0, 6, size=(4096, 4))
    state = {"t": 0}

    def chunk() -> int:
        for _ in range(256):
            if not env.agents:
                env.reset()
            row = table[state["t"] % 4096]
            state["t"] += 1
            env.step({agent: int(row[i]) for i, agent in enumerate(env.agents)})
        return 256

    return rate(chunk, seconds)


def state_megabytes(num_games: int) -> float:
    env = BatchedPommerman(num_games, seed=0)
    arrays = (
        env.board, env.items, env.flames, env.num_flames, env.agents, env.bombs, env.num_bombs,
        env.step_count, env.finished, env.mt, env.mt_pos,
    )  # fmt: skip
    return sum(a.nbytes for a in arrays) / 1e6


def run(quick: bool = False) -> dict:
    seconds = 0.3 if quick else 2.0
    engine = {str(b): engine_rate(b, seconds) for b in (1, 64, 1024)}
    return {
        "engine": engine,
        "observe_games_per_s_b1024": observe_rate(1024, seconds),
        "pettingzoo_steps_per_s": pettingzoo_rate(seconds),
        "state_mb_b1024": state_megabytes(1024),
        "reference_steps_per_s": REFERENCE,
        "reference_measured_on": reference_measured_on(),
        "targets": TARGETS,
    }


def table(f: dict) -> str:
    rows = [(f"engine, B={b} (game-steps/s, obs incl.)", e["game_steps_per_s"]) for b, e in f["engine"].items()]
    rows += [
        ("observations, B=1024 (games/s, 4 agents each)", f["observe_games_per_s_b1024"]),
        ("PettingZoo parallel_env (steps/s, dict obs)", f["pettingzoo_steps_per_s"]),
    ]
    rows += [(name, value) for name, value in f["reference_steps_per_s"].items()]
    width = max(len(r[0]) for r in rows)
    lines = ["Engine speed, one core (uniformly random actions)", "-" * (width + 14)]
    lines += [f"{name:<{width}}  {value:>12,.0f}" for name, value in rows]
    lines.append(f"{'state of 1024 games (MB)':<{width}}  {f['state_mb_b1024']:>12.2f}")
    mean_len = f["engine"]["1024"]["mean_game_length"]
    lines.append(f"(random-action games last {mean_len:.1f} steps on average, so board dealing is part of the figure)")
    lines.append(reference_note())
    return "\n".join(lines)
