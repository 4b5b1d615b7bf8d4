"""Milliseconds per team step of every learner at the paper profile on a GPU, and what Table 1 costs there.

`make bench-gpu` (a few minutes). Each learner trains through the harness's own loop
(`magnet.harness.rounds.TrainingRound`) against the heuristic team on `BATCH` fresh games for `STEPS` team
steps after `WARM_STEPS` untimed ones, with its networks, updates and minibatches on the device and its warm-up
set to 0 so that the timed steps learn at the profile's rates (MAGnet's two stages are timed apart). The same
loop runs on the CPU for `magnet` and `magnet-sa-gs-mg`, beside. Table 1 at the paper scale is priced as
`magnet-bench suite costs` prices it (`magnet.report.costs.project`): every run's stage-1 and decision-stage team
steps at these milliseconds (decision-stage games of an untrained greedy team's length), one run after another
on one device, training only (evaluations not priced); the share of `magnet` and `magnet-sa-gs-mg` is priced on
both devices.
Without a CUDA device nothing is measured and the benchmark says so.
"""

from __future__ import annotations

import os

import pandas as pd
import torch

from ..harness.seeding import training_seeds
from ..model.config import VARIANTS
from .timing import timed_steps
from .training import learner_round

BATCH, STEPS, WARM_STEPS = 64, 8, 2
BASELINES = ("dqn", "maddpg", "mctsnet", "ppo")
CPU_BESIDE = ("magnet", "magnet-sa-gs-mg")


def team_step_ms(agent: str, device: str, stage: int | None = None, profile: str = "paper", batch: int = BATCH,
                 steps: int = STEPS, warm_steps: int = WARM_STEPS) -> dict:  # fmt: skip
    """Wall ms per learner team step of `steps` harness steps (after `warm_steps`) of `batch` games on `device`;
    `stage` 1 or 2 for a MAGnet variant."""
    _, rnd = learner_round(agent, batch, stage, profile, device)
    sync = torch.cuda.synchronize if device.startswith("cuda") else None
    team_steps, seconds = timed_steps(rnd, 0, training_seeds(0, range(batch)), steps, warm_steps, sync=sync)
    return {"agent": agent, "stage": stage, "device": device, "profile": profile, "team_steps": team_steps,
            "seconds": seconds, "ms_per_team_step": 1e3 * seconds / max(team_steps, 1)}  # fmt: skip


def measure(device: str, agents: tuple[str, ...], **kwargs) -> list[dict]:
    """team_step_ms of every agent (both stages of a MAGnet variant)."""
    rows = []
    for agent in agents:
        for stage in (1, 2) if agent in VARIANTS else (None,):
            rows.append(team_step_ms(agent, device, stage, **kwargs))
    return rows


def table1_hours(rows: list[dict], scale: str = "paper") -> dict:
    """Table 1's training at `scale` priced at these milliseconds, on one device (device-hours)."""
    from ..report.costs import STAGE2_LENGTH, project

    frame = pd.DataFrame([r for r in rows if r["stage"] is not None])
    if frame.empty:
        return {}
    per_agent = frame.pivot_table(index="agent", columns="stage", values="ms_per_team_step")
    per_agent = per_agent.rename(columns={1: "stage1_ms", 2: "stage2_ms"})
    per_agent["eval_seconds_per_game"] = 0.0
    per_agent["stage2_length"] = STAGE2_LENGTH
    hours = project("table1", scale, per_agent, workers=1)
    return {"device_hours": hours.get("core_hours"), "missing": hours.get("missing", [])}


def run(quick: bool = False) -> dict:
    if not torch.cuda.is_available():
        return {"cuda": False}
    kwargs = {"steps": 2, "batch": 8} if quick else {}
    agents = tuple(VARIANTS) + BASELINES
    gpu = measure("cuda", agents, **kwargs)
    cpu_threads = torch.get_num_threads()
    cpu = measure("cpu", CPU_BESIDE, **kwargs)
    return {"cuda": True, "gpu_name": torch.cuda.get_device_name(0), "cpu_threads": cpu_threads,
            "gpu": gpu, "cpu": cpu, "table1_paper_gpu": table1_hours(gpu),
            "table1_paper_share": {"agents": list(CPU_BESIDE), "cpu": table1_hours(cpu),
                                   "gpu": table1_hours([r for r in gpu if r["agent"] in CPU_BESIDE])},
            "load_average": list(os.getloadavg())}  # fmt: skip


def table(f: dict) -> str:
    if not f.get("cuda"):
        return "bench gpu: no CUDA device on this machine; nothing measured (run `make bench-gpu` where one is)"
    cpu = {(r["agent"], r["stage"]): r["ms_per_team_step"] for r in f["cpu"]}
    lines = [f"ms per team step at the paper profile, batch of {BATCH} games vs the heuristic team "
             f"({f['gpu_name']}; CPU beside on {f['cpu_threads']} threads)",
             f"{'agent, stage':<24}{'GPU ms':>10}{'CPU ms':>10}"]  # fmt: skip
    for r in f["gpu"]:
        key = (r["agent"], r["stage"])
        name = r["agent"] + (f", {r['stage']}" if r["stage"] else "")
        beside = f"{cpu[key]:>10.1f}" if key in cpu else f"{'-':>10}"
        lines.append(f"{name:<24}{r['ms_per_team_step']:>10.2f}{beside}")
    t = f["table1_paper_gpu"]
    if t.get("device_hours") is not None:
        lines.append(f"Table 1 at the paper scale, training only, one GPU: {t['device_hours']:,.0f} GPU-hours")
    share = f["table1_paper_share"]
    if share["cpu"].get("device_hours") is not None:
        lines.append(f"  its {', '.join(share['agents'])} runs alone: {share['gpu']['device_hours']:,.0f} GPU-hours, "
                     f"{share['cpu']['device_hours']:,.0f} hours of this CPU ({f['cpu_threads']} threads)")  # fmt: skip
    return "\n".join(lines)
