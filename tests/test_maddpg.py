"""The MADDPG baseline: networks, the replay's joint entries and the dead-agent rule, updates, resume, determinism.

Every test runs the real engine and real torch training, through the training
harness where a run is needed, with small labelled overrides (short warm-up,
small minibatch) so a run takes seconds.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from baselines.maddpg import PROFILES, MADDPGLearner
from magnet.agents import make
from magnet.agents.encodings import FLAT_DIVISOR, encode_flat, flat_numerators
from magnet.agents.learning import generator_state
from magnet.harness.checkpoint import from_plain, to_plain
from magnet.harness.training import TIMING_COLUMNS, TrainSettings, evaluate_agent, train
from magnet.pommerman import BatchedPommerman

SMALL = {"warmup": 300, "minibatch": 64, "update_every": 50}


def _run(tmp_path=None, episodes=24, stop_after=None, resume=False, **overrides):
    return train(
        TrainSettings(
            "maddpg",
            episodes=episodes,
            batch_games=8,
            eval_games=4,
            eval_every=8,
            opponent="random",
            seed=3,
            overrides={**SMALL, **overrides},
        ),
        out=tmp_path,
        stop_after=stop_after,
        resume=resume,
    )


@pytest.fixture(scope="module")
def stored():
    """A learner that played one round of 16 games against the random team without learning (replay only)."""
    result = train(TrainSettings("maddpg", episodes=16, batch_games=16, eval_games=1, eval_every=16, opponent="random",
                                 seed=5, overrides={"update_every": 10**9}))  # fmt: skip
    return result


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same 24-episode run three times: twice straight through, once stopped at 16 episodes and resumed."""
    a = _run()
    b = _run()
    path = tmp_path_factory.mktemp("maddpg_resume")
    _run(path, stop_after=16)
    c = _run(path, resume=True)
    return a, b, c


def _game_obs(steps: int = 30, seed: int = 1):
    env = BatchedPommerman(4, seed=seed, auto_reset=False)
    env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        if env.finished.all():
            break
        env.step(rng.integers(0, 6, size=(4, 4)))
    return env


def _weights(learner):
    return [p.detach().clone() for m in (learner.actor, learner.critic) for p in m.parameters()]


def test_networks_have_the_specified_sizes():
    learner = make("maddpg", profile="cpu", seed=0)
    assert isinstance(learner, MADDPGLearner)
    assert learner.config.replay_capacity == 200_000 and PROFILES["paper"].replay_capacity == 1_000_000
    paper = PROFILES["paper"]
    assert (paper.minibatch, paper.update_every, paper.warmup, paper.tau) == (1024, 100, 10_000, 0.01)
    # the cpu profile's departures: a few hundred updates in a run of a few thousand team steps
    assert (learner.config.minibatch, learner.config.update_every, learner.config.warmup) == (1024, 4, 500)
    assert learner.actor.member_parameters() == 372 * 128 + 128 + 4 * (128 * 128 + 128) + 128 * 6 + 6  # 114,566
    assert learner.critic.member_parameters() == 1512 * 128 + 128 + 2 * (128 * 128 + 128) + 128 + 1  # 226,817
    assert MADDPGLearner(critic_scope="team").critic_in == 2 * 372 + 2 * 6
    assert MADDPGLearner(critic_scope="paper").critic_in == 372 + 4 * 6
    with pytest.raises(ValueError, match="critic_scope"):
        MADDPGLearner(critic_scope="everyone")
    # the two learners' actors are separate networks: different weights, independent outputs
    w = learner.actor.weights[0]
    assert w.shape == (2, 372, 128) and not torch.equal(w[0], w[1])


