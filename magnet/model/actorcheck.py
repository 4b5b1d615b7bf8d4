"""The actor check (docs/PROTOCOL.md#actor-check): does an actor follow a fixed critic?

A MAGnet run whose greedy team does not learn has two suspects: its critic (the values carry no sign of how to
win) and its actor (it cannot follow the critic). The check takes one of the run's checkpoints, freezes the
critic and the graph network, and trains a fresh actor of each kind (the MLP actor and the message-passing
actor of the variant with the same graph modules) against that critic on the run's own replay, with the run's
DDPG actor loss; the run's own actor is scored beside them untrained. Each actor is scored on held-out replay
states (how often its greedy action is the critic's best one-hot action, and the critic's regret of it) and on
the run's fixed evaluation games, played greedily. Actors of both kinds that follow the critic alike and win
alike put the fault on the critic; an MLP actor that wins where the message-passing one does not puts it on
the actor.

`python -m magnet.model.actorcheck <checkpoint> [--steps N] [--games N]` prints the figures as JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from ..agents import registry
from ..pommerman.constants import NUM_ACTIONS
from .config import VARIANTS

ACTOR_KINDS = ("run", "mlp", "message-passing")  # the run's own actor (untrained here), then the fresh ones


@dataclasses.dataclass(frozen=True)
class ActorCheckSettings:
    """Actor steps at the run's batch size and the actor rate of its config (`lr` None), held-out states, games."""

    steps: int = 2_000
    lr: float | None = None
    held_out: int = 2_000
    games: int = 100
    seed: int = 0


def _sibling(agent: str, message_generation: bool) -> str:
    """The variant with `agent`'s graph modules (SA, GS) and the actor of `message_generation`."""
    sa, gs, _ = VARIANTS[agent]
    return next(name for name, s in VARIANTS.items() if s == (sa, gs, message_generation))


def load_run(checkpoint: str | Path):
    """The run's learner at `checkpoint`, with its settings (a MAGnet run's checkpoint, else a ValueError)."""
    from ..harness.checkpoint import load_checkpoint
    from ..harness.learners import learner_for, resolved
    from ..harness.settings import TrainSettings

    payload = load_checkpoint(Path(checkpoint))
    settings = resolved(TrainSettings.from_json(payload["settings"]))
    if settings.agent not in VARIANTS:
        raise ValueError(f"{checkpoint}: the actor check reads MAGnet runs; this one trains {settings.agent!r}")
    learner = learner_for(settings)
    learner.load_state_dict(payload["learner"])
    if learner.stage != 2 or learner.counters["ddpg_updates"] == 0:
        raise ValueError(f"{checkpoint}: no DDPG update yet (stage {learner.stage}), so there is no critic to follow")
    return learner, settings


def _critic_values(run, batch) -> torch.Tensor:
    """Q of the run's critic (eval mode) for every one-hot action: [N, 6]."""
    eye = torch.eye(NUM_ACTIONS, device=run.device)
    with torch.no_grad():
        return torch.stack([run.critic(batch.own_planes, batch.g, eye[a].expand(len(batch.learners), -1))
                            for a in range(NUM_ACTIONS)], dim=1)  # fmt: skip


def _follow(learner, actor, batch, q: torch.Tensor) -> dict:
    """How the greedy actions of `actor` on `batch` stand against the critic's values `q`."""
    with torch.no_grad():
        actor.eval()
        logits = learner._logits(actor, batch.maps, batch.scal, batch.seats, batch.planes, batch.w, batch.learners)
        greedy = learner._masked(logits, batch.safe).argmax(dim=1)
    best = q.argmax(dim=1)
    share = np.bincount(greedy.cpu().numpy(), minlength=NUM_ACTIONS) / len(greedy)
    return {
        "agreement": float((greedy == best).float().mean()),
        "regret": float((q.max(dim=1).values - q.gather(1, greedy[:, None])[:, 0]).mean()),
        "modal_share": float(share.max()),
    }


