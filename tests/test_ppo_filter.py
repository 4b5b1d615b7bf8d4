"""PPO with the action filter on: training and the greedy player never take an action the filter removes, the
update sees the same masked distribution, the numbers stay finite, and a resumed run is the uninterrupted one.

Real runs through the harness on the escape task against the static team, where Stop and Bomb (and moves into
walls) at the first step are certain death, so an unfiltered policy takes such actions at once.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from baselines.ppo import PPOGreedy, PPOLearner, flat_rows, masked
from magnet.agents import Agent, make, register
from magnet.agents.action_filter import mask_logits, safe_actions
from magnet.harness.training import TIMING_COLUMNS, TrainSettings, evaluate_agent, train
from magnet.pommerman import BatchedPommerman

RUN = dict(episodes=16, batch_games=8, eval_every=8, eval_games=8, opponent="static", task="escape", seed=5)
ON = {"action_filter": True}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def unsafe_taken(obs, seats: np.ndarray, acting: np.ndarray, actions: np.ndarray) -> tuple[int, int]:
    """(acting seats whose action the filter removes, acting seats for which the filter removes something)."""
    safe = safe_actions(obs, seats)
    kept = np.take_along_axis(safe, np.asarray(actions, np.int64)[..., None], axis=2)[..., 0]
    return int((acting & ~kept).sum()), int((acting & ~safe.all(-1)).sum())


class CheckedPPO(PPOLearner):
    """PPO that counts, in training, the actions it takes that the filter removes, and keeps each batch it learns
    from with the log-probabilities the policy gives it just before the update, unmasked and masked."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.unsafe = self.filtered = 0
        self.batches: list[tuple[dict, np.ndarray, np.ndarray]] = []

    def act(self, obs, seats, acting, streams):
        actions = super().act(obs, seats, acting, streams)
        if self.training:
            unsafe, filtered = unsafe_taken(obs, seats, np.asarray(acting, bool), actions)
            self.unsafe, self.filtered = self.unsafe + unsafe, self.filtered + filtered
        return actions

    def learn(self, batch):
        with torch.no_grad():
            logits = self.policy(flat_rows(batch["obs"]))
            action = torch.from_numpy(batch["action"])[:, None]
            plain = torch.log_softmax(logits, -1).gather(1, action)[:, 0].numpy()
            safe = torch.from_numpy(batch["safe"]) if "safe" in batch else None
            under_mask = torch.log_softmax(masked(logits, safe), -1).gather(1, action)[:, 0].numpy()
        self.batches.append(({k: v.copy() for k, v in batch.items()}, plain, under_mask))
        return super().learn(batch)


register("test-ppo-filter-checked", CheckedPPO)


@pytest.fixture(scope="module")
def filtered_runs(tmp_path_factory):
    """The filtered run twice (checked, and stopped at 8 then resumed), and the same run unfiltered (checked)."""
    torch.set_num_threads(1)
    on = train(TrainSettings("test-ppo-filter-checked", overrides=ON, **RUN))
    off = train(TrainSettings("test-ppo-filter-checked", **RUN))
    path = tmp_path_factory.mktemp("ppo-filter") / "run"
    full = train(TrainSettings("ppo", overrides=ON, **RUN))
    train(TrainSettings("ppo", overrides=ON, **RUN), out=path, stop_after=8)
    resumed = train(TrainSettings("ppo", overrides=ON, **RUN), out=path, resume=True)
    return on, off, full, resumed, path


def test_training_never_takes_a_removed_action(filtered_runs):
    on, off, _, _, _ = filtered_runs
    assert on.learner.updates == off.learner.updates == 2
    assert on.learner.filtered > 0 and on.learner.unsafe == 0
    assert off.learner.filtered > 0 and off.learner.unsafe > 0  # the same check catches the unfiltered policy


def test_the_update_sees_the_masked_distribution_the_actions_were_drawn_from(filtered_runs):
    on, off, _, _, _ = filtered_runs
    for batch, plain, under_mask in on.learner.batches:
        safe, action = batch["safe"], batch["action"]
        assert safe.shape == (len(action), 6) and safe[np.arange(len(action)), action].all()
        np.testing.assert_allclose(batch["logp"], under_mask, atol=1e-5)  # stored: the masked distribution's
        removed = ~safe.all(-1)
        assert removed.any() and (under_mask[removed] > plain[removed] + 1e-3).all()  # renormalised over fewer
        assert np.isfinite(batch["logp"]).all() and (batch["logp"] <= 0).all()
    for batch, _, _ in off.learner.batches:
        assert "safe" not in batch
    for row in on.learner.history:
        assert all(np.isfinite(row[k]) for k in ("policy_loss", "value_loss", "entropy", "approx_kl"))
    assert all(torch.isfinite(p).all() for p in on.learner.policy.parameters())


