"""Whether S runs of one configuration gain from taking their gradient steps as one stacked model, here.

The runs of a variant (S = 3 seeds) train as separate processes, each doing its own small products. Stacked, the
S runs' parameters lie along a leading run dimension (`torch.func.stack_module_state`), one `vmap` of the per-run
loss's gradient (`torch.func.grad`) computes all S gradients, each from its own minibatch, and one Adam steps the
stacked tensors: Adam is elementwise, so that is S separate Adams. The benchmark times S separate gradient steps
against one stacked step for two of the learners' networks at their minibatch sizes: DQN's Q-network
(convolutions and batch norm, 32 rows) and MAGnet's critic (ConvEnc and a 1,024-wide layer, 64 rows; its
dropout left out, a mask that costs little and whose draws would differ between the two forms), one thread on
the CPU and on a CUDA device where there is one. It also checks that the two forms compute the same thing:
one step from the same initial weights on the same minibatches, and how far a stacked run's gradients and
batch-norm statistics are from its separate twin's (float order only). Later steps drift apart further, and not
because of the stacking: Adam's first steps move every weight by about the learning rate in the sign of its
gradient, so a weight whose true gradient is 0 (a bias feeding a batch norm, a unit no row reaches) steps in the
sign of its float noise, in either form.
docs/PROTOCOL.md#stacked-runs says what the figures decided.
"""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import functional_call, grad, stack_module_state, vmap

from .training import one_thread

RUNS = 3
LEARNING_RATE = 1e-4


class Network(NamedTuple):
    """One learner's network as the benchmark steps it: how to build it, a minibatch of its inputs, the value its
    loss reads (given the network's forward) and the loss."""

    build: Callable[[], nn.Module]
    batch: Callable[[int, torch.Generator], tuple[torch.Tensor, ...]]  # rows, generator -> (*inputs, target)
    rows: int
    value: Callable[[Callable[..., torch.Tensor], tuple[torch.Tensor, ...]], torch.Tensor]
    loss: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _q_network() -> nn.Module:
    from baselines.dqn import QNetwork

    return QNetwork()


def _q_batch(rows: int, g: torch.Generator) -> tuple[torch.Tensor, ...]:
    planes = torch.rand(rows, 4, 11, 11, generator=g)
    prev = F.one_hot(torch.randint(0, 6, (rows,), generator=g), 6).float()
    action = torch.randint(0, 6, (rows,), generator=g)
    return planes, prev, action, torch.randn(rows, generator=g)


def _q_of_taken_action(forward: Callable[..., torch.Tensor], inputs: tuple[torch.Tensor, ...]) -> torch.Tensor:
    planes, prev, action = inputs
    return forward(planes, prev).gather(1, action[:, None]).squeeze(1)


def _critic() -> nn.Module:
    from magnet.model.decision import Critic

    return Critic(dropout=0.0)


def _critic_batch(rows: int, g: torch.Generator) -> tuple[torch.Tensor, ...]:
    planes = torch.rand(rows, 25, 11, 11, generator=g)
    graph = torch.rand(rows, 250, generator=g)
    y = torch.softmax(torch.randn(rows, 6, generator=g), dim=1)
    return planes, graph, y, torch.randn(rows, generator=g)


NETWORKS = {
    "dqn Q-network": Network(_q_network, _q_batch, 32, _q_of_taken_action, F.smooth_l1_loss),
    "magnet critic": Network(_critic, _critic_batch, 64, lambda forward, inputs: forward(*inputs), F.mse_loss),
}


class SeparateRuns:
    """S networks with S Adams: what S processes do today, one after another."""

    def __init__(self, nets: list[nn.Module], name: str) -> None:
        self.nets, self.network = nets, NETWORKS[name]
        self.optimizers = [torch.optim.Adam(n.parameters(), lr=LEARNING_RATE) for n in nets]

    def step(self, batches: list[tuple[torch.Tensor, ...]]) -> None:
        for net, opt, b in zip(self.nets, self.optimizers, batches, strict=True):
            loss = self.network.loss(self.network.value(net, b[:-1]), b[-1])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()


class StackedRuns:
    """The same S networks as one stacked model: one vmap of the gradient, one Adam over the stacked tensors."""

    def __init__(self, nets: list[nn.Module], name: str) -> None:
        params, self.buffers = stack_module_state(nets)
        self.params = {k: v.detach().clone() for k, v in params.items()}
        self.optimizer = torch.optim.Adam(list(self.params.values()), lr=LEARNING_RATE)
        base = copy.deepcopy(nets[0]).to("meta")
        network = NETWORKS[name]

        def loss(p: dict, b: dict, inputs: tuple[torch.Tensor, ...], target: torch.Tensor) -> torch.Tensor:
            forward = lambda *x: functional_call(base, (p, b), x, strict=True)  # noqa: E731
            return network.loss(network.value(forward, inputs), target)

        self.gradients = vmap(grad(loss), in_dims=(0, 0, 0, 0))

    def step(self, batches: list[tuple[torch.Tensor, ...]]) -> None:
        stacked = [torch.stack(column) for column in zip(*batches, strict=True)]
        grads = self.gradients(self.params, self.buffers, tuple(stacked[:-1]), stacked[-1])
        for k, p in self.params.items():
            p.grad = grads[k]
        self.optimizer.step()


