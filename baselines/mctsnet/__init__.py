"""MCTSNet after Guez et al. 2018, adapted to team play: the paper's MCTSNet baseline (docs/PROTOCOL.md#mctsnet).

Each learner decision runs a learned search on a copy of the true engine
state: an embedding network gives every node a memory, a simulation policy
picks the actions that descend the tree, a gated backup network carries each
new node's memory up to the root, and a readout of the root memory is the
policy. The tree is expanded with the simulator itself: a child is the state
after one engine step with the searcher's action and the heuristic agent's
choices for its teammate and both opponents. MCTSNet is therefore a
model-based agent with full-state search: the root copy holds agents and
bombs outside the searcher's view (only the items hidden under wood are
removed), a privilege the other agents lack, and reports say so.

The search needs the engine state, which `act` does not get: the harness
calls `bind_env(env)` with the batch's `BatchedPommerman` before a round (the
training harness) or before the first game (the evaluation loop), and `act`
then searches from games `env` holds. All trees of a call are searched
together on one private batch holding every node's state: each simulation is
one descent kernel, one engine step, one heuristic-agent call and one network
call for the new nodes of every tree, and a backup call per tree level.

Training is on-policy policy gradient (docs/PROTOCOL.md#mctsnet-training): after B complete episodes every
stored tree is replayed from its stored node inputs with gradients, end to
end through the readout, the backups and the embeddings; the simulation
policy gets REINFORCE with the anytime credit (the decrease of the readout
loss each simulation brings, discounted geometrically). All search
randomness of a decision (simulation-policy draws, the heuristic models'
streams, the executed-action draw) comes from one SeedSequence keyed by the
run seed, the episode, the step and the seat, so results do not depend on
batch size or slot.

`action_filter` (off by default, a departure from the paper) masks the searcher's actions of certain death at
the root and at every simulated node, exploring and greedy (the learner's module docstring says how).

The package, one module per part:

- `config`: `MCTSNetConfig`, its two profiles and the keys of the run's seed (torch-free);
- `network`: the four networks (embedding, simulation policy, backup, readout);
- `features`: what a node stores of its state and the E_4 planes the networks read from it;
- `search`: the batched search on a private engine, the recomputation of stored trees and the search's draws;
- `store`: the stored decisions and their discounted returns;
- `acting`: the per-slot state shared by the learner and its greedy player, and the greedy player;
- `learner`: the learner, trained end to end by on-policy policy gradient.
"""

from .acting import Acting, MCTSNetPlayer
from .config import EVAL_SEARCH_KEY, INIT_KEY, PROFILES, TRAIN_SEARCH_KEY, MCTSNetConfig
from .features import BOARD, MAPS_KEPT, node_inputs, node_tensors, planes_e4
from .learner import MCTSNetLearner
from .network import MCTSNet
from .search import (
    Search,
    SearchResult,
    backup_paths,
    choose,
    eval_keys,
    replay_trees,
    search_draws,
    seed_streams,
    simulation_outcomes,
)
from .store import DecisionStore, returns

__all__ = [
    "BOARD",
    "EVAL_SEARCH_KEY",
    "INIT_KEY",
    "MAPS_KEPT",
    "PROFILES",
    "TRAIN_SEARCH_KEY",
    "Acting",
    "DecisionStore",
    "MCTSNet",
    "MCTSNetConfig",
    "MCTSNetLearner",
    "MCTSNetPlayer",
    "Search",
    "SearchResult",
    "backup_paths",
    "choose",
    "eval_keys",
    "node_inputs",
    "node_tensors",
    "planes_e4",
    "replay_trees",
    "returns",
    "search_draws",
    "seed_streams",
    "simulation_outcomes",
]
