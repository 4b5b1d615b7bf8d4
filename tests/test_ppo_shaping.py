"""PPO's optional reward shaping (docs/PROTOCOL.md#ppo-shaping): the terms on hand-built steps, one real step of
the engine that earns all three, real positions where an opponent dies by its own side's bombs (no kill) or by
the learners' (a kill), annealing, the rollout's rewards with shaping off and on, bit-for-bit equality with the
unshaped run when every coefficient is 0, resume, labels, and no suite turning it on.

Training runs are short real runs through the harness against the random team (deaths happen: random agents
die on their own bombs, which earns the learners nothing), a few seconds each.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import learner_step

from baselines.ppo import PPOConfig, PPOLearner, Shaping, cell_index, explore_weight, shaped_reward, shaping_counts
from magnet.agents import register
from magnet.harness.play import tally_events
from magnet.harness.training import TIMING_COLUMNS, TrainSettings, train
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import (
    AGENT0,
    BOMB,
    EV_DIED_IN_BLAST,
    EV_DIED_IN_FLAMES,
    EV_PICKED_EXTRA_BOMB,
    EV_PICKED_INCR_RANGE,
    EV_PICKED_KICK,
    INCR_RANGE,
    LEFT,
    NUM_ACTIONS,
    NUM_CELLS,
    NUM_EVENTS,
    PASSAGE,
    RIGHT,
    START_POSITIONS,
    STOP,
)

ROOT = Path(__file__).resolve().parent.parent
RUN = dict(episodes=16, batch_games=8, eval_every=8, eval_games=8, opponent="random", seed=7)
SHAPED = {"shaping": True}
ZERO = {"shaping": True, "shape_kill": 0.0, "shape_powerup": 0.0, "shape_explore": 0.0}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def weights(learner: PPOLearner) -> list[torch.Tensor]:
    return [p.detach().clone() for net in (learner.policy, learner.critic) for p in net.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def counts_of(events, seats, acted, alive=None, cells=None, visited=None, kills=None) -> np.ndarray:
    B = len(seats)
    alive = np.ones((B, 2), bool) if alive is None else alive
    cells = np.zeros((B, 2), np.int64) if cells is None else cells
    visited = np.ones((B, 2, NUM_CELLS), bool) if visited is None else visited  # every cell seen: no new cell
    kills = np.zeros((B, 4, 4), bool) if kills is None else kills
    return shaping_counts(events, kills, np.asarray(seats), np.asarray(acted), alive, cells, visited)


def test_an_opponent_the_team_killed_counts_once_for_both_teammates_that_acted():
    kills = np.zeros((3, 4, 4), bool)  # kills[g, k, v]: seat k's bomb killed opponent v
    kills[0, 0, 1] = kills[0, 2, 3] = True  # learners 0, 2: both opponents die, one by each learner's bomb
    kills[1, 1, 0] = kills[1, 3, 0] = True  # learners 1, 3: opponent 0 dies in a chain of both their bombs
    kills[2, 1, 0] = True  # learners 0, 2: their seat 0 killed by opponent 1, not a kill of theirs
    events = np.zeros((3, 4, NUM_EVENTS), np.int8)
    events[[0, 0, 1, 2], [1, 3, 0, 0], EV_DIED_IN_BLAST] = 1
    counts = counts_of(events, [[0, 2], [1, 3], [0, 2]], [[True, False], [True, True], [True, True]], kills=kills)
    assert counts[..., 0].tolist() == [[2, 0], [1, 1], [0, 0]]  # seat 2 of game 0 did not act: nothing
    assert (counts[..., 1:] == 0).all()
    reward = shaped_reward(counts, np.zeros(3, np.int64), PPOConfig())
    np.testing.assert_array_equal(reward, np.float32([[0.4, 0], [0.2, 0.2], [0, 0]]))


def test_power_ups_count_for_the_seat_that_picked_them():
    events = np.zeros((2, 4, NUM_EVENTS), np.int8)
    events[0, 2, EV_PICKED_EXTRA_BOMB] = 1
    events[0, 1, EV_PICKED_KICK] = 1  # an opponent's pick-up: nothing
    events[1, 3, EV_PICKED_INCR_RANGE] = events[1, 1, EV_PICKED_KICK] = 1
    counts = counts_of(events, [[0, 2], [1, 3]], np.ones((2, 2), bool))
    assert counts[..., 1].tolist() == [[0, 1], [1, 1]]
    assert (counts[..., [0, 2]] == 0).all()
    reward = shaped_reward(counts, np.array([5, 5]), PPOConfig(shape_powerup=0.25))
    np.testing.assert_array_equal(reward, np.float32([[0, 0.25], [0.25, 0.25]]))


def test_a_new_cell_counts_once_only_for_a_living_seat():
    visited = np.zeros((1, 2, NUM_CELLS), bool)
    visited[0, 0, cell_index(np.array([1, 1]))] = visited[0, 1, cell_index(np.array([1, 2]))] = True
    cells = cell_index(np.array([[[1, 2], [1, 2]]]))  # both stand on (1, 2): new for column 0 only
    events = np.zeros((1, 4, NUM_EVENTS), np.int8)
    alive = np.ones((1, 2), bool)
    assert counts_of(events, [[0, 2]], alive, alive, cells, visited)[..., 2].tolist() == [[1, 0]]
    dead = np.array([[False, True]])
    assert counts_of(events, [[0, 2]], alive, dead, cells, visited)[..., 2].tolist() == [[0, 0]]  # died there
    reward = shaped_reward(np.float64([[[0, 0, 1], [0, 0, 0]]]), np.array([0]), PPOConfig())
    np.testing.assert_array_equal(reward, np.float32([[0.01, 0]]))


def test_the_exploration_bonus_anneals_to_zero_and_the_other_terms_do_not():
    assert explore_weight(np.array([0, 250, 500, 999, 1000, 5000]), 1000).tolist() == [
        1.0, 0.75, 0.5, pytest.approx(0.001), 0.0, 0.0]  # fmt: skip
    counts = np.ones((4, 2, 3))  # a kill, a pick-up and a new cell everywhere
    reward = shaped_reward(counts, np.array([0, 50, 100, 200]), PPOConfig(shape_anneal_episodes=100))
    np.testing.assert_allclose(reward[:, 0], [0.26, 0.255, 0.25, 0.25], rtol=1e-6)


def one_step_state() -> dict:
    """Empty board, the agents on their start cells: an IncrRange right of agent 0, and a bomb of agent 2 with one
    step of life beside agent 1, whose blast (strength 2) reaches agent 1 and no one else."""
    board = [[PASSAGE] * 11 for _ in range(11)]
    agents = []
    for i, (r, c) in enumerate(START_POSITIONS):
        board[r][c] = AGENT0 + i
        agents.append({"agent_id": i, "position": [r, c], "is_alive": True, "ammo": 1, "blast_strength": 2,
                       "can_kick": False})  # fmt: skip
    board[1][2] = INCR_RANGE
    board[8][1] = BOMB  # agent 1 stands at (9, 1)
    bomb = {"position": [8, 1], "bomber_id": 2, "life": 1, "blast_strength": 2, "moving_direction": None}
    return {"step_count": 0, "board": board, "agents": agents, "bombs": [bomb], "flames": [], "items": []}


def test_one_real_step_earns_a_kill_a_power_up_and_a_new_cell():
    """Agent 0 steps onto the IncrRange (a new cell), agent 2 stands still, agent 1 dies in agent 2's blast:
    0.2 + 0.05 + 0.01 x 0.75 for agent 0 at episode 250 of 1000, 0.2 for agent 2."""
    env = BatchedPommerman(1, auto_reset=False)
    env.set_state(0, one_step_state())
    seats, acting = np.array([[0, 2]]), np.ones((1, 2), bool)
    shaping = Shaping(PPOConfig(shaping=True), 1)
    shaping.stand(env.observations, seats, acting)
    actions = np.array([[RIGHT, STOP, STOP, STOP]])
    res = env.step(actions)
    assert res.events[0, 1, EV_DIED_IN_BLAST] and res.events[0, 0, EV_PICKED_INCR_RANGE]  # the state does it
    step, _ = learner_step(env, res, seats, np.ones(1, bool), acting, actions, np.zeros((1, 2), bool),
                           np.array([250]))  # fmt: skip
    np.testing.assert_allclose(shaping.reward(step), [[0.2 + 0.05 + 0.0075, 0.2]], rtol=1e-6)
    # the next step: agent 0 walks back to its start cell, stood on before; nothing else happens
    shaping.stand(env.observations, seats, acting)
    actions = np.array([[LEFT, STOP, STOP, STOP]])
    res = env.step(actions)
    step, _ = learner_step(env, res, seats, np.ones(1, bool), acting, actions, np.zeros((1, 2), bool),
                           np.array([250]))  # fmt: skip
    assert env.observations.position[0, 0].tolist() == [1, 1]
    assert shaping.reward(step).tolist() == [[0.0, 0.0]]


def position(agents: dict[int, tuple[int, int]], bombs: list[tuple[int, int, int]]) -> dict:
    """An empty board with the agents on the given cells (the others on their start cells) and bombs (row, col,
    bomber) of blast strength 2, each exploding at the next step."""
    state = one_step_state()
    state["board"][1][2] = state["board"][8][1] = PASSAGE
    state["bombs"] = []
    for a, (r, c) in agents.items():
        old = state["agents"][a]["position"]
        state["board"][old[0]][old[1]] = PASSAGE
        state["agents"][a]["position"] = [r, c]
        state["board"][r][c] = AGENT0 + a
    for r, c, bomber in bombs:
        state["bombs"].append({"position": [r, c], "bomber_id": bomber, "life": 1, "blast_strength": 2,
                               "moving_direction": None})  # fmt: skip
        state["board"][r][c] = BOMB
        state["agents"][bomber]["ammo"] = 0
    return state


@pytest.mark.parametrize(
    ("bombers", "credited", "reward"),
    [
        ((1,), [0, 0, 0, 0], 0.0),  # the opponent's own bomb: no kill
        ((3,), [0, 0, 0, 0], 0.0),  # its teammate's bomb: no kill
        ((0,), [1, 0, 0, 0], 0.2),  # a learner's bomb: a kill, for both learners
        ((2,), [0, 0, 1, 0], 0.2),
        ((0, 2), [1, 0, 1, 0], 0.2),  # both learners' bombs: each is credited, the team gets one kill
    ],
)
def test_a_kill_is_the_teams_whose_bomb_killed_the_opponent_as_the_game_records_count_it(bombers, credited, reward):
    """Opponent 1 at (5, 5) dies in the blast of the bombs beside it, laid by `bombers`; the learners (0 and 2,
    far away) stand still on cells they stood on. The harness's kill count of the game's record (`tally_events`)
    credits the same seats as the learner's step shows."""
    cells = [(5, 4), (4, 5)]  # beside (5, 5): a blast of strength 2 reaches it
    env = BatchedPommerman(1, auto_reset=False)
    env.set_state(0, position({1: (5, 5)}, [(*cells[i], b) for i, b in enumerate(bombers)]))
    seats, acting = np.array([[0, 2]]), np.ones((1, 2), bool)
    shaping = Shaping(PPOConfig(shaping=True), 1)
    shaping.stand(env.observations, seats, acting)
    may_act = env.observations.alive == 1
    actions = np.zeros((1, 4), np.int64)
    res = env.step(actions)
    assert res.events[0, 1, EV_DIED_IN_BLAST] and not res.done[0]
    assert [s for s in range(4) if res.killed_by[0, 1] >> s & 1] == sorted(bombers)
    assert res.events[0, [0, 2, 3], EV_DIED_IN_BLAST].tolist() == [0, 0, 0]  # nobody else is hit
    step, _ = learner_step(env, res, seats, np.ones(1, bool), acting, actions, np.zeros((1, 2), bool),
                           np.array([0]))  # fmt: skip
    assert step.kills[0].sum(1).tolist() == credited
    np.testing.assert_allclose(shaping.reward(step), [[reward, reward]], rtol=1e-6)
    bombs, kicks, powerups, cause, kills = (np.zeros((1, 4), np.int64) for _ in range(5))  # as the game loop keeps
    tally_events(res.events, res.killed_by, np.ones(1, bool), may_act, actions, np.array([[0, 1, 0, 1]]),
                 env.step_count, bombs, kicks, powerups, np.full((1, 4), -1), cause,
                 np.zeros((1, 4, NUM_ACTIONS), np.int64), np.zeros((1, 4), bool), kills)  # fmt: skip
    assert kills[0].tolist() == credited


