"""MCTSNet's configuration: the hyper-parameters in both profiles and the keys of the run's seed.

Nothing here imports torch, so reading a profile costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MCTSNetConfig:
    profile: str = "cpu"
    simulations: int = 4  # M per decision (paper profile 10; cpu 4 is the listed reduction)
    episodes_per_update: int = 8  # B complete on-policy episodes per gradient step
    gamma: float = 0.99
    anytime_gamma: float = 0.5  # gamma_s of the anytime credit
    learning_rate: float = 5e-4  # Adam
    grad_clip: float = 5.0  # gradient-norm clip
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    memory: int = 128  # d_h: width of the embedding's last FC layer
    embed_channels: int = 64
    embed_blocks: int = 3  # residual blocks of two convs after the stem: 7 convs
    sim_channels: int = 32
    sim_blocks: int = 2  # 5 convs
    fc_blocks: int = 2  # residual FC blocks after the first FC: 3 FC layers
    backup_hidden: int = 64
    backup_layers: int = 5
    readout_hidden: int = 128
    readout_layers: int = 2
    replay_trees: int = 256  # trees per recomputation chunk (gradients accumulate over chunks; memory only)
    # A departure from the paper, off in every profile: mask the searcher's actions of certain death (the action
    # filter, magnet.agents.action_filter) at the root and at every simulated node (learner module docstring).
    action_filter: bool = False


PROFILES = {
    "paper": MCTSNetConfig(profile="paper", simulations=10),
    "cpu": MCTSNetConfig(
        profile="cpu",
        simulations=4,
        episodes_per_update=4,  # docs/PROTOCOL.md#cpu-departures: 20 gradient steps in 80 episodes, not 10
    ),
}

# Keys under the run's seed (magnet.agents.learning): initialisation, training searches, evaluation searches.
INIT_KEY, TRAIN_SEARCH_KEY, EVAL_SEARCH_KEY = 0, 1, 2