def twin_runs(name: str, runs: int = RUNS, device: str = "cpu", seed: int = 0) -> tuple[SeparateRuns, StackedRuns]:
    """S networks of `name` from seeds seed..seed+S-1, as separate runs and as their stacked twin."""
    nets = []
    for r in range(runs):
        torch.manual_seed(seed + r)
        nets.append(NETWORKS[name].build().to(device).train())
    return SeparateRuns(nets, name), StackedRuns([copy.deepcopy(n) for n in nets], name)


def minibatches(name: str, runs: int, steps: int, device: str = "cpu", seed: int = 0) -> list[list[tuple]]:
    """`steps` lists of S minibatches (one per run) of `name`'s rows, drawn from `seed`."""
    network = NETWORKS[name]
    g = torch.Generator().manual_seed(seed)
    return [[tuple(t.to(device) for t in network.batch(network.rows, g)) for _ in range(runs)] for _ in range(steps)]


def largest_difference(separate: SeparateRuns, stacked: StackedRuns) -> dict[str, float]:
    """How far a stacked run is from its separate twin after the same step: the step's gradients (the largest
    |g_separate - g_stacked| over the run's largest |g|) and the batch-norm statistics (largest absolute
    difference)."""
    gradient, statistic = 0.0, 0.0
    for r, net in enumerate(separate.nets):
        named = dict(net.named_parameters())
        scale = max(float(p.grad.abs().max()) for p in named.values())
        for k, p in stacked.params.items():
            gradient = max(gradient, float((named[k].grad - p.grad[r]).abs().max()) / scale)
        buffers = dict(net.named_buffers())
        for k, v in stacked.buffers.items():
            if v.dtype.is_floating_point:
                statistic = max(statistic, float((buffers[k] - v[r]).abs().max()))
    return {"gradient": gradient, "statistic": statistic}


def _ms_per_step(step: Callable[[list], None], batches: list[list[tuple]], sync: Callable[[], None] | None) -> float:
    step(batches[0])  # warm: first-call set-up is not the steady state
    best = float("inf")
    for _ in range(3):
        if sync:
            sync()
        start = time.perf_counter()
        for b in batches:
            step(b)
        if sync:
            sync()
        best = min(best, (time.perf_counter() - start) / len(batches))
    return 1e3 * best


def run(quick: bool = False) -> dict:
    steps = 2 if quick else 8
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    rows = []
    with one_thread():
        for name in NETWORKS:
            separate, stacked = twin_runs(name)
            batch = minibatches(name, RUNS, 1, seed=1)[0]
            separate.step(batch)
            stacked.step(batch)
            difference = largest_difference(separate, stacked)
            for device in devices:
                sync = torch.cuda.synchronize if device == "cuda" else None
                separate, stacked = twin_runs(name, device=device)
                batches = minibatches(name, RUNS, steps, device=device, seed=2)
                ms_separate = _ms_per_step(separate.step, batches, sync)
                ms_stacked = _ms_per_step(stacked.step, batches, sync)
                rows.append({"network": name, "device": device, "runs": RUNS, "rows": NETWORKS[name].rows,
                             "ms_separate": ms_separate, "ms_stacked": ms_stacked,
                             "speedup": ms_separate / ms_stacked, "gradient_difference": difference["gradient"],
                             "statistic_difference": difference["statistic"]})  # fmt: skip
    return {"rows": rows, "torch_threads": 1, "load_average": list(os.getloadavg())}


def table(f: dict) -> str:
    head = f"{'network':<16}{'device':>8}{'S separate, ms':>16}{'stacked, ms':>13}{'speed-up':>10}{'grad diff':>11}"
    head += f"{'BN diff':>10}"
    lines = [f"{RUNS} runs' gradient steps: separately, and as one stacked model (torch.func vmap)", head,
             "-" * len(head)]  # fmt: skip
    for r in f["rows"]:
        lines.append(f"{r['network']:<16}{r['device']:>8}{r['ms_separate']:>16.1f}{r['ms_stacked']:>13.1f}"
                     f"{r['speedup']:>9.2f}x{r['gradient_difference']:>11.1e}"
                     f"{r['statistic_difference']:>10.1e}")  # fmt: skip
    lines.append("(one torch thread; one step on the CPU, a stacked run against its separate twin: "
                 "grad diff, the last gradients' largest difference over their largest value; BN diff, the batch-norm "
                 f"statistics' largest difference; load average "
                 f"{', '.join(f'{x:.1f}' for x in f['load_average'])})")  # fmt: skip
    return "\n".join(lines)