class StepRecordingPPO(PPOLearner):
    """PPO that keeps what the harness delivered at every step (completions, rewards, events, learner seats)."""

    def observe(self, step) -> None:
        kept = (step.complete.copy(), step.reward.copy(), step.events.copy(), step.seats.copy(), step.acted.copy(),
                step.kills.copy())  # fmt: skip
        self.seen = [*getattr(self, "seen", []), kept]
        super().observe(step)


register("test-ppo-shaping-steps", StepRecordingPPO)


def played_round(overrides: dict) -> PPOLearner:
    """One round of 8 standard games against the random team, no update: the round's rollout stays."""
    settings = TrainSettings("test-ppo-shaping-steps", episodes=8, batch_games=8, eval_every=8, eval_games=1,
                             opponent="random", seed=1, learn=False, overrides=overrides)  # fmt: skip
    return train(settings).learner


def test_rollout_rewards_are_the_games_without_shaping_and_the_game_plus_shaping_with_it():
    off, on = played_round({}), played_round(SHAPED)
    r = off.rollout
    assert r.shaped is None and r.rewards() is r.reward
    complete = np.stack([c for c, *_ in off.seen])
    delivered = np.stack([rw for _, rw, *_ in off.seen])
    T = r.steps
    for g, j in np.argwhere(r.valid[:T].any(0)):
        n = int(r.valid[:T, g, j].sum())
        finished = np.flatnonzero(complete[:, g, j])[-1]
        assert r.rewards()[: n - 1, g, j].tolist() == [0.0] * (n - 1)  # the game's reward, nothing added
        assert r.rewards()[n - 1, g, j] == delivered[finished, g, j] != 0
    # with shaping the same games are played (shaping draws nothing) and the game's part is the same
    s = on.rollout
    np.testing.assert_array_equal(s.reward, r.reward)
    np.testing.assert_array_equal(s.valid, r.valid)
    np.testing.assert_array_equal(s.rewards(), s.reward + s.shaped)
    valid = s.valid[: s.steps]
    shaped = s.shaped[: s.steps]
    assert (shaped[~valid] == 0).all() and (shaped >= 0).all() and (shaped[valid] > 0).any()
    # each learner seat that acted at a step gets the kill term per opponent its team's bombs killed in it, and
    # nothing for an opponent dead by its own side's bombs (the rest is at most a power-up and a new cell)
    uncredited = 0  # random opponents die on their own bombs: deaths that earn nothing
    for t, (_, _, events, seats, acted, credit) in enumerate(on.seen):
        dead = events[..., [EV_DIED_IN_BLAST, EV_DIED_IN_FLAMES]].any(-1)  # [B, 4]
        for g, j in np.argwhere(acted):
            killed = int(credit[g, seats[g]].any(0).sum())
            died = sum(int(dead[g, o]) for o in range(4) if o not in seats[g])
            assert 0.2 * killed - 1e-6 <= shaped[t, g, j] <= 0.2 * killed + 0.05 + 0.01 + 1e-6
            uncredited += died - killed
    assert uncredited > 0
    batch = on.rollout.batch(on.config.gamma, on.config.gae_lambda)
    assert len(batch["shaped"]) == len(batch["action"])


