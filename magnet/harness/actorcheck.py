"""The actor check (docs/PROTOCOL.md#actor-check): can an actor of each kind follow a run's critic, and can it
play the run's own policy?

A MAGnet run whose greedy team does not learn has two suspects: the critic, whose values may carry no sign of
how to win, and the actor, which may be unable to follow the critic or to express a winning policy. The check
takes one of the run's checkpoints, freezes its critic and graph network, and trains two fresh actors of each
kind (the MLP actor and the message-passing actor of the variant with the same graph modules) on the run's own
replay:

- "follow": the run's DDPG actor loss against the frozen critic. Scored on held-out replay states by how often
  the greedy action is the critic's best one-hot action, and by the critic's regret of it.
- "imitate": cross-entropy towards the run's own greedy actions. Scored by how often it picks the same action
  on the held-out states.

Every actor, and the run's own, then plays the run's fixed evaluation games greedily. A kind that imitates a
winning run's actor and wins as that actor does can express the policy, so its failure to learn one lies in the
learning, not in the network.

`python -m magnet.harness.actorcheck <checkpoint> [--steps N] [--games N]` prints the figures as JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..agents import registry
from ..model.config import VARIANTS
from ..pommerman.constants import NUM_ACTIONS
from .checkpoint import CheckpointError, load_checkpoint
from .evaluation import evaluate_agent
from .learners import learner_for, resolved
from .settings import TrainSettings

if TYPE_CHECKING:
    from ..model.learner import MAGnetLearner

ACTOR_KINDS = ("mlp", "message-passing")  # the fresh actors' kinds
MODES = ("follow", "imitate")  # what a fresh actor is trained towards: the frozen critic, or the run's greedy actor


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


def load_run(checkpoint: str | Path) -> tuple[MAGnetLearner, TrainSettings]:
    """The run's learner at `checkpoint`, with its settings (a MAGnet run's checkpoint, else a ValueError)."""
    payload = load_checkpoint(Path(checkpoint))
    settings = resolved(TrainSettings.from_json(payload["settings"]))
    if settings.agent not in VARIANTS:
        raise ValueError(f"{checkpoint}: the actor check reads MAGnet runs; this one trains {settings.agent!r}")
    learner = learner_for(settings)
    learner.load_state_dict(payload["learner"])
    if learner.stage != 2 or learner.counters["ddpg_updates"] == 0:
        raise ValueError(f"{checkpoint}: no DDPG update yet (stage {learner.stage}), so there is no critic to follow")
    return learner, settings


def _critic_values(run: MAGnetLearner, batch) -> torch.Tensor:
    """Q of the run's critic (eval mode) for every one-hot action: [N, 6]."""
    eye = torch.eye(NUM_ACTIONS, device=run.device)
    with torch.no_grad():
        return torch.stack([run.critic(batch.own_planes, batch.g, eye[a].expand(len(batch.learners), -1))
                            for a in range(NUM_ACTIONS)], dim=1)  # fmt: skip


def _greedy(learner, actor, batch) -> torch.Tensor:
    """The greedy actions of `actor` (eval mode, masked by the filter where the run has it) on `batch`."""
    with torch.no_grad():
        actor.eval()
        logits = learner._logits(actor, batch.maps, batch.scal, batch.seats, batch.planes, batch.w, batch.learners)
        return learner._masked(logits, batch.safe).argmax(dim=1)


def _scores(greedy: torch.Tensor, q: torch.Tensor, teacher: torch.Tensor) -> dict:
    """Greedy actions on the held-out states against the critic's values `q` and the run's greedy actions."""
    share = np.bincount(greedy.cpu().numpy(), minlength=NUM_ACTIONS) / len(greedy)
    return {
        "critic_agreement": float((greedy == q.argmax(dim=1)).float().mean()),
        "regret": float((q.max(dim=1).values - q.gather(1, greedy[:, None])[:, 0]).mean()),
        "run_agreement": float((greedy == teacher).float().mean()),
        "modal_share": float(share.max()),
    }


def _train_step(learner, actor, optimizer, run, mode: str, batch, generator: torch.Generator) -> None:
    if mode == "follow":
        learner.actor_step(actor, optimizer, run.critic, batch, generator)
        return
    target = _greedy(run, run.actor, batch)
    actor.train()
    logits = learner._logits(actor, batch.maps, batch.scal, batch.seats, batch.planes, batch.w, batch.learners)
    loss = torch.nn.functional.cross_entropy(learner._masked(logits, batch.safe), target)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    actor.eval()


