"""MAGnet's configuration: the hyper-parameters in both profiles, the three switches and the eight variants.

The variant table is the one place the eight registered names are written: the registry registers them
from it, the report reads each name's switches from it and the suite knows from it which agents have a
graph pre-training stage. Nothing here imports torch, so reading the table costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple


@dataclass(frozen=True)
class MAGnetConfig:
    """Hyper-parameters (docs/PROTOCOL.md#magnet). The cpu profile's reductions: replay 200,000 team steps,
    one DDPG gradient step per 4 team steps, eps decaying over 10% of the stage-2 budget (of `total_episodes`
    - `stage1_episodes`, 100 episodes when the run length is unknown), a 200-episode stage 1 and 20-episode
    graph-loss blocks; its departures, sized to a few hundred DDPG updates: tau 0.01 and a 1,000-step warm-up;
    budgets are set per run."""

    profile: str
    # The three switches (fixed by the variant's registry name).
    self_attention: bool = False
    graph_sharing: bool = False
    message_generation: bool = False
    # Graph generating network.
    sa_layers: int = 1  # Transformer encoder and decoder layers (6 = the authors' size)
    graph_dropout: float = 0.4  # p_g in the output head
    kill_target: float = 100.0
    powerup_target: float = 10.0
    kill_target_sign: int = 1  # -1 reproduces the authors' code
    graph_clip: float = 200.0  # graphs produced while acting are clipped to +-this (twice the largest target)
    # Decision stage.
    critic_dropout: float = 0.4  # p_c
    mp_hidden: int = 32
    mp_steps: int = 5
    # Schedule.
    stage1_episodes: int = 50_000
    ggn_train_in_stage2: bool = True
    # Graph training (Adam, minibatch from the last `graph_window` samples, one update per 4 team steps).
    graph_lr: float = 1e-4
    graph_batch: int = 64
    graph_window: int = 100_000
    graph_update_every: int = 4
    # a departure, off by default: docs/PROTOCOL.md#departure-event-minibatch
    graph_event_share: float = 0.0  # share of each graph minibatch drawn from samples holding an event (0: uniform)
    # a departure, off by default: docs/PROTOCOL.md#departure-event-label
    event_label: str = "after"  # the graph an event labels: "after" W_t (the paper's rule), "before" W_{t-1}
    graph_curve_block: int = 1_000  # episodes per point of the graph-loss curve
    probe_games: int = 100  # fixed games scoring the graph network at each stage-1 block's end (0: none)
    # DDPG with Gumbel-softmax (docs/PROTOCOL.md#gumbel-ddpg).
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 1e-3
    replay_capacity: int = 1_000_000  # team steps
    batch_size: int = 64
    warmup_steps: int = 10_000  # stage-2 team steps of uniformly random actions before the first update
    eps_start: float = 1.0
    eps_end: float = 0.1
    exploration_episodes: int | None = 10_000  # stage-2 episodes of the eps decay; None: 10% of stage 2
    total_episodes: int | None = None  # the run's length (set by the training harness)
    ddpg_update_every: int = 1  # team steps per gradient step
    gumbel_tau: float = 1.0
    # a departure, off by default: docs/PROTOCOL.md#departure-straight-through (the hard one-hot Gumbel action with
    # the soft sample's gradient, when acting and in the DDPG update)
    straight_through: bool = False
    logit_penalty: float = 1e-3
    # A departure from the paper, off in every profile: mask the actor's actions of certain death (the action
    # filter, magnet.agents.action_filter) when acting, exploring and in the DDPG update (learner module docstring).
    action_filter: bool = False


PROFILES = {
    "paper": MAGnetConfig(profile="paper"),
    "cpu": MAGnetConfig(
        profile="cpu",
        stage1_episodes=200,
        graph_curve_block=20,
        probe_games=50,
        replay_capacity=200_000,
        exploration_episodes=None,
        ddpg_update_every=4,
        tau=0.01,  # docs/PROTOCOL.md#cpu-departures: a few hundred updates at 1e-3 leave targets ~60% initial
        warmup_steps=1_000,  # docs/PROTOCOL.md#cpu-departures: stage 2 at the cpu scale is ~2,000 team steps
    ),
}


EVENT_LABELS = ("after", "before")  # `event_label`'s values (docs/PROTOCOL.md#departure-event-label)


class Switches(NamedTuple):
    """A variant's three modules: the graph network's form (SA), one graph for the team (GS), the actor's (MG)."""

    self_attention: bool
    graph_sharing: bool
    message_generation: bool


SWITCHES = Switches._fields
SWITCH_LABELS = Switches("SA", "GS", "MG")  # the paper's short names

# The eight registered variants, one per combination of the switches.
VARIANTS: dict[str, Switches] = {
    "magnet-sa-gs-mg": Switches(True, True, True),
    "magnet-sa-gs": Switches(True, True, False),
    "magnet-sa-mg": Switches(True, False, True),
    "magnet-sa": Switches(True, False, False),
    "magnet-gs-mg": Switches(False, True, True),
    "magnet-gs": Switches(False, True, False),
    "magnet-mg": Switches(False, False, True),
    "magnet": Switches(False, False, False),
}


def variant_description(name: str) -> str:
    """The variant's one line for `magnet-bench agents`: its three modules in words."""
    sa, gs, mg = VARIANTS[name]
    graph = "self-attention graph" if sa else "MLP graph network"
    sharing = "shared team graph" if gs else "individual graphs"
    actor = "message-passing actor" if mg else "MLP actor"
    return f"MAGnet: {graph}, {sharing}, {actor}"


def variant_descriptions() -> dict[str, str]:
    """Every variant's one line, in table order: what the agents' registry registers."""
    return {name: variant_description(name) for name in VARIANTS}
