"""What every learning agent needs and should not write again: profiles, seeded generators, replay, targets.

Each learner keeps its hyper-parameters in one dataclass with a `paper` and a
`cpu` profile (docs/PROTOCOL.md#profiles);
`make_config` picks one and applies overrides, refusing unknown keys. Its
randomness (initialisation, exploration, replay sampling, dropout, Gumbel
noise) comes from generators made here from the run's seed through
`SeedSequence`, never from global state, so a run is a function of its seed.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import torch

from ..pommerman import Observations
from .action_filter import safe_actions

# The seed tree's purpose for a learner's own generators (magnet.harness.seeding names it LEARNER beside the
# other purposes; never renumber it).
LEARNER_STREAM = 10


def make_config(profiles: Mapping[str, Any], profile: str, overrides: Mapping[str, Any]) -> Any:
    """The named profile's config dataclass with `overrides` applied; unknown profiles and keys are errors.

    `profiles` maps "paper" and "cpu" to config instances; each config has a `profile` field naming itself,
    so a run records which one it used."""
    if profile not in profiles:
        raise ValueError(f"unknown profile {profile!r}; known profiles: {', '.join(profiles)}")
    base = profiles[profile]
    names = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        known = ", ".join(sorted(names))
        raise ValueError(f"unknown config key(s) {', '.join(unknown)} for {type(base).__name__}; known: {known}")
    return dataclasses.replace(base, **dict(overrides))


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    """Refuse a config value that is none of its named choices, naming them."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def check_switch(name: str, value: Any) -> None:
    """Refuse a config switch that is not a real bool: "false" from a command line is a true string, and 0 or 1
    would pass as the switch's value while the run's records said a number."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false, got {value!r}")


def masked(logits: torch.Tensor, safe: torch.Tensor | None) -> torch.Tensor:
    """`logits` with the filter's removed actions (`safe` False) at the dtype's lowest finite value: probability
    0, yet log-probabilities, entropy and gradients stay finite (at -inf, p log p would be 0 * -inf = NaN)."""
    return logits if safe is None else logits.masked_fill(~safe, torch.finfo(logits.dtype).min)


def acting_safe(obs: Observations, seats: np.ndarray, acting: np.ndarray, on: bool) -> np.ndarray | None:
    """The action filter's mask, None when it is off: bool[acting seats, 6] in np.nonzero order for `acting`
    bool[B, k]; bool[acting games, k, 6] for a mask of games bool[B]. Only those seats are searched."""
    if not on:
        return None
    acting, seats = np.asarray(acting, np.bool_), np.asarray(seats)
    if acting.ndim == 1:
        games = np.flatnonzero(acting)
        return safe_actions(obs, seats[games], games=games)
    return safe_actions(obs, *acting_rows(seats, acting))[:, 0]


def acting_rows(seats: np.ndarray, acting: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The acting seats of bool[B, k] `acting` as the batch-row readers take them (`games`, then int[n, 1] seats),
    in np.nonzero order: the encoders and the filter read only those rows."""
    g, j = np.nonzero(acting)
    return np.asarray(seats)[g, j][:, None], g


def seed_sequence(seed: int, *key: int) -> np.random.SeedSequence:
    """The learner's SeedSequence child `key` of the run's root seed."""
    return np.random.SeedSequence(int(seed), spawn_key=(LEARNER_STREAM, *map(int, key)))


def numpy_generator(seed: int, *key: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(seed_sequence(seed, *key)))


def torch_generator(seed: int, *key: int, device: torch.device | str = "cpu") -> torch.Generator:
    g = torch.Generator(device=device)
    g.manual_seed(int(seed_sequence(seed, *key).generate_state(1, dtype=np.uint64)[0]) & (2**63 - 1))
    return g


