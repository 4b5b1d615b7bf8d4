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
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from numba import njit
from torch import nn

from baselines.heuristic import HeuristicAgent
from magnet.agents.base import Agent, Learner, TrainStep
from magnet.agents.blocks import Tower
from magnet.agents.encodings import NUM_E4_CHANNELS, RELATIVE_CODES
from magnet.agents.learning import (
    checkpoint_parts,
    make_config,
    resolve_device,
    restore_parts,
    seed_sequence,
    seeded_init,
)
from magnet.pommerman import BatchedPommerman, GameStreams, Observations
from magnet.pommerman.constants import A_ALIVE, A_COL, A_ROW, NUM_ACTIONS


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
BOARD = 11
MAPS_KEPT = 3  # relative board, bomb blast strength, bomb life: what E_4 reads besides the position
_F = np.float32
_OTHERS = np.array([[b for b in range(4) if b != s] for s in range(4)], dtype=np.int64)  # the three other seats
_ONE_HOT = np.vstack([np.zeros((1, NUM_ACTIONS), _F), np.eye(NUM_ACTIONS, dtype=_F)])  # row a + 1; -1 -> zeros


# -- networks (docs/PROTOCOL.md#mctsnet-networks) --------------------------------------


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


# -- node inputs -------------------------------------------------------------------


