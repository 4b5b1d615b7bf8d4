"""One round of training episodes on the run's batch: the learners' team against a fixed team or a learner.

Episode e is played with the learners on seats 0 and 2 when e is even and on 1
and 3 when it is odd. Each step the learner acts for both its seats in every
game in one call, the fixed team acts, the engine steps, and the learner
`observe`s the step (with the dead-agent rule applied, `_transitions`) and
`update`s (docs/PROTOCOL.md#seeds). The games are played by the harness's one
game loop (`play.GameLoop`), so a training game is the game a tournament
would play on the same seed and seats with the same agents.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import agents as registry
from ..agents import Agent, Learner, TrainStep
from ..pommerman import BatchedPommerman
from ..workers import watched
from .play import GameLoop, GameSpec, scatter_actions, step_kills, untimed
from .tasks import seat_rewards

LEARNER_SEATS = np.array([[0, 2], [1, 3]], dtype=np.int64)  # by episode parity

# -- one round of training episodes ----------------------------------------------


@dataclass
class TrainingTeam:
    """One side of the training games: its learner (None for a fixed team) and who acts in its seats this round."""

    learner: Learner | None
    actor: Agent
    pending: np.ndarray | None = None  # bool[B, 2]: died before the end, transition completes at game end
    died_at: np.ndarray | None = None  # int64[B, 2]: the step of a pending seat's last action


def _transitions(
    team: TrainingTeam, seats, acted, running, actions, res, alive_after, episode, obs, kills, task: str = "standard"
) -> TrainStep:
    """The step as the team's learner sees it, with the dead-agent rule applied: a seat that died before the end
    completes at game end with the final reward times gamma^(T - t_death) (`obs`: after the step); the task
    says whether that final reward is the team's or the seat's own (`tasks.seat_rewards`). `kills` is the
    step's kill credit (`play.step_kills`), the same for both teams."""
    done = res.done
    t = obs.step_count.astype(np.int64) - 1  # [B]: the step at which these actions were taken
    died = acted & ~alive_after & ~done[:, None]  # dead before the end: completes at game end
    late = team.pending & done[:, None]  # dead seats whose game ends now
    complete = (acted & ~died) | late
    team.died_at = np.where(died, t[:, None], team.died_at)
    team.pending = (team.pending | died) & ~done[:, None]
    team_reward = np.take_along_axis(res.rewards, seats[:, :1], axis=1).astype(np.float64)  # [B, 1]
    terminal = complete & done[:, None]
    discount = float(team.learner.gamma) ** np.where(late, t[:, None] - team.died_at, 0)  # 1 for a survivor
    dead = late | (acted & ~alive_after)  # died earlier, or in this last step
    reward = np.where(terminal, seat_rewards(task, team_reward, dead) * discount, 0.0).astype(np.float32)
    return TrainStep(
        obs=obs, seats=seats, running=running, acted=acted, actions=actions, complete=complete, reward=reward,
        terminal=terminal, game_done=done, episode=episode, events=res.events, kills=kills,
    )  # fmt: skip


def round_teams(
    agents: tuple[Agent, Agent], first: int, n: int, behaviours: dict[str, Agent]
) -> tuple[TrainingTeam, TrainingTeam]:
    """The two sides of the round of episodes first..first+n-1. A learner starts its round, then plays its seats
    itself or through the behaviour policy it names (MAGnet's stage 1: the heuristic), one instance per side kept
    in `behaviours` across rounds; a fixed agent plays its own seats."""
    teams = []
    for t, agent in enumerate(agents):
        if isinstance(agent, Learner):
            agent.start_round(first, n)
            name = agent.behaviour()
            actor = agent if name is None else behaviours.setdefault(f"{t}:{name}", registry.build(name))
            teams.append(TrainingTeam(agent, actor))
        else:
            teams.append(TrainingTeam(None, agent))
    return teams[0], teams[1]