def test_acting_is_batched_and_stops_seats_that_do_not_act():
    env = _game_obs()
    learner = MADDPGLearner(seed=1)
    seats = np.array([[0, 2], [1, 3], [0, 2], [1, 3]])
    acting = np.array([[True, True], [True, False], [False, False], [True, True]])
    before = generator_state(learner.act_gen)
    actions = learner.act(env.observations, seats, acting, env.streams)
    assert actions.shape == (4, 2) and actions.dtype == np.int64
    assert ((actions >= 0) & (actions < 6)).all() and (actions[~acting] == 0).all()
    assert not torch.equal(before, generator_state(learner.act_gen))
    # the executed action is the argmax of the stored relaxed sample; non-acting seats store zeros
    y = learner.y[:4]
    assert np.allclose(y[acting].sum(-1), 1) and (y[~acting] == 0).all()
    assert (y[acting].argmax(-1) == actions[acting]).all()
    # greedy: argmax of the logits, the same from the learner in eval mode and from its greedy agent
    learner.eval()
    greedy = learner.act(env.observations, seats, acting, env.streams)
    flat = torch.from_numpy(encode_flat(env.observations, seats)).transpose(0, 1)
    with torch.no_grad():
        expected = learner.actor(flat).argmax(-1).T.numpy()
    assert (greedy == np.where(acting, expected, 0)).all()
    assert (learner.greedy_agent().act(env.observations, seats, acting, env.streams) == greedy).all()


def test_replay_numerators_decode_to_exactly_encode_flat():
    env = _game_obs(steps=40)
    seats = np.tile(np.arange(4), (4, 1))
    num, flat = flat_numerators(env.observations, seats), encode_flat(env.observations, seats)
    assert num.dtype == np.int8 and flat.shape == (4, 4, 372)
    assert np.array_equal(num, np.round(flat * FLAT_DIVISOR))
    decoded = MADDPGLearner()._decode(num).numpy()
    assert np.array_equal(decoded, flat)  # bit for bit: the critic sees what the actor saw


def test_dead_agent_rule_in_the_joint_entries(stored):
    """Each learner's last transition is terminal with the team's final reward, discounted by gamma^(T - t_death)
    when it died early (the step of the game's last actions T is the chain's last entry)."""
    learner, records = stored.learner, stored.episodes
    data = {k: v[: len(learner.replay)] for k, v in learner.replay.data.items()}
    pointed = set(data["next"][data["next"] >= 0].tolist())
    starts = [p for p in range(16) if p not in pointed]  # the first step of game g is entry g
    assert starts == list(range(16))
    early_deaths = 0
    for g in starts:
        chain = [g]
        while data["next"][chain[-1]] >= 0:
            chain.append(int(data["next"][chain[-1]]))
        record = records[records.episode == g].iloc[0]
        assert len(chain) == record.length
        team_reward = 1.0 if record.result == "win" else -1.0
        seats = data["seats"][g]
        for j in range(2):
            acted = data["actions"][chain, seats[j]] >= 0
            last = int(np.flatnonzero(acted)[-1])
            assert acted[: last + 1].all() and not acted[last + 1 :].any()  # acts until it dies, never after
            assert data["done"][chain, j].tolist() == [k == last for k in range(len(chain))]
            assert data["ready"][chain, j].tolist() == acted.tolist()  # every transition it made is stored
            final = np.float32(team_reward * learner.config.gamma ** (len(chain) - 1 - last))
            assert data["reward"][chain[last], j] == final and (data["reward"][chain, j][acted][:-1] == 0).all()
            if last < len(chain) - 1:
                early_deaths += 1
                later = chain[last + 1 :]
                assert (data["y"][later, j] == 0).all()  # zero action vector once dead
                # and its last observation (the one it acted on) stands in for it in the later joint entries
                assert (data["obs"][later, seats[j]] == data["obs"][chain[last], seats[j]]).all()
    assert early_deaths > 0


def test_one_update_changes_the_networks_and_lowers_the_critic_loss_on_its_batch(stored):
    """On a batch of terminal transitions (target = the team's +1 / -1, discounted for an early death; no bootstrap)
    one update must fit better."""
    learner = MADDPGLearner(seed=2, minibatch=256)
    learner.replay.load_state_dict(stored.learner.replay.state_dict())
    data = {k: v[: len(learner.replay)] for k, v in learner.replay.data.items()}
    batch = learner._batch(data["ready"] & data["done"])
    target = learner._target(batch)
    assert torch.equal(target, batch["reward"]) and {-1.0, 1.0} <= set(target.unique().tolist())
    assert ((target.abs() > 0) & (target.abs() <= 1)).all()
    with torch.no_grad():
        before, _ = learner._critic_loss(batch, target)
    weights = _weights(learner)
    target_weights = [p.clone() for p in learner.target_critic.parameters()]
    stats = learner._learn(batch)
    with torch.no_grad():
        after, _ = learner._critic_loss(batch, target)
    assert (after < before).all(), (before, after)
    assert all(not torch.equal(w, p) for w, p in zip(weights, _weights(learner), strict=True))
    assert all(not torch.equal(w, p) for w, p in zip(target_weights, learner.target_critic.parameters(), strict=True))
    assert np.isfinite([stats[k] for k in ("critic_loss_0", "critic_loss_1", "actor_loss_0", "actor_loss_1")]).all()


