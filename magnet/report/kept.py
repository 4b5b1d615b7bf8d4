"""Agents a report keeps: the checkpoint file a product writes, played by name from any folder.

`make figure-ppo SCALE=cpu` keeps its best run's final checkpoint as `ppo-best`;
the project registers that name through its own entry points (pyproject.toml,
`magnet_bench.agents`), so the registry never names a room above its own.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from ..agents import Agent
from ..harness.checkpoint import CheckpointError


class KeptAgent(NamedTuple):
    """A checkpoint a report keeps and the registry plays by name."""

    path: str  # relative to the repository, so the registry finds it from any folder
    make: str  # the command whose report writes it


# The one table of kept agents: their loaders read it, and the reports that write the files name them by it.
KEPT_AGENTS = {"ppo-best": KeptAgent("results/cpu/ppo-best.pt", "make figure-ppo SCALE=cpu")}
REPOSITORY = Path(__file__).resolve().parents[2]


def kept_path(name: str) -> Path:
    """Where kept agent `name` (`KEPT_AGENTS`) lies, whatever the working folder."""
    return REPOSITORY / KEPT_AGENTS[name].path


def ppo_best(device: str = "cpu") -> Agent:
    """The greedy player of the best cpu-scale PPO run of `make figure-ppo` (an addition; registry `ppo-best`)."""
    from ..harness.learners import checkpoint_agent

    path = kept_path("ppo-best")
    if not path.is_file():
        raise CheckpointError(f"ppo-best: {path} is missing; `{KEPT_AGENTS['ppo-best'].make}` keeps the best run's "
                              "final checkpoint there")  # fmt: skip
    return checkpoint_agent(str(path), device)
