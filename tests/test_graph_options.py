"""The two graph-training options, off by default: event-rich graph minibatches
(docs/PROTOCOL.md#departure-event-minibatch) and which graph an event labels (docs/PROTOCOL.md#departure-event-label).
At their defaults a run is today's bit for bit; "before" moves each event onto the graph made while its named cell
is still a vertex, in the learner's storage and in the fixed-games probe alike."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch
from conftest import learner_step

from magnet.agents import make
from magnet.harness.evaluation import evaluation_games
from magnet.harness.play import GameSpec, play_games
from magnet.harness.training import TrainSettings, train
from magnet.model.encoder import S_ALIVE, S_COL, S_ROW
from magnet.model.events import EVENT_KILL, EVENT_POWERUP, NO_EVENT, hand_built_state
from magnet.model.graph import CELL0, T_BOMB, T_EXTRA, column_seats, vertex_inputs
from magnet.model.graphgate import graph_gate
from magnet.model.probe import GraphLossProbe
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import EXTRA_BOMB, RIGHT, STOP

torch.set_num_threads(1)
SEATS = np.array([[0, 2]])  # the learners' team: agents 0 and 2
STORE_ONLY = {"stage1_episodes": 10, "graph_update_every": 10**6}  # stage 1, no graph update: the storage alone
# Agent 0 dies in the blast of the bomb at (4, 5), life 1; agent 2 lives on, so the game goes on.
KILL = (hand_built_state(agents={0: {"position": [5, 5]}},
                         bombs=[{"position": [4, 5], "life": 1, "blast_strength": 2, "bomber_id": 1}]),
        [STOP] * 4, (4, 5), EVENT_KILL)  # fmt: skip
# Agent 0 steps right onto an extra-bomb power-up.
POWERUP = (hand_built_state(agents={0: {"position": [5, 5]}}, cells={(5, 6): EXTRA_BOMB}),
           [RIGHT, STOP, STOP, STOP], (5, 6), EVENT_POWERUP)  # fmt: skip
TINY_RUN = dict(episodes=0, graph_episodes=2, batch_games=2, eval_games=1, seed=0)
TINY_GRAPH = {"probe_games": 0, "graph_batch": 8, "graph_update_every": 8}


def col(cell: tuple[int, int]) -> int:
    return CELL0 + cell[0] * 11 + cell[1]


def cell_type(maps: np.ndarray, scal: np.ndarray, cell: tuple[int, int]) -> int:
    """The vertex type of `cell` in agent 0's graph (GS-: its own view) of one step's frames of both learners."""
    types, _ = vertex_inputs(maps[None, :1], scal[None, :1], column_seats(SEATS, False)[:, 0], rows=1)
    return int(types[0, col(cell)])


def one_step(label: str, state: dict, actions: list[int]):
    """Play one step of `state` through a stage-1 learner as the training harness does (act, step, observe); the
    learner and the ring's two entries (t = 0 and t = 1)."""
    learner = make("magnet", seed=0, event_label=label, **STORE_ONLY)
    env = BatchedPommerman(1, auto_reset=False)
    env.set_state(0, state)
    learner.start_round(0, 1)
    running = ~env.finished
    acted = np.take_along_axis(running[:, None] & (env.observations.alive == 1), SEATS, axis=1)
    learner.act(env.observations, SEATS, acted, env.streams)
    acts = np.array([actions])
    step, _ = learner_step(env, env.step(acts), SEATS, running, acted, acts, np.zeros((1, 2), bool), np.zeros(1, int))
    learner.observe(step)
    d = learner.store.data
    assert len(learner.store) == 2 and not step.game_done[0]
    return learner, [{k: d[k][i].copy() for k in ("maps", "scalars", "events", "rows")} for i in range(2)]


@pytest.mark.parametrize("position", [KILL, POWERUP], ids=["kill", "power-up"])
def test_before_labels_the_graph_made_while_the_named_cell_is_a_vertex(position):
    state, actions, cell, code = position
    _, (a0, a1) = one_step("after", state, actions)
    learner, (b0, b1) = one_step("before", state, actions)
    # "after", the paper's rule: the event labels W_1, when the cell no longer shows what the event names.
    assert not a0["events"].any() and a1["events"][0, col(cell)] == code
    assert np.count_nonzero(a1["events"]) == 1 and a1["rows"].tolist() == [True, True]  # alive at t - 1
    if code == EVENT_KILL:
        assert a1["scalars"][0, S_ALIVE] == 0 and cell_type(a1["maps"], a1["scalars"], cell) != T_BOMB  # flames
    else:
        assert tuple(a1["scalars"][0, [S_ROW, S_COL]]) == cell  # the agent stands on the cell: no power-up vertex
        assert cell_type(a1["maps"], a1["scalars"], cell) != T_EXTRA
    # "before": the same event labels W_0, whose frames still hold the bomb that will explode, or the power-up.
    assert np.array_equal(b0["events"], a1["events"]) and not b1["events"].any()
    assert cell_type(b0["maps"], b0["scalars"], cell) == (T_BOMB if code == EVENT_KILL else T_EXTRA)
    assert b0["rows"].tolist() == [True, True]  # the rows are the agents alive at the labelled step
    assert b1["rows"].tolist() == [code != EVENT_KILL, True]
    # An entry whose next step has not come has no targets yet: it is no graph sample.
    assert [cand.tolist() for cand in learner._graph_candidates()] == [[0], [0]]
    after = one_step("after", state, actions)[0]
    assert [cand.tolist() for cand in after._graph_candidates()] == [[0, 1], [0, 1]]