def test_updates_run_every_update_every_steps_after_warmup(stored):
    learner = stored.learner
    assert learner.updates == 0 and learner.env_steps == len(learner.replay) == stored.steps
    fresh = MADDPGLearner(seed=2, minibatch=32, warmup=100, update_every=40)
    fresh.replay.load_state_dict(learner.replay.state_dict())
    fresh.env_steps = 39
    assert fresh.update() == {} and fresh.updates == 0
    fresh.env_steps = 121  # crossed 40, 80 and 120 since the last call: three updates at once
    assert fresh.update()["updates"] == 3


def test_same_seed_same_run_gives_identical_weights_and_actions(runs):
    a, b, _ = runs
    assert a.learner.updates >= 3
    assert all(torch.equal(x, y) for x, y in zip(_weights(a.learner), _weights(b.learner), strict=True))
    assert a.curve.drop(columns=TIMING_COLUMNS).equals(b.curve.drop(columns=TIMING_COLUMNS))
    env = _game_obs(steps=20, seed=7)
    seats, acting = np.array([[0, 2], [1, 3], [0, 2], [1, 3]]), np.ones((4, 2), dtype=bool)
    for learner in (a.learner, b.learner):
        learner.train()
    assert (a.learner.act(env.observations, seats, acting, env.streams)
            == b.learner.act(env.observations, seats, acting, env.streams)).all()  # fmt: skip
    assert not torch.equal(_weights(a.learner)[0], _weights(MADDPGLearner(seed=4, **SMALL))[0])


def test_resumed_run_equals_the_uninterrupted_run(runs):
    a, _, c = runs
    assert all(torch.equal(x, y) for x, y in zip(_weights(a.learner), _weights(c.learner), strict=True))
    assert a.learner.history == c.learner.history
    assert a.curve.drop(columns=TIMING_COLUMNS).equals(c.curve.drop(columns=TIMING_COLUMNS))


def test_state_dict_round_trip_gives_the_same_actions_and_next_update(runs):
    source = runs[0].learner
    buffer = io.BytesIO()
    torch.save(to_plain(source.state_dict()), buffer)  # the checkpoint's safe form, read as checkpoints are
    state = from_plain(torch.load(io.BytesIO(buffer.getvalue()), weights_only=True))
    twin = MADDPGLearner(seed=99, **SMALL)  # other seed: everything must come from the state
    twin.load_state_dict(state)
    env = _game_obs(steps=25, seed=9)
    seats, acting = np.array([[0, 2], [1, 3], [0, 2], [1, 3]]), np.ones((4, 2), dtype=bool)
    for learner in (source, twin):
        learner.train()
    assert (source.act(env.observations, seats, acting, env.streams)
            == twin.act(env.observations, seats, acting, env.streams)).all()  # fmt: skip
    ready = source.replay.data["ready"][: len(source.replay)]
    assert source._update_once(ready) == twin._update_once(ready)
    assert all(torch.equal(x, y) for x, y in zip(_weights(source), _weights(twin), strict=True))
    with pytest.raises(ValueError, match="critic_scope"):
        MADDPGLearner(critic_scope="team").load_state_dict(state)


def test_greedy_evaluation_draws_nothing_from_the_training_generators(runs):
    learner = runs[0].learner
    gens = (learner.act_gen, learner.update_gen)
    states = [generator_state(g) for g in gens]
    rng_state = generator_state(learner.sample_rng)
    evaluate_agent(learner.greedy_agent(), make("random"), games=4, eval_seed=1, batch=4)
    assert all(torch.equal(s, generator_state(g)) for s, g in zip(states, gens, strict=True))
    assert generator_state(learner.sample_rng) == rng_state
