"""MAGnet's networks and graph (docs/PROTOCOL.md#magnet): shapes and sizes, vertex types, the graph loss by
hand, message passing, and what each graph may read."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from magnet.agents.encodings import encode_magnet
from magnet.model.decision import Critic, GraphBatch, MessagePassingActor, MLPActor, graph_input
from magnet.model.encoder import CeilMaxPool2x2, ConvEnc, encode_frames, frames_from_obs
from magnet.model.events import EVENT_KILL, EVENT_POWERUP, graph_loss, hand_built_state
from magnet.model.graph import (
    CELL0,
    INACTIVE,
    NUM_COLS,
    NUM_VERTEX_FEATURES,
    T_ALLY,
    T_BOMB,
    T_ENEMY,
    T_EXTRA,
    T_KICK,
    T_RANGE,
    T_WOOD,
    GraphNetwork,
    GraphStage,
    column_seats,
    initial_graph,
    vertex_inputs,
)
from magnet.model.learner import MAGnetLearner, magnet_variant
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import EXTRA_BOMB, INCR_RANGE, KICK, WOOD

torch.set_num_threads(1)


def n_params(module: torch.nn.Module) -> float:
    return sum(p.numel() for p in module.parameters()) / 1e6


# -- sizes (docs/PROTOCOL.md#cost-estimates) --------------------------------------------------------


def test_parameter_counts_match_the_cost_table():
    def ggn(rows, sa, layers=1):
        net = GraphNetwork(rows, sa, layers, 0.4, list(range(rows)))
        return n_params(net) - n_params(net.conv)

    assert n_params(ConvEnc()) == pytest.approx(0.071, abs=0.001)
    assert ggn(2, False) == pytest.approx(4.79, abs=0.01)
    assert ggn(1, False) == pytest.approx(2.77, abs=0.01)
    assert ggn(2, True) == pytest.approx(8.38, abs=0.02)
    assert ggn(1, True) == pytest.approx(8.37, abs=0.02)
    assert n_params(MLPActor()) == pytest.approx(1.20, abs=0.01)
    assert n_params(MessagePassingActor()) == pytest.approx(0.27, abs=0.01)
    assert n_params(Critic(0.4)) == pytest.approx(0.93, abs=0.01)


def test_graph_networks_shapes_and_self_entries():
    torch.manual_seed(0)
    for shared in (True, False):
        for sa in (False, True):
            stage = GraphStage(shared, sa, 1, 0.4).eval()
            w = stage(torch.rand(3, 2, 3, 25, 11, 11), torch.rand(3, 2, NUM_COLS) * 50)
            assert w.shape == (3, 2, NUM_COLS)
            assert torch.all(w[:, 0, 0] == 0)
            assert torch.all(w[:, 1, 1 if shared else 0] == 0)
            assert torch.count_nonzero(w) == w.numel() - 6


def test_initial_graph_range_and_self_entries():
    w = initial_graph(np.random.default_rng(0), 50, shared=False)
    assert np.all(w[:, :, 0] == 0)
    rest = w[:, :, 1:]
    assert rest.min() >= 1e-4 and rest.max() < 1 + 1e-4


# -- frames and vertices ---------------------------------------------------------------------------


def test_frames_encode_like_the_live_observation():
    env = BatchedPommerman(6, seed=2)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step(rng.integers(0, 6, size=(6, 4)))
    seats = np.array([[0, 2], [1, 3]] * 3)
    prev = rng.integers(-1, 6, size=(6, 2))
    maps, scal = frames_from_obs(env.observations, seats)
    assert np.array_equal(encode_frames(maps, scal, seats, prev), encode_magnet(env.observations, seats, prev))


def test_vertex_types_and_features_on_a_hand_built_position():
    state = hand_built_state(
        agents={0: {"position": [2, 2]}, 1: {"position": [2, 5]}, 2: {"position": [8, 8]}, 3: {"position": [9, 5]}},
        cells={(1, 3): WOOD, (3, 3): EXTRA_BOMB, (4, 4): INCR_RANGE, (0, 6): KICK, (9, 6): WOOD},
        bombs=[{"position": [2, 3], "life": 7, "blast_strength": 3}],
    )
    env = BatchedPommerman(1, auto_reset=False)
    env.set_state(0, state)
    seats = np.array([[0, 2]])
    maps, scal = frames_from_obs(env.observations, seats)
    # Individual graph of agent 0 (rows = 1, its own view only).
    types, feats = vertex_inputs(maps[:, :1], scal[:, :1], column_seats(seats, False)[:, 0], 1)
    t = types[0]
    assert t[0] == T_ALLY and t[1] == INACTIVE  # itself; its teammate at (8, 8) is out of view
    assert t[2] == T_ENEMY and t[3] == INACTIVE  # agent 1 at (2, 5) is seen, agent 3 at (9, 5) is not
    cells = {(r, c): t[CELL0 + r * 11 + c] for r in range(11) for c in range(11)}
    assert cells[(2, 3)] == T_BOMB and cells[(1, 3)] == T_WOOD and cells[(3, 3)] == T_EXTRA
    assert cells[(4, 4)] == T_RANGE and cells[(0, 6)] == T_KICK
    assert cells[(9, 6)] == INACTIVE  # wood in the fog
    assert sum(v >= 0 for v in cells.values()) == 5
    f = feats[0]
    assert f.shape == (NUM_COLS, NUM_VERTEX_FEATURES)
    bomb = f[CELL0 + 2 * 11 + 3]
    assert bomb[T_BOMB] == 1 and bomb[7:11].tolist() == pytest.approx([0.2, 0.3, 0.7, 0.3])
    assert f[0, 11:13].tolist() == [1, 1] and f[2, 11:13].tolist() == [1, 0]  # active; own observation attached
    assert not f[1].any() and not f[CELL0 + 9 * 11 + 6].any()  # inactive vertices are all zero
    # The shared graph pools both teammates' views: agent 2 sees the wood at (9, 6) and agent 3.
    types2, _ = vertex_inputs(maps, scal, column_seats(seats, True)[:, 0], 2)
    assert types2[0, 1] == T_ALLY and types2[0, 3] == T_ENEMY
    assert types2[0, CELL0 + 9 * 11 + 6] == T_WOOD


# -- the graph loss (Eq. 5) ------------------------------------------------------------------------


def test_graph_loss_by_hand():
    w = torch.zeros(2, 2, NUM_COLS)
    w_prev = torch.zeros(2, 2, NUM_COLS)
    events = torch.zeros(2, 2, NUM_COLS, dtype=torch.int8)
    w[0, 0, 5], w_prev[0, 0, 5], events[0, 0, 5] = 3, 1, EVENT_POWERUP  # (3-1)^2 + (3-10)^2
    w[0, 1, 10], events[0, 1, 10] = 8, EVENT_KILL  # 8^2 + (8-100)^2
    w[0, 1, 1] = 7  # row 1's own column: outside the loss
    w_prev[0, 0, 0] = 5  # row 0's own column
    w[1, 0, 20], w_prev[1, 0, 20] = 2, 4  # (2-4)^2
    w[1, 1, 30], events[1, 1, 30] = 9, EVENT_KILL  # sample 1 has no row 1 (that agent was dead at t-1)
    rows = torch.tensor([[True, True], [True, False]])
    loss, stats = graph_loss(w, w_prev, events, rows, torch.tensor([0, 1]), 100.0, 10.0)
    l0 = 4 + 49 + 64 + 92**2
    l1 = 4
    assert float(loss) == pytest.approx((l0 + l1) / 2)
    assert stats["graph_loss_per_row"] == pytest.approx((l0 + l1) / 3)
    assert stats["graph_events"] == 2
    # The previous graph is a constant; the gradient is 2 (W_t - W_{t-1}) + 2 (W_t - s) on event entries.
    w.requires_grad_(True)
    graph_loss(w, w_prev, events, rows, torch.tensor([0, 1]), -100.0, 10.0)[0].backward()
    assert w.grad[0, 0, 5] == pytest.approx((2 * 2 + 2 * (3 - 10)) / 2)
    assert w.grad[0, 1, 10] == pytest.approx((2 * 8 + 2 * (8 + 100)) / 2)
    assert w.grad[0, 1, 1] == 0 and w.grad[1, 1, 30] == 0


# -- message passing -------------------------------------------------------------------------------


def _random_graphs(G: int, R: int, seed: int = 0) -> GraphBatch:
    g = torch.Generator().manual_seed(seed)
    types = torch.randint(-1, 7, (G, NUM_COLS), generator=g)
    types[:, :R] = T_ALLY
    types[:, 2:4] = T_ENEMY
    feats = torch.rand(G, NUM_COLS, NUM_VERTEX_FEATURES, generator=g) * (types >= 0)[:, :, None]
    w = torch.rand(G, R, NUM_COLS, generator=g) * 100
    return GraphBatch(types, feats, w, torch.rand(G, R, 25, 11, 11, generator=g))


@pytest.mark.parametrize("rows", [1, 2])
def test_message_passing_with_zero_graph_weights_reduces_to_the_init_mlps(rows):
    torch.manual_seed(1)
    actor = MessagePassingActor()
    graphs = _random_graphs(4, rows)
    graphs.w = torch.zeros_like(graphs.w)
    conv = actor.conv(graphs.planes)
    mu0 = actor.init[T_ALLY](torch.cat([graphs.features[:, :rows], conv], dim=-1))  # [G, R, 32]
    with torch.no_grad():
        # T = 0: the choice network reads the init MLP's output directly.
        zero_steps = MessagePassingActor(steps=0)
        zero_steps.load_state_dict(actor.state_dict())
        assert torch.allclose(zero_steps(graphs), actor.choice(mu0), atol=1e-6)
        # T = 5: each row agent's residual LSTM update runs on an empty inbox; nothing else reaches it.
        h, c = mu0.reshape(-1, 32), torch.zeros(4 * rows, 32)
        for _ in range(5):
            step, c = actor.update[T_ALLY](torch.zeros(4 * rows, 32), (h, c))
            h = h + step
        assert torch.allclose(actor(graphs), actor.choice(h.reshape(4, rows, 32)), atol=1e-6)
        other = _random_graphs(4, rows, seed=9)
        other.features[:, :rows], other.planes, other.types[:, :rows] = graphs.features[:, :rows], graphs.planes, T_ALLY
        other.w = torch.zeros_like(other.w)
        assert torch.allclose(actor(other), actor(graphs), atol=1e-6)


def _dense_per_type_reference(actor: MessagePassingActor, graphs: GraphBatch) -> torch.Tensor:
    """The message-passing actor written the direct way: dense [G, 125, H] states, every sender's messages,
    each typed network writing its vertices into a fresh copy of the states."""
    types, feats, w = graphs.types, graphs.features, graphs.w
    G, R = w.shape[:2]
    act = (types >= 0).to(w.dtype)
    groups = [(t, torch.nonzero(types == t, as_tuple=True)) for t in range(7)]
    groups = [(t, idx) for t, idx in groups if idx[0].numel()]
    attached = torch.zeros(G, NUM_COLS, 576)
    attached[:, :R] = actor.conv(graphs.planes)
    mu = torch.zeros(G, NUM_COLS, actor.hidden)
    for t, (g, v) in groups:
        x = torch.cat([feats[g, v], attached[g, v]], dim=1) if t == T_ALLY else feats[g, v]
        mu = mu.index_put((g, v), actor.init[t](x))
    cell = torch.zeros_like(mu)
    scaled = w / 100
    to_rows = scaled * act[:, None, :]
    to_rows[:, torch.arange(R), torch.arange(R)] = 0
    to_rows = to_rows * act[:, :R, None]
    from_rows = scaled * act[:, :R, None] * act[:, None, :]
    for _ in range(actor.steps):
        m_agent, m_object = actor.message[0](mu[:, :4]), actor.message[1](mu)
        inbox = torch.cat(
            [torch.einsum("grv,grh->gvh", from_rows[:, :, :4], m_agent[:, :R]),
             torch.einsum("grv,grh->gvh", from_rows[:, :, 4:], m_object[:, :R])], dim=1)  # fmt: skip
        inbox[:, :R] = torch.bmm(to_rows, torch.cat([m_agent, m_object[:, 4:]], dim=1))
        new_mu, new_cell = mu.clone(), torch.zeros_like(cell)
        for t, (g, v) in groups:
            h, c = actor.update[t](inbox[g, v], (mu[g, v], cell[g, v]))
            new_mu = new_mu.index_put((g, v), h, accumulate=True)
            new_cell = new_cell.index_put((g, v), c)
        mu, cell = new_mu, new_cell
    return actor.choice(mu[:, :R])


@pytest.mark.parametrize("rows", [1, 2])
@pytest.mark.parametrize("inactive", [0.0, 0.75])
def test_message_passing_computes_what_the_dense_per_type_form_computes(rows, inactive):
    """The packed states give the dense form's logits bit for bit; the gradients agree to float rounding
    (their sums are taken in another order)."""
    torch.manual_seed(3)
    actor = MessagePassingActor()
    graphs = _random_graphs(48, rows, seed=4)
    drop = torch.rand(graphs.types.shape, generator=torch.Generator().manual_seed(5)) < inactive
    drop[:, :4] = False
    graphs.types[drop], graphs.features[drop] = INACTIVE, 0
    logits, reference = actor(graphs), _dense_per_type_reference(actor, graphs)
    assert torch.equal(logits, reference)
    weights = torch.randn(logits.shape, generator=torch.Generator().manual_seed(6))
    grads = torch.autograd.grad((logits * weights).sum(), list(actor.parameters()))
    expected = torch.autograd.grad((reference * weights).sum(), list(actor.parameters()))
    for got, want in zip(grads, expected, strict=True):
        assert torch.allclose(got, want, rtol=1e-4, atol=1e-5)


def test_the_channels_last_pooling_is_the_channels_first_one_bit_for_bit():
    """Values and gradients, on activations full of ties (a ReLU's zeros, constant planes)."""
    torch.manual_seed(7)
    x = (torch.randint(0, 3, (64, 32, 11, 11)).float() * torch.rand(64, 32, 1, 1)).requires_grad_()
    y = CeilMaxPool2x2()(x)
    expected = torch.nn.functional.max_pool2d(x, 2, 2, ceil_mode=True)
    assert torch.equal(y, expected) and y.is_contiguous()
    g = torch.randn(y.shape)
    assert torch.equal(*(torch.autograd.grad((out * g).sum(), x)[0] for out in (y, expected)))


def test_messages_follow_the_graph_weights():
    """A vertex reaches the row agent only through a non-zero weight of the row's graph."""
    torch.manual_seed(2)
    actor = MessagePassingActor()
    graphs = _random_graphs(1, 1)
    linked, unlinked = CELL0 + 7, CELL0 + 50
    graphs.types[0, [linked, unlinked]] = T_WOOD
    graphs.features[0, [linked, unlinked]] = torch.rand(2, NUM_VERTEX_FEATURES)
    graphs.w = torch.zeros_like(graphs.w)
    graphs.w[0, 0, linked] = 60.0
    with torch.no_grad():
        base = actor(graphs)
        changed = GraphBatch(graphs.types, graphs.features.clone(), graphs.w, graphs.planes)
        changed.features[0, unlinked] += 1
        assert torch.allclose(actor(changed), base, atol=1e-6)
        changed.features[0, linked] += 1
        assert (actor(changed) - base).abs().max() > 1e-6
        inactive = GraphBatch(graphs.types.clone(), graphs.features, graphs.w, graphs.planes)
        inactive.types[0, linked] = INACTIVE  # an inactive vertex sends nothing, whatever its weight
        changed_inactive = GraphBatch(inactive.types, graphs.features.clone(), graphs.w, graphs.planes)
        changed_inactive.features[0, linked] += 1
        assert torch.allclose(actor(changed_inactive), actor(inactive), atol=1e-6)


def test_graph_input_puts_the_own_row_first():
    w = torch.arange(2 * 2 * NUM_COLS, dtype=torch.float32).reshape(2, 2, NUM_COLS)
    j = torch.tensor([1, 0])
    shared = graph_input(w, j, True)
    assert torch.equal(shared[0], torch.cat([w[0, 1], w[0, 0]]) / 100)
    alone = graph_input(w, j, False)
    assert torch.equal(alone[0, :NUM_COLS], w[0, 1] / 100) and not alone[:, NUM_COLS:].any()
    dead_teammate = graph_input(w, j, True, torch.tensor([[False, True], [True, True]]))
    assert not dead_teammate[0, NUM_COLS:].any() and torch.equal(dead_teammate[1], shared[1])


# -- what a graph reads ----------------------------------------------------------------------------


def _states_differing_in_the_teammate() -> list[dict]:
    """Agent 0 at (1, 1) and its teammate far away at (9, 9): the two states differ only in what agent 0
    cannot see (the teammate's ammo, blast strength and surroundings)."""
    a = hand_built_state(agents={2: {"position": [9, 9]}})
    b = hand_built_state(agents={2: {"position": [9, 9], "ammo": 3, "blast_strength": 4}}, cells={(8, 9): WOOD})
    return [a, b]


@pytest.mark.parametrize(("name", "shared"), [("magnet", False), ("magnet-gs", True)])
def test_an_individual_graph_never_reads_the_teammate(name, shared):
    learner: MAGnetLearner = magnet_variant(name, stage1_episodes=0, warmup_steps=0)
    player = learner.greedy_agent()
    seats = np.array([[0, 2]])
    graphs, played, actions, views = [], [], [], []
    for state in _states_differing_in_the_teammate():
        env = BatchedPommerman(1, auto_reset=False)
        env.set_state(0, state)
        views.append(env.observations.maps[0].copy())
        learner.start_round(0, 1)  # episode 0 both times: the same initial graph
        learner.act(env.observations, seats, np.ones((1, 2), bool), env.streams)
        graphs.append(learner.w_last[0].copy())
        player.reset(np.array([0]))
        actions.append(player.act(env.observations, seats, np.ones((1, 2), bool), env.streams)[0])
        played.append(player.w_last[0].copy())
    assert np.array_equal(views[0][0], views[1][0]) and not np.array_equal(views[0][2], views[1][2])
    if shared:  # positive control: the team graph pools both views
        assert not np.allclose(graphs[0], graphs[1]) and not np.allclose(played[0], played[1])
    else:
        assert np.array_equal(graphs[0][0], graphs[1][0]) and not np.allclose(graphs[0][1], graphs[1][1])
        assert np.array_equal(played[0][0], played[1][0]) and actions[0][0] == actions[1][0]


def test_message_passing_on_graphs_without_an_active_vertex_reads_zero_states():
    actor = MessagePassingActor()
    graphs = _random_graphs(3, 2)
    graphs.types[:] = INACTIVE
    graphs.features[:] = 0
    with torch.no_grad():
        assert torch.equal(actor(graphs), _dense_per_type_reference(actor, graphs))
