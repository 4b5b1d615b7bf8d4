"""MCTSNet's search (docs/PROTOCOL.md#mctsnet-search): M simulations for many trees on copies of the engine state.

Also here: the recomputation of stored trees from their node inputs (what training replays) and the
search's random draws, which fix a decision's randomness whatever the batch.

With the action filter (`run`'s `safe`, the root's mask) every node's simulation policy is masked with the
filter's answer for the searcher on that node's state, as the searcher sees it (the root's from the game's
own observation, a new node's from the private engine's observation after its simulated step), so a
simulation never expands an action the filter removes; the readout's logits are masked with the root's mask.
The tree keeps the masks (`safe` bool[K, 6]) and the replay masks the same logits with them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F
from numba import njit

from baselines.heuristic import HeuristicAgent
from magnet.agents.action_filter import safe_actions
from magnet.agents.learning import masked, seed_sequence
from magnet.pommerman import BatchedPommerman, Observations
from magnet.pommerman.constants import A_ALIVE, NUM_ACTIONS

from .config import EVAL_SEARCH_KEY
from .features import BOARD, MAPS_KEPT, node_inputs, node_tensors
from .network import MCTSNet

_OTHERS = np.array([[b for b in range(4) if b != s] for s in range(4)], dtype=np.int64)  # the three other seats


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


def node_safe(env: BatchedPommerman, slots: np.ndarray, seats: np.ndarray) -> np.ndarray:
    """bool[n, 6]: the action filter of seat seats[i] on game slots[i] of `env`, from that game's observation
    (the filter runs on these games only, not on the private engine's every slot)."""
    obs = env.observations
    rows = Observations(**{f.name: getattr(obs, f.name)[slots] for f in fields(obs)})
    return safe_actions(rows, np.asarray(seats, np.int64)[:, None])[:, 0]


@dataclass
class SearchResult:
    """The readout of each tree after M simulations and the tree itself, as stored for training."""

    logits: torch.Tensor  # [T, 6] pi_M logits (with the action filter, masked with the root's mask)
    value: torch.Tensor  # [T]
    tree: dict  # numpy arrays, one row per tree (see _new_tree)
    children: np.ndarray  # int[T, K, 6]: child node per (node, action), -1 where none
    memory: torch.Tensor  # [T, K, d] node memories after the last backup


@dataclass
class _Trees:
    """One search's trees as they grow and the scratch rows of its simulated steps, held together so that planting
    the roots and each simulation's expansions work on the same arrays."""

    tree: dict  # the stored form (`_new_tree`)
    children: np.ndarray  # int[T, K, 6]: child node per (node, action), -1 where none
    probs: np.ndarray  # float64[T, K, 6]: simulation-policy probabilities per node
    H: torch.Tensor  # [T, K, d] node memories
    edge_action: torch.Tensor  # [T, K] tree["action"] on the device, for the backups
    edge_reward: torch.Tensor  # [T, K] tree["reward"] on the device
    expand: np.ndarray  # int[T, 4]: (tree, parent, new node, action) per expansion of a simulation
    actions: np.ndarray  # int[slots, 4]: joint actions of the slots being stepped, Stop elsewhere
    acting: np.ndarray  # bool[slots, 3]: which of a slot's heuristic models act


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
    def _new_nodes(
        self, maps: np.ndarray, position: np.ndarray, action: np.ndarray, safe: np.ndarray | None = None
    ) -> tuple[torch.Tensor, np.ndarray]:
        """Memories and simulation-policy probabilities of new nodes (networks in eval mode; the policy masked
        with the action filter's `safe` when given: a removed action has probability 0, never drawn)."""
        planes, one_hot = node_tensors(maps, position, action, self.device)
        h = self.net.embed(planes, one_hot)
        mask = None if safe is None else torch.from_numpy(safe).to(self.device)
        p = torch.softmax(masked(self.net.sim_logits(planes, one_hot), mask), dim=1)
        return h, p.double().cpu().numpy()

    @torch.inference_mode()
    def run(
        self,
        env: BatchedPommerman,
        games: np.ndarray,
        seats: np.ndarray,
        prev: np.ndarray,
        draws,
        safe: np.ndarray | None = None,
    ) -> SearchResult:
        """Search M simulations from games[t] of `env` for the searcher on seats[t] (previous action prev[t]).

        `draws` = (uniforms float[T, M, M], stream seeds uint64[T, M]): the
        simulation-policy draws and the heuristic models' stream seeds. `safe` bool[T, 6], the action filter's
        mask of each root (None: no filter), turns the filter on for the whole search (module docstring).
        """
        clock = self.clock
        t_start = clock()
        net = self.net
        if net.training:  # searching reads running BN statistics
            net.eval()
        uniforms, stream_seeds = draws
        T = len(games)
        games = np.asarray(games, dtype=np.int64)
        seats = np.asarray(seats, dtype=np.int64)
        self._ensure(T, env.full_observability)
        trees = self._plant(env, games, seats, prev, safe)
        tree = trees.tree
        for m in range(self.M):
            n = _descend(m, uniforms, trees.probs, trees.children, tree["terminal"], tree["n_nodes"], tree["action"],
                         tree["paths"], tree["path_len"], trees.expand)  # fmt: skip
            if n:
                self._expand(trees, n, seats, stream_seeds[:, m])
            t0 = clock()
            trees.H = backup_paths(net, trees.H, tree["paths"][:, m], tree["path_len"][:, m], trees.edge_action,
                                   trees.edge_reward)  # fmt: skip
            self.timing["network"] += clock() - t0
        t0 = clock()
        logits, value = net.readout(trees.H[:, 0])
        logits = masked(logits, None if safe is None else torch.from_numpy(safe).to(self.device))
        self.timing["network"] += clock() - t0
        self.timing["search"] += clock() - t_start
        self.timing["trees"] += T
        return SearchResult(logits, value, tree, trees.children, trees.H)

    def _plant(
        self, env: BatchedPommerman, games: np.ndarray, seats: np.ndarray, prev: np.ndarray, safe: np.ndarray | None
    ) -> _Trees:
        """Each tree's root: a copy of its game in the first of the tree's K slots, seen as the searcher sees it
        (with the action filter, the root's mask `safe` masks its simulation policy and is the tree's node 0's)."""
        clock, K, dev = self.clock, self.K, self.device
        T = len(games)
        te, heur = self.env, self.heuristic
        root = np.arange(T, dtype=np.int64) * K
        t0 = clock()
        te.copy_games(env, games, root)
        te.items[root] = 0  # the searcher must not see under wood: hidden items are not in its model
        te.finished[:] = True  # only the slots being expanded are unfinished, during their step
        self.timing["engine"] += clock() - t0
        for name in ("recent", "nrecent", "prev_dir"):  # heuristic models start with empty memory at the root
            getattr(heur, name)[root] = 0
        self._model_seats[: T * K] = np.repeat(_OTHERS[seats], K, axis=0)  # the three seats the models play, per slot
        tree = _new_tree(T, self.M, safe is not None)
        tree["action"][:, 0] = prev
        maps, position = node_inputs(te, root, seats)
        tree["maps"][:, 0], tree["position"][:, 0] = maps, position
        if safe is not None:
            tree["safe"][:, 0] = safe
        t0 = clock()
        h, p = self._new_nodes(maps, position, tree["action"][:, 0], safe)
        H = torch.zeros((T, K, h.shape[1]), dtype=h.dtype, device=dev)
        H[:, 0] = h
        probs = np.zeros((T, K, NUM_ACTIONS), np.float64)
        probs[:, 0] = p
        self.timing["network"] += clock() - t0
        return _Trees(
            tree=tree,
            children=np.full((T, K, NUM_ACTIONS), -1, np.int64),
            probs=probs,
            H=H,
            edge_action=torch.from_numpy(tree["action"].astype(np.int64)).to(dev),
            edge_reward=torch.from_numpy(tree["reward"]).to(dev),
            expand=np.zeros((T, 4), np.int64),
            actions=np.zeros((te.num_games, 4), np.int64),
            acting=np.zeros((te.num_games, 3), np.bool_),
        )

    def _expand(self, trees: _Trees, n: int, seats: np.ndarray, stream_seeds: np.ndarray) -> None:
        """The n new nodes of this simulation (rows of trees.expand): one engine step from the parent's state, with
        the searcher's edge action and the heuristic models' choices, then their memories and policies."""
        clock, K, dev = self.clock, self.K, self.device
        te, heur, model_seats, tree = self.env, self.heuristic, self._model_seats, trees.tree
        t, parent, new, a = (x.copy() for x in trees.expand[:n].T)
        s = seats[t]
        src, dst = t * K + parent, t * K + new
        t0 = clock()
        te.copy_games(te, src, dst)
        seed_streams(te.mt, te.mt_pos, dst, stream_seeds[t])
        _prepare_models(src, dst, heur.recent, heur.nrecent, heur.prev_dir, te.agents, model_seats, trees.acting)
        t1 = clock()
        out = heur.act(te.observations, model_seats, trees.acting, te.streams)
        t2 = clock()
        _joint_actions(dst, s, a, model_seats, out, trees.acting, trees.actions)
        te.finished[dst] = False
        res = te.step(trees.actions)
        te.finished[dst] = True
        reward = np.empty(n, np.float32)
        terminal = np.empty(n, np.bool_)
        simulation_outcomes(dst, s, res.rewards, res.done, te.agents, trees.actions, reward, terminal, self.own_outcome)
        tree["reward"][t, new] = reward
        tree["terminal"][t, new] = terminal
        maps, position = node_inputs(te, dst, s)
        tree["maps"][t, new], tree["position"][t, new] = maps, position
        safe = node_safe(te, dst, s) if "safe" in tree else None  # on the simulated state (engine's time)
        if safe is not None:
            tree["safe"][t, new] = safe
        t3 = clock()
        h, p = self._new_nodes(maps, position, a, safe)
        tt, nn_ = torch.from_numpy(t).to(dev), torch.from_numpy(new).to(dev)
        trees.H[tt, nn_] = h
        trees.probs[t, new] = p
        trees.edge_action[tt, nn_] = torch.from_numpy(a).to(dev)
        trees.edge_reward[tt, nn_] = torch.from_numpy(reward).to(dev)
        self.timing["engine"] += (t1 - t0) + (t3 - t2)
        self.timing["heuristic"] += t2 - t1
        self.timing["expansions"] += n
        self.timing["network"] += clock() - t3


def _new_tree(T: int, M: int, filtered: bool = False) -> dict:
    """The stored form of T trees of M simulations (K = M + 1 nodes at most), before the root is set; `filtered`:
    with the action filter's mask per node (True where no node is)."""
    K = M + 1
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
    if filtered:
        tree["safe"] = np.ones((T, K, NUM_ACTIONS), np.bool_)
    return tree


def replay_trees(net: MCTSNet, tree: dict, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Recompute stored trees from their node inputs, without the engine: the same memories, backups and readouts.

    Returns (readout logits [N, M+1, 6] after 0..M simulations, value [N] of the
    final root memory, summed log pi_sim of each simulation's descent [N, M]).
    With the action filter's masks in the tree (`safe`), the readouts and every node's simulation policy are
    masked as in the search. The networks' mode (train: batch statistics) is the caller's."""
    n_nodes = tree["n_nodes"]
    N, K = tree["action"].shape
    M = K - 1
    ti, ki = np.nonzero(np.arange(K)[None, :] < n_nodes[:, None])
    planes, one_hot = node_tensors(tree["maps"][ti, ki], tree["position"][ti, ki], tree["action"][ti, ki], device)
    h0 = net.embed(planes, one_hot)
    safe = tree.get("safe")  # the action filter's masks per node (none without the filter)
    node_mask = None if safe is None else torch.from_numpy(safe[ti, ki]).to(device)
    root_mask = None if safe is None else torch.from_numpy(np.ascontiguousarray(safe[:, 0])).to(device)
    log_sim = torch.log_softmax(masked(net.sim_logits(planes, one_hot), node_mask), dim=1)
    index = (torch.from_numpy(ti).to(device), torch.from_numpy(ki).to(device))
    H = torch.zeros((N, K, h0.shape[1]), dtype=h0.dtype, device=device).index_put(index, h0)
    S = torch.zeros((N, K, NUM_ACTIONS), dtype=log_sim.dtype, device=device).index_put(index, log_sim)
    edge_action = torch.from_numpy(tree["action"].astype(np.int64)).to(device)
    edge_reward = torch.from_numpy(tree["reward"].astype(np.float32)).to(device)
    logits = [masked(net.readout(H[:, 0])[0], root_mask)]
    for m in range(M):
        H = backup_paths(net, H, tree["paths"][:, m], tree["path_len"][:, m], edge_action, edge_reward)
        logits.append(masked(net.readout(H[:, 0])[0], root_mask))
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


def choose(logits: torch.Tensor, u: np.ndarray | None) -> np.ndarray:
    """argmax (u None) or the inverse-CDF sample of softmax(logits) with uniforms u."""
    if u is None:
        return logits.argmax(dim=1).cpu().numpy().astype(np.int64)
    p = torch.softmax(logits.double(), dim=1).cpu().numpy()
    out = np.empty(len(p), np.int64)
    _sample_rows(p, np.asarray(u, np.float64), out)
    return out