def actor_check(checkpoint: str | Path, settings: ActorCheckSettings = ActorCheckSettings()) -> dict:
    """The check's figures: the run's own actor, then per fresh actor kind and mode, its scores on the held-out
    states before and after `steps` steps, and every actor's greedy games on the run's evaluation games."""
    run, run_settings = load_run(checkpoint)
    run.critic.eval()
    candidates = run._transition_candidates()
    if len(candidates) <= settings.held_out:
        raise ValueError(f"{checkpoint}: {len(candidates)} stored transitions, not more than the {settings.held_out} "
                         "held out")  # fmt: skip
    rng = np.random.default_rng(settings.seed)
    order = rng.permutation(len(candidates))
    held, train = candidates[order[: settings.held_out]], candidates[order[settings.held_out :]]
    held_batch = run.decision_batch(held // 2, held % 2)
    q = _critic_values(run, held_batch)
    teacher = _greedy(run, run.actor, held_batch)
    opponent = registry.make(run_settings.opponent)

    def games(learner) -> dict:
        s = evaluate_agent(learner.greedy_agent(), opponent, settings.games, run_settings.eval_seed,
                           run_settings.eval_batch, run_settings.task)  # fmt: skip
        return {"wins": s["wins"], "ties": s["ties"], "losses": s["losses"], "win_ci": list(s["win_ci"]),
                "opponent_kills": s["opponent_kills"], "bombs_per_agent": s["bombs_per_agent"]}  # fmt: skip

    best = np.bincount(q.argmax(dim=1).cpu().numpy(), minlength=NUM_ACTIONS) / len(held)
    out = {"checkpoint": str(checkpoint), "agent": run_settings.agent, "steps": settings.steps,
           "held_out": settings.held_out, "games": settings.games,
           "critic_best_action_share": best.round(4).tolist(),
           "critic_gap": float((q.max(dim=1).values - q.mean(dim=1)).mean()),
           "run": _scores(teacher, q, teacher) | games(run)}  # fmt: skip
    # fresh weights from the check's seed and the run's, so no fresh actor starts as the run's own actor started
    fresh_seed = int(np.random.SeedSequence([settings.seed, run_settings.seed]).generate_state(1)[0])
    for kind in ACTOR_KINDS:
        agent = _sibling(run_settings.agent, kind == "message-passing")
        sibling = dataclasses.replace(run_settings, agent=agent, seed=fresh_seed)
        for mode in MODES:
            learner = learner_for(sibling, str(run.device))
            learner.graph.load_state_dict(run.graph.state_dict())
            learner.store = run.store
            actor = learner.actor
            row = {"before": _scores(_greedy(learner, actor, held_batch), q, teacher)}
            lr = learner.config.actor_lr if settings.lr is None else settings.lr
            optimizer = torch.optim.Adam(actor.parameters(), lr=lr)
            generator = torch.Generator(device=run.device).manual_seed(settings.seed)
            for _ in range(settings.steps):
                pick = train[rng.integers(0, len(train), size=learner.config.batch_size)]
                _train_step(learner, actor, optimizer, run, mode, learner.decision_batch(pick // 2, pick % 2),
                            generator)  # fmt: skip
            row["after"] = _scores(_greedy(learner, actor, held_batch), q, teacher)
            out[f"{kind}/{mode}"] = row | games(learner)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m magnet.harness.actorcheck",
        description="Fresh MLP and message-passing actors trained on a MAGnet run's replay against its frozen critic "
        "(follow) and towards its greedy actions (imitate), scored on held-out states and the fixed games.",
    )
    parser.add_argument("checkpoint", help="a checkpoint of a MAGnet run in stage 2 (<run>/checkpoints/*.pt)")
    defaults = ActorCheckSettings()
    parser.add_argument("--steps", type=int, default=defaults.steps, help="training steps of each fresh actor")
    parser.add_argument("--lr", type=float, default=None, help="actor rate (default: the run's actor_lr)")
    parser.add_argument("--held-out", type=int, default=defaults.held_out, help="replay states kept for scoring")
    parser.add_argument("--games", type=int, default=defaults.games, help="fixed evaluation games per actor")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="split, batches, noise, fresh weights")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    settings = ActorCheckSettings(args.steps, args.lr, args.held_out, args.games, args.seed)
    try:
        figures = actor_check(args.checkpoint, settings)
    except (ValueError, CheckpointError) as e:
        parser.exit(2, f"actor check: {e}\n")
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
