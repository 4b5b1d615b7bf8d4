"""DQN and MADDPG with the action filter on: no removed action is ever taken (greedy, exploring, by the greedy
players), the replay keeps the masks of the states it stores, the targets ignore removed actions, a filtered
run trains and checkpoints, and with the filter off a run is the default run.

Hand-built positions: both learners (seats 0 and 2) stand next to a bomb that explodes at the next step, so
Stop, Bomb and the move into the bomb are certain death; the opponents stand still. The training runs are real
runs through the harness on the escape task against the static team (every agent starts on a fresh bomb, so the
filter removes actions at once, and the games last 10 steps).
"""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import learner_step

from baselines.dqn import DQNLearner, encode_stored
from baselines.maddpg import MADDPGLearner
from magnet.agents.action_filter import safe_actions
from magnet.agents.learning import generator_state, set_generator_state
from magnet.harness.checkpoint import from_plain, to_plain
from magnet.harness.training import TIMING_COLUMNS, TrainSettings, train
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import AGENT0, BOMB, LAY_BOMB, RIGHT, STOP

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SEATS = np.array([0, 2])  # the learners' seats in every game of the positions
REMOVED = [STOP, RIGHT, LAY_BOMB]  # at the start of the positions: stay in the blast, walk into the bomb, or bomb
ON = {"action_filter": True}


def danger(games: int = 8) -> BatchedPommerman:
    """`games` copies of the position: agents 0 and 2 each left of a bomb of life 1 (strength 2), 1 and 3 far."""
    rows = ["1.........3", *["." * 11] * 4, ".....0b....", *["." * 11] * 2, ".....2b....", *["." * 11] * 2]
    board = [[AGENT0 + int(ch) if ch.isdigit() else (BOMB if ch == "b" else 0) for ch in line] for line in rows]
    agents = {int(ch): (r, c) for r, line in enumerate(rows) for c, ch in enumerate(line) if ch.isdigit()}
    state = {
        "step_count": 100, "board": board, "items": [], "flames": [],
        "agents": [{"agent_id": i, "position": list(agents[i]), "is_alive": True, "ammo": 1, "blast_strength": 2,
                    "can_kick": False} for i in range(4)],
        "bombs": [{"position": [r, 6], "bomber_id": i, "life": 1, "blast_strength": 2, "moving_direction": None}
                  for i, r in ((0, 5), (2, 8))],
    }  # fmt: skip
    env = BatchedPommerman(games, auto_reset=False)
    for g in range(games):
        env.set_state(g, state)
    return env


def seats_of(env: BatchedPommerman) -> np.ndarray:
    return np.tile(SEATS, (env.num_games, 1))


