"""Compact frames of an agent's observation, their E_M planes, and the convolutional encoder ConvEnc.

See docs/PROTOCOL.md#graph-network.

A learner keeps what it saw as frames (the five 11x11 byte maps and six byte
scalars of one agent's observation, about 610 bytes), not as encoded planes,
so its replay stays small; planes are made again when a minibatch is drawn,
with the project's one E_M encoder (`magnet.agents.encodings.encode_magnet`).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..agents.encodings import NUM_MAGNET_PLANES, encode_magnet
from ..pommerman import Observations

# Frame scalars: own position, ammo, blast strength, can_kick, alive (int8[..., FRAME_SCALARS]).
S_ROW, S_COL, S_AMMO, S_BLAST, S_KICK, S_ALIVE = range(6)
FRAME_SCALARS = 6
# Frame maps, in the engine's observation order (Observations.maps).
M_BOARD, M_BOMB_BLAST, M_BOMB_LIFE, M_BOMB_DIR, M_FLAME = range(5)
FRAME_MAPS = 5
TOKEN_FEATURES = 576  # 64 filters x 3 x 3 after two ceil-mode poolings of 11 x 11


def frames_from_obs(
    obs: Observations, seats: np.ndarray, slots: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The frames of `seats` int[n, k] in the games `slots` int[n] of the batch (default: 0..n-1):
    (maps int8[n, k, 5, 11, 11], scalars int8[n, k, 6]), fresh copies."""
    seats = np.asarray(seats, dtype=np.intp)
    rows = (np.arange(seats.shape[0]) if slots is None else np.asarray(slots, dtype=np.intp))[:, None]
    maps = obs.maps[rows, seats]
    scalars = np.empty((*seats.shape, FRAME_SCALARS), np.int8)
    scalars[..., S_ROW : S_COL + 1] = obs.position[rows, seats]
    scalars[..., S_AMMO] = obs.ammo[rows, seats]
    scalars[..., S_BLAST] = obs.blast_strength[rows, seats]
    scalars[..., S_KICK] = obs.can_kick[rows, seats]
    scalars[..., S_ALIVE] = obs.alive[rows, seats]
    return maps, scalars


def encode_frames(maps: np.ndarray, scalars: np.ndarray, seats: np.ndarray, prev_actions: np.ndarray) -> np.ndarray:
    """E_M planes float32[..., 25, 11, 11] of frames seen from `seats` with the previous actions (-1 = none).

    The frames are shown to `encode_magnet` as observations of every seat (broadcast views, no copy), so the
    planes are exactly the ones the live observation gives."""
    lead = np.shape(seats)
    n = int(np.prod(lead, dtype=np.int64))
    m = maps.reshape(n, 1, FRAME_MAPS, 11, 11)
    s = scalars.reshape(n, 1, FRAME_SCALARS)

    def seat_view(x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(x, (n, 4, *x.shape[2:]))

    fake = SimpleNamespace(
        board=seat_view(m[:, :, M_BOARD]),
        bomb_blast_strength=seat_view(m[:, :, M_BOMB_BLAST]),
        bomb_life=seat_view(m[:, :, M_BOMB_LIFE]),
        bomb_moving_direction=seat_view(m[:, :, M_BOMB_DIR]),
        flame_life=seat_view(m[:, :, M_FLAME]),
        position=seat_view(s[:, :, S_ROW : S_COL + 1]),
        ammo=seat_view(s[:, :, S_AMMO]),
        blast_strength=seat_view(s[:, :, S_BLAST]),
        can_kick=seat_view(s[:, :, S_KICK]),
    )
    planes = encode_magnet(fake, np.reshape(seats, (n, 1)), np.reshape(prev_actions, (n, 1)))
    return planes.reshape(*lead, NUM_MAGNET_PLANES, 11, 11)


class CeilMaxPool2x2(nn.Module):
    """nn.MaxPool2d(2, 2, ceil_mode=True) run on a channels-last copy: the same values and the same gradients
    (a max is exact and both kernels send a tie's gradient to the window's first element), and on a CPU several
    times faster at these sizes (channels-first pooling of [192, 32, 11, 11] took 2.7 ms, channels-last 0.4).
    Inside `torch.func` transforms (vmap has no channels-last copy) it pools as it is: the same values again."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch._C._functorch.is_functorch_wrapped_tensor(x):  # inside torch.func transforms
            return F.max_pool2d(x, 2, 2, ceil_mode=True)
        return F.max_pool2d(x.contiguous(memory_format=torch.channels_last), 2, 2, ceil_mode=True).contiguous()


class ConvEnc(nn.Module):
    """Conv 5x5 (25 -> 32), max-pool 2x2, conv 5x5 (32 -> 64), max-pool 2x2, flatten: 576 features per token.

    Ceil-mode pooling keeps the board's last row and column (11 -> 6 -> 3)."""

    def __init__(self, planes: int = NUM_MAGNET_PLANES) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(planes, 32, 5, padding=2),
            nn.ReLU(),
            CeilMaxPool2x2(),
            nn.Conv2d(32, 64, 5, padding=2),
            nn.ReLU(),
            CeilMaxPool2x2(),
            nn.Flatten(),
        )

    def forward(self, planes: torch.Tensor) -> torch.Tensor:
        """planes [..., 25, 11, 11] -> features [..., 576]."""
        lead = planes.shape[:-3]
        return self.net(planes.reshape(-1, *planes.shape[-3:])).reshape(*lead, TOKEN_FEATURES)