class SeenSteps(GraphLossProbe):
    """The probe, keeping what each `seen` call is shown and the player's a(t-1) at that moment."""

    def start(self, env, agents) -> None:
        super().start(env, agents)
        self.calls: list[dict] = []

    def seen(self, idx, w_prev, maps, scal, w, events, rows) -> None:
        super().seen(idx, w_prev, maps, scal, w, events, rows)
        self.calls.append({"maps": maps.copy(), "scal": scal.copy(), "w_prev": w_prev.copy(), "w": w.copy(),
                           "events": events.copy(), "rows": rows.copy(),
                           "action": self.player.prev_action[idx].copy()})  # fmt: skip


def probe_one_step(label: str, state: dict, actions: list[int]) -> SeenSteps:
    """The probe over one step of `state` and the game's end, driven as the harness's game loop drives it."""
    probe = SeenSteps(make("magnet", seed=0, event_label=label).greedy_agent(), 100.0, 10.0)
    env = BatchedPommerman(1, auto_reset=False)
    env.set_state(0, state)
    probe.start(env, None)
    probe.dealt([0], [GameSpec(0, 0, "02")])
    acts = np.array([actions])
    env.step(acts)
    probe.stepped(acts, np.array([True]))
    probe.finished(0, {})
    return probe


@pytest.mark.parametrize("position", [KILL, POWERUP], ids=["kill", "power-up"])
def test_the_probe_scores_the_alignment_the_learner_stores(position):
    state, actions, cell, code = position
    after, before = probe_one_step("after", state, actions), probe_one_step("before", state, actions)
    a, b = after.calls, before.calls
    assert len(a) == len(b) == 2  # the game's last step is shown under "before" too, when the game ends
    assert not a[0]["events"].any() and a[1]["events"][0, 0, col(cell)] == code
    for k in ("maps", "scal", "w_prev", "w", "action"):  # the same steps, graphs and a(t-1), each with other events
        assert all(np.array_equal(x[k], y[k]) for x, y in zip(a, b, strict=True)), k
    assert np.array_equal(b[0]["events"], a[1]["events"]) and not b[1]["events"].any()
    assert cell_type(b[0]["maps"][0], b[0]["scal"][0], cell) == (T_BOMB if code == EVENT_KILL else T_EXTRA)
    assert b[0]["rows"].tolist() == [[True, True]] and b[1]["rows"].tolist() == [[code != EVENT_KILL, True]]
    assert b[0]["action"].tolist() == [[-1, -1]] and before.player.prev_action[0].tolist() == actions[::2]
    assert after.sums["events"] == before.sums["events"] == 1


def test_real_games_see_the_same_steps_under_both_labels():
    """On whole heuristic games the gate's states, graphs and actions are the same under both labels (so its
    reach figures are), and so is the number of event entries; only which graph each event is read on moves."""
    games = evaluation_games(0, 2)
    gates = {}
    for label in ("after", "before"):
        player = make("magnet", seed=0, event_label=label).greedy_agent()
        gates[label] = graph_gate(player, make("heuristic"), games, 2, make("heuristic"), play_games)
    a, b = gates["after"], gates["before"]
    assert a["graph_gate_events"] == b["graph_gate_events"] > 0
    for k in ("graph_logit_spread", "graph_reach_zero", "graph_reach_shuffle", "graph_flip_zero"):
        assert a[k] == b[k], k
    assert a["graph_event_share"] != b["graph_event_share"]


def run_hash(overrides: dict):
    """A tiny real stage-1 run (two heuristic games, graph updates on Eq. 5): its learner and a hash of its
    networks, optimiser state and stored graphs."""
    learner = train(TrainSettings("magnet", overrides={**TINY_GRAPH, **overrides}, **TINY_RUN)).learner
    h = hashlib.sha256()
    for part in (learner.nets.state_dict(), learner.graph_opt.state_dict()["state"]):
        for k, v in sorted(part.items(), key=lambda kv: str(kv[0])):
            for x in v.values() if isinstance(v, dict) else [v]:
                h.update(str(k).encode() + torch.as_tensor(x).numpy().tobytes())
    h.update(np.ascontiguousarray(learner.store.data["w"][: len(learner.store)]).tobytes())
    return learner, h.hexdigest()


def event_share_of_minibatches(learner, draws: int = 20) -> float:
    """The share of drawn graph samples that hold an event on the drawing network's row."""
    d, held = learner.store.data, []
    for k, cand in enumerate(learner._graph_candidates()):
        for _ in range(draws):
            pos = learner._graph_minibatch(cand, [k])
            held.append((d["events"][pos, k] != NO_EVENT).any(axis=1) & d["rows"][pos, k])
    return float(np.concatenate(held).mean())


def test_the_event_share_at_zero_is_todays_run_and_above_zero_fills_minibatches_with_events():
    base, digest = run_hash({})
    zero, zero_digest = run_hash({"graph_event_share": 0.0})
    assert zero_digest == digest and zero.counters == base.counters
    rich, rich_digest = run_hash({"graph_event_share": 0.5})
    assert rich_digest != digest and rich.counters["graph_updates"] == base.counters["graph_updates"]
    assert len(rich.store) == len(base.store)  # the replay keeps everything: only the minibatch changes
    assert event_share_of_minibatches(rich) >= 0.5 > 2 * event_share_of_minibatches(base)
    online = base.curves()["graph_loss"][0]["graph_events"], rich.curves()["graph_loss"][0]["graph_events"]
    assert online[1] > 2 * online[0]  # the updates' minibatches held more events


@pytest.mark.parametrize(("key", "value"), [("event_label", "later"), ("event_label", None),
                                            ("graph_event_share", 1.5), ("graph_event_share", -0.1),
                                            ("graph_event_share", "0.5"), ("graph_event_share", True)])  # fmt: skip
def test_a_bad_value_is_refused(key, value):
    with pytest.raises(ValueError, match=key):
        make("magnet", **{key: value})