def node_inputs(env: BatchedPommerman, games: np.ndarray, seats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a node stores of its state: the seat's int8 maps (relative board, blast strength, life) and position."""
    maps = np.empty((len(games), MAPS_KEPT, BOARD, BOARD), dtype=np.int8)
    position = np.empty((len(games), 2), dtype=np.int8)
    _node_inputs(env.observations.maps, env.agents, games, seats, RELATIVE_CODES, maps, position)
    return maps, position


@njit(cache=True)
def _node_inputs(obs_maps, agents, games, seats, relative, maps, position):
    for i in range(games.shape[0]):
        g = games[i]
        s = seats[i]
        for r in range(BOARD):
            for c in range(BOARD):
                maps[i, 0, r, c] = relative[s, obs_maps[g, s, 0, r, c]]
                maps[i, 1, r, c] = obs_maps[g, s, 1, r, c]
                maps[i, 2, r, c] = obs_maps[g, s, 2, r, c]
        position[i, 0] = agents[g, s, A_ROW]
        position[i, 1] = agents[g, s, A_COL]


def planes_e4(maps: np.ndarray, position: np.ndarray) -> np.ndarray:
    """E_4 (float32[n, 4, 11, 11]) from stored node inputs, with the arithmetic of `encode_e4`."""
    n = len(maps)
    out = np.zeros((n, NUM_E4_CHANNELS, BOARD, BOARD), _F)
    out[:, 0] = maps[:, 0].astype(_F) / _F(12)
    out[:, 1] = np.minimum(maps[:, 1].astype(_F) / _F(10), _F(1))
    out[:, 2] = maps[:, 2].astype(_F) / _F(10)
    pos = position.astype(np.intp)
    out[np.arange(n), 3, pos[:, 0], pos[:, 1]] = 1
    return out


def _tensors(maps: np.ndarray, position: np.ndarray, action: np.ndarray, device) -> tuple[torch.Tensor, torch.Tensor]:
    planes = torch.from_numpy(planes_e4(maps, position)).to(device)
    one_hot = torch.from_numpy(_ONE_HOT[action.astype(np.intp) + 1]).to(device)
    return planes, one_hot


# -- search (docs/PROTOCOL.md#mctsnet-search) ------------------------------------------------


@njit(cache=True)
def seed_streams(mt, pos, slots, seeds):
    """Fill the Mersenne Twister words of `slots` from 64-bit seeds (splitmix64) and start at word 0.

    A heuristic model in the tree then draws from a stream fixed by the search's
    seed; filling the state directly costs a fraction of `random.seed`'s
    initialisation, which would dominate a simulated step."""
    for i in range(slots.shape[0]):
        g = slots[i]
        z = seeds[i]
        for k in range(mt.shape[1] // 2):
            z += np.uint64(0x9E3779B97F4A7C15)
            x = z
            x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            x ^= x >> np.uint64(31)
            mt[g, 2 * k] = np.uint32(x & np.uint64(0xFFFFFFFF))
            mt[g, 2 * k + 1] = np.uint32(x >> np.uint64(32))
        pos[g] = 0


@njit(cache=True)
def _prepare_models(src, dst, recent, nrecent, prev_dir, agents, model_seats, acting):
    """The heuristic models of new nodes start from their parent's memory and act where they are alive."""
    for i in range(dst.shape[0]):
        a = src[i]
        b = dst[i]
        for s in range(4):
            for k in range(recent.shape[2]):
                recent[b, s, k] = recent[a, s, k]
            nrecent[b, s] = nrecent[a, s]
            prev_dir[b, s] = prev_dir[a, s]
        for j in range(3):
            acting[b, j] = agents[b, model_seats[b, j], A_ALIVE] == 1


@njit(cache=True)
def _joint_actions(dst, seats, action, model_seats, model_actions, acting, actions):
    """actions[dst] = the searcher's action and the models' choices (rows of other slots stay Stop)."""
    for i in range(dst.shape[0]):
        b = dst[i]
        actions[b, seats[i]] = action[i]
        for j in range(3):
            actions[b, model_seats[b, j]] = model_actions[b, j]
            acting[b, j] = False


@njit(cache=True)
def simulation_outcomes(dst, seats, rewards, done, agents, actions, reward, terminal, own_outcome):
    """Edge reward and terminal flag of each new node (game over or searcher dead); clears the joint actions.
    With `own_outcome` (the task's rule, docs/PROTOCOL.md#tasks) a searcher that died scores -1."""
    for i in range(dst.shape[0]):
        b = dst[i]
        dead = agents[b, seats[i], A_ALIVE] == 0
        reward[i] = -1.0 if (own_outcome and dead) else rewards[b, seats[i]]
        terminal[i] = done[b] or dead
        for k in range(4):
            actions[b, k] = 0


@njit(cache=True)
def _sample(p, u):
    """Inverse-CDF draw from probabilities p with uniform u (the last action with mass takes rounding slack)."""
    total = 0.0
    for a in range(p.shape[0]):
        total += p[a]
    x = u * total
    acc = 0.0
    last = 0
    for a in range(p.shape[0]):
        if p[a] > 0:
            last = a
            acc += p[a]
            if x < acc:
                return a
    return last


@njit(cache=True)
def _sample_rows(p, u, out):
    for i in range(p.shape[0]):
        out[i] = _sample(p[i], u[i])


@njit(cache=True)
def _descend(m, uniforms, probs, children, terminal, n_nodes, node_action, paths, path_len, expand):
    """Simulation m of every tree: descend with the simulation policy until a new child or a terminal node.

    Writes the path (root first) and its length; for each tree that expands,
    a row (tree, parent, new node, action) of `expand`; returns their number.
    Draw d of simulation m of tree t is uniforms[t, m, d], whatever the batch.
    """
    n_exp = 0
    for t in range(children.shape[0]):
        node = 0
        d = 0
        paths[t, m, 0] = 0
        while not terminal[t, node]:
            a = _sample(probs[t, node], uniforms[t, m, d])
            d += 1
            c = children[t, node, a]
            if c >= 0:
                paths[t, m, d] = c
                node = c
                continue
            new = n_nodes[t]
            n_nodes[t] = new + 1
            children[t, node, a] = new
            node_action[t, new] = a
            paths[t, m, d] = new
            expand[n_exp, 0] = t
            expand[n_exp, 1] = node
            expand[n_exp, 2] = new
            expand[n_exp, 3] = a
            n_exp += 1
            break
        path_len[t, m] = d + 1
    return n_exp


def backup_paths(net: MCTSNet, H: torch.Tensor, path: np.ndarray, length: np.ndarray, action, reward) -> torch.Tensor:
    """Back one simulation's paths up, leaf to root, for all trees at once: one beta call per tree level.

    H is [T, K, d] (node memories); path int[T, K] (-1 padded), length int[T];
    action int[T, K] and reward float[T, K] (tensors) belong to the edge into
    each node. Returns the new H (out of place, so gradients flow)."""
    device = H.device
    for j in range(int(length.max()) - 1):
        t = np.flatnonzero(length > j + 1)
        i = length[t] - 1 - j
        child = path[t, i].astype(np.int64)
        parent = path[t, i - 1].astype(np.int64)
        tt, cc, pp = (torch.from_numpy(x).to(device) for x in (t.astype(np.int64), child, parent))
        a = action[tt, cc]
        one_hot = F.one_hot(a.clamp_min(0), NUM_ACTIONS).to(H.dtype)
        new = net.backup(H[tt, pp], H[tt, cc], reward[tt, cc], one_hot)
        H = H.index_put((tt, pp), new)
    return H


@dataclass
class SearchResult:
    """The readout of each tree after M simulations and the tree itself, as stored for training."""

    logits: torch.Tensor  # [T, 6] pi_M logits
    value: torch.Tensor  # [T]
    tree: dict  # numpy arrays, one row per tree (see Search.run)
    children: np.ndarray  # int[T, K, 6]: child node per (node, action), -1 where none
    memory: torch.Tensor  # [T, K, d] node memories after the last backup


class Search:
    """Batched MCTSNet search for many trees on one private `BatchedPommerman` holding every node's state."""

    def __init__(self, net: MCTSNet, simulations: int, device: torch.device) -> None:
        self.net = net
        self.M = int(simulations)
        self.K = self.M + 1  # nodes per tree at most: the root and one per simulation
        self.device = device
        self.env: BatchedPommerman | None = None
        self.heuristic: HeuristicAgent | None = None
        self.capacity = 0  # trees
        self.timing = {"engine": 0.0, "heuristic": 0.0, "network": 0.0, "search": 0.0, "expansions": 0, "trees": 0}
        self.clock = time.perf_counter  # the benchmark may count thread CPU time instead
        self.own_outcome = False  # score a dead searcher -1 (the task's reward rule, see Learner.reward_rule)

    def _ensure(self, trees: int, full_observability: bool) -> None:
        env = self.env
        if env is not None and trees <= self.capacity and env.full_observability == full_observability:
            return
        self.capacity = max(trees, self.capacity)
        slots = self.capacity * self.K
        self.env = BatchedPommerman(slots, full_observability=full_observability, auto_reset=False, seeds=[0] * slots)
        self.heuristic = HeuristicAgent(slots)
        self._model_seats = np.tile(np.array([1, 2, 3], dtype=np.int64), (slots, 1))

    @torch.inference_mode()
    def _new_nodes(self, maps: np.ndarray, position: np.ndarray, action: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
        """Memories and simulation-policy probabilities of new nodes (networks in eval mode)."""
        planes, one_hot = _tensors(maps, position, action, self.device)
        h = self.net.embed(planes, one_hot)
        p = torch.softmax(self.net.sim_logits(planes, one_hot), dim=1)
        return h, p.double().cpu().numpy()

    @torch.inference_mode()
    def run(self, env: BatchedPommerman, games: np.ndarray, seats: np.ndarray, prev: np.ndarray, draws) -> SearchResult:
        """Search M simulations from games[t] of `env` for the searcher on seats[t] (previous action prev[t]).

        `draws` = (uniforms float[T, M, M], stream seeds uint64[T, M]): the
        simulation-policy draws and the heuristic models' stream seeds.
        """
        clock = self.clock
        t_start = clock()
        net, M, K, dev = self.net, self.M, self.K, self.device
        if net.training:  # searching reads running BN statistics
            net.eval()
        uniforms, stream_seeds = draws
        T = len(games)
        games = np.asarray(games, dtype=np.int64)
        seats = np.asarray(seats, dtype=np.int64)
        self._ensure(T, env.full_observability)
        te, heur = self.env, self.heuristic
        root = np.arange(T, dtype=np.int64) * K
        t0 = clock()
        te.copy_games(env, games, root)
        te.items[root] = 0  # the searcher must not see under wood: hidden items are not in its model
        te.finished[:] = True  # only the slots being expanded are unfinished, during their step
        self.timing["engine"] += clock() - t0
        for name in ("recent", "nrecent", "prev_dir"):  # heuristic models start with empty memory at the root
            getattr(heur, name)[root] = 0
        model_seats = self._model_seats
        model_seats[: T * K] = np.repeat(_OTHERS[seats], K, axis=0)  # the three seats the models play, per slot

        tree = {
            "maps": np.zeros((T, K, MAPS_KEPT, BOARD, BOARD), np.int8),
            "position": np.zeros((T, K, 2), np.int8),
            "action": np.full((T, K), -1, np.int8),  # edge action into the node; the root's previous action
            "reward": np.zeros((T, K), np.float32),  # team reward on the edge into the node
            "terminal": np.zeros((T, K), np.bool_),
            "n_nodes": np.ones(T, np.int64),
            "paths": np.full((T, M, K), -1, np.int8),
            "path_len": np.zeros((T, M), np.int64),
        }
        children = np.full((T, K, NUM_ACTIONS), -1, np.int64)
        probs = np.zeros((T, K, NUM_ACTIONS), np.float64)
        tree["action"][:, 0] = prev
        maps, position = node_inputs(te, root, seats)
        tree["maps"][:, 0], tree["position"][:, 0] = maps, position
        t0 = clock()
        h, p = self._new_nodes(maps, position, tree["action"][:, 0])
        H = torch.zeros((T, K, h.shape[1]), dtype=h.dtype, device=dev)
        H[:, 0] = h
        probs[:, 0] = p
        self.timing["network"] += clock() - t0
        expand = np.zeros((T, 4), np.int64)
        actions = np.zeros((te.num_games, 4), np.int64)
        acting = np.zeros((te.num_games, 3), np.bool_)
        edge_action = torch.from_numpy(tree["action"].astype(np.int64)).to(dev)
        edge_reward = torch.from_numpy(tree["reward"]).to(dev)
        for m in range(M):
            n = _descend(m, uniforms, probs, children, tree["terminal"], tree["n_nodes"], tree["action"],
                         tree["paths"], tree["path_len"], expand)  # fmt: skip
            if n:
                t, parent, new, a = (x.copy() for x in expand[:n].T)
                s = seats[t]
                src, dst = t * K + parent, t * K + new
                t0 = clock()
                te.copy_games(te, src, dst)
                seed_streams(te.mt, te.mt_pos, dst, stream_seeds[t, m])
                _prepare_models(src, dst, heur.recent, heur.nrecent, heur.prev_dir, te.agents, model_seats, acting)
                t1 = clock()
                out = heur.act(te.observations, model_seats, acting, te.streams)
                t2 = clock()
                _joint_actions(dst, s, a, model_seats, out, acting, actions)
                te.finished[dst] = False
                res = te.step(actions)
                te.finished[dst] = True
                reward = np.empty(n, np.float32)
                terminal = np.empty(n, np.bool_)
                simulation_outcomes(
                    dst, s, res.rewards, res.done, te.agents, actions, reward, terminal, self.own_outcome
                )
                tree["reward"][t, new] = reward
                tree["terminal"][t, new] = terminal
                maps, position = node_inputs(te, dst, s)
                tree["maps"][t, new], tree["position"][t, new] = maps, position
                t3 = clock()
                h, p = self._new_nodes(maps, position, a)
                tt, nn_ = torch.from_numpy(t).to(dev), torch.from_numpy(new).to(dev)
                H[tt, nn_] = h
                probs[t, new] = p
                edge_action[tt, nn_] = torch.from_numpy(a).to(dev)
                edge_reward[tt, nn_] = torch.from_numpy(reward).to(dev)
                self.timing["engine"] += (t1 - t0) + (t3 - t2)
                self.timing["heuristic"] += t2 - t1
                self.timing["expansions"] += n
                self.timing["network"] += clock() - t3
            t0 = clock()
            H = backup_paths(net, H, tree["paths"][:, m], tree["path_len"][:, m], edge_action, edge_reward)
            self.timing["network"] += clock() - t0
        t0 = clock()
        logits, value = net.readout(H[:, 0])
        self.timing["network"] += clock() - t0
        self.timing["search"] += clock() - t_start
        self.timing["trees"] += T
        return SearchResult(logits, value, tree, children, H)


def replay_trees(net: MCTSNet, tree: dict, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Recompute stored trees from their node inputs, without the engine: the same memories, backups and readouts.

    Returns (readout logits [N, M+1, 6] after 0..M simulations, value [N] of the
    final root memory, summed log pi_sim of each simulation's descent [N, M]).
    The networks' mode (train: batch statistics) is the caller's."""
    n_nodes = tree["n_nodes"]
    N, K = tree["action"].shape
    M = K - 1
    ti, ki = np.nonzero(np.arange(K)[None, :] < n_nodes[:, None])
    planes, one_hot = _tensors(tree["maps"][ti, ki], tree["position"][ti, ki], tree["action"][ti, ki], device)
    h0 = net.embed(planes, one_hot)
    log_sim = torch.log_softmax(net.sim_logits(planes, one_hot), dim=1)
    index = (torch.from_numpy(ti).to(device), torch.from_numpy(ki).to(device))
    H = torch.zeros((N, K, h0.shape[1]), dtype=h0.dtype, device=device).index_put(index, h0)
    S = torch.zeros((N, K, NUM_ACTIONS), dtype=log_sim.dtype, device=device).index_put(index, log_sim)
    edge_action = torch.from_numpy(tree["action"].astype(np.int64)).to(device)
    edge_reward = torch.from_numpy(tree["reward"].astype(np.float32)).to(device)
    logits = [net.readout(H[:, 0])[0]]
    for m in range(M):
        H = backup_paths(net, H, tree["paths"][:, m], tree["path_len"][:, m], edge_action, edge_reward)
        logits.append(net.readout(H[:, 0])[0])
    value = net.readout(H[:, 0])[1]
    # each simulation's policy decisions: (path[i], action into path[i + 1]) along its descent
    paths = tree["paths"].astype(np.int64)
    parent, child = paths[:, :, :-1], paths[:, :, 1:]
    valid = child >= 0
    rows = np.broadcast_to(np.arange(N)[:, None, None], child.shape)
    taken = np.where(valid, tree["action"][rows, np.maximum(child, 0)], 0).astype(np.int64)

    def put(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(device)

    lp = S[put(rows), put(np.maximum(parent, 0)), put(taken)] * put(valid.astype(np.float32))
    return torch.stack(logits, dim=1), value, lp.sum(dim=2)


def search_draws(seed: int, keys: np.ndarray, simulations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per tree, from SeedSequence(seed, (LEARNER_STREAM, *keys[t])): the simulation-policy uniforms
    [T, M, M], the heuristic models' stream seeds [T, M] and the uniform of the executed-action draw [T]."""
    M = int(simulations)
    T = len(keys)
    words = np.empty((T, M * M + M + 1), np.uint64)
    for t in range(T):
        words[t] = seed_sequence(seed, *keys[t]).generate_state(M * M + M + 1, np.uint64)
    uniforms = (words >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
    return uniforms[:, : M * M].reshape(T, M, M), words[:, M * M : M * M + M].copy(), uniforms[:, -1]


def eval_keys(env: BatchedPommerman, games: np.ndarray, seats: np.ndarray) -> np.ndarray:
    """Search keys for evaluation, where episodes have no index: the game's own stream state (a function of its
    seed and history, not of its slot or batch), its step and the seat."""
    words = env.mt[games, :4].astype(np.int64)
    return np.column_stack(
        [np.full(len(games), EVAL_SEARCH_KEY), words, env.mt_pos[games], env.step_count[games], seats]
    )


def _choose(logits: torch.Tensor, u: np.ndarray | None) -> np.ndarray:
    """argmax (u None) or the inverse-CDF sample of softmax(logits) with uniforms u."""
    if u is None:
        return logits.argmax(dim=1).cpu().numpy().astype(np.int64)
    p = torch.softmax(logits.double(), dim=1).cpu().numpy()
    out = np.empty(len(p), np.int64)
    _sample_rows(p, np.asarray(u, np.float64), out)
    return out


# -- stored decisions -----------------------------------------------------------------


class DecisionStore:
    """Every stored learner decision: its tree, executed action, seat column, episode and reward, in time order."""

    def __init__(self, simulations: int) -> None:
        M, K = int(simulations), int(simulations) + 1
        self.fields = {
            "maps": ((K, MAPS_KEPT, BOARD, BOARD), np.int8),
            "position": ((K, 2), np.int8),
            "action": ((K,), np.int8),
            "reward": ((K,), np.float32),
            "terminal": ((K,), np.bool_),
            "n_nodes": ((), np.int64),
            "paths": ((M, K), np.int8),
            "path_len": ((M,), np.int64),
            "executed": ((), np.int64),
            "episode": ((), np.int64),
            "column": ((), np.int64),
            "step_reward": ((), np.float32),
        }
        self.size = 0
        self.data = {k: np.zeros((64, *shape), dtype) for k, (shape, dtype) in self.fields.items()}

    def add(self, **columns: np.ndarray) -> np.ndarray:
        n = len(columns["executed"])
        while self.size + n > len(self.data["executed"]):
            for k, v in self.data.items():
                self.data[k] = np.concatenate([v, np.zeros_like(v)])
        ids = np.arange(self.size, self.size + n)
        for k in self.fields:
            self.data[k][ids] = columns[k]
        self.size += n
        return ids

    def get(self, ids: np.ndarray) -> dict[str, np.ndarray]:
        return {k: v[ids] for k, v in self.data.items()}

    def remove(self, ids: np.ndarray) -> np.ndarray:
        """Drop these decisions; the new id of every old one (-1 for the dropped)."""
        keep = np.ones(self.size, np.bool_)
        keep[ids] = False
        new_id = np.full(self.size, -1, np.int64)
        new_id[keep] = np.arange(int(keep.sum()))
        for v in self.data.values():
            kept = v[: self.size][keep]
            v[: len(kept)] = kept
        self.size = int(keep.sum())
        return new_id

    def state_dict(self) -> dict:
        return {k: v[: self.size].copy() for k, v in self.data.items()}

    def load_state_dict(self, state: dict) -> None:
        self.size = 0
        self.data = {k: np.zeros((64, *shape), dtype) for k, (shape, dtype) in self.fields.items()}
        if len(state["executed"]):
            self.add(**state)


@njit(cache=True)
def _discounted_returns(key, reward, gamma):
    """G_i = r_i + gamma G_next within each run of equal key (decisions of one seat's episode, in time order)."""
    n = key.shape[0]
    out = np.zeros(n, np.float64)
    for i in range(n - 1, -1, -1):
        out[i] = reward[i]
        if i + 1 < n and key[i + 1] == key[i]:
            out[i] += gamma * out[i + 1]
    return out


def returns(episode: np.ndarray, column: np.ndarray, reward: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted returns of decisions in time order, per (episode, seat column)."""
    key = episode * 2 + column
    order = np.argsort(key, kind="stable")
    out = np.empty(len(key), np.float64)
    out[order] = _discounted_returns(key[order], reward[order].astype(np.float64), float(gamma))
    return out


# -- players ---------------------------------------------------------------------------


class _Acting:
    """Per-slot state and the bound env shared by the learner and its greedy player."""

    def __init__(self, search: Search) -> None:
        self.search = search
        self.env: BatchedPommerman | None = None
        self.prev = np.full((0, 2), -1, np.int64)

    def bind(self, env: BatchedPommerman) -> None:
        self.env = env

    def slots(self, B: int, k: int) -> None:
        if self.prev.shape[0] < B or self.prev.shape[1] != k:
            prev = np.full((B, k), -1, np.int64)
            r, c = min(B, self.prev.shape[0]), min(k, self.prev.shape[1])
            prev[:r, :c] = self.prev[:r, :c]
            self.prev = prev

    def clear(self, games: np.ndarray) -> None:
        games = np.atleast_1d(np.asarray(games))
        if games.dtype == np.bool_:
            games = np.flatnonzero(games)
        if games.size:
            self.slots(int(games.max()) + 1, max(self.prev.shape[1], 2))
            self.prev[games] = -1

    def bound(self, obs: Observations) -> BatchedPommerman:
        env = self.env
        if env is None:
            raise RuntimeError("MCTSNet searches the engine state: call bind_env(env) with the games' env first")
        if obs is not env.observations:
            raise ValueError("act's observations are not those of the bound env: call bind_env with their env")
        return env


class MCTSNetPlayer(Agent):
    """The greedy MCTSNet: argmax of the readout after M simulations (the simulation policy still samples)."""

    description = "MCTSNet greedy player: model-based, full-state search (docs/PROTOCOL.md#mctsnet)"

    def __init__(
        self, net: MCTSNet, simulations: int, seed: int, device: torch.device, own_outcome: bool = False
    ) -> None:
        self.net, self.seed, self.device = net, int(seed), device
        self.M = int(simulations)
        self.acting = _Acting(Search(net, simulations, device))
        self.acting.search.own_outcome = bool(own_outcome)

    def bind_env(self, env: BatchedPommerman) -> None:
        """Search from the states of `env`, whose observations `act` receives."""
        self.acting.bind(env)

    def reset(self, games: np.ndarray) -> None:
        self.acting.clear(games)

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        env = self.acting.bound(obs)
        seats = np.asarray(seats, dtype=np.int64)
        acting = np.asarray(acting, dtype=np.bool_)
        B, k = seats.shape
        self.acting.slots(B, k)
        out = np.zeros((B, k), np.int64)
        g, j = np.nonzero(acting)
        if len(g):
            s = seats[g, j]
            uniforms, stream_seeds, _ = search_draws(self.seed, eval_keys(env, g, s), self.M)
            res = self.acting.search.run(env, g, s, self.acting.prev[g, j], (uniforms, stream_seeds))
            out[g, j] = _choose(res.logits, None)
            self.acting.prev[g, j] = out[g, j]
        return out


class MCTSNetLearner(Learner):
    """MCTSNet (Guez et al. 2018): learned search over the simulator, trained end to end by policy gradient.

    `bind_env(env)` must be called with the env whose observations `act`
    receives (the harness does, before every round); the search copies its
    games' states (see the module docstring).
    """

    description = "MCTSNet after Guez et al. 2018: model-based, full-state search (docs/PROTOCOL.md#mctsnet)"

    def __init__(self, profile: str = "cpu", seed: int = 0, device: str = "cpu", **overrides) -> None:
        self.config: MCTSNetConfig = make_config(PROFILES, profile, overrides)
        c = self.config
        if c.simulations < 1:
            raise ValueError(f"simulations must be at least 1, got {c.simulations}")
        self.seed = int(seed)
        self.device = resolve_device(device)
        with seeded_init(self.seed, INIT_KEY):
            self.net = MCTSNet(c)
        self.net.to(self.device).eval()
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=c.learning_rate)
        self.acting = _Acting(Search(self.net, c.simulations, self.device))
        self.store = DecisionStore(c.simulations)
        self.training = True
        self.slot_episode = np.zeros(0, np.int64)
        self.pending = np.full((0, 2), -1, np.int64)  # stored decision awaiting its reward, per slot and column
        self.completed: list[int] = []  # finished episodes not yet learned from, in order of completion
        self.updates = 0
        self.log: list[dict] = []

    # -- Learner hooks -------------------------------------------------------------

    def bind_env(self, env: BatchedPommerman) -> None:
        """Search from the states of `env`, whose observations `act` receives."""
        self.acting.bind(env)

    def reward_rule(self, own_outcome: bool) -> None:
        """The search scores simulated outcomes by the task's rule, in training and in the greedy player."""
        super().reward_rule(own_outcome)
        self.acting.search.own_outcome = self.own_outcome

    def train(self) -> None:
        self.training = True

    def eval(self) -> None:
        self.training = False

    def _grow(self, B: int) -> None:
        self.acting.slots(B, 2)
        if len(self.slot_episode) < B:
            n = len(self.slot_episode)
            self.slot_episode = np.concatenate([self.slot_episode, np.arange(n, B, dtype=np.int64)])
            self.pending = np.concatenate([self.pending, np.full((B - n, 2), -1, np.int64)])

    def reset(self, games: np.ndarray) -> None:
        games = np.atleast_1d(np.asarray(games, dtype=np.int64))
        if games.size:
            self._grow(int(games.max()) + 1)
            self.acting.clear(games)
            self.pending[games] = -1

    def start_round(self, first_episode: int, num_episodes: int) -> None:
        n = int(num_episodes)
        self._grow(n)
        self.slot_episode[:n] = int(first_episode) + np.arange(n)
        self.reset(np.arange(n))

    def act(self, obs: Observations, seats: np.ndarray, acting: np.ndarray, streams: GameStreams) -> np.ndarray:
        """Search for every acting seat; training samples a_t from pi_M and stores the tree, eval takes argmax."""
        env = self.acting.bound(obs)
        seats = np.asarray(seats, dtype=np.int64)
        acting = np.asarray(acting, dtype=np.bool_)
        B = seats.shape[0]
        self._grow(B)
        out = np.zeros((B, seats.shape[1]), np.int64)
        g, j = np.nonzero(acting)
        if not len(g):
            return out
        s = seats[g, j]
        M = self.config.simulations
        if self.training:
            e = self.slot_episode[g]
            keys = np.column_stack([np.full(len(g), TRAIN_SEARCH_KEY), e, env.step_count[g], s])
        else:
            keys = eval_keys(env, g, s)
        uniforms, stream_seeds, u_act = search_draws(self.seed, keys, M)
        res = self.acting.search.run(env, g, s, self.acting.prev[g, j], (uniforms, stream_seeds))
        a = _choose(res.logits, u_act if self.training else None)
        if self.training:
            ids = self.store.add(**res.tree, executed=a, episode=e, column=j, step_reward=np.zeros(len(g), _F))
            self.pending[g, j] = ids
        out[g, j] = a
        self.acting.prev[g, j] = a
        return out

    def observe(self, step: TrainStep) -> None:
        """Rewards of the decisions that completed; episodes that ended become ready for learning."""
        if not self.training:
            return
        B = step.seats.shape[0]
        self._grow(B)
        done = step.complete & (self.pending[:B] >= 0)
        ids = self.pending[:B][done]
        self.store.data["step_reward"][ids] = step.reward[done]
        self.pending[:B][done] = -1
        for g in np.flatnonzero(step.game_done):
            self.completed.append(int(step.episode[g]))

    def update(self) -> dict:
        """One gradient step on the first B completed episodes, once B have completed; else nothing."""
        c = self.config
        if not self.training or len(self.completed) < c.episodes_per_update:
            return {}
        episodes = self.completed[: c.episodes_per_update]
        self.completed = self.completed[c.episodes_per_update :]
        n = self.store.size
        ids = np.flatnonzero(np.isin(self.store.data["episode"][:n], episodes))
        batch = self.store.get(ids)
        G = returns(batch["episode"], batch["column"], batch["step_reward"], c.gamma)
        stats = self.learn(batch, G)
        new_id = self.store.remove(ids)
        live = self.pending >= 0
        self.pending[live] = new_id[self.pending[live]]
        self.updates += 1
        stats.update(update=self.updates, episodes=len(episodes), decisions=len(ids))
        self.log.append(stats)
        return stats

    def losses(self, tree: dict, executed: np.ndarray, G: np.ndarray) -> tuple[torch.Tensor, dict]:
        """Summed training losses of a chunk of stored decisions (readout policy gradient, value, entropy and the
        simulation policy's anytime REINFORCE; docs/PROTOCOL.md#mctsnet-training); networks in the caller's mode."""
        c, dev = self.config, self.device
        logits, value, sim_logp = replay_trees(self.net, tree, dev)
        logp = torch.log_softmax(logits, dim=2)  # [N, M+1, 6]
        a = torch.from_numpy(executed.astype(np.int64)).to(dev)
        ret = torch.from_numpy(G.astype(np.float32)).to(dev)
        lpa = logp.gather(2, a[:, None, None].expand(-1, logp.shape[1], 1))[:, :, 0]  # log pi_m(a_t), m = 0..M
        adv = ret - value.detach()
        pM = logp[:, -1].exp()
        entropy = -(pM * logp[:, -1]).sum(dim=1)
        readout = -(adv * lpa[:, -1]) - c.entropy_coef * entropy + c.value_coef * (value - ret) ** 2
        with torch.no_grad():
            lm = -(adv[:, None] * lpa)  # l_m, m = 0..M
            r = lm[:, :-1] - lm[:, 1:]  # r_m, m = 1..M: the loss decrease simulation m brought
            R = torch.zeros_like(r)
            acc = torch.zeros_like(r[:, 0])
            for m in range(r.shape[1] - 1, -1, -1):
                acc = r[:, m] + c.anytime_gamma * acc
                R[:, m] = acc
        sim = -(R * sim_logp).sum(dim=1)
        total = (readout + sim).sum()
        with torch.no_grad():
            stats = {
                "policy": float((-(adv * lpa[:, -1])).sum()),
                "value": float(((value - ret) ** 2).sum()),
                "entropy": float(entropy.sum()),
                "sim": float(sim.sum()),
                "anytime_gain": float(r.sum()),
            }
        return total, stats

    def learn(self, batch: dict, G: np.ndarray) -> dict:
        """Replay every stored tree with gradients (BN in train mode), mean loss over decisions, one Adam step."""
        c = self.config
        N = len(G)
        tree_keys = ("maps", "position", "action", "reward", "terminal", "n_nodes", "paths", "path_len")
        self.optimizer.zero_grad(set_to_none=True)
        totals: dict[str, float] = {}
        self.net.train()
        try:
            for lo in range(0, N, c.replay_trees):
                sl = slice(lo, lo + c.replay_trees)
                tree = {k: batch[k][sl] for k in tree_keys}
                loss, stats = self.losses(tree, batch["executed"][sl], G[sl])
                (loss / N).backward()
                for k, v in stats.items():
                    totals[k] = totals.get(k, 0.0) + v
        finally:
            self.net.eval()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), c.grad_clip)
        self.optimizer.step()
        out = {k: v / N for k, v in totals.items()}
        out.update(grad_norm=float(grad_norm), mean_return=float(np.mean(G)))
        return out

    def greedy_agent(self) -> Agent:
        net = copy.deepcopy(self.net).eval()
        return MCTSNetPlayer(net, self.config.simulations, self.seed, self.device, self.own_outcome)

    def curves(self) -> dict[str, list[dict]]:
        """Per-update losses and statistics (written by the harness next to the win-rate curve)."""
        return {"updates": list(self.log)}

    # -- checkpoints -------------------------------------------------------------------

    CHECKPOINT_PARTS = ("net", "optimizer", "store")

    def state_dict(self) -> dict:
        return checkpoint_parts(self, self.CHECKPOINT_PARTS) | {
            "seed": self.seed,
            "slot_episode": self.slot_episode.copy(),
            "pending": self.pending.copy(),
            "prev": self.acting.prev.copy(),
            "completed": list(self.completed),
            "updates": self.updates,
            "log": copy.deepcopy(self.log),
            "training": self.training,
        }

    def load_state_dict(self, state: dict) -> None:
        restore_parts(self, state, self.CHECKPOINT_PARTS, "MCTSNet")
        self.slot_episode = state["slot_episode"].copy()
        self.pending = state["pending"].copy()
        self.acting.prev = state["prev"].copy()
        self.completed = list(state["completed"])
        self.updates = int(state["updates"])
        self.log = copy.deepcopy(state["log"])
        self.training = bool(state["training"])
