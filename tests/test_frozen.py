"""`frozen`: a critic frozen for an actor step passes gradients through to its inputs, gets none itself, and
gets each parameter's own requires_grad flag back afterwards, also when the step raises."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from magnet.agents.learning import frozen


def _critic() -> nn.Module:
    torch.manual_seed(0)
    critic = nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 1))
    critic[2].bias.requires_grad_(False)  # a parameter already frozen before the block must stay frozen after it
    return critic


def _flags(*modules: nn.Module) -> list[bool]:
    return [p.requires_grad for m in modules for p in m.parameters()]


def test_frozen_critic_passes_gradients_to_its_input_only_and_restores_flags():
    critic, other = _critic(), nn.Linear(2, 2)
    before = _flags(critic, other)
    assert before == [True, True, True, False, True, True]
    x = torch.randn(5, 3, requires_grad=True)
    with frozen(critic, other):
        assert _flags(critic, other) == [False] * len(before)
        critic(x).sum().backward()
    assert _flags(critic, other) == before
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in critic.parameters())
    critic(x).sum().backward()  # unfrozen again: the critic's weights get gradients
    assert critic[0].weight.grad is not None and critic[2].bias.grad is None


def test_frozen_restores_flags_when_the_block_raises():
    critic = _critic()
    before = _flags(critic)
    with pytest.raises(RuntimeError, match="boom"), frozen(critic):
        assert not any(_flags(critic))
        raise RuntimeError("boom")
    assert _flags(critic) == before
