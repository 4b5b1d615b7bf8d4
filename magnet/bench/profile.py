"""Where the learners' updates spend their time, and how near this core's arithmetic ceiling their kernels run.

Each learner's update is run a few times under `torch.profiler` (one thread, so the figures are for one core)
on a replay filled by the training harness's own loop against the heuristic team, at the cpu profile: MAGnet's
graph update (stage 1) and its DDPG step (stage 2) for `magnet` and `magnet-sa-gs-mg`, a DQN gradient step
(batch 32), a MADDPG update (minibatch 1024, both learners) and MCTSNet's tree recomputation with gradients
(M = 4, 32 trees). The ops' own CPU time is grouped by kind; "outside torch" is the rest of the wall time
(sampling, encoding in numpy, Python). The profiler counts the floating-point work of matrix products and of
forward convolutions, so each of those kinds gets its achieved GFLOP/s, printed beside this core's ceiling: a
1024 x 1024 float32 matrix product on one thread. A kind that runs near the ceiling has nothing left to win
without doing less arithmetic (docs/PROTOCOL.md#update-cost).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

from ..agents import make
from ..harness.seeding import training_seeds
from ..pommerman import BatchedPommerman
from .heuristic import mid_game
from .training import learner_round, one_thread, play_rounds

# Op kinds, by the first pattern of an op's name that matches (the order matters: backward before forward).
KINDS = (
    ("convolution backward", ("convolution_backward",)),
    ("convolution", ("convolution",)),
    ("matrix products", ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::_addmm_activation")),
    ("pooling", ("max_pool",)),
    ("optimizer", ("adam", "optimizer")),
    ("copies and indexing", ("copy_", "fill_", "zero_", "index", "cat", "stack", "gather", "scatter", "clone")),
)
OTHER, OUTSIDE = "other torch ops", "outside torch"
FLOP_KINDS = {"matrix products": ("aten::mm", "aten::addmm", "aten::bmm"), "convolution": ("aten::conv2d",)}


def kind_of(op: str) -> str:
    low = op.lower()
    for kind, patterns in KINDS:
        if any(p in low for p in patterns):
            return kind
    return OTHER


def ceiling_gflops(size: int = 1024, repeats: int = 10) -> float:
    """This core's float32 matrix-product rate (one thread): the best of `repeats` products of size x size."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def profiled(update: Callable[[], object], calls: int) -> dict:
    """ms per call of `update` (after one untimed call) and its split by op kind, with achieved GFLOP/s."""
    update()
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        start = time.perf_counter()
        for _ in range(calls):
            update()
        wall = time.perf_counter() - start
    ms: dict[str, float] = {kind: 0.0 for kind, _ in KINDS} | {OTHER: 0.0}
    flops = {k: 0.0 for k in FLOP_KINDS}
    for e in prof.key_averages():
        ms[kind_of(e.key)] += e.self_cpu_time_total / 1e3
        for k, names in FLOP_KINDS.items():
            if e.key in names:
                flops[k] += e.flops
    ms[OUTSIDE] = max(0.0, 1e3 * wall - sum(ms.values()))
    per_call = {k: v / calls for k, v in ms.items()}
    rate = {k: flops[k] / (ms[k] / 1e3) / 1e9 if ms[k] > 0 else None for k in FLOP_KINDS}
    return {"ms": 1e3 * wall / calls, "ms_by_kind": per_call, "gflops": rate, "calls": calls}


def _magnet_updates(name: str, stage: int, steps: int = 8, batch: int = 64) -> dict[str, Callable[[], object]]:
    """A MAGnet learner after `steps` team steps of `batch` games in `stage`: its graph and DDPG updates."""
    learner, rnd = learner_round(name, batch, stage)
    rnd.play(0, batch, training_seeds(0, range(batch)), batch_steps=steps)
    updates = {"graph update": lambda: learner._graph_update(learner._graph_candidates())}
    if stage == 2:
        updates["DDPG step"] = lambda: learner._ddpg_update(learner._transition_candidates())
    return updates


