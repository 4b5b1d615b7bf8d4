"""MAGnet training speed: team steps/s of stage 1 and stage 2 for `magnet` and `magnet-sa-gs-mg` at batch 64.

The loop is the training harness's (one `act` for both learner seats of every
game, the heuristic agents seat by seat on the games' streams, the engine,
`observe`, `update`), run for a fixed number of steps from the start of 64
games, with the cpu profile's update rates (one graph update per 4 team
steps; in stage 2 also one DDPG step per 4 team steps, warm-up skipped so the
updates are measured). Time is split between the engine, the heuristic
agents, the learner's encoding (frames, E_M planes, vertex inputs, events and
storage), its graph network and actor forward passes while acting, and its
graph and DDPG updates. docs/PROTOCOL.md#cost-estimates estimates, per team step on this
machine kind: stage 1 acting 1-2 ms and learning 27 ms (MLP graph) to 41 ms
(self-attention); stage 2 `magnet` 3 ms + 43 ms, `magnet-sa-gs-mg` 8 ms + 88 ms.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np
import torch

from ..agents import TrainStep, make
from ..harness.play import scatter_actions, seat_acting
from ..model import agent as magnet_agent
from ..pommerman import BatchedPommerman

SPEC_MS_PER_TEAM_STEP = {  # docs/PROTOCOL.md#cost-estimates: (acting, learning)
    ("magnet", 1): (1.5, 27.0),
    ("magnet-sa-gs-mg", 1): (1.5, 41.0),
    ("magnet", 2): (3.0, 43.0),
    ("magnet-sa-gs-mg", 2): (8.0, 88.0),
}
PARTS = ("engine", "heuristic", "encoding", "graph network", "actor", "graph updates", "ddpg updates", "other")


class _Clock:
    """Seconds per part; `wrap` times a callable under a name while the clock is in `phase` (None: always)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.phase: str | None = None

    @contextmanager
    def part(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - start

    def wrap(self, fn, name: str, phase: str | None = None):
        def timed(*args, **kwargs):
            if phase is not None and self.phase != phase:
                return fn(*args, **kwargs)
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - start

        return timed


@contextmanager
def _instrumented(learner, clock: _Clock):
    """Time the learner's parts: module functions of magnet.model.agent and the networks' forward passes."""
    saved = {name: getattr(magnet_agent, name) for name in ("frames_from_obs", "encode_frames", "vertex_inputs")}
    for name, fn in saved.items():
        setattr(magnet_agent, name, clock.wrap(fn, "encoding", phase="act"))
    learner.graph.forward = clock.wrap(learner.graph.forward, "graph network", phase="act")
    learner.actor.forward = clock.wrap(learner.actor.forward, "actor", phase="act")
    learner._graph_update = clock.wrap(learner._graph_update, "graph updates")
    learner._ddpg_update = clock.wrap(learner._ddpg_update, "ddpg updates")
    try:
        yield
    finally:
        for name, fn in saved.items():
            setattr(magnet_agent, name, fn)
        for attr in ("forward",):
            del learner.graph.__dict__[attr], learner.actor.__dict__[attr]
        del learner.__dict__["_graph_update"], learner.__dict__["_ddpg_update"]


def measure(name: str, stage: int, steps: int, batch: int = 64, warm_steps: int = 2, seed: int = 0) -> dict:
    """Team steps/s and the split of time of `steps` harness steps of `batch` fresh games (after `warm_steps`)."""
    torch.manual_seed(seed)
    overrides = {"stage1_episodes": 10**9 if stage == 1 else 0, "warmup_steps": 0}
    learner = make(name, profile="cpu", seed=seed, **overrides)
    env = BatchedPommerman(batch, seed=seed, auto_reset=False)
    env.reset()
    episode = np.arange(batch)
    seats = np.array([[0, 2], [1, 3]])[episode % 2]
    opp = np.array([[1, 3], [0, 2]])[episode % 2]
    owner = np.zeros((batch, 4), np.int64)
    np.put_along_axis(owner, opp, 1, axis=1)
    heuristic_opp, heuristic_own = make("heuristic"), make("heuristic")
    learner.start_round(0, batch)
    clock = _Clock()
    pending = np.zeros((batch, 2), bool)
    acting_buf = np.empty((batch, 2), bool)
    team_steps, elapsed, running_sum = 0, 0.0, 0
    with _instrumented(learner, clock):
        for k in range(warm_steps + steps):
            if k == warm_steps:
                clock.seconds.clear()
                start = time.perf_counter()
            obs = env.observations
            running = ~env.finished
            if not running.any():
                break
            may_act = running[:, None] & (obs.alive == 1)
            acted = np.take_along_axis(may_act, seats, axis=1)
            actions = np.zeros((batch, 4), np.int64)
            clock.phase = "act"
            with clock.part("learner act"):
                own = learner.act(obs, seats, acted, env.streams)
            clock.phase = None
            if stage == 2:
                scatter_actions(actions, own, acted, seats)
            with clock.part("heuristic"):
                for s in range(4):
                    for t, agent, team in ((0, heuristic_own, seats), (1, heuristic_opp, opp)):
                        if t == 0 and stage == 2:
                            continue
                        if seat_acting(may_act, owner, s, t, acting_buf):
                            scatter_actions(actions, agent.act(obs, team, acting_buf, env.streams), acting_buf, team)
            with clock.part("engine"):
                res = env.step(actions)
            alive = np.take_along_axis(env.observations.alive, seats, axis=1) == 1
            died = acted & ~alive & ~res.done[:, None]
            complete = (acted & ~died) | (pending & res.done[:, None])
            pending = (pending | died) & ~res.done[:, None]
            terminal = complete & res.done[:, None]
            reward = np.where(terminal, np.take_along_axis(res.rewards, seats[:, :1], axis=1), 0).astype(np.float32)
            step = TrainStep(env.observations, seats, running, acted, actions, complete, reward, terminal,
                             res.done, episode, res.events)  # fmt: skip
            with clock.part("learner observe"):
                learner.observe(step)
            with clock.part("learner update"):
                learner.update()
            if k >= warm_steps:
                team_steps += int(running.sum())
                running_sum += int(running.sum())
        elapsed = time.perf_counter() - start
    sec = dict(clock.seconds)
    act_rest = sec.pop("learner act", 0.0) - sec.get("encoding", 0.0) - sec.get("graph network", 0.0)
    act_rest -= sec.get("actor", 0.0)
    sec["encoding"] = sec.get("encoding", 0.0) + sec.pop("learner observe", 0.0)  # events and storage
    upd_rest = sec.pop("learner update", 0.0) - sec.get("graph updates", 0.0) - sec.get("ddpg updates", 0.0)
    sec["other"] = max(0.0, elapsed - sum(sec.values())) + max(0.0, act_rest) + max(0.0, upd_rest)
    per_step_ms = {p: 1000 * sec.get(p, 0.0) / max(1, team_steps) for p in PARTS}
    acting = sum(per_step_ms[p] for p in ("encoding", "graph network", "actor"))
    learning = per_step_ms["graph updates"] + per_step_ms["ddpg updates"]
    spec_act, spec_learn = SPEC_MS_PER_TEAM_STEP[(name, stage)]
    return {
        "agent": name,
        "stage": stage,
        "batch": batch,
        "steps": steps,
        "team_steps": team_steps,
        "mean_running_games": running_sum / max(1, steps),
        "seconds": elapsed,
        "team_steps_per_s": team_steps / elapsed,
        "ms_per_team_step": per_step_ms,
        "acting_ms_per_team_step": acting,
        "learning_ms_per_team_step": learning,
        "spec_acting_ms": spec_act,
        "spec_learning_ms": spec_learn,
        "graph_updates": learner.counters["graph_updates"],
        "ddpg_updates": learner.counters["ddpg_updates"],
    }


def run(quick: bool = False) -> dict:
    steps = 2 if quick else 12
    torch_threads = torch.get_num_threads()
    rows = [measure(name, stage, steps) for name in ("magnet", "magnet-sa-gs-mg") for stage in (1, 2)]
    return {"runs": rows, "torch_threads": torch_threads, "load_average": list(os.getloadavg())}


def table(f: dict) -> str:
    head = f"{'agent, stage':<22} {'steps/s':>8} " + " ".join(f"{p[:11]:>11}" for p in PARTS)
    lines = ["MAGnet team steps/s at batch 64 (cpu profile), ms per team step by part", head, "-" * len(head)]
    for r in f["runs"]:
        ms = r["ms_per_team_step"]
        lines.append(
            f"{r['agent'] + ', ' + str(r['stage']):<22} {r['team_steps_per_s']:>8.1f} "
            + " ".join(f"{ms[p]:>11.2f}" for p in PARTS)
        )
    lines.append("")
    lines.append(f"{'agent, stage':<22} {'acting ms':>10} {'spec':>6} {'learning ms':>12} {'spec':>6}")
    for r in f["runs"]:
        lines.append(
            f"{r['agent'] + ', ' + str(r['stage']):<22} {r['acting_ms_per_team_step']:>10.2f} "
            f"{r['spec_acting_ms']:>6.1f} {r['learning_ms_per_team_step']:>12.2f} {r['spec_learning_ms']:>6.1f}"
        )
    load = ", ".join(f"{x:.1f}" for x in f["load_average"])
    lines.append(f"(torch threads {f['torch_threads']}; load average {load}: a busy machine slows every figure)")
    return "\n".join(lines)
