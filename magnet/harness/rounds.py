"""One round of training episodes on the run's batch: the learners' team against a fixed team or a learner.

Episode e is played with the learners on seats 0 and 2 when e is even and on 1
and 3 when it is odd. Each step the learner acts for both its seats in every
game in one call, the fixed team acts, the engine steps, and the learner
`observe`s the step (with the dead-agent rule applied, `_transitions`) and
`update`s (docs/PROTOCOL.md#seeds).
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
from .play import scatter_actions, seat_acting, step_kills
from .tasks import seat_rewards, start_games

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
            actor = agent if name is None else behaviours.setdefault(f"{t}:{name}", registry.make(name))
            teams.append(TrainingTeam(agent, actor))
        else:
            teams.append(TrainingTeam(None, agent))
    return teams[0], teams[1]


PHASES = ("act", "agents", "engine", "observe", "update")  # the parts of a step a `TrainingRound` clock times
_UNTIMED = contextlib.nullcontext()


def _untimed(phase: str) -> contextlib.AbstractContextManager:
    return _UNTIMED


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
        env, teams = self.env, self.teams
        phase = _untimed if clock is None else clock
        limit = np.inf if batch_steps is None else int(batch_steps)
        B = env.num_games
        slots = np.arange(n, dtype=np.int64)
        episode = np.full(B, -1, dtype=np.int64)
        episode[:n] = first + slots
        parity = np.maximum(episode, 0) % 2
        team_seats = (LEARNER_SEATS[parity], LEARNER_SEATS[1 - parity])
        owner = np.zeros((B, 4), dtype=np.int64)  # 0 = learners, 1 = the other team
        np.put_along_axis(owner, team_seats[1], 1, axis=1)
        env.end_games(np.arange(B))
        start_games(env, slots, seeds, self.task)
        for team in teams:
            team.pending = np.zeros((B, 2), dtype=np.bool_)
            team.died_at = np.zeros((B, 2), dtype=np.int64)
            agents = {id(a): a for a in (team.learner, team.actor) if a is not None}
            for agent in agents.values():
                agent.bind_env(env)
                with watched("reset", type(agent).__name__):
                    agent.reset(slots)
        # seats are played by the learner itself, or by its behaviour policy, or by the fixed team's agent
        learners = [(t, team) for t, team in enumerate(teams) if team.learner is not None]
        free = [(t, team.actor) for t, team in enumerate(teams) if team.actor is not team.learner
                and not team.actor.uses_game_stream]  # fmt: skip
        stream = [(t, team.actor) for t, team in enumerate(teams) if team.actor is not team.learner
                  and team.actor.uses_game_stream]  # fmt: skip
        records: list[dict] = []
        steps = 0
        acting_buf = np.empty((B, 2), dtype=np.bool_)
        played = 0
        while played < limit and not env.finished.all():
            played += 1
            obs = env.observations
            running = ~env.finished
            may_act = running[:, None] & (obs.alive == 1)
            acted = [np.take_along_axis(may_act, team_seats[t], axis=1) for t in (0, 1)]
            actions = np.zeros((B, 4), dtype=np.int64)
            for t, team in learners:
                with phase("act"), watched("act", type(team.learner).__name__):
                    own = np.asarray(team.learner.act(obs, team_seats[t], acted[t], env.streams), dtype=np.int64)
                    if team.actor is team.learner:
                        scatter_actions(actions, own, acted[t], team_seats[t])
            with phase("agents"), watched("act", "the fixed team"):
                for t, agent in free:
                    if acted[t].any():
                        out = np.asarray(agent.act(obs, team_seats[t], acted[t], env.streams), dtype=np.int64)
                        scatter_actions(actions, out, acted[t], team_seats[t])
                for s in range(4):  # agents on the games' streams: one seat at a time, in seat order
                    for t, agent in stream:
                        if seat_acting(may_act, owner, s, t, acting_buf):
                            out = np.asarray(agent.act(obs, team_seats[t], acting_buf, env.streams), dtype=np.int64)
                            scatter_actions(actions, out, acting_buf, team_seats[t])
            with phase("engine"):
                res = env.step(actions)
            steps += int(running.sum())
            after = env.observations
            kills = step_kills(res.events, res.killed_by, owner)
            for t, team in learners:
                alive_after = np.take_along_axis(after.alive, team_seats[t], axis=1) == 1
                step = _transitions(
                    team, team_seats[t], acted[t], running, actions, res, alive_after, episode, after, kills, self.task
                )
                with phase("observe"):
                    team.learner.observe(step)
                if self.learn:
                    with phase("update"), watched("update", type(team.learner).__name__):
                        team.learner.update()
            for g in np.flatnonzero(res.done):
                r = int(res.rewards[g, team_seats[0][g, 0]])
                outcome = "win" if r > 0 else ("tie" if int(res.winner[g]) < 0 else "loss")
                records.append({"episode": int(episode[g]), "result": outcome, "length": int(res.length[g]),
                                "seats": "02" if team_seats[0][g, 0] == 0 else "13"})  # fmt: skip
            if on_step is not None:
                on_step(int(running.sum()))
        records.sort(key=lambda r: r["episode"])
        return records, steps