@pytest.fixture(scope="module")
def shaped_runs(tmp_path_factory):
    """The run unshaped, shaped with every coefficient 0, shaped, and shaped stopped at 8 and resumed."""
    torch.set_num_threads(1)
    plain, zero, shaped = (
        train(TrainSettings("ppo", **RUN)),
        train(TrainSettings("ppo", overrides=ZERO, **RUN)),
        train(TrainSettings("ppo", overrides=SHAPED, **RUN)),
    )
    path = tmp_path_factory.mktemp("ppo-shaping") / "run"
    train(TrainSettings("ppo", overrides=SHAPED, **RUN), out=path, stop_after=8)
    resumed = train(TrainSettings("ppo", overrides=SHAPED, **RUN), out=path, resume=True)
    return plain, zero, shaped, resumed, path


def test_zero_coefficients_train_the_unshaped_run_bit_for_bit_and_shaping_changes_it(shaped_runs):
    plain, zero, shaped, _, _ = shaped_runs
    assert plain.learner.updates == zero.learner.updates == shaped.learner.updates == 2
    assert same(weights(plain.learner), weights(zero.learner))
    assert not same(weights(plain.learner), weights(shaped.learner))
    assert all("shaped_reward" not in row for row in plain.learner.history)
    assert [row["shaped_reward"] for row in zero.learner.history] == [0.0, 0.0]
    assert all(row["shaped_reward"] > 0 for row in shaped.learner.history)
    # evaluation reports the game's outcome: before any update, the shaped and unshaped runs score the same
    columns = ["episodes", "win_rate", "tie_rate", "loss_rate"]
    assert plain.curve[columns].iloc[0].equals(shaped.curve[columns].iloc[0])


