"""The PPO learner: GAE, the round's rollout and the dead-agent rule, one update, determinism, resume, checkpoints.

Runs are real training runs through the harness on the escape task against the static team (games of about
ten steps), so each takes about a second.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from baselines.ppo import PPOLearner, acting_numerators, flat_rows, gae
from magnet.agents import describe, make, register
from magnet.agents.encodings import encode_flat
from magnet.harness.checkpoint import list_checkpoints, load_checkpoint
from magnet.harness.learners import load_learner
from magnet.harness.training import TIMING_COLUMNS, TrainSettings, train
from magnet.pommerman import BatchedPommerman

RUN = dict(episodes=32, batch_games=8, eval_every=16, eval_games=8, opponent="static", task="escape", seed=3)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same 32-episode run twice straight through, and once stopped at its checkpoint at 16 and resumed."""
    torch.set_num_threads(1)
    a, b = train(TrainSettings("ppo", **RUN)), train(TrainSettings("ppo", **RUN))
    path = tmp_path_factory.mktemp("ppo") / "run"
    train(TrainSettings("ppo", **RUN), out=path, stop_after=16)
    c = train(TrainSettings("ppo", **RUN), out=path, resume=True)
    return a, b, c, path


def weights(learner: PPOLearner) -> list[torch.Tensor]:
    return [p.detach().clone() for net in (learner.policy, learner.critic) for p in net.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_registry_profiles_and_config():
    learner = make("ppo", profile="cpu", seed=0, device="cpu", clip_coef=0.1)
    assert isinstance(learner, PPOLearner) and learner.config.clip_coef == 0.1
    assert "not one of the paper's agents" in describe("ppo")
    c = PPOLearner().config
    assert (c.learning_rate, c.gamma, c.gae_lambda, c.clip_coef, c.ent_coef, c.vf_coef, c.max_grad_norm) == (
        3e-4, 0.99, 0.95, 0.2, 0.01, 0.5, 0.5)  # fmt: skip
    assert (c.epochs, c.minibatches) == (4, 4)
    with pytest.raises(ValueError, match="unknown profile"):
        PPOLearner(profile="paper")
    with pytest.raises(ValueError, match="unknown config key"):
        PPOLearner(clip=0.1)


def test_gae_matches_the_direct_sum_with_a_terminal_in_the_middle():
    """Column 0: a trajectory ends (done) at t = 2 and another runs t = 3..5; column 1 ends at t = 3 and the
    column's later entries (large values, as garbage would be) must not reach it."""
    gamma, lam = 0.9, 0.8
    reward = np.array([[0, 0], [0, 0], [1, 0], [0, -1], [0, 5], [-1, 5]], np.float32)
    value = np.array([[0.1, 0.3], [0.2, -0.2], [0.5, 0.4], [0.3, 0.6], [-0.4, 9], [0.7, 9]], np.float32)
    done = np.zeros((6, 2), bool)
    done[[2, 5], 0] = True
    done[3, 1] = True
    adv, ret = gae(reward, value, done, gamma, lam)
    for col, segments in ((0, [(0, 2), (3, 5)]), (1, [(0, 3)])):
        for start, end in segments:  # inclusive; end is the done step
            for t in range(start, end + 1):
                # A_t = sum_l (gamma lam)^l delta_{t+l}, delta_k = r_k + gamma V_{k+1} - V_k (no V after the end)
                direct = 0.0
                for k in range(t, end + 1):
                    next_v = 0.0 if k == end else float(value[k + 1, col])
                    delta = float(reward[k, col]) + gamma * next_v - float(value[k, col])
                    direct += (gamma * lam) ** (k - t) * delta
                assert adv[t, col] == pytest.approx(direct, abs=1e-6)
                assert ret[t, col] == pytest.approx(direct + float(value[t, col]), abs=1e-6)
    # lambda = 1: the return is the discounted Monte-Carlo return to the end of the trajectory
    _, mc = gae(reward, value, done, gamma, 1.0)
    assert mc[0, 0] == pytest.approx(gamma**2 * 1) and mc[3, 0] == pytest.approx(gamma**2 * -1)
    assert mc[0, 1] == pytest.approx(gamma**3 * -1)


class StepRecordingPPO(PPOLearner):
    """PPO that keeps a copy of every TrainStep's completions (what the harness delivered)."""

    def observe(self, step) -> None:
        self.seen = [*getattr(self, "seen", []), (step.complete.copy(), step.reward.copy(), step.terminal.copy())]
        super().observe(step)


register("test-ppo-steps", StepRecordingPPO)


def test_rollout_holds_every_seat_trajectory_with_the_rewards_the_harness_delivered():
    """Standard games against the random team (short, with early deaths), no update: the round's rollout stays."""
    result = train(TrainSettings("test-ppo-steps", episodes=8, batch_games=8, eval_every=8, eval_games=1,
                                 opponent="random", seed=1, learn=False))  # fmt: skip
    learner = result.learner
    assert same(weights(learner), weights(PPOLearner(seed=1)))  # learn=False: no gradient step
    r = learner.rollout
    T = r.steps
    valid, done, reward = r.valid[:T], r.done[:T], r.reward[:T]
    complete = np.stack([c for c, _, _ in learner.seen])  # [steps, B, 2]
    assert valid.sum() == complete.sum() == len(np.concatenate(r.obs))  # every transition completed once
    delivered = np.stack([rw for _, rw, _ in learner.seen])
    early = 0
    for g in range(8):
        for j in range(2):
            n = int(valid[:, g, j].sum())
            assert n > 0 and valid[:n, g, j].all()  # a prefix of the round's steps
            assert done[:, g, j].tolist() == [t == n - 1 for t in range(T)]  # terminal exactly at its last step
            assert reward[: n - 1, g, j].tolist() == [0.0] * (n - 1)
            finished = np.flatnonzero(complete[:, g, j])[-1]  # where the harness completed its last transition
            assert reward[n - 1, g, j] == delivered[finished, g, j] != 0
            early += finished > n - 1  # died before its game ended: completed at the end, discounted
            if finished > n - 1:
                assert abs(reward[n - 1, g, j]) == pytest.approx(learner.config.gamma ** (finished - (n - 1)))
    assert early > 0
    learner.start_round(8, 8)  # a new round drops the unused rollout
    assert learner.rollout is None


def test_one_update_moves_the_policy_toward_positive_advantages():
    learner = PPOLearner(seed=2)
    env = BatchedPommerman(16, seed=4)
    env.reset()
    seats = np.tile([0, 2], (16, 1))
    actions = learner.act(env.observations, seats, np.ones((16, 2), bool), env.streams)
    batch = learner.rollout
    obs = np.concatenate(batch.obs)
    logp = batch.logp[0].reshape(-1)
    adv = np.where(actions.reshape(-1) % 2 == 0, 1.0, -1.0).astype(np.float32)
    before = weights(learner)
    stats = learner.learn({"obs": obs, "action": actions.reshape(-1), "logp": logp, "value": np.zeros(32, np.float32),
                           "advantage": adv, "return": adv})  # fmt: skip
    assert not same(before, weights(learner)) and stats["gradient_steps"] == 16
    with torch.no_grad():
        new = torch.log_softmax(learner.policy(flat_rows(obs)), -1).gather(1, torch.from_numpy(
            actions.reshape(-1, 1)))[:, 0].numpy()  # fmt: skip
    assert (new[adv > 0] > logp[adv > 0]).all() and (new[adv < 0] < logp[adv < 0]).all()
    with pytest.raises(RuntimeError, match="between rounds"):
        learner.state_dict()  # the rollout's games have not ended


def test_same_seed_same_run(runs):
    a, b, _, _ = runs
    assert a.learner.updates == 4 and a.learner.gradient_steps == 64
    assert same(weights(a.learner), weights(b.learner))
    assert a.learner.history == b.learner.history
    assert a.curve.drop(columns=TIMING_COLUMNS).equals(b.curve.drop(columns=TIMING_COLUMNS))
    other = train(TrainSettings("ppo", **{**RUN, "seed": 4, "episodes": 8, "eval_every": 8}))
    assert not same(weights(other.learner)[:1], weights(a.learner)[:1])


def test_resumed_run_equals_the_uninterrupted_run(runs):
    a, _, c, _ = runs
    assert same(weights(a.learner), weights(c.learner))
    assert a.learner.history == c.learner.history and len(c.learner.history) == 4
    assert a.curve.drop(columns=TIMING_COLUMNS).equals(c.curve.drop(columns=TIMING_COLUMNS))
    assert a.episodes.equals(c.episodes)


def test_checkpoint_loads_with_the_safe_loader(runs):
    a, _, _, path = runs
    newest = list_checkpoints(path / "checkpoints")[-1]
    raw = torch.load(newest, map_location="cpu", weights_only=True)  # refuses anything but tensors and plain data
    assert raw["episodes_done"] == 32
    assert load_checkpoint(newest)["learner"]["counters"]["updates"] == 4
    learner, _ = load_learner(newest)
    assert isinstance(learner, PPOLearner) and same(weights(learner), weights(a.learner))
    env = BatchedPommerman(4, seed=6)
    env.reset()
    seats, acting = np.array([[0, 2], [1, 3], [0, 2], [1, 3]]), np.ones((4, 2), bool)
    np.testing.assert_array_equal(
        learner.greedy_agent().act(env.observations, seats, acting, env.streams),
        a.learner.greedy_agent().act(env.observations, seats, acting, env.streams),
    )


def test_the_rollout_keeps_numerators_that_give_exactly_the_encoding():
    env = BatchedPommerman(8, seed=6)
    env.reset()
    for _ in range(30):
        env.step(np.random.default_rng(0).integers(0, 6, (8, 4)))
    seats = np.tile([[0, 2], [1, 3]], (4, 1))
    acting = np.random.default_rng(1).random((8, 2)) < 0.6
    rows = acting_numerators(env.observations, seats, acting)
    assert rows.dtype == np.int8 and len(rows) == acting.sum()
    assert torch.equal(flat_rows(rows), torch.from_numpy(encode_flat(env.observations, seats)[acting]))
    assert torch.equal(flat_rows(flat_rows(rows)), flat_rows(rows))  # E_flat rows pass as they are
