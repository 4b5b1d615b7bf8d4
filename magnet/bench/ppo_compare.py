"""PPO's training throughput here and at an earlier commit, side by side on one machine in one run.

A speed-up is claimed against the code it replaces, measured beside it: this benchmark checks the base commit
out into a temporary git worktree and runs the same measurement in both trees, each in a fresh process on one
torch thread (`magnet.bench.training`'s PPO loop against the heuristic team, with the action filter, 64 games
a round as PPO's suites play; the untimed first round compiles and warms up), alternating base and here so
that a change in the machine's load falls on both. Each part of the loop is given in microseconds per team
step. The same short seeded run (two rounds of 16 games, filter on) is played in both trees, and its final
weights' digest tells whether the learning is the same bit for bit (docs/PROTOCOL.md#ppo-throughput).

Beside the two, and alternating with them, the loop of this tree runs PPO's chosen fast configuration
(`CHOSEN`, `CHOSEN_GAMES` games a round, docs/PROTOCOL.md#ppo-kickstart): the configuration whose learning was
measured against the cpu profile's, in its steady state after the kickstarting teacher has left the loss.

The base is `BASE` unless `MAGNET_BENCH_BASE` names another commit; it must have
`magnet.bench.training.ppo_training` (`_ppo_training` before it was public) and `play_rounds`. Outside a git
checkout, or where the base is not in the history, nothing is measured and the figures say why.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from .training import PPO_TARGET

# The commit before PPO's acting-only encoding and filter (the code this benchmark's first figures compare with).
BASE = "d7d0e29"
# PPO's fast configuration (one torso of 64 x 64, one pass of 16 minibatches, 512 games a round), measured beside
# the two trees: the 20,000 team steps a second are claimed for it
CHOSEN = {"hidden": [64, 64], "shared_torso": True, "epochs": 1, "minibatches": 16}
CHOSEN_GAMES = 512
ROOT = Path(__file__).resolve().parents[2]

# Run in each tree's own process (PYTHONPATH is the tree): the timed loop, then the digest of a short seeded run.
SCRIPT = """
import hashlib, json, sys
import torch
torch.set_num_threads(1)
from baselines import ppo
from magnet.agents import make
from magnet.bench.training import play_rounds
try:
    from magnet.bench.training import ppo_training
except ImportError:  # a base from before it was public
    from magnet.bench.training import _ppo_training as ppo_training
from magnet.pommerman import BatchedPommerman
games, rounds, config = int(sys.argv[1]), int(sys.argv[2]), json.loads(sys.argv[3])
timed = ppo_training(games, rounds, True, **config)  # a base tree is only ever given {}
learner = ppo.PPOLearner(profile="cpu", seed=0, action_filter=True)
play_rounds(learner, make("heuristic"), BatchedPommerman(16, auto_reset=False), 0, 2)
digest = hashlib.sha256()
for p in [*learner.policy.parameters(), *learner.critic.parameters()]:
    digest.update(p.detach().numpy().tobytes())
