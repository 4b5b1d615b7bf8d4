"""MCTSNet's four networks (docs/PROTOCOL.md#mctsnet-networks): embedding, simulation policy, backup, readout.

One module holds them so the search and the recomputation of stored trees call the same layers.
"""

from __future__ import annotations

import torch
from torch import nn

from magnet.agents.blocks import Tower
from magnet.pommerman.constants import NUM_ACTIONS

from .config import MCTSNetConfig


class MCTSNet(nn.Module):
    """The four networks of one MCTSNet: embedding epsilon, simulation policy pi_sim, backup beta, readout rho."""

    def __init__(self, c: MCTSNetConfig) -> None:
        super().__init__()
        d = c.memory
        self.embedding = Tower(c.embed_channels, c.embed_blocks, d, c.fc_blocks)  # 7 conv 64 + 3 FC 128
        self.sim_tower = Tower(c.sim_channels, c.sim_blocks, c.readout_hidden, c.fc_blocks)  # 5 conv 32 + 3 FC 128
        self.sim_head = nn.Linear(c.readout_hidden, NUM_ACTIONS)
        layers: list[nn.Module] = []
        width = 2 * d + 1 + NUM_ACTIONS  # h_node, h_child, edge reward, edge action
        for _ in range(c.backup_layers):
            layers += [nn.Linear(width, c.backup_hidden), nn.ReLU()]
            width = c.backup_hidden
        self.backup_mlp = nn.Sequential(*layers, nn.Linear(width, 2 * d))  # (delta, gate)
        layers, width = [], d
        for _ in range(c.readout_layers):
            layers += [nn.Linear(width, c.readout_hidden), nn.ReLU()]
            width = c.readout_hidden
        self.readout_mlp = nn.Sequential(*layers)
        self.policy_head = nn.Linear(width, NUM_ACTIONS)
        self.value_head = nn.Linear(width, 1)

    def embed(self, planes: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.embedding(planes, action)

    def sim_logits(self, planes: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.sim_head(self.sim_tower(planes, action))

    def backup(self, h_node: torch.Tensor, h_child: torch.Tensor, reward: torch.Tensor, action: torch.Tensor):
        """The gated residual update h_node + sigmoid(gate) * delta."""
        delta, gate = self.backup_mlp(torch.cat([h_node, h_child, reward[:, None], action], dim=1)).chunk(2, dim=1)
        return h_node + torch.sigmoid(gate) * delta

    def readout(self, h_root: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(policy logits, state value) of root memories."""
        x = self.readout_mlp(h_root)
        return self.policy_head(x), self.value_head(x)[:, 0]
