"""The network building blocks of the E_4 baselines: residual conv and FC blocks and the tower made of them.

DQN's Q-network (docs/PROTOCOL.md#dqn-network) and MCTSNet's embedding and simulation
policy (docs/PROTOCOL.md#mctsnet-networks) read E_4 and an action one-hot through the same layers: a 3x3
conv stem, residual conv blocks, a flatten and an FC layer over the
concatenated action, and residual FC blocks, each with batch norm. They are
defined once here, so the baselines cannot drift apart. The attribute names
are part of the checkpoints (state_dict keys): keep them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..pommerman.constants import BOARD_SIZE, NUM_ACTIONS
from .encodings import NUM_E4_CHANNELS


class ConvBlock(nn.Module):
    """Conv -> BN -> ReLU -> Conv -> BN, plus the input, ReLU (ResNet basic block, stride 1)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        return F.relu(x + self.bn2(self.conv2(y)))


class FCBlock(nn.Module):
    """FC -> BN, plus the input, ReLU."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.fc = nn.Linear(width, width)
        self.bn = nn.BatchNorm1d(width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.bn(self.fc(x)))


class Tower(nn.Module):
    """E_4 (4x11x11) and an action one-hot (6) -> a `width`-vector.

    A 3x3 conv stem of `channels` with BN and ReLU, `blocks` residual conv
    blocks, flatten and concatenate the action, FC to `width` with BN and
    ReLU, then `fc_blocks` residual FC blocks.
    """

    def __init__(self, channels: int, blocks: int, width: int, fc_blocks: int) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(NUM_E4_CHANNELS, channels, 3, padding=1), nn.BatchNorm2d(channels), nn.ReLU()
        )
        self.blocks = nn.Sequential(*(ConvBlock(channels) for _ in range(blocks)))
        self.fc = nn.Sequential(
            nn.Linear(channels * BOARD_SIZE * BOARD_SIZE + NUM_ACTIONS, width), nn.BatchNorm1d(width), nn.ReLU()
        )
        self.fc_blocks = nn.Sequential(*(FCBlock(width) for _ in range(fc_blocks)))

    def forward(self, planes: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = self.blocks(self.stem(planes)).flatten(1)
        return self.fc_blocks(self.fc(torch.cat([x, action], dim=1)))
