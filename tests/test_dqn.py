"""The DQN baseline (docs/PROTOCOL.md#dqn): network, DQN step, Egorov's round scheme, checkpoints, determinism.

Training games are real: a small loop here plays rounds of episodes on the
engine like the training harness does (learners on seats 0/2 in even episodes
and 1/3 in odd ones, the dead-agent rule), so each test can look between
rounds. Random opponents keep the games short.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from conftest import learner_step

from baselines.dqn import PROFILES, DQNLearner, QNetwork, encode_stored, greedy_actions
from magnet.agents import make, register
from magnet.agents.encodings import encode_e4
from magnet.agents.learning import generator_state
from magnet.harness.checkpoint import from_plain, to_plain
from magnet.harness.play import GameSpec, play_games
from magnet.harness.seeding import TRAINING, game_seeds
from magnet.pommerman import BatchedPommerman

SEATS = np.array([[0, 2], [1, 3]], dtype=np.int64)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def play_round(learner: DQNLearner, first: int, n: int, opponent: str = "random", seed: int = 0) -> dict:
    """Episodes first..first+n-1 side by side, learner against `opponent`; counts of what happened."""
    env = BatchedPommerman(n, auto_reset=False)
    env.reset_games(np.arange(n), game_seeds(seed, TRAINING, 0, range(first, first + n)))
    opp = make(opponent)
    episode = first + np.arange(n)
    seats = SEATS[episode % 2]
    opp_seats = SEATS[1 - episode % 2]
    learner.start_round(first, n)
    learner.reset(np.arange(n))
    opp.reset(np.arange(n))
    pending = np.zeros((n, 2), dtype=bool)
    acted_total = np.zeros((n, 2), dtype=np.int64)
    actions_seen = []
    while not env.finished.all():
        obs = env.observations
        running = ~env.finished
        may_act = running[:, None] & (obs.alive == 1)
        acted = np.take_along_axis(may_act, seats, axis=1)
        actions = np.zeros((n, 4), dtype=np.int64)
        own = learner.act(obs, seats, acted, env.streams)
        assert own.dtype == np.int64 and own.shape == (n, 2)
        assert ((own >= 0) & (own < 6)).all() and (own[~acted] == 0).all()
        actions_seen.append(own.copy())
        np.put_along_axis(actions, seats, np.where(acted, own, 0), axis=1)
        for s in range(4):  # stream agents one seat at a time, in seat order
            acting = np.take_along_axis(may_act, opp_seats, axis=1) & (opp_seats == s)
            if acting.any():
                out = opp.act(obs, opp_seats, acting, env.streams)
                actions[acting.any(axis=1), s] = out[acting]
        step, pending = learner_step(env, env.step(actions), seats, running, acted, actions, pending, episode)
        learner.observe(step)
        learner.update()
        acted_total += acted
    return {"acted": acted_total, "seats": seats, "actions": np.concatenate(actions_seen)}


def weights(net: torch.nn.Module) -> list[torch.Tensor]:
    return [v.detach().clone() for v in net.state_dict().values()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_profiles_follow_the_spec():
    paper, cpu = PROFILES["paper"], PROFILES["cpu"]
    assert (paper.round_length, cpu.round_length) == (1000, 100)
    assert (paper.replay_capacity, cpu.replay_capacity) == (1_000_000, 100_000)
    assert (paper.learning_starts, cpu.learning_starts) == (10_000, 500)  # cpu: a departure sized to its runs
    assert (paper.target_every, cpu.target_every) == (1000, 100)  # likewise
    for c in (paper, cpu):
        assert (c.learning_rate, c.gamma, c.batch_size, c.train_every) == (1e-4, 0.99, 32, 4)
        assert (c.eps_start, c.eps_end, c.eps_fraction) == (1.0, 0.05, 0.1)
    with pytest.raises(ValueError, match="unknown config key"):
        DQNLearner(round_lenght=3)


def test_epsilon_decays_only_from_the_first_round_after_learning_starts():
    learner = DQNLearner(seed=2, round_length=2, learning_starts=8, total_episodes=22, batch_size=8)
    assert learner.epsilon(np.array([0, 5, 21])) == pytest.approx([1.0, 1.0, 1.0])  # no decay before learning
    play_round(learner, 0, 2)
    assert learner.gradient_steps > 0 and learner.decay_from is None  # episodes in flight keep their eps
    learner.start_round(2, 2)
    assert learner.decay_from == 2  # then over 10% of the 20 episodes left
    assert learner.epsilon(np.array([2, 3, 4, 21])) == pytest.approx([1.0, 0.525, 0.05, 0.05])
    idle = DQNLearner(seed=2, round_length=2, learning_starts=10**9, total_episodes=22)
    for first in (0, 2, 4):
        play_round(idle, first, 2)
    assert idle.decay_from is None and idle.epsilon(np.array([6, 21])) == pytest.approx([1.0, 1.0])


class BatchLoggingDQN(DQNLearner):
    """DQN that keeps the (first episode, count) of every batch of games the harness starts."""

    def start_round(self, first_episode: int, num_episodes: int) -> None:
        self.batches = [*getattr(self, "batches", []), (first_episode, num_episodes)]
        super().start_round(first_episode, num_episodes)


register("test-dqn-batches", BatchLoggingDQN)


def test_harness_batches_never_straddle_an_egorov_round():
    from magnet.harness.training import TrainSettings, train

    result = train(
        TrainSettings(
            "test-dqn-batches",
            episodes=8,
            batch_games=4,
            eval_every=8,
            eval_games=2,
            opponent="random",
            overrides={"round_length": 3, "learning_starts": 10**9},
        )
    )
    learner = result.learner
    assert learner.milestones() == [3, 6]
    assert learner.batches == [(0, 3), (3, 3), (6, 2)]  # batches of 4 would mix rounds (episodes 0-2 and 3)
    assert learner.fixed_round == 2


def test_network_shapes_and_parameter_count():
    net = QNetwork()
    assert sum(p.numel() for p in net.parameters()) == 1_177_414  # "about 1.18 M"
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    fcs = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert len(convs) == 5 and all(c.out_channels == 64 and c.kernel_size == (3, 3) for c in convs)
    assert [f.out_features for f in fcs] == [128, 128, 128, 6] and fcs[0].in_features == 7744 + 6
    env = BatchedPommerman(3, seed=1)
    env.reset()
    planes, one_hot = encode_e4(env.observations, SEATS[[0, 1, 0]], np.full((3, 2), -1))
    assert planes.shape == (3, 2, 4, 11, 11) and one_hot.shape == (3, 2, 6)
    q = net.eval()(torch.from_numpy(planes.reshape(6, 4, 11, 11)), torch.from_numpy(one_hot.reshape(6, 6)))
    assert q.shape == (6, 6) and torch.isfinite(q).all()


def test_stored_entries_encode_like_live_observations():
    env = BatchedPommerman(4, seed=3)
    env.reset()
    for _ in range(5):
        env.step(np.random.default_rng(0).integers(0, 6, size=(4, 4)))
    obs = env.observations
    seats = np.array([[0, 2], [1, 3], [0, 2], [1, 3]])
    prev = np.array([[-1, 0], [5, 2], [3, -1], [1, 4]])
    planes, one_hot = encode_e4(obs, seats, prev)
    g = np.repeat(np.arange(4), 2)
    s = seats.reshape(-1)
    stored = encode_stored(obs.maps[g, s, :3], obs.position[g, s], s.astype(np.int8), prev.reshape(-1).astype(np.int8))
    np.testing.assert_array_equal(stored[0], planes.reshape(8, 4, 11, 11))
    np.testing.assert_array_equal(stored[1], one_hot.reshape(8, 6))


def test_gradient_step_changes_weights_and_lowers_loss_on_a_fixed_batch():
    learner = DQNLearner(seed=1, learning_starts=10**9)
    play_round(learner, 0, 4)
    assert learner.gradient_steps == 0 and len(learner.replay) > 32
    batch = learner.replay.get(np.arange(32))
    batch["reward"][:] = np.where(np.arange(32) % 2 == 0, 1.0, -1.0)  # targets far from the initial Q
    batch["done"][:] = True
    before = weights(learner.q)
    target = weights(learner.target)
    first, _ = learner.gradient_step(batch)
    assert not same(before, weights(learner.q))
    assert same(target, weights(learner.target))  # the target moves only every target_every steps
    second, _ = learner.gradient_step(batch)
    assert second < first


def test_round_scheme_trainee_alternates_and_teammate_is_frozen():
    learner = DQNLearner(seed=2, round_length=2, learning_starts=40, total_episodes=20, batch_size=8)
    stored_seats = []
    theta_moved = []
    for k in range(3):  # Egorov rounds 0, 1, 2 = episodes (0, 1), (2, 3), (4, 5)
        added = learner.replay.added
        theta_before = weights(learner.q)
        info = play_round(learner, 2 * k, 2)
        # theta_fixed took theta's weights when the round began and kept them through the round
        assert same(weights(learner.fixed), theta_before)
        theta_moved.append(not same(weights(learner.q), theta_before))
        col = k % 2
        # only the trainee's transitions enter the replay, one per step it acted
        assert learner.replay.added - added == info["acted"][:, col].sum()
        new = (added + np.arange(learner.replay.added - added)) % learner.replay.capacity
        stored_seats.append(set(learner.replay.data["seat"][new].tolist()))
        assert stored_seats[-1] == set(info["seats"][:, col].tolist())
    assert stored_seats == [{0, 1}, {2, 3}, {0, 1}]
    assert theta_moved[1] and theta_moved[2]  # learning happened inside the rounds
    assert learner.fixed_round == 2


def test_teammate_plays_greedy_frozen_and_trainee_explores():
    learner = DQNLearner(seed=3, round_length=8, total_episodes=10**6)
    env = BatchedPommerman(8, seed=4)
    env.reset()
    obs = env.observations
    seats = np.tile(SEATS[0], (8, 1))
    acting = np.ones((8, 2), dtype=bool)
    planes, one_hot = encode_e4(obs, seats, np.full((8, 2), -1))
    flat = planes.reshape(16, 4, 11, 11), one_hot.reshape(16, 6)
    for k in (0, 1):  # round 0 trains column 0, round 1 column 1
        learner.start_round(8 * k, 8)
        with torch.no_grad():  # theta moves away from theta_fixed: its greedy action becomes k + 1 everywhere
            learner.q.head.bias.copy_(100 * torch.eye(6)[k + 1])
        frozen = greedy_actions(learner.fixed, *flat, learner.device).reshape(8, 2)
        assert (frozen != greedy_actions(learner.q, *flat, learner.device).reshape(8, 2)).all()
        mate = 1 - k
        learner.reset(np.arange(8))
        first = learner.act(obs, seats, acting, env.streams)
        np.testing.assert_array_equal(first[:, mate], frozen[:, mate])
        draws = [first[:, k]]
        for _ in range(15):
            learner.reset(np.arange(8))
            draws.append(learner.act(obs, seats, acting, env.streams)[:, k])
        assert len(np.unique(np.concatenate(draws))) == 6  # eps is about 1 this early: uniformly random


def test_greedy_agent_plays_theta_and_draws_nothing_from_training():
    learner = DQNLearner(seed=4)
    agent = learner.greedy_agent()
    state = (generator_state(learner.explore_rng), generator_state(learner.replay_rng))
    env = BatchedPommerman(4, seed=5)
    env.reset()
    seats = np.tile(SEATS[1], (4, 1))
    acting = np.array([[True, False], [True, True], [False, True], [True, True]])
    agent.reset(np.arange(4))
    out = agent.act(env.observations, seats, acting, env.streams)
    planes, one_hot = encode_e4(env.observations, seats, np.full((4, 2), -1))
    np.testing.assert_array_equal(out[acting], greedy_actions(learner.q, planes[acting], one_hot[acting], "cpu"))
    assert (out[~acting] == 0).all()
    records = play_games(agent, make("random"), [GameSpec(i, 100 + i, "02" if i % 2 == 0 else "13") for i in range(4)])
    assert len(records) == 4 and all(r["error"] is None for r in records)
    assert state == (generator_state(learner.explore_rng), generator_state(learner.replay_rng))


def test_registry_builds_the_learner():
    learner = make("dqn", profile="cpu", seed=0, device="cpu", learning_starts=7)
    assert isinstance(learner, DQNLearner) and learner.config.learning_starts == 7


def test_same_seed_same_run_same_weights_and_actions():
    runs = []
    for seed in (5, 5, 6):
        learner = DQNLearner(seed=seed, learning_starts=30, round_length=2, total_episodes=8, batch_size=8)
        actions = [play_round(learner, first, 2)["actions"] for first in (0, 2)]
        assert learner.gradient_steps > 0
        runs.append((weights(learner.q), actions))
    (wa, aa), (wb, ab), (wc, _) = runs
    assert same(wa, wb)
    assert all(np.array_equal(x, y) for x, y in zip(aa, ab, strict=True))
    assert not same(wa, wc)


def test_state_dict_round_trip_resumes_bit_for_bit():
    config = {"learning_starts": 10, "round_length": 2, "total_episodes": 8, "batch_size": 8}
    learner = DQNLearner(seed=7, **config)
    play_round(learner, 0, 2)
    play_round(learner, 2, 2)
    assert learner.gradient_steps > 0
    buffer = io.BytesIO()
    torch.save(to_plain(learner.state_dict()), buffer)  # the checkpoint's safe form, read as checkpoints are
    buffer.seek(0)
    resumed = DQNLearner(seed=99, **config)  # another seed: everything must come from the state
    resumed.load_state_dict(from_plain(torch.load(buffer, weights_only=True)))
    assert learner.decay_from is not None and resumed.decay_from == learner.decay_from  # the eps schedule
    for net in ("q", "target", "fixed"):
        assert same(weights(getattr(learner, net)), weights(getattr(resumed, net)))
    a = play_round(learner, 4, 2)
    b = play_round(resumed, 4, 2)
    np.testing.assert_array_equal(a["actions"], b["actions"])  # exploration draws included
    assert learner.gradient_steps == resumed.gradient_steps
    assert same(weights(learner.q), weights(resumed.q))
    assert learner.gradient_step() == resumed.gradient_step()  # replay sampling and optimiser state
    with pytest.raises(ValueError, match="round_length"):
        DQNLearner(seed=7, **{**config, "round_length": 3}).load_state_dict(learner.state_dict())


def test_training_harness_resumes_dqn_bit_for_bit(tmp_path):
    from magnet.harness.training import TrainSettings, train

    settings = dict(
        episodes=4, batch_games=2, eval_every=2, eval_games=2, opponent="random", seed=3,
        overrides={"learning_starts": 20, "batch_size": 8, "round_length": 2},
    )  # fmt: skip
    whole = train(TrainSettings("dqn", **settings))
    train(TrainSettings("dqn", **settings), out=tmp_path / "run", stop_after=2)
    resumed = train(TrainSettings("dqn", **settings), out=tmp_path / "run", resume=True)
    assert whole.learner.gradient_steps > 0 and whole.learner.config.total_episodes == 4
    assert whole.learner.gradient_steps == resumed.learner.gradient_steps
    assert same(weights(whole.learner.q), weights(resumed.learner.q))
    assert whole.curve["wins"].tolist() == resumed.curve["wins"].tolist()
    assert whole.learner.curves() == resumed.learner.curves() and whole.learner.log
