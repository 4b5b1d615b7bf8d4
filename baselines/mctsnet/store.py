"""The learner's stored decisions (docs/PROTOCOL.md#mctsnet-training) and their discounted returns.

Training replays every stored tree of B complete episodes, so the store keeps each decision's tree in time order.
With the action filter the tree's masks (`safe`, per node) are a column of their own, there only with the filter
on, so a store saved without the filter keeps its form.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from magnet.pommerman.constants import NUM_ACTIONS

from .features import BOARD, MAPS_KEPT


class DecisionStore:
    """Every stored learner decision: its tree, executed action, seat column, episode and reward, in time order."""

    def __init__(self, simulations: int, action_filter: bool = False) -> None:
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
        if action_filter:
            self.fields["safe"] = ((K, NUM_ACTIONS), np.bool_)  # the filter's mask per node (the root's: node 0)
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
        if set(state) != set(self.fields):
            missing, extra = sorted(set(self.fields) - set(state)), sorted(set(state) - set(self.fields))
            raise ValueError(
                f"MCTSNet decision store mismatch: the checkpoint lacks {missing} and has {extra} beyond this "
                "learner's columns (the action filter's masks, `safe`, are stored only with the filter on)"
            )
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
