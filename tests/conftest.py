"""Shared test configuration.

The conformance data recorded from the reference Pommerman implementation is
vendored under tests/data/conformance/ (unchanged, README included), so a fresh
clone runs every test without anything outside the repository.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from magnet.agents import TrainStep
from magnet.harness.play import step_kills


@pytest.fixture
def one_torch_thread():
    """Tiny networks at small batches: torch's thread pool only adds synchronisation (and stalls on a busy
    machine). A test module opts in with `pytestmark = pytest.mark.usefixtures("one_torch_thread")`."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def run_suite_file(root: Path, name: str, text: str, scale: str = "smoke", complete: bool = True):
    """Write suite `text` to root/<name>.toml, run it into root/results on one worker; (suite, results).
    `complete`: every product's inputs must exist afterwards (a gated suite may leave rungs unrun)."""
    from magnet.runner import run_suite
    from magnet.suite import load_suite

    (root / f"{name}.toml").write_text(text)
    suite = load_suite(root / f"{name}.toml")
    results = root / "results"
    out = run_suite(suite, scale, results=results, workers=1, progress=False)
    assert not complete or out["missing"] == [], out["missing"]
    return suite, results


# The smoke scale of the tests' stage-1 suites: 2 seeds of 4 graph episodes and 1 decision episode, 2 games a round
TINY_GRAPH_SCALE = """
[scale.smoke]
graph_episodes = 4
episodes = 1
seeds = 2
eval_games = 2
eval_every = 1
batch_games = 2
"""


def trained_and_resumed(settings, path: Path, stop_after: int) -> tuple:
    """The run trained in one go, and the same run stopped after `stop_after` episodes in `path`, then resumed
    there: a resumed run must be the uninterrupted one bit for bit."""
    from magnet.harness.training import train

    torch.set_num_threads(1)
    full = train(settings)
    train(settings, out=path, stop_after=stop_after)
    return full, train(settings, out=path, resume=True)


def assert_same_ppo_run(full, resumed) -> None:
    """Two PPO runs are one: the same weights bit for bit, the same losses history and the same episodes."""
    for a, b in zip(full.learner.params, resumed.learner.params, strict=True):
        assert torch.equal(a, b)
    assert full.learner.history == resumed.learner.history
    assert full.episodes.equals(resumed.episodes)


def one_group_suite(group: str) -> str:
    """A suite of one [[train]] table (`group`: its lines) at a smoke scale of one 8-episode run, 4 games a round:
    for the tests of a group's keys."""
    return f"""
[suite]
name = "one-group"

[[train]]
{group}

[scale.smoke]
episodes = 8
seeds = 1
eval_games = 4
eval_every = 8
batch_games = 4
"""


def untrained_dqn_suite(name: str, produces: list[str], seeds: int) -> str:
    """A suite of `seeds` runs of a DQN that does not get to learn (2 episodes, learning starts at 64 steps) against
    the heuristic team, evaluated on 4 games at episodes 0 and 2: real runs on disk for the reports' tests."""
    return f"""
[suite]
name = "{name}"
produces = {json.dumps(produces)}

[[train]]
agents = ["dqn"]
opponent = "heuristic"
config = {{learning_starts = 64, batch_size = 8}}

[scale.smoke]
graph_episodes = 0
episodes = 2
seeds = {seeds}
eval_games = 4
eval_every = 2
batch_games = 2
"""


CONFORMANCE_DIR = Path(__file__).resolve().parent / "data" / "conformance"


@pytest.fixture(scope="session")
def conformance_dir() -> Path:
    """The folder holding the vendored conformance data."""
    if not (CONFORMANCE_DIR / "games.jsonl").is_file():
        pytest.fail(f"conformance data missing: {CONFORMANCE_DIR} has no games.jsonl")
    return CONFORMANCE_DIR


AGENT_KEYS = ("position", "is_alive", "ammo", "blast_strength", "can_kick")
BOMB_KEYS = ("position", "bomber_id", "life", "blast_strength", "moving_direction")


def canonical_state(state: dict) -> dict:
    """A conformance-format state with what is not engine state dropped or put in a fixed order.

    Bomb order is kept (it is engine state); bomb uids are the recorder's
    numbering and dropped; flames are a multiset and items a map.
    """
    return {
        "step_count": state["step_count"],
        "board": [list(row) for row in state["board"]],
        "agents": [{k: (list(a[k]) if k == "position" else a[k]) for k in AGENT_KEYS} for a in state["agents"]],
        "bombs": [{k: (list(b[k]) if k == "position" else b[k]) for k in BOMB_KEYS} for b in state["bombs"]],
        "flames": sorted((tuple(f["position"]), f["life"]) for f in state["flames"]),
        "items": sorted((tuple(pos), code) for pos, code in state["items"]),
    }


def state_differences(got: dict, want: dict) -> list[str]:
    """Field-by-field differences between two states (boards cell by cell), empty if equal."""
    g, w = canonical_state(got), canonical_state(want)
    if g == w:
        return []
    out = []
    for r in range(len(w["board"])):
        for c in range(len(w["board"][r])):
            if g["board"][r][c] != w["board"][r][c]:
                out.append(f"board[{r}][{c}]: engine {g['board'][r][c]}, reference {w['board'][r][c]}")
    for i, (ga, wa) in enumerate(zip(g["agents"], w["agents"], strict=True)):
        for k in AGENT_KEYS:
            if ga[k] != wa[k]:
                out.append(f"agents[{i}].{k}: engine {ga[k]}, reference {wa[k]}")
    for k in ("step_count", "bombs", "flames", "items"):
        if g[k] != w[k]:
            out.append(f"{k}: engine {g[k]}, reference {w[k]}")
    return out


def learner_step(env, res, seats, running, acted, actions, pending, episode) -> tuple[TrainStep, np.ndarray]:
    """After `res = env.step(actions)`: the step as the training harness gives it to the learner on `seats`,
    with the dead-agent rule (docs/PROTOCOL.md#dead-agent-rule) applied, and the new `pending` (bool[B, 2]: died
    before the end, the transition completes at game end)."""
    done = res.done
    alive = np.take_along_axis(env.observations.alive, seats, axis=1) == 1
    died = acted & ~alive & ~done[:, None]
    complete = (acted & ~died) | (pending & done[:, None])
    pending = (pending | died) & ~done[:, None]
    terminal = complete & done[:, None]
    reward = np.where(terminal, np.take_along_axis(res.rewards, seats[:, :1], axis=1), 0).astype(np.float32)
    owner = np.ones((len(seats), 4), np.int64)  # the learners' team 0, the other team 1
    np.put_along_axis(owner, seats, 0, axis=1)
    step = TrainStep(
        obs=env.observations, seats=seats, running=running, acted=acted, actions=actions, complete=complete,
        reward=reward, terminal=terminal, game_done=done, episode=episode, events=res.events,
        kills=step_kills(res.events, res.killed_by, owner),
    )  # fmt: skip
    return step, pending