@contextlib.contextmanager
def seeded_init(seed: int, *key: int) -> Iterator[None]:
    """Build networks inside this block: PyTorch's default initialisation draws from the global generator,
    which is forked, seeded from (seed, key) and restored afterwards, so nothing outside is disturbed."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed_sequence(seed, *key).generate_state(1, dtype=np.uint64)[0]) & (2**63 - 1))
        yield


@contextlib.contextmanager
def frozen(*modules: torch.nn.Module) -> Iterator[None]:
    """Inside the block the modules' parameters need no gradient: an actor loss then differentiates through a
    critic without computing (or accumulating) the critic's weight gradients. Each parameter's own flag comes
    back afterwards, also when the block raises."""
    params = [p for m in modules for p in m.parameters()]
    flags = [p.requires_grad for p in params]
    try:
        for p in params:
            p.requires_grad_(False)
        yield
    finally:
        for p, flag in zip(params, flags, strict=True):
            p.requires_grad_(flag)


def resolve_device(device: str | torch.device) -> torch.device:
    """'auto' -> CUDA when present, else CPU; 'cuda' without CUDA is an error that says so."""
    name = str(device)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} asked for, but this machine has no CUDA device (use 'auto' or 'cpu')")
    if name != "cpu" and not name.startswith("cuda"):
        raise ValueError(f"unknown device {name!r}; use auto, cpu or cuda")
    return torch.device(name)


def deterministic_torch() -> None:
    """Same seed, same machine: same numbers (deterministic kernels where torch has a choice)."""
    torch.use_deterministic_algorithms(True, warn_only=True)


def generator_state(g: np.random.Generator | torch.Generator) -> Any:
    return g.bit_generator.state if isinstance(g, np.random.Generator) else g.get_state()


def set_generator_state(g: np.random.Generator | torch.Generator, state: Any) -> None:
    if isinstance(g, np.random.Generator):
        g.bit_generator.state = state
    else:
        g.set_state(state)


class ReplayBuffer:
    """A FIFO ring of fixed-capacity numpy columns, e.g. {"obs": ((5, 11, 11), np.int8), "reward": ((), np.float32)}.

    Stores compact arrays (byte maps, not encoded planes) so a paper-sized
    buffer fits in memory; learners encode what they sample.
    """

    def __init__(self, capacity: int, fields: Mapping[str, tuple[tuple[int, ...], Any]]) -> None:
        if int(capacity) < 1:
            raise ValueError(f"replay capacity must be at least 1, got {capacity}")
        self.capacity = int(capacity)
        self.fields = {name: (tuple(shape), np.dtype(dtype)) for name, (shape, dtype) in fields.items()}
        self.data = {name: np.zeros((self.capacity, *shape), dtype) for name, (shape, dtype) in self.fields.items()}
        self.size = 0
        self.next = 0  # where the next entry goes
        self.added = 0  # entries ever added

    def __len__(self) -> int:
        return self.size

    def add(self, **columns: np.ndarray) -> np.ndarray:
        """Append n entries (every field, arrays of leading size n); their positions in the ring."""
        if set(columns) != set(self.fields):
            raise ValueError(f"replay add needs exactly the fields {sorted(self.fields)}, got {sorted(columns)}")
        n = len(next(iter(columns.values())))
        idx = (self.next + np.arange(n)) % self.capacity
        for name, values in columns.items():
            self.data[name][idx] = values
        self.next = int((self.next + n) % self.capacity)
        self.size = min(self.capacity, self.size + n)
        self.added += n
        return idx

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n positions drawn uniformly, with replacement, from what is stored."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return rng.integers(0, self.size, size=int(n))

    def get(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        return {name: column[idx] for name, column in self.data.items()}

    def state_dict(self) -> dict:
        return {
            "capacity": self.capacity,
            "size": self.size,
            "next": self.next,
            "added": self.added,
            "data": {name: column[: self.size].copy() for name, column in self.data.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        if int(state["capacity"]) != self.capacity or set(state["data"]) != set(self.fields):
            raise ValueError(
                f"replay buffer mismatch: stored capacity {state['capacity']} with fields {sorted(state['data'])}, "
                f"this learner has capacity {self.capacity} with fields {sorted(self.fields)}"
            )
        self.size, self.next, self.added = int(state["size"]), int(state["next"]), int(state["added"])
        for name, column in state["data"].items():
            self.data[name][: self.size] = column


def gumbel_softmax(
    logits: torch.Tensor, generator: torch.Generator | None, tau: float = 1.0, hard: bool = False
) -> torch.Tensor:
    """The soft relaxed sample softmax((l + g) / tau), g ~ Gumbel(0, 1), as MADDPG (docs/PROTOCOL.md#gumbel-ddpg).

    `hard`: the straight-through sample, the one-hot of its argmax in the forward pass with the soft sample's
    gradient, so the critic scores the action that is executed (docs/PROTOCOL.md#departure-straight-through).
    The same noise is drawn either way."""
    u = torch.rand(logits.shape, generator=generator, device=logits.device, dtype=logits.dtype)
    g = -torch.log((-torch.log(u.clamp_min(1e-20))).clamp_min(1e-20))
    y = torch.softmax((logits + g) / tau, dim=-1)
    if not hard:
        return y
    y_hard = torch.zeros_like(y).scatter_(-1, y.argmax(dim=-1, keepdim=True), 1.0)
    return y_hard + (y - y.detach())  # exactly one-hot forward (y - y.detach() is 0), the soft sample's gradient


@torch.no_grad()
def polyak(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source, parameters and buffers."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.mul_(1 - tau).add_(s, alpha=tau)
    for t, s in zip(target.buffers(), source.buffers(), strict=True):
        t.copy_(s)


def checkpoint_parts(learner: Any, parts: tuple[str, ...]) -> dict:
    """The state of the learner's config (as a dict, under "config") and of its attributes named in `parts`.

    A part is a network (its tensors, cloned), an optimiser (its state, deep-copied), a numpy or torch
    generator (its state) or anything else with a `state_dict` that returns copies (a replay buffer): the
    checkpoint does not change when the learner trains on. `restore_parts` loads it back.
    """
    state: dict[str, Any] = {"config": dataclasses.asdict(learner.config)}
    for name in parts:
        part = getattr(learner, name)
        if isinstance(part, np.random.Generator | torch.Generator):
            state[name] = generator_state(part)
        elif isinstance(part, torch.nn.Module):
            state[name] = {k: v.detach().clone() for k, v in part.state_dict().items()}
        elif isinstance(part, torch.optim.Optimizer):
            state[name] = copy.deepcopy(part.state_dict())
        else:
            state[name] = part.state_dict()
    return state


def with_added_fields(stored: Mapping[str, Any], config: Any) -> dict:
    """A config saved in a checkpoint, completed with the fields added to `config`'s class since it was saved, each
    at its default: a new field's default keeps the behaviour from before it existed, so older checkpoints load."""
    if config is None:
        return dict(stored)
    added = {f.name: f.default for f in dataclasses.fields(config)
             if f.name not in stored and f.default is not dataclasses.MISSING}  # fmt: skip
    return {**stored, **added}


def restore_parts(learner: Any, state: Mapping[str, Any], parts: tuple[str, ...], what: str) -> None:
    """Load what `checkpoint_parts` saved into the learner's same parts; a checkpoint made with another config
    is refused, naming the keys that differ (`what` names the learner in the message)."""
    mine = dataclasses.asdict(learner.config)
    stored = with_added_fields(state["config"], learner.config)
    if stored != mine:
        changed = sorted(k for k in mine if stored.get(k) != mine[k])
        raise ValueError(f"checkpoint was made with another {what} config (differs in {', '.join(changed)})")
    for name in parts:
        part = getattr(learner, name)
        if isinstance(part, np.random.Generator | torch.Generator):
            set_generator_state(part, state[name])
        elif isinstance(part, torch.optim.Optimizer):
            part.load_state_dict(copy.deepcopy(state[name]))
        else:
            part.load_state_dict(state[name])