PHASES = ("act", "agents", "engine", "observe", "update")  # the parts of a step a `TrainingRound` clock times
OUTCOME = {"A": "win", None: "tie", "B": "loss"}  # a game's winning team, as the learners' team (A) sees it


class TrainingRound:
    """Plays one round of episodes on the run's batch: team 0 is the learner, team 1 a fixed agent or a learner."""

    def __init__(
        self,
        env: BatchedPommerman,
        teams: tuple[TrainingTeam, TrainingTeam],
        task: str = "standard",
        learn: bool = True,
    ) -> None:
        self.env, self.teams, self.task, self.learn = env, teams, task, learn

    def play(
        self,
        first: int,
        n: int,
        seeds: list[int],
        on_step: Callable[[int], None] | None = None,
        *,
        clock: Callable[[str], contextlib.AbstractContextManager] | None = None,
        batch_steps: int | None = None,
    ) -> tuple[list[dict], int]:
        """Play episodes first..first+n-1 on `seeds` to their end; the records of the games and the team steps.

        `on_step(k)` is told the games that ran each step. For the benchmarks, which time this loop rather than
        copy it: `clock(phase)` is entered around each of the step's `PHASES` (a learner's act, the other
        agents' acts, the engine, a learner's observe and update), and `batch_steps` stops after that many steps
        of the batch, games still in flight."""
        specs = [GameSpec(e, seeds[e - first], "02" if e % 2 == 0 else "13") for e in range(first, first + n)]
        self.env.end_games(np.arange(self.env.num_games))
        loop = _RoundLoop(self, specs, on_step, untimed if clock is None else clock)
        records = [
            {"episode": r["game"], "result": OUTCOME[r["winner"]], "length": r["length"], "seats": r["seats_a"]}
            for r in loop.run(batch_steps)
        ]
        return records, loop.steps


class _RoundLoop(GameLoop):
    """The game loop of a round: the learners act for all their seats first, then observe and update each step.

    A learner is asked for every step's actions even where its behaviour policy plays its seats, so that it
    keeps what it needs (MAGnet's stage 1 learns from the heuristic's games)."""

    def __init__(self, rnd: TrainingRound, specs: list[GameSpec], on_step, clock) -> None:
        teams = rnd.teams
        members = tuple(
            tuple({id(a): a for a in (team.learner, team.actor) if a is not None}.values()) for team in teams
        )
        actors = tuple(None if team.actor is team.learner else team.actor for team in teams)
        names = tuple(type(team.actor).__name__ for team in teams)
        super().__init__(rnd.env, actors, specs, members=members, names=names, task=rnd.task, forfeit=False,
                         clock=clock)  # fmt: skip
        self.learners = [(t, team) for t, team in enumerate(teams) if team.learner is not None]
        self.learn, self.on_step, self.steps = rnd.learn, on_step, 0
        for team in teams:
            team.pending = np.zeros((self.B, 2), dtype=np.bool_)
            team.died_at = np.zeros((self.B, 2), dtype=np.int64)

    def before_agents(self, obs, acted, actions) -> None:
        for t, team in self.learners:
            seats = self.team_seats[t]
            with self.clock("act"), watched("act", type(team.learner).__name__):
                own = np.asarray(team.learner.act(obs, seats, acted[t], self.env.streams), dtype=np.int64)
                if team.actor is team.learner:
                    scatter_actions(actions, own, acted[t], seats)

    def after_step(self, res, running, acted, actions) -> None:
        self.steps += int(running.sum())
        after = self.env.observations
        kills = step_kills(res.events, res.killed_by, self.owner)
        for t, team in self.learners:
            seats = self.team_seats[t]
            alive_after = np.take_along_axis(after.alive, seats, axis=1) == 1
            step = _transitions(team, seats, acted[t], running, actions, res, alive_after, self.game, after, kills,
                                self.task)  # fmt: skip
            with self.clock("observe"):
                team.learner.observe(step)
            if self.learn:
                with self.clock("update"), watched("update", type(team.learner).__name__):
                    team.learner.update()
        if self.on_step is not None:
            self.on_step(int(running.sum()))