def test_masked_entropy_and_gradients_are_finite_and_right():
    """The finite mask gives the entropy of the distribution renormalised over the safe actions and a finite
    gradient, where a mask at -inf makes both NaN."""
    logits = torch.tensor([[0.5, -1.0, 2.0, 0.0, 0.3, -0.2], [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]], requires_grad=True)
    safe = torch.tensor([[False, True, True, False, True, False], [True] * 6])
    log_probs = torch.log_softmax(masked(logits, safe), -1)
    entropy = -(log_probs.exp() * log_probs).sum(-1)
    kept = torch.log_softmax(logits[0, safe[0]].detach(), -1)
    assert float(entropy[0].detach()) == pytest.approx(float(-(kept.exp() * kept).sum()), abs=1e-6)
    assert float(entropy[1].detach()) == pytest.approx(np.log(6), abs=1e-6)
    assert (log_probs.exp()[0, ~safe[0]] == 0).all()
    entropy.sum().backward()
    assert torch.isfinite(logits.grad).all() and (logits.grad[0, ~safe[0]] == 0).all()
    naive = torch.log_softmax(mask_logits(logits.detach(), safe.numpy()), -1)
    assert torch.isnan(-(naive.exp() * naive).sum(-1)[0])  # why the mask is finite


class Checked(Agent):
    """Any agent, with a count of its actions the filter removes."""

    def __init__(self, agent: Agent) -> None:
        self.agent, self.unsafe, self.filtered = agent, 0, 0

    def act(self, obs, seats, acting, streams):
        actions = np.asarray(self.agent.act(obs, seats, acting, streams), np.int64)
        unsafe, filtered = unsafe_taken(obs, seats, np.asarray(acting, bool), actions)
        self.unsafe, self.filtered = self.unsafe + unsafe, self.filtered + filtered
        return actions


def test_greedy_player_never_plays_a_removed_action():
    """A policy whose argmax is Stop everywhere (certain death at the escape task's first step): the filtered
    greedy player walks out, the unfiltered one stays; evaluation games of the escape task."""
    learner = PPOLearner(seed=1, action_filter=True)
    with torch.no_grad():
        learner.policy[-1].bias[0] += 10.0
    on = Checked(learner.greedy_agent())
    assert isinstance(on.agent, PPOGreedy) and "action filter" in on.agent.description
    off = Checked(PPOGreedy(learner.policy, learner.device))
    s_on = evaluate_agent(on, make("static"), 16, task="escape")
    s_off = evaluate_agent(off, make("static"), 16, task="escape")
    assert on.filtered > 0 and on.unsafe == 0
    assert off.unsafe > 0
    assert s_on["both_alive_rate"] > s_off["both_alive_rate"] == 0
    # in eval mode the learner's own act is the same masked argmax
    env = BatchedPommerman(4, seed=2)
    env.reset()
    seats, acting = np.array([[0, 2], [1, 3], [0, 2], [1, 3]]), np.ones((4, 2), bool)
    learner.eval()
    np.testing.assert_array_equal(learner.act(env.observations, seats, acting, env.streams),
                                  on.agent.act(env.observations, seats, acting, env.streams))  # fmt: skip


def test_filtered_resume_equals_the_uninterrupted_run_and_the_manifest_says_filtered(filtered_runs):
    _, _, full, resumed, path = filtered_runs
    weights = [[p.detach() for net in (r.learner.policy, r.learner.critic) for p in net.parameters()]
               for r in (full, resumed)]  # fmt: skip
    assert all(torch.equal(x, y) for x, y in zip(*weights, strict=True))
    assert full.learner.history == resumed.learner.history and len(full.learner.history) == 2
    assert full.curve.drop(columns=TIMING_COLUMNS).equals(resumed.curve.drop(columns=TIMING_COLUMNS))
    assert full.episodes.equals(resumed.episodes)
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["config"]["action_filter"] is True and manifest["settings"]["overrides"] == ON
    assert resumed.learner.config.action_filter and "action filter" in resumed.learner.description


def test_filter_is_off_by_default_and_must_be_a_boolean():
    assert PPOLearner().config.action_filter is False
    assert "action filter" not in PPOLearner().description
    with pytest.raises(ValueError, match="action_filter must be true or false"):
        PPOLearner(action_filter="false")
    learner = PPOLearner(action_filter=True)
    with pytest.raises(ValueError, match="needs each transition's mask"):
        learner.learn({"obs": np.zeros((1, 372), np.float32), "action": np.zeros(1, np.int64)})
