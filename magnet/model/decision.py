"""The decision stage (docs/PROTOCOL.md#decision-network): MLP actor, NerveNet-style message-passing actor, critic.

Each has its own ConvEnc. The graph reaches them as W / 100 and never carries
their gradients back to the graph network (the graph is a regression problem
of its own). The message-passing actor runs on graphs padded to 125 vertex
slots with masks, so a batch is dense; messages are computed once per sender
and per edge type, and the typed networks run on the active vertices of their
type only.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ..pommerman.constants import NUM_ACTIONS
from .encoder import TOKEN_FEATURES, ConvEnc
from .graph import EVENT_SCALE, NUM_AGENT_COLS, NUM_COLS, NUM_TYPES, NUM_VERTEX_FEATURES, T_ALLY

GRAPH_INPUT = 2 * NUM_COLS  # own row first, zero-padded to two rows
STATE_WIDTH = TOKEN_FEATURES + GRAPH_INPUT  # 826


def mlp(widths: list[int], relu_last: bool = False) -> nn.Sequential:
    """Linear layers of the given widths with ReLU between them (and after the last one if asked)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(widths) - 2 or relu_last:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def graph_input(
    w: torch.Tensor, learner: torch.Tensor, shared: bool, alive: torch.Tensor | None = None
) -> torch.Tensor:
    """g_i: float[N, 250] = W_t / 100 with the acting learner's own row first (GS-: own row, then 125 zeros).

    w [N, 2, 125] in the learner layout (GS+: the team's rows; GS-: row j = learner j's graph), learner long[N];
    alive bool[N, 2]: a dead teammate's row (GS+) is ignored (zeros)."""
    n = torch.arange(w.shape[0], device=w.device)
    own = w[n, learner]
    other = w[n, 1 - learner] if shared else torch.zeros_like(own)
    if shared and alive is not None:
        other = other * alive[n, 1 - learner][:, None].to(other.dtype)
    return torch.cat([own, other], dim=1) / EVENT_SCALE


