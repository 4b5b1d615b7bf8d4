"""Where a number came from: machine, package versions and git commit.

Every stored result (benchmarks, tournament and training manifests) carries
these, so a figure can be traced to the code and hardware that produced it.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

PACKAGES = ("magnet-bench", "numpy", "numba", "torch", "pettingzoo", "gymnasium", "scipy", "pandas")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def cpu_kind() -> str:
    """The CPU as its float kernels see it: model name, vendor family / model / stepping, and the instruction set
    torch dispatches to. Cloud VMs report one model name ("AMD EPYC") for several generations whose kernels
    round differently (AVX2 on one, AVX-512 on the next), so the name alone does not tell two kinds apart."""
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key in ("cpu family", "model", "stepping") and key not in fields:
                fields[key] = value.strip()
            if not line.strip() and fields:
                break
    except OSError:
        pass
    try:
        import torch

        isa = torch.backends.cpu.get_cpu_capability()
    except (ImportError, AttributeError):
        isa = "unknown"
    where = ", ".join(f"{k.split()[-1]} {fields[k]}" for k in ("cpu family", "model", "stepping") if k in fields)
    return f"{cpu_model()} ({where}{', ' if where else ''}torch {isa})"


def machine_info() -> dict:
    """The machine: CPU model and count, memory, OS and Python."""
    mem_gib = None
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        mem_gib = round(pages / 2**30, 1)
    except (ValueError, OSError, AttributeError):
        pass
    return {
        "cpu": cpu_model(),
        "cpu_kind": cpu_kind(),
        "cpu_count": os.cpu_count(),
        "memory_gib": mem_gib,
        "system": f"{platform.system()} {platform.release()}",
        "machine": platform.machine(),
        "python": platform.python_version(),
    }


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict:
    versions = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def git_commit(path: str | Path | None = None) -> str | None:
    """The checkout's commit, with '+dirty' when there are uncommitted changes."""
    cwd = Path(path) if path else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        status = ["git", "status", "--porcelain", "--untracked-files=no"]
        dirty = subprocess.run(status, cwd=cwd, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")


def torch_threads() -> int | None:
    """The process's torch threads (None before torch is loaded): a run is bit-for-bit reproducible at a given
    count on one CPU kind, since the reductions' order follows the threads."""
    torch = sys.modules.get("torch")
    return None if torch is None else int(torch.get_num_threads())


def provenance() -> dict:
    return {"machine": machine_info(), "versions": package_versions(), "commit": git_commit(),
            "torch_threads": torch_threads()}  # fmt: skip