def test_shaped_resume_equals_the_uninterrupted_run_and_the_records_say_shaped(shaped_runs):
    _, _, shaped, resumed, path = shaped_runs
    assert same(weights(shaped.learner), weights(resumed.learner))
    assert shaped.learner.history == resumed.learner.history
    assert shaped.curve.drop(columns=TIMING_COLUMNS).equals(resumed.curve.drop(columns=TIMING_COLUMNS))
    assert shaped.episodes.equals(resumed.episodes)
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["config"]["shaping"] is True and manifest["settings"]["overrides"] == SHAPED
    assert "reward shaping" in resumed.learner.description
    assert "reward shaping" in resumed.learner.greedy_agent().description


def test_shaping_is_off_by_default_and_its_settings_are_checked():
    c = PPOLearner().config
    assert c.shaping is False and (c.shape_kill, c.shape_powerup, c.shape_explore) == (0.2, 0.05, 0.01)
    assert c.shape_anneal_episodes == 1000
    assert "shaping" not in PPOLearner().description and "shaping" not in PPOLearner().greedy_agent().description
    for bad, message in (({"shaping": "false"}, "shaping must be true or false, got 'false'"),
                         ({"shaping": 1}, "shaping must be true or false, got 1"),
                         ({"action_filter": 0}, "action_filter must be true or false, got 0"),
                         ({"shape_anneal_episodes": 0}, "at least 1"), ({"shape_anneal_episodes": 2.5}, "whole"),
                         ({"shape_kill": float("nan")}, "finite"), ({"shape_explore": "0.1"}, "finite")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            PPOLearner(**bad)


def overrides_in(value) -> list[str]:
    """Every key anywhere in a parsed suite file."""
    if isinstance(value, dict):
        return [k for k in value] + [k for v in value.values() for k in overrides_in(v)]
    if isinstance(value, list):
        return [k for v in value for k in overrides_in(v)]
    return []


def test_no_suite_turns_shaping_on():
    """Shaping is an addition: the suites (the paper's and PPO's own) train on the game's reward alone."""
    files = sorted((ROOT / "suites").glob("*.toml"))
    assert files
    for path in files:
        keys = overrides_in(tomllib.loads(path.read_text()))
        assert not [k for k in keys if k == "shaping" or k.startswith("shape_")], path.name


def test_a_checkpoint_saved_before_the_shaping_fields_existed_still_loads_and_resumes(tmp_path):
    """Fields added to a config keep the old behaviour at their defaults, so a checkpoint without them is the same
    run: it resumes and plays. A field that truly differs is still refused, by name."""
    from magnet.agents import make
    from magnet.harness.checkpoint import CheckpointError, list_checkpoints

    added = [k for k in PPOConfig.__dataclass_fields__ if k.startswith("shap")]
    train(TrainSettings("ppo", **{**RUN, "episodes": 8}), out=tmp_path, progress=False)
    (path,) = list_checkpoints(tmp_path / "checkpoints")
    payload = torch.load(path, weights_only=True)
    for config in (payload["config"], payload["learner"]["config"]):
        for key in added:
            del config[key]
    torch.save(payload, path)  # as a run of the code before shaping wrote it
    make("checkpoint", path=str(path))
    resumed = train(TrainSettings("ppo", **RUN), out=tmp_path, resume=True, progress=False)
    assert int(resumed.curve["episodes"].iloc[-1]) == 16
    payload["config"]["gamma"] = 0.5
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=r"gamma: checkpoint has 0\.5, this run has 0\.99"):
        make("checkpoint", path=str(path))
