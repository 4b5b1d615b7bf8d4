"""MAGnet (docs/PROTOCOL.md#magnet), in the parts of the paper's Figure 1.

- `encoder`: the compact per-agent frames a learner keeps, their E_M planes, and ConvEnc;
- `graph`: the relevance graph (fixed vertex set, typed vertices, initial graph) and the
  graph generating network in its MLP and self-attention forms with the output head;
- `events`: the heuristic events (docs/PROTOCOL.md#graph-loss) from consecutive observations and the graph loss (Eq. 5);
- `decision`: the MLP actor, the NerveNet-style message-passing actor and the critic;
- `agent`: `MAGnetConfig` (the three switches, both profiles), the learner with its two-stage
  schedule and DDPG, the greedy player, and the eight registered variants.
"""