print(json.dumps({"timed": timed, "digest": digest.hexdigest(), "history": learner.history}))
"""


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True).stdout.strip()


def measure(tree: Path, games: int, rounds: int, config: dict | None = None) -> dict:
    """The timed loop (PPO's config overridden by `config`) and the digest, in a fresh process that imports the
    code of `tree`."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    args = [sys.executable, "-c", SCRIPT, str(games), str(rounds), json.dumps(config or {})]
    done = subprocess.run(args, cwd=tree, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"the PPO measurement failed in {tree}:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def per_step(timed: dict) -> dict[str, float]:
    """Microseconds of CPU time per team step, per part of the loop and in all."""
    steps = timed["game_steps"]
    parts = {k: 1e6 * v / steps for k, v in timed["seconds_by_part"]["cpu"].items()}
    return {k: round(v, 2) for k, v in parts.items()} | {"total": round(1e6 * timed["seconds"]["cpu"] / steps, 2)}


def best(runs: list[dict]) -> dict:
    """The run with the most team steps per CPU second (the least disturbed by the machine's other work)."""
    return max(runs, key=lambda r: r["timed"]["game_steps_per_s"]["cpu"])


def compare(base: str, games: int, rounds: int, repeats: int, chosen_games: int = CHOSEN_GAMES) -> dict:
    """Both trees measured `repeats` times, alternately with this tree's chosen configuration; the best of each,
    its split and the digests."""
    commit = git("rev-parse", "--verify", f"{base}^{{commit}}")
    here = git("rev-parse", "HEAD")
    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    with tempfile.TemporaryDirectory(prefix="ppo-base-") as tmp:
        tree = Path(tmp) / "base"
        git("worktree", "add", "--detach", str(tree), commit)
        try:
            runs: dict[str, list[dict]] = {"base": [], "here": [], "chosen": []}
            for _ in range(repeats):
                runs["base"].append(measure(tree, games, rounds))
                runs["here"].append(measure(ROOT, games, rounds))
                runs["chosen"].append(measure(ROOT, chosen_games, rounds, CHOSEN))
        finally:
            git("worktree", "remove", "--force", str(tree))
    figures: dict = {"base_commit": commit, "here_commit": here, "here_has_uncommitted_changes": dirty,
                     "batch_games": games, "timed_rounds": rounds, "repeats": repeats,
                     "target_team_steps_per_s": PPO_TARGET}  # fmt: skip
    for name, got in runs.items():
        top = best(got)
        figures[name] = {
            "team_steps_per_s": {k: round(top["timed"]["game_steps_per_s"][k]) for k in ("cpu", "wall")},
            "every_run_cpu": [round(r["timed"]["game_steps_per_s"]["cpu"]) for r in got],
            "us_per_team_step": per_step(top["timed"]),
            "game_steps": top["timed"]["game_steps"],
            "learner_transitions": top["timed"]["learner_transitions"],
            "digest": top["digest"],
        }
    figures["chosen"] |= {"config": CHOSEN, "batch_games": chosen_games,
                          "target_met": figures["chosen"]["team_steps_per_s"]["cpu"] >= PPO_TARGET}  # fmt: skip
    figures["same_learning"] = figures["base"]["digest"] == figures["here"]["digest"]
    figures["speedup_cpu"] = round(
        figures["here"]["team_steps_per_s"]["cpu"] / figures["base"]["team_steps_per_s"]["cpu"], 3
    )
    return figures


def run(quick: bool = False) -> dict:
    base = os.environ.get("MAGNET_BENCH_BASE", BASE)
    try:
        git("rev-parse", "--verify", f"{base}^{{commit}}")
    except (subprocess.CalledProcessError, FileNotFoundError) as err:
        return {"skipped": f"base commit {base!r} is not in this checkout's history ({ROOT}): {err}"}
    return compare(base, 64, 1 if quick else 4, 1 if quick else 2, 64 if quick else CHOSEN_GAMES)


def table(f: dict) -> str:
    if "skipped" in f:
        return f"PPO beside its base commit: not measured ({f['skipped']})"
    b, h = f["base"], f["here"]
    lines = [
        f"PPO + filter vs heuristic, B={f['batch_games']}, {f['timed_rounds']} timed rounds, one torch thread, "
        f"best of {f['repeats']} alternating runs",
        f"  base {f['base_commit'][:10]}  here {f['here_commit'][:10]}"
        f"{' (with uncommitted changes)' if f['here_has_uncommitted_changes'] else ''}",
        f"  {'team steps / CPU s':<24} {b['team_steps_per_s']['cpu']:>10,} {h['team_steps_per_s']['cpu']:>10,}   "
        f"x{f['speedup_cpu']:.2f}; target {f['target_team_steps_per_s']:,}",
        f"  {'us per team step':<24} {'base':>10} {'here':>10}",
    ]
    for part in h["us_per_team_step"]:
        lines.append(f"    {part:<22} {b['us_per_team_step'].get(part, float('nan')):>10.1f} "
                     f"{h['us_per_team_step'][part]:>10.1f}")  # fmt: skip
    verdict = "the same bit for bit" if f["same_learning"] else "different (float order or batching changed)"
    lines.append(f"  learning (weights after a seeded 2-round run): {verdict}")
    if "chosen" in f:  # figures written before the chosen configuration was measured have none
        c = f["chosen"]
        settings = ", ".join(f"{k} {v}" for k, v in c["config"].items())
        split = ", ".join(f"{k} {v:.1f}" for k, v in c["us_per_team_step"].items())
        met = "met" if c["target_met"] else "not met"
        lines += [
            f"  here, the chosen configuration ({settings}; B={c['batch_games']}): "
            f"{c['team_steps_per_s']['cpu']:,} team steps / CPU s, target {met}",
            f"    {split} us per team step",
        ]
    return "\n".join(lines)
