"""The straight-through Gumbel action (docs/PROTOCOL.md#departure-straight-through): off, the soft sample of before,
bit for bit; on, the executed one-hot forward with the soft sample's gradient, when acting and in the DDPG update."""

from __future__ import annotations

import numpy as np
import torch

from magnet.agents.learning import gumbel_softmax
from magnet.harness.training import TrainSettings, train

torch.set_num_threads(1)
STAGE2 = {"graph_batch": 4, "graph_update_every": 8, "warmup_steps": 30, "batch_size": 8, "probe_games": 0}
RUN = dict(episodes=4, graph_episodes=2, batch_games=2, eval_start=6, eval_games=2, opponent="random", seed=1)


def _soft(logits: torch.Tensor, seed: int, tau: float) -> torch.Tensor:
    """softmax((l + g) / tau) with g = -log(-log(u)), u uniform from a generator seeded `seed`: the relaxed sample."""
    u = torch.rand(logits.shape, generator=torch.Generator().manual_seed(seed), dtype=logits.dtype)
    g = -torch.log((-torch.log(u.clamp_min(1e-20))).clamp_min(1e-20))
    return torch.softmax((logits + g) / tau, dim=-1)


def test_off_is_the_soft_sample_and_on_draws_the_same_noise():
    logits = torch.randn(64, 6, generator=torch.Generator().manual_seed(5))
    soft, hard = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    assert torch.equal(gumbel_softmax(logits, soft, 0.7), _soft(logits, 9, 0.7))
    y = gumbel_softmax(logits, hard, 0.7, hard=True)
    assert torch.equal(soft.get_state(), hard.get_state())  # the same draws: switching it on moves no other stream
    assert torch.equal(y, torch.eye(6)[_soft(logits, 9, 0.7).argmax(dim=-1)])  # exactly one-hot, the soft argmax


def test_on_carries_the_soft_samples_gradient():
    logits = torch.randn(32, 6, generator=torch.Generator().manual_seed(1)).requires_grad_()
    weights = torch.randn(6, generator=torch.Generator().manual_seed(2))
    grads = []
    for hard in (False, True):
        y = gumbel_softmax(logits, torch.Generator().manual_seed(3), 1.0, hard=hard)
        grads.append(torch.autograd.grad((y * weights).sum(), logits)[0])
    assert grads[0].abs().sum() > 0 and torch.equal(grads[0], grads[1])
    safe = torch.zeros(32, 6, dtype=torch.bool)
    safe[:, 2:4] = True
    masked = logits.detach().masked_fill(~safe, torch.finfo(logits.dtype).min)
    picked = gumbel_softmax(masked, torch.Generator().manual_seed(4), 1.0, hard=True).argmax(dim=-1)
    assert ((picked == 2) | (picked == 3)).all()  # the action filter's mask holds


def _acted_actions(learner) -> np.ndarray:
    """The stored actions y of every stage-2 decision."""
    d, n = learner.store.data, len(learner.store)
    return d["y"][:n][d["acted"][:n]].astype(np.float32)


def test_off_reproduces_runs_and_on_stores_and_trains_on_one_hot_actions():
    default = train(TrainSettings("magnet", overrides=STAGE2, **RUN)).learner
    off = train(TrainSettings("magnet", overrides={**STAGE2, "straight_through": False}, **RUN)).learner
    on = train(TrainSettings("magnet", overrides={**STAGE2, "straight_through": True}, **RUN)).learner
    assert default.counters["ddpg_updates"] > 0
    for k, v in default.nets.state_dict().items():
        assert torch.equal(v, off.nets.state_dict()[k]), k
    for name, column in default.store.data.items():
        assert np.array_equal(column, off.store.data[name]), name
    soft, hard = _acted_actions(default), _acted_actions(on)
    assert (soft.max(axis=1) < 1).mean() > 0.3  # relaxed actions: most decisions after the warm-up are soft
    assert np.isin(hard, (0.0, 1.0)).all() and (hard.sum(axis=1) == 1).all()  # every stored action one-hot
    assert on.counters["ddpg_updates"] == default.counters["ddpg_updates"]
    changed = [k for k, v in default.nets.state_dict().items() if not torch.equal(v, on.nets.state_dict()[k])]
    assert any(k.startswith("actor.") for k in changed) and any(k.startswith("critic.") for k in changed)
