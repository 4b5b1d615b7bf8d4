"""MCTSNet as a learner (docs/PROTOCOL.md#mctsnet-training): search to act, on-policy policy gradient to learn.

After B complete episodes every stored tree is replayed with gradients, end to end; checkpoints hold the store.

Action filter (`action_filter`, off by default and in every profile: a departure from the paper, whose searcher
chooses among all six actions; on, the run's config and the descriptions say so). The searcher's actions are
masked with the action filter (magnet.agents.action_filter), exploring and greedy: the root's readout, from
which the executed action is sampled (training) or its argmax taken (evaluation, and the greedy player), with
the mask of the game's own observation, and inside the search every node's simulation policy with the filter
on that node's simulated state, so no simulation expands a removed action (`search`'s module docstring). Each
stored tree keeps its masks (the decision store's `safe`, node 0 the root's), and the update's replay masks
the readouts and the simulation policies with them, so its policy gradient, entropy and anytime credit are
those of the masked distributions the search drew from. With the filter off every number of a run is as before.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from magnet.agents.base import Agent, Learner, TrainStep
from magnet.agents.learning import (
    acting_safe,
    check_switch,
    checkpoint_parts,
    make_config,
    resolve_device,
    restore_parts,
    seeded_init,
)
from magnet.pommerman import BatchedPommerman, GameStreams, Observations

from .acting import Acting, MCTSNetPlayer
from .config import INIT_KEY, PROFILES, TRAIN_SEARCH_KEY, MCTSNetConfig
from .network import MCTSNet
from .search import Search, choose, eval_keys, replay_trees, search_draws
from .store import DecisionStore, returns


class MCTSNetLearner(Learner):
    """MCTSNet (Guez et al. 2018): learned search over the simulator, trained end to end by policy gradient.

    `bind_env(env)` must be called with the env whose observations `act`
    receives (the harness does, before every round); the search copies its
    games' states (see the package docstring).
    """

    description = "MCTSNet after Guez et al. 2018: model-based, full-state search (docs/PROTOCOL.md#mctsnet)"
    profiles = PROFILES  # its profile configs, read by the harness before building it (told the run's length)

    def __init__(self, profile: str = "cpu", seed: int = 0, device: str = "cpu", **overrides) -> None:
        self.config: MCTSNetConfig = make_config(PROFILES, profile, overrides)
        c = self.config
        if c.simulations < 1:
            raise ValueError(f"simulations must be at least 1, got {c.simulations}")
        check_switch("action_filter", c.action_filter)
        if c.action_filter:
            self.description = f"{self.description}; with the action filter"
        self.seed = int(seed)
        self.device = resolve_device(device)
        with seeded_init(self.seed, INIT_KEY):
            self.net = MCTSNet(c)
        self.net.to(self.device).eval()
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=c.learning_rate)
        self.acting = Acting(Search(self.net, c.simulations, self.device))
        self.store = DecisionStore(c.simulations, c.action_filter)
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
        safe = acting_safe(obs, seats, acting, self.config.action_filter)  # the roots' masks, in (g, j) order
        res = self.acting.search.run(env, g, s, self.acting.prev[g, j], (uniforms, stream_seeds), safe)
        a = choose(res.logits, u_act if self.training else None)
        if self.training:
            ids = self.store.add(**res.tree, executed=a, episode=e, column=j, step_reward=np.zeros(len(g), np.float32))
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
        tree_keys += ("safe",) if "safe" in batch else ()  # the action filter's masks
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
        c = self.config
        return MCTSNetPlayer(net, c.simulations, self.seed, self.device, self.own_outcome, c.action_filter)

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