class MLPActor(nn.Module):
    """MG-: s_i = concat(ConvEnc_pi(E_M), g_i) -> 1024 -> 256 -> 64 -> 6 logits."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = ConvEnc()
        self.net = mlp([STATE_WIDTH, 1024, 256, 64, NUM_ACTIONS])

    def forward(self, planes: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """planes [N, 25, 11, 11], g [N, 250] -> logits [N, 6]."""
        return self.net(torch.cat([self.conv(planes), g], dim=1))


class Critic(nn.Module):
    """Q(s_i, y_i): concat(ConvEnc_c(E_M), g_i, y_i) -> 1024 -> ReLU -> Dropout(p_c) -> 1."""

    def __init__(self, dropout: float) -> None:
        super().__init__()
        self.conv = ConvEnc()
        self.net = nn.Sequential(
            nn.Linear(STATE_WIDTH + NUM_ACTIONS, 1024), nn.ReLU(), nn.Dropout(dropout), nn.Linear(1024, 1)
        )

    def forward(self, planes: torch.Tensor, g: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """planes [N, 25, 11, 11], g [N, 250], y [N, 6] -> Q [N]."""
        return self.net(torch.cat([self.conv(planes), g, y], dim=1)).squeeze(1)


@dataclass
class GraphBatch:
    """G graphs for the message-passing actor, each with R row agents in agent columns 0..R-1.

    types long[G, 125] (-1 inactive), features float[G, 125, 13], w float[G, R, 125] (the graph rows, in the
    units of the events), planes float[G, R, 25, 11, 11] (the row agents' own E_M planes)."""

    types: torch.Tensor
    features: torch.Tensor
    w: torch.Tensor
    planes: torch.Tensor


class MessagePassingActor(nn.Module):
    """MG+: typed init MLPs, typed message MLPs per edge type, typed residual LSTM updates, T steps, a choice MLP.

    An undirected edge joins each row agent r with every other active vertex u. The receiver v weighs what
    u sends by W[row(v), u] / 100 when v is a row agent and by W[row(u), v] / 100 otherwise. Messages come
    from the sender's state, one MLP per edge type (agent-agent, agent-object). Inactive vertices stay 0
    and send nothing."""

    def __init__(self, hidden: int = 32, steps: int = 5) -> None:
        super().__init__()
        self.hidden, self.steps = hidden, steps
        self.conv = ConvEnc()
        self.init = nn.ModuleList(
            mlp([NUM_VERTEX_FEATURES + (TOKEN_FEATURES if t == T_ALLY else 0), 128, hidden]) for t in range(NUM_TYPES)
        )
        self.message = nn.ModuleList(mlp([hidden, 128, hidden]) for _ in range(2))  # per edge type
        self.update = nn.ModuleList(nn.LSTMCell(hidden, hidden) for _ in range(NUM_TYPES))
        self.choice = mlp([hidden, 128, hidden, NUM_ACTIONS])

    def forward(self, graphs: GraphBatch) -> torch.Tensor:
        """Logits [G, R, 6] of the row agents."""
        types, feats, w = graphs.types, graphs.features, graphs.w
        G, R = w.shape[:2]
        active = types >= 0
        act = active.to(w.dtype)
        # The active vertices, grouped by type (each typed network's rows are one contiguous slice): the
        # states live packed as [A, H] and are scattered into the dense [G, 125, H] layout once per step for
        # the messages. Each vertex has one type, so this is the per-type computation without a copy of the
        # dense states per type.
        order = [torch.nonzero(types == t, as_tuple=True) for t in range(NUM_TYPES)]
        groups = [(t, len(idx[0])) for t, idx in enumerate(order) if idx[0].numel()]
        at = (torch.cat([idx[0] for idx in order]), torch.cat([idx[1] for idx in order]))
        sizes = [n for _, n in groups]

        def dense(packed: torch.Tensor) -> torch.Tensor:
            return packed.new_zeros(G, NUM_COLS, packed.shape[1]).index_put(at, packed)

        if not groups:  # no active vertex anywhere: every state stays 0
            return self.choice(w.new_zeros(G, R, self.hidden))

        # 1. Initialisation; row agents carry their own ConvEnc_pi features (a teammate without a row, zeros).
        conv = self.conv(graphs.planes)  # [G, R, 576]
        attached = torch.cat([conv, conv.new_zeros(G, 1, TOKEN_FEATURES)], dim=1)
        inits = []
        for t, _ in groups:
            g, v = order[t]
            x = feats[g, v]
            if t == T_ALLY:
                x = torch.cat([x, attached[g, v.clamp(max=R)]], dim=1)
            inits.append(self.init[t](x))
        mu_p = torch.cat(inits)
        cell_p = torch.zeros_like(mu_p)
        mu = dense(mu_p)

        # Edge weights, fixed over the steps.
        scaled = w / EVENT_SCALE
        rows_active = act[:, :R]
        to_rows = scaled * act[:, None, :]  # receiver: row agent r, sender: any active u
        to_rows[:, torch.arange(R), torch.arange(R)] = 0  # no self edge
        to_rows = to_rows * rows_active[:, :, None]
        from_rows = scaled * rows_active[:, :, None] * act[:, None, :]  # receiver v (not a row agent), sender r

        for _ in range(self.steps):
            # 2. Messages, once per sender and edge type.
            m_agent = self.message[0](mu[:, :NUM_AGENT_COLS])  # senders that are agents, to agents
            m_object = dense(self.message[1](mu_p))  # any active sender on an agent-object edge
            # 3. Aggregation. Row receivers hear every vertex; the edge type is set by the sender's kind.
            sent_to_agent = torch.cat([m_agent, m_object[:, NUM_AGENT_COLS:]], dim=1)
            inbox = torch.empty_like(mu)
            inbox[:, NUM_AGENT_COLS:] = torch.einsum("grv,grh->gvh", from_rows[:, :, NUM_AGENT_COLS:], m_object[:, :R])
            inbox[:, :NUM_AGENT_COLS] = torch.einsum("grv,grh->gvh", from_rows[:, :, :NUM_AGENT_COLS], m_agent[:, :R])
            inbox[:, :R] = torch.bmm(to_rows, sent_to_agent)
            # A residual update (docs/PROTOCOL.md#departure-residual-update): h <- h + LSTM(m, (h, c)).
            parts = zip(inbox[at].split(sizes), mu_p.split(sizes), cell_p.split(sizes), strict=True)
            hc = [self.update[t](m, (h, c)) for (t, _), (m, h, c) in zip(groups, parts, strict=True)]
            mu_p = mu_p + torch.cat([h for h, _ in hc])
            cell_p = torch.cat([c for _, c in hc])
            mu = dense(mu_p)
        # 4. Choice for each row agent.
        return self.choice(mu[:, :R])
