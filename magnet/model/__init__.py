"""MAGnet (docs/PROTOCOL.md#magnet), in the parts of the paper's Figure 1.

- `encoder`: the compact per-agent frames a learner keeps, their E_M planes, and ConvEnc;
- `graph`: the relevance graph (fixed vertex set, typed vertices, initial graph) and the
  graph generating network in its MLP and self-attention forms with the output head;
- `events`: the heuristic events (docs/PROTOCOL.md#graph-loss) from consecutive observations and the graph loss (Eq. 5);
- `decision`: the MLP actor, the NerveNet-style message-passing actor and the critic;
- `config`: `MAGnetConfig` (both profiles), the three switches and the variant table, the one
  source of the eight registered names (torch-free, so the registry and reports read it freely);
- `acting`: acting as a team (history, one graph and actor step, graph recording), and the greedy player;
- `learner`: the learner with its two-stage schedule, graph training and DDPG, and the variants' factory.
"""