def removed_taken(env: BatchedPommerman, actions: np.ndarray) -> int:
    """How many of the learners' actions (int[n B, 2]: n acts on the env's games, stacked) the filter removes in
    the env's current position."""
    safe = safe_actions(env.observations, seats_of(env))
    safe = np.tile(safe, (len(actions) // len(safe), 1, 1))
    return int((~np.take_along_axis(safe, np.asarray(actions, np.int64)[..., None], axis=2)).sum())


def test_the_position_removes_stop_right_and_bomb():
    safe = safe_actions(danger(1).observations, seats_of(danger(1)))
    assert (safe[0, :, REMOVED] == False).all() and safe[0].sum() == 6  # noqa: E712


def play(learner, env: BatchedPommerman, steps: int, check=None) -> None:
    """`steps` training steps of the env's games (learners on seats 0 and 2, the opponents standing still), the
    way the harness drives a learner; `check(safe_before, step)` sees each, with the learners' safe actions
    (bool[B, 2, 6]) in the state they acted on."""
    seats, pending = seats_of(env), np.zeros((env.num_games, 2), bool)
    learner.start_round(0, env.num_games)
    learner.reset(np.arange(env.num_games))
    for _ in range(steps):
        before = safe_actions(env.observations, seats)
        running = ~env.finished
        acted = running[:, None] & (np.take_along_axis(env.observations.alive, seats, axis=1) == 1)
        actions = np.zeros((env.num_games, 4), np.int64)
        np.put_along_axis(actions, seats, learner.act(env.observations, seats, acted, env.streams), axis=1)
        step, pending = learner_step(env, env.step(actions), seats, running, acted, actions, pending,
                                     np.zeros(env.num_games, np.int64))  # fmt: skip
        learner.observe(step)
        learner.update()
        if check is not None:
            check(before, step)


# -- DQN ------------------------------------------------------------------------------------------------------------


def stop_loving_dqn(**config) -> DQNLearner:
    """A DQN whose theta and theta_fixed both rate Stop far above everything (certain death at the position)."""
    learner = DQNLearner(seed=1, learning_starts=10**9, **config)
    with torch.no_grad():
        for net in (learner.q, learner.fixed):
            net.head.bias[STOP] += 100.0
    return learner


def test_dqn_never_takes_a_removed_action_greedy_or_exploring():
    env = danger()
    seats, acting = seats_of(env), np.ones((env.num_games, 2), bool)
    explorer = stop_loving_dqn(**ON)  # eps is eps_start = 1 until learning starts: the trainee (column 0) explores
    explorer.start_round(0, env.num_games)
    draws = np.concatenate([explorer.act(env.observations, seats, acting, env.streams) for _ in range(40)])
    assert removed_taken(env, draws) == 0
    assert set(draws[:, 0].tolist()) == {1, 2, 3}  # uniform among the safe actions
    assert (draws[:, 1] != STOP).all()  # the teammate, greedy with theta_fixed
    plain = stop_loving_dqn()
    plain.start_round(0, env.num_games)
    draws = np.concatenate([plain.act(env.observations, seats, acting, env.streams) for _ in range(40)])
    assert removed_taken(env, draws) > 0 and (draws[:, 1] == STOP).all()  # the check would catch it
    greedy = stop_loving_dqn(eps_start=0.0, eps_end=0.0, **ON)  # the trainee greedy with theta
    greedy.start_round(0, env.num_games)
    assert removed_taken(env, greedy.act(env.observations, seats, acting, env.streams)) == 0
    for learner in (explorer, plain):
        learner.eval()
        agent = learner.greedy_agent()
        agent.reset(np.arange(env.num_games))
        out = agent.act(env.observations, seats, acting, env.streams)
        assert (out == learner.act(env.observations, seats, acting, env.streams)).all()
        assert (removed_taken(env, out) == 0) == learner.config.action_filter
        assert ("; with the action filter" in agent.description) == learner.config.action_filter
        assert ("; with the action filter" in learner.description) == learner.config.action_filter


def test_dqn_replay_keeps_the_next_states_masks():
    learner = DQNLearner(seed=2, learning_starts=10**9, **ON)
    seen = []

    def check(_, step):
        added = np.flatnonzero(step.complete[:, 0])  # round 0 trains column 0 only: one entry per such game
        stored = learner.replay.data["next_safe"][learner.replay.added - len(added) : learner.replay.added]
        np.testing.assert_array_equal(stored, safe_actions(step.obs, step.seats)[added, 0])
        seen.append(stored)

    play(learner, danger(), 6, check)
    seen = np.concatenate(seen)
    assert len(seen) == learner.replay.added > 0 and not seen.all()  # flames after the blast remove moves
    assert "next_safe" not in DQNLearner().replay.fields


def dqn_target_loss(learner: DQNLearner, batch: dict) -> torch.Tensor:
    """The Huber loss written out: r + gamma (1 - done) max over next_safe of Q_target(s', .)."""
    planes, one_hot = encode_stored(batch["maps"], batch["position"], batch["seat"], batch["prev"])
    nxt = encode_stored(batch["next_maps"], batch["next_position"], batch["seat"], batch["action"])
    with torch.no_grad():
        q_next = learner.target(*map(torch.from_numpy, nxt)).numpy()
        q = learner.q(torch.from_numpy(planes), torch.from_numpy(one_hot))
    best = np.where(batch["next_safe"], q_next, -np.inf).max(1)
    y = batch["reward"] + learner.config.gamma * (~batch["done"]) * best
    q_sa = q.gather(1, torch.from_numpy(batch["action"].astype(np.int64))[:, None])[:, 0]
    return F.huber_loss(q_sa, torch.from_numpy(y.astype(np.float32)))


def test_dqn_target_ignores_removed_next_actions():
    learner = DQNLearner(seed=3, learning_starts=10**9, **ON)
    play(learner, danger(), 4)
    batch = learner.replay.get(np.arange(len(learner.replay)))
    batch["next_safe"][:, LAY_BOMB] = False  # Bomb removed in every next state, then rated far above the rest
    losses = []
    for bias in (0.0, 1e4):
        with torch.no_grad():
            learner.target.head.bias[LAY_BOMB] = bias
        losses.append(learner.loss(batch, train=False)[0].detach())
        torch.testing.assert_close(losses[-1], dqn_target_loss(learner, batch))
    assert torch.equal(losses[0], losses[1])
    batch["next_safe"][:] = True  # the same check sees the huge value when Bomb is kept
    assert learner.loss(batch, train=False)[0] > losses[0] + 100
    with pytest.raises(ValueError, match="next mask"):
        learner.loss({k: v for k, v in batch.items() if k != "next_safe"})


RUN = dict(episodes=8, eval_every=8, eval_games=4, opponent="static", task="escape", seed=3)
DQN_SMALL = {"learning_starts": 20, "batch_size": 8, "round_length": 4}


def runs(agent: str, small: dict, batch_games: int) -> list:
    """A filtered run, and the run with the filter off, explicitly and by default (one torch thread: module
    fixtures are set up before the function fixture `one_torch_thread`)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return [train(TrainSettings(agent, overrides={**small, **extra}, batch_games=batch_games, **RUN))
                for extra in (ON, {"action_filter": False}, {})]  # fmt: skip
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def dqn_runs():
    return runs("dqn", DQN_SMALL, 4)


def dqn_from(state: dict, **config) -> DQNLearner:
    """A DQN (another seed: everything must come from the state) loaded from `state` through a checkpoint."""
    learner = DQNLearner(seed=99, **DQN_SMALL, total_episodes=8, **config)
    learner.load_state_dict(checkpoint(state))
    return learner


def checkpoint(state: dict) -> dict:
    """`state` through the checkpoint's safe form, read back as checkpoints are."""
    buffer = io.BytesIO()
    torch.save(to_plain(state), buffer)
    return from_plain(torch.load(io.BytesIO(buffer.getvalue()), weights_only=True))


def test_dqn_filtered_run_trains_and_checkpoints(dqn_runs):
    on = dqn_runs[0].learner
    assert on.gradient_steps > 0 and on.config.action_filter and "; with the action filter" in on.description
    assert all(torch.isfinite(p).all() for p in on.q.parameters())
    masks = on.replay.data["next_safe"][: len(on.replay)]
    assert not masks.all() and masks.any(1).all()
    a, b = dqn_from(on.state_dict(), **ON), dqn_from(on.state_dict(), **ON)  # the run's learner stays as it ran
    np.testing.assert_array_equal(a.replay.data["next_safe"], on.replay.data["next_safe"])
    assert a.gradient_step() == b.gradient_step()
    assert dqn_runs[0].curve["wins"].iloc[-1] > dqn_runs[2].curve["wins"].iloc[-1]  # the filter escapes the bomb


def test_dqn_checkpoint_from_before_the_filter_loads_with_it_off(dqn_runs):
    state = dqn_runs[1].learner.state_dict()
    old = checkpoint(state)
    del old["config"]["action_filter"]  # as saved before the option existed; its replay has no mask column
    assert "next_safe" not in old["replay"]["data"]
    assert dqn_from(old).gradient_step() == dqn_from(state).gradient_step()
    with pytest.raises(ValueError, match="differs in action_filter"):
        dqn_from(old, **ON)


def test_dqn_filter_off_is_the_default_run(dqn_runs):
    _, off, default = dqn_runs
    assert off.learner.gradient_steps == default.learner.gradient_steps > 0
    for a, b in zip(off.learner.state_dict()["q"].values(), default.learner.state_dict()["q"].values(), strict=True):
        assert torch.equal(a, b)
    assert off.curve.drop(columns=TIMING_COLUMNS).equals(default.curve.drop(columns=TIMING_COLUMNS))
    assert off.learner.log == default.learner.log
    with pytest.raises(ValueError, match="action_filter must be true or false"):
        DQNLearner(action_filter="false")


# -- MADDPG ---------------------------------------------------------------------------------------------------------


def stop_loving_maddpg(**config) -> MADDPGLearner:
    """A MADDPG whose actors both put their weight on Stop (certain death at the position)."""
    learner = MADDPGLearner(seed=1, **config)
    with torch.no_grad():
        learner.actor.biases[-1][:, 0, STOP] += 30.0
    return learner


def test_maddpg_never_takes_a_removed_action_exploring_or_greedy():
    env = danger()
    seats, acting = seats_of(env), np.ones((env.num_games, 2), bool)
    safe = safe_actions(env.observations, seats)
    on, off = stop_loving_maddpg(**ON), stop_loving_maddpg()
    for learner in (on, off):
        draws = []
        for _ in range(30):
            draws.append(learner.act(env.observations, seats, acting, env.streams))
            if learner is on:  # the relaxed sample puts nothing on a removed action; the mask is kept for the replay
                assert (learner.y[: env.num_games][~safe] == 0).all()
                np.testing.assert_array_equal(learner.safe[: env.num_games], safe)
        draws = np.concatenate(draws)
        assert (removed_taken(env, draws) == 0) == (learner is on)  # the check catches the other
        if learner is on:
            assert set(draws.ravel().tolist()) == {1, 2, 3}  # sampled among the safe actions
        learner.eval()
        agent = learner.greedy_agent()
        greedy = agent.act(env.observations, seats, acting, env.streams)
        assert (greedy == learner.act(env.observations, seats, acting, env.streams)).all()
        assert (removed_taken(env, greedy) == 0) == (learner is on)
        assert ("; with the action filter" in agent.description) == (learner is on)
    assert "; with the action filter" in on.description and "action filter" not in off.description


def test_maddpg_replay_keeps_each_entrys_masks():
    learner = MADDPGLearner(seed=2, update_every=10**9, **ON)
    seen = []

    def check(before, step):
        g = np.flatnonzero(step.running)  # one joint entry per running game, of the state the learners acted on
        stored = learner.replay.data["safe"][learner.replay.added - len(g) : learner.replay.added]
        np.testing.assert_array_equal(stored, before[g])
        seen.append(stored)

    play(learner, danger(), 6, check)
    seen = np.concatenate(seen)
    assert (seen[:8][:, :, REMOVED] == False).all() and not seen[8:].all()  # noqa: E712
    assert "safe" not in MADDPGLearner().replay.fields


def test_maddpg_target_actors_and_actor_step_ignore_removed_actions():
    """Two learners alike but for a huge Bomb logit in both actors and target actors: with Bomb removed in every
    state and next state of the minibatch (no logit penalty), the whole update is the same bit for bit."""
    config = dict(minibatch=32, update_every=10**9, logit_penalty=0.0, **ON)
    learner = MADDPGLearner(seed=4, **config)
    play(learner, danger(), 5)
    twin = MADDPGLearner(seed=4, **config)
    twin.load_state_dict(learner.state_dict())
    with torch.no_grad():
        for net in (twin.actor, twin.target_actor):
            net.biases[-1][:, 0, LAY_BOMB] += 1e4
    ready = learner.replay.data["ready"][: len(learner.replay)]
    assert ready.any(0).all()
    batch = learner._batch(ready)
    assert batch["safe"].shape == (2, 32, 6) and batch["safe_next"].shape == (2, 64, 6)
    for kept in (False, True):
        b = {**batch, "safe": batch["safe"].clone(), "safe_next": batch["safe_next"].clone()}
        b["safe"][..., LAY_BOMB] = b["safe_next"][..., LAY_BOMB] = kept
        state = generator_state(learner.update_gen)
        rows = []
        for x in (learner, twin):
            set_generator_state(x.update_gen, state)
            rows.append(x._target(b))
        assert torch.equal(*rows) != kept  # the target actors' huge Bomb counts only where Bomb is kept
    b["safe"][..., LAY_BOMB] = b["safe_next"][..., LAY_BOMB] = False
    rows = [x._learn(b) for x in (learner, twin)]
    assert rows[0] == rows[1]  # critic step (through the targets) and actor step alike


MADDPG_SMALL = {"warmup": 40, "minibatch": 32, "update_every": 10}


@pytest.fixture(scope="module")
def maddpg_runs():
    return runs("maddpg", MADDPG_SMALL, 8)


def maddpg_from(state: dict, **config) -> MADDPGLearner:
    """A MADDPG (another seed) loaded from `state` through a checkpoint."""
    learner = MADDPGLearner(seed=99, **MADDPG_SMALL, **config)
    learner.load_state_dict(checkpoint(state))
    return learner


def test_maddpg_filtered_run_trains_and_checkpoints(maddpg_runs):
    on = maddpg_runs[0].learner
    assert on.updates > 0 and on.config.action_filter and "; with the action filter" in on.description
    assert all(np.isfinite(v) for row in on.history for k, v in row.items() if "loss" in k)
    masks = on.replay.data["safe"][: len(on.replay)]
    assert not masks.all() and masks.any(-1).all()
    y = on.replay.data["y"][: len(on.replay)]
    assert (y[~masks] == 0).all()  # no relaxed sample put weight on a removed action
    a, b = maddpg_from(on.state_dict(), **ON), maddpg_from(on.state_dict(), **ON)
    ready = on.replay.data["ready"][: len(on.replay)]
    assert a._update_once(ready) == b._update_once(ready)


def test_maddpg_checkpoint_from_before_the_filter_loads_with_it_off(maddpg_runs):
    state = maddpg_runs[1].learner.state_dict()
    old = checkpoint(state)
    del old["config"]["action_filter"]  # as saved before the option existed; its replay has no mask column
    assert "safe" not in old["replay"]["data"]
    ready = state["replay"]["data"]["ready"]
    assert maddpg_from(old)._update_once(ready) == maddpg_from(state)._update_once(ready)
    with pytest.raises(ValueError, match="differs in action_filter"):
        maddpg_from(old, **ON)


def test_maddpg_filter_off_is_the_default_run(maddpg_runs):
    _, off, default = maddpg_runs
    assert off.learner.updates == default.learner.updates > 0
    weights = [[p.detach() for net in (r.learner.actor, r.learner.critic) for p in net.parameters()]
               for r in (off, default)]  # fmt: skip
    assert all(torch.equal(a, b) for a, b in zip(*weights, strict=True))
    assert off.learner.history == default.learner.history
    assert off.curve.drop(columns=TIMING_COLUMNS).equals(default.curve.drop(columns=TIMING_COLUMNS))
    with pytest.raises(ValueError, match="action_filter must be true or false"):
        MADDPGLearner(action_filter=1)