def actor_check(checkpoint: str | Path, settings: ActorCheckSettings = ActorCheckSettings()) -> dict:
    """The check's figures: per actor kind, its agreement and regret on the held-out states before and after
    `steps` actor steps against the frozen critic, and its greedy wins on the run's evaluation games."""
    from ..harness.evaluation import evaluate_agent
    from ..harness.learners import learner_for

    run, run_settings = load_run(checkpoint)
    run.critic.eval()
    candidates = run._transition_candidates()
    rng = np.random.default_rng(settings.seed)
    order = rng.permutation(len(candidates))
    if len(candidates) <= settings.held_out:
        raise ValueError(f"{checkpoint}: {len(candidates)} stored transitions, not more than the {settings.held_out} "
                         "held out")  # fmt: skip
    held, train = candidates[order[: settings.held_out]], candidates[order[settings.held_out :]]
    held_batch = run.decision_batch(held // 2, held % 2)
    q = _critic_values(run, held_batch)
    best = np.bincount(q.argmax(dim=1).cpu().numpy(), minlength=NUM_ACTIONS) / len(held)
    opponent = registry.make(run_settings.opponent)
    out = {"checkpoint": str(checkpoint), "agent": run_settings.agent, "steps": settings.steps,
           "held_out": settings.held_out, "games": settings.games,
           "critic_best_action_share": best.round(4).tolist(),
           "critic_gap": float((q.max(dim=1).values - q.mean(dim=1)).mean())}  # fmt: skip
    for kind in ACTOR_KINDS:
        if kind == "run":
            learner = run
        else:
            sibling = dataclasses.replace(run_settings, agent=_sibling(run_settings.agent, kind == "message-passing"))
            learner = learner_for(sibling, str(run.device))
            learner.graph.load_state_dict(run.graph.state_dict())
            learner.store = run.store
        actor = learner.actor
        row = {"before": _follow(learner, actor, held_batch, q)}
        if kind != "run":
            lr = learner.config.actor_lr if settings.lr is None else settings.lr
            optimizer = torch.optim.Adam(actor.parameters(), lr=lr)
            generator = torch.Generator(device=run.device).manual_seed(settings.seed)
            for _ in range(settings.steps):
                pick = train[rng.integers(0, len(train), size=learner.config.batch_size)]
                learner.actor_step(actor, optimizer, run.critic, learner.decision_batch(pick // 2, pick % 2), generator)
            row["after"] = _follow(learner, actor, held_batch, q)
        summary = evaluate_agent(learner.greedy_agent(), opponent, settings.games, run_settings.eval_seed,
                                 run_settings.eval_batch, run_settings.task)  # fmt: skip
        row |= {"wins": summary["wins"], "ties": summary["ties"], "losses": summary["losses"],
                "win_ci": list(summary["win_ci"]), "opponent_kills": summary["opponent_kills"],
                "bombs_per_agent": summary["bombs_per_agent"]}  # fmt: skip
        out[kind] = row
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m magnet.model.actorcheck", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a checkpoint of a MAGnet run in stage 2 (<run>/checkpoints/*.pt)")
    defaults = ActorCheckSettings()
    parser.add_argument("--steps", type=int, default=defaults.steps, help="actor steps against the frozen critic")
    parser.add_argument("--lr", type=float, default=None, help="actor rate (default: the run's actor_lr)")
    parser.add_argument("--held-out", type=int, default=defaults.held_out, help="replay states kept for scoring")
    parser.add_argument("--games", type=int, default=defaults.games, help="fixed evaluation games per actor")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="the split, the minibatches and Gumbel noise")
    args = parser.parse_args(argv)
    from ..harness.checkpoint import CheckpointError

    torch.set_num_threads(1)
    settings = ActorCheckSettings(args.steps, args.lr, args.held_out, args.games, args.seed)
    try:
        figures = actor_check(args.checkpoint, settings)
    except (ValueError, CheckpointError) as e:
        parser.exit(2, f"actor check: {e}\n")
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
