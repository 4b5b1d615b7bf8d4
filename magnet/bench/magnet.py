"""MAGnet training speed: team steps/s of stage 1 and stage 2 for `magnet` and `magnet-sa-gs-mg` at batch 64.

The loop is the training harness's own (`TrainingRound`, timed phase by phase
by its clock: one `act` for both learner seats of every game, the heuristic
agents seat by seat on the games' streams, the engine, `observe`, `update`),
run for a fixed number of steps from the start of the first 64 training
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
from contextlib import ExitStack, contextmanager

import torch

from ..harness.seeding import training_seeds
from ..model import acting as magnet_acting
from ..model import learner as magnet_learner
from .timing import Timers, patched, timed_steps
from .training import learner_round

SPEC_MS_PER_TEAM_STEP = {  # docs/PROTOCOL.md#cost-estimates: (acting, learning)
    ("magnet", 1): (1.5, 27.0),
    ("magnet-sa-gs-mg", 1): (1.5, 41.0),
    ("magnet", 2): (3.0, 43.0),
    ("magnet-sa-gs-mg", 2): (8.0, 88.0),
}
PARTS = ("engine", "heuristic", "encoding", "graph network", "actor", "graph updates", "ddpg updates", "other")


@contextmanager
def _instrumented(learner, timers: Timers):
    """Time the learner's parts inside the loop's phases: the encoding functions that magnet.model.acting and
    magnet.model.learner call, the networks' forward passes, its graph and DDPG updates."""
    with ExitStack() as stack:
        for module in (magnet_acting, magnet_learner):
            encoding = [n for n in ("frames_from_obs", "encode_frames", "vertex_inputs") if hasattr(module, n)]
            stack.enter_context(patched(module, encoding, timers, label="encoding"))
        stack.enter_context(patched(learner.graph, ["forward"], timers, label="graph network"))
        stack.enter_context(patched(learner.actor, ["forward"], timers, label="actor"))
        stack.enter_context(patched(learner, ["_graph_update"], timers, label="graph updates"))
        stack.enter_context(patched(learner, ["_ddpg_update"], timers, label="ddpg updates"))
        yield


def measure(name: str, stage: int, steps: int, batch: int = 64, warm_steps: int = 2, seed: int = 0) -> dict:
    """Team steps/s and the split of time of `steps` harness steps of `batch` fresh games (after `warm_steps`)."""
    learner, rnd = learner_round(name, batch, stage, seed=seed)
    timers = Timers()
    with _instrumented(learner, timers):
        team_steps, elapsed = timed_steps(rnd, 0, training_seeds(seed, range(batch)), steps, warm_steps,
                                          clock=timers.part, on_start=timers.clear)  # fmt: skip
    s = timers.wall
    sec = {
        "engine": s["engine"],
        "heuristic": s["agents"],
        "encoding": s["act.encoding"] + s["observe"],  # acting's, and observe's events and storage
        "graph network": s["act.graph network"],
        "actor": s["act.actor"],
        "graph updates": s["update.graph updates"],
        "ddpg updates": s["update.ddpg updates"],
    }
    act_rest = s["act"] - s["act.encoding"] - s["act.graph network"] - s["act.actor"]
    upd_rest = s["update"] - s["update.graph updates"] - s["update.ddpg updates"]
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
        "mean_running_games": team_steps / max(1, steps),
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