def _dqn_step() -> Callable[[], object]:
    learner = make("dqn", profile="cpu", seed=0)
    play_rounds(learner, make("heuristic"), BatchedPommerman(16, auto_reset=False), 0, 1)
    return learner.gradient_step


def _maddpg_update() -> Callable[[], object]:
    learner = make("maddpg", profile="cpu", seed=0)
    play_rounds(learner, make("heuristic"), BatchedPommerman(16, auto_reset=False), 0, 1)
    ready = learner.replay.data["ready"][: len(learner.replay)]
    return lambda: learner._update_once(ready)


def _mctsnet_recomputation(trees: int = 32, simulations: int = 4) -> Callable[[], object]:
    from baselines.mctsnet import MCTSNetLearner, Search, search_draws

    from .mctsnet import MID_GAME_STEPS, learner_searchers

    learner = MCTSNetLearner(seed=0, simulations=simulations)
    env = mid_game(trees // 2, MID_GAME_STEPS)
    games, seats = learner_searchers(env)
    keys = np.column_stack([np.ones(len(games), np.int64), games, np.zeros(len(games), np.int64), seats])
    search = Search(learner.net, simulations, learner.device)
    res = search.run(env, games, seats, np.full(len(games), -1), search_draws(0, keys, simulations)[:2])
    executed, returns = np.zeros(len(games), np.int64), np.ones(len(games))

    def step() -> None:
        learner.net.train()
        loss, _ = learner.losses(res.tree, executed, returns)
        learner.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        learner.optimizer.step()
        learner.net.eval()

    return step


def run(quick: bool = False) -> dict:
    calls = 1 if quick else 4
    rows = []
    with one_thread():
        torch.manual_seed(0)
        ceiling = ceiling_gflops(repeats=3 if quick else 10)
        for name in ("magnet", "magnet-sa-gs-mg"):
            for stage in (1, 2):
                for what, fn in _magnet_updates(name, stage).items():
                    rows.append({"learner": f"{name}, stage {stage}", "update": what, **profiled(fn, calls)})
        cases = [("dqn", _dqn_step, "gradient step, batch 32"), ("maddpg", _maddpg_update, "update, 1024 x 2"),
                 ("mctsnet", _mctsnet_recomputation, "recomputation + step, 32 trees, M = 4")]  # fmt: skip
        for learner, build, what in cases:
            rows.append({"learner": learner, "update": what, **profiled(build(), calls)})
    return {"ceiling_gflops": ceiling, "torch_threads": 1, "rows": rows, "load_average": list(os.getloadavg())}


def table(f: dict) -> str:
    kinds = [k for k, _ in KINDS] + [OTHER, OUTSIDE]
    short = {"convolution backward": "conv bwd", "convolution": "conv", "matrix products": "matmul",
             "copies and indexing": "copy/index", "other torch ops": "other", "outside torch": "outside"}  # fmt: skip
    head = f"{'learner, update':<44}{'ms':>8}" + "".join(f"{short.get(k, k)[:10]:>11}" for k in kinds)
    head += f"{'matmul GF/s':>13}{'conv GF/s':>11}"
    lines = ["Learners' updates, one core: ms per update and % of it by op kind", head, "-" * len(head)]
    for r in f["rows"]:
        pct = {k: 100 * r["ms_by_kind"][k] / r["ms"] for k in kinds}
        g = r["gflops"]
        rate = [f"{g[k]:.0f}" if g[k] else "-" for k in ("matrix products", "convolution")]
        lines.append(f"{r['learner'] + ': ' + r['update']:<44}{r['ms']:>8.1f}" + "".join(f"{pct[k]:>10.0f}%"
                     for k in kinds) + f"{rate[0]:>13}{rate[1]:>11}")  # fmt: skip
    lines.append(f"(this core's ceiling: {f['ceiling_gflops']:.0f} GFLOP/s, a 1024 x 1024 float32 matrix product; "
                 "conv GF/s is the forward convolutions'; load average "
                 f"{', '.join(f'{x:.1f}' for x in f['load_average'])})")  # fmt: skip
    return "\n".join(lines)
