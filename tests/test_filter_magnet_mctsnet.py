"""MAGnet and MCTSNet with the action filter on (`action_filter`, a departure from the paper, off by default).

On a hand-built position where Stop, Left (into a bomb) and Bomb are certain death for both learners, with the
networks biased towards Stop: no removed action is ever taken, greedy or exploring, and the search never expands
one; the stored masks are the filter's answer; the updates use them; short real runs train with the filter;
checkpoints keep the masks; and with the filter off everything is as with the default config.
"""

from __future__ import annotations

import io
from dataclasses import asdict
from itertools import pairwise

import numpy as np
import pytest
import torch
from conftest import learner_step
from torch import nn

from baselines.mctsnet import PROFILES as MCTSNET_PROFILES
from baselines.mctsnet import DecisionStore, MCTSNetLearner, replay_trees, search_draws
from magnet.agents import make
from magnet.agents.action_filter import safe_actions
from magnet.harness.checkpoint import from_plain, to_plain
from magnet.harness.training import TrainSettings, train
from magnet.model.config import PROFILES as MAGNET_PROFILES
from magnet.model.config import SWITCHES, VARIANTS
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import AGENT0, BOMB, DOWN, RIGHT, STOP, UP

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ON = {"action_filter": True}
SAFE = np.isin(np.arange(6), [UP, DOWN, RIGHT])  # both learners' safe actions on the trap
REMOVED = ~SAFE
MAGNET_TINY = {"graph_batch": 4, "batch_size": 4, "warmup_steps": 8, "stage1_episodes": 0, "graph_update_every": 8,
               "ddpg_update_every": 8}  # fmt: skip
NO_UPDATES = {"graph_update_every": 10**6, "warmup_steps": 10**6}
MCTSNET_SMALL = dict(
    embed_channels=8, embed_blocks=1, sim_channels=8, sim_blocks=1, memory=16, readout_hidden=16,
    backup_hidden=16, fc_blocks=1,
)  # fmt: skip


def trap_state() -> dict:
    """Agents 0 and 2 each just right of a bomb (life 1, strength 2) that explodes this step: staying, moving
    left into the bomb or laying a bomb is certain death, Up, Down and Right escape; agents 1 and 3 far away."""
    board = [[0] * 11 for _ in range(11)]
    agents = {0: (5, 6), 1: (9, 9), 2: (2, 3), 3: (9, 1)}
    bombs = [(5, 5, 0), (2, 2, 2)]  # (row, col, bomber)
    for i, (r, c) in agents.items():
        board[r][c] = AGENT0 + i
    for r, c, _ in bombs:
        board[r][c] = BOMB
    return {
        "step_count": 50,
        "board": board,
        "agents": [
            {
                "agent_id": i,
                "position": list(agents[i]),
                "is_alive": True,
                "ammo": 1,
                "blast_strength": 2,
                "can_kick": False,
            }
            for i in range(4)
        ],
        "bombs": [
            {"position": [r, c], "bomber_id": b, "life": 1, "blast_strength": 2, "moving_direction": None}
            for r, c, b in bombs
        ],
        "flames": [],
        "items": [],
    }


def trap(games: int) -> BatchedPommerman:
    env = BatchedPommerman(games, auto_reset=False, seeds=list(range(games)))
    for g in range(games):
        env.set_state(g, trap_state())
    return env


def team(games: int) -> np.ndarray:
    return np.tile(np.array([[0, 2]]), (games, 1))


def test_the_trap_removes_stop_left_and_bomb():
    env = trap(2)
    assert (safe_actions(env.observations, team(2)) == SAFE).all()


def bias_to_stop(module: nn.Module) -> None:
    """+10 on the Stop logit of the module's output layer (its last Linear): unmasked, Stop wins."""
    with torch.no_grad():
        [m for m in module.modules() if isinstance(m, nn.Linear)][-1].bias[STOP] += 10.0


def draws(agent, env: BatchedPommerman, calls: int) -> np.ndarray:
    """int[calls, B, 2]: the actions of `calls` acts on the env's current position, both learners acting."""
    B = env.num_games
    acting = np.ones((B, 2), np.bool_)
    return np.stack([agent.act(env.observations, team(B), acting, env.streams) for _ in range(calls)])


def roundtrip(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(to_plain(state), buffer)  # the checkpoint's safe form, read as checkpoints are
    buffer.seek(0)
    return from_plain(torch.load(buffer, weights_only=True))


def params(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.named_parameters()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# -- the switch ------------------------------------------------------------------------------------------------


def test_filter_is_off_in_every_profile_must_be_a_boolean_and_is_described():
    assert not any(p.action_filter for p in (*MAGNET_PROFILES.values(), *MCTSNET_PROFILES.values()))
    for name in VARIANTS:
        with pytest.raises(ValueError, match="action_filter must be true or false"):
            make(name, action_filter="false")
    with pytest.raises(ValueError, match="action_filter must be true or false"):
        MCTSNetLearner(action_filter=1)
    off, on = (make("magnet-gs", replay_capacity=64, graph_window=64, action_filter=f) for f in (False, True))
    assert "action filter" not in off.description and on.description.endswith("; with the action filter")
    assert "action filter" not in off.greedy_agent().description
    assert on.greedy_agent().description.endswith("; with the action filter")
    assert "safe" not in off.store.fields and on.store.fields["safe"][0] == (2, 6)
    off, on = MCTSNetLearner(**MCTSNET_SMALL), MCTSNetLearner(**MCTSNET_SMALL, **ON)
    assert "action filter" not in off.description + off.greedy_agent().description
    assert on.description.endswith("; with the action filter")
    assert on.greedy_agent().description.endswith("; with the action filter")
    assert "safe" not in off.store.fields and on.store.fields["safe"][0] == (5, 6)


# -- MAGnet ----------------------------------------------------------------------------------------------------


def magnet_on_trap(name: str, filtered: bool, games: int = 16, **config):
    """A stage-2 MAGnet biased to Stop, at the start of a round of `games` trap positions."""
    learner = make(name, seed=0, stage1_episodes=0, graph_update_every=10**6, action_filter=filtered, **config)
    bias_to_stop(learner.actor)
    env = trap(games)
    learner.start_round(0, games)
    return learner, env


@pytest.mark.parametrize("name", ["magnet", "magnet-sa-gs-mg"])
def test_magnet_never_takes_a_removed_action_exploring_or_greedy(name):
    warm, env = magnet_on_trap(name, True, warmup_steps=10**6)  # warm-up: uniformly random actions
    actions = draws(warm, env, 8)
    assert not REMOVED[actions].any() and set(np.unique(actions)) == {UP, DOWN, RIGHT}  # among the safe ones
    gumbel, env = magnet_on_trap(name, True, warmup_steps=0, eps_start=0.0, eps_end=0.0)  # Gumbel-softmax only
    assert not REMOVED[draws(gumbel, env, 8)].any()
    d, pos = gumbel.store.data, gumbel._pos(gumbel.cur[: env.num_games])
    np.testing.assert_array_equal(d["safe"][pos], safe_actions(env.observations, team(env.num_games)))
    assert not d["y"][pos][..., REMOVED].any()  # the stored relaxed actions put no mass on a removed action
    gumbel.eval()
    assert not REMOVED[draws(gumbel, env, 1)].any()
    assert not REMOVED[draws(gumbel.greedy_agent(), env, 1)].any()
    plain, env = magnet_on_trap(name, False, warmup_steps=0, eps_start=0.0, eps_end=0.0)  # the same check catches
    assert (draws(plain, env, 2) == STOP).mean() > 0.9 and (draws(plain.greedy_agent(), env, 1) == STOP).all()


def drive(learner, steps: int, B: int = 2, seed: int = 0, check: bool = True) -> list[dict]:
    """Real games against random opponents, played as the training harness plays them (act, step, observe,
    update); with `check`, at every act the masks the learner stored for the step are the filter's answer for
    the observation it acted on. The stats of each update."""
    env = BatchedPommerman(B, auto_reset=False, seeds=[seed * 1000 + i for i in range(B)])
    env.reset()
    episode, seats = np.arange(B), team(B)
    rng = np.random.default_rng(seed)
    learner.start_round(0, B)
    pending, stats = np.zeros((B, 2), bool), []
    for _ in range(steps):
        if env.finished.all():
            break
        obs, running = env.observations, ~env.finished
        acted = np.take_along_axis(running[:, None] & (obs.alive == 1), seats, axis=1)
        actions = rng.integers(0, 6, size=(B, 4))
        np.put_along_axis(actions, seats, learner.act(obs, seats, acted, env.streams), axis=1)
        if check:
            idx = np.flatnonzero(acted.any(1))
            stored = learner.store.data["safe"][learner._pos(learner.cur[idx])]
            np.testing.assert_array_equal(stored, safe_actions(obs, seats)[idx])
        step, pending = learner_step(env, env.step(actions), seats, running, acted, actions, pending, episode)
        learner.observe(step)
        stats.append(learner.update())
    return stats


def test_magnet_stores_the_masks_of_real_games_and_acts_within_them():
    learner = make("magnet", seed=0, **{**MAGNET_TINY, **ON})
    stats = drive(learner, 60, seed=3)  # the masks checked at every act
    assert any("critic_loss" in s for s in stats) and all(np.isfinite(v) for s in stats for v in s.values())
    d, n = learner.store.data, len(learner.store)
    acted, action = d["acted"][:n], d["y"][:n].astype(np.float32).argmax(-1)
    assert acted.any() and np.take_along_axis(d["safe"][:n], action[..., None], -1)[..., 0][acted].all()
    assert (~d["safe"][:n][acted]).any()  # the games did reach positions with actions of certain death


def test_magnet_update_masks_the_actor_and_the_target_actor():
    """Two identical learners whose target actors differ: with every stored mask leaving Right alone, the target
    actor's next action is Right whatever its weights (same update, same numbers) and no gradient reaches the
    actor through a one-action relaxed sample (its weights stay); with nothing removed, both differences show."""
    config = {**MAGNET_TINY, **NO_UPDATES, **ON, "logit_penalty": 0.0}
    a, b = make("magnet", seed=0, **config), make("magnet", seed=0, **config)
    for learner in (a, b):
        drive(learner, 40, seed=3, check=False)
    with torch.no_grad():
        for p in b.target_actor.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
    candidates = a._transition_candidates()
    assert len(candidates) and np.array_equal(candidates, b._transition_candidates())
    for learner in (a, b):
        learner.store.data["safe"][:] = np.eye(6, dtype=np.bool_)[RIGHT]
    actor = params(a.actor)
    assert a._ddpg_update(candidates) == b._ddpg_update(candidates)
    assert same(params(a.actor), actor) and same(params(a.critic), params(b.critic))
    for learner in (a, b):
        learner.store.data["safe"][:] = True
    ra, rb = a._ddpg_update(candidates), b._ddpg_update(candidates)
    assert ra["target"] != rb["target"] and not same(params(a.actor), actor)


def test_magnet_trains_with_the_filter_through_the_harness_and_checkpoints_the_masks():
    small = {"graph_batch": 4, "batch_size": 4, "warmup_steps": 2, "graph_update_every": 16, "ddpg_update_every": 4,
             "eps_start": 0.3, "probe_games": 0, **ON}  # fmt: skip
    settings = TrainSettings("magnet-gs-mg", episodes=2, graph_episodes=1, batch_games=2, eval_games=1,
                             eval_every=2, opponent="random", overrides=small)  # fmt: skip
    learner = train(settings).learner
    assert learner.config.action_filter and learner.description.endswith("; with the action filter")
    assert learner.counters["ddpg_updates"] > 0 and learner.counters["graph_updates"] > 0
    ddpg = learner.curves()["ddpg"]
    assert ddpg and all(np.isfinite(v) for p in ddpg for k, v in p.items() if isinstance(v, float))
    assert all(torch.isfinite(p).all() for p in learner.nets.parameters())
    d, n = learner.store.data, len(learner.store)
    acted, action = d["acted"][:n], d["y"][:n].astype(np.float32).argmax(-1)
    assert acted.any() and np.take_along_axis(d["safe"][:n], action[..., None], -1)[..., 0][acted].all()
    state = roundtrip(learner.state_dict())
    run_config = {k: v for k, v in asdict(learner.config).items() if k not in (*SWITCHES, "profile")}
    clone = make("magnet-gs-mg", seed=7, **run_config)  # the run's config, as the harness resumes it
    clone.load_state_dict(state)
    np.testing.assert_array_equal(clone.store.data["safe"][:n], d["safe"][:n])
    with pytest.raises(ValueError, match="differs in action_filter"):
        make("magnet-gs-mg", seed=7, **{**run_config, "action_filter": False}).load_state_dict(state)


def test_magnet_filter_off_is_the_default_and_loads_checkpoints_from_before_the_switch():
    default, off = make("magnet", seed=3, **MAGNET_TINY), make("magnet", seed=3, action_filter=False, **MAGNET_TINY)
    s1, s2 = drive(default, 12, check=False), drive(off, 12, check=False)
    assert s1 == s2 and any(s for s in s1) and same(params(default.nets), params(off.nets))
    state = default.state_dict()
    assert "safe" not in state["store"]["data"]
    del state["config"]["action_filter"]  # as a checkpoint saved before the switch existed
    clone = make("magnet", seed=5, **MAGNET_TINY)
    clone.load_state_dict(roundtrip(state))
    assert same(params(clone.nets), params(default.nets)) and len(clone.store) == len(default.store)
    with pytest.raises(ValueError, match="differs in action_filter"):
        make("magnet", seed=5, **MAGNET_TINY, **ON).load_state_dict(roundtrip(state))


# -- MCTSNet ---------------------------------------------------------------------------------------------------

M = 3  # simulations per decision: a tiny search budget


def mctsnet_on_trap(filtered: bool, games: int = 4):
    """An MCTSNet whose readout and simulation policy are biased to Stop, bound to `games` trap positions."""
    learner = MCTSNetLearner(seed=0, simulations=M, action_filter=filtered, **MCTSNET_SMALL)
    bias_to_stop(learner.net.policy_head)
    bias_to_stop(learner.net.sim_head)
    env = trap(games)
    learner.bind_env(env)
    return learner, env


def check_trees(learner: MCTSNetLearner, tree: dict, seats: np.ndarray) -> int:
    """The stored trees of the last search (searchers on `seats`, in search order): every node's mask is the
    filter's answer on that node's state in the search's engine, and every edge is an action its parent's mask
    keeps. The number of removed actions in the trees' nodes below the root."""
    te, K = learner.acting.search.env, M + 1
    both = safe_actions(te.observations, np.tile(np.array([[0, 2]]), (te.num_games, 1)))
    for t, s in enumerate(seats):
        n = tree["n_nodes"][t]
        np.testing.assert_array_equal(tree["safe"][t, :n], both[t * K : t * K + n, s // 2])
        assert tree["safe"][t, n:].all()
        for m in range(M):
            path = tree["paths"][t, m, : tree["path_len"][t, m]]
            assert all(tree["safe"][t, p, tree["action"][t, c]] for p, c in pairwise(path))
    return int((~tree["safe"][:, 1:]).sum())


def test_mctsnet_never_takes_or_searches_a_removed_action_exploring_or_greedy():
    learner, env = mctsnet_on_trap(True)
    B = env.num_games
    obs, seats, acting = env.observations, team(B), np.ones((B, 2), np.bool_)
    g, j = np.nonzero(acting)
    removed_below_root = 0
    for r in range(4):  # training: every round's episodes draw afresh
        learner.start_round(r * B, B)
        actions = learner.act(obs, seats, acting, env.streams)
        assert not REMOVED[actions].any()
        tree = learner.store.get(learner.pending[g, j])
        np.testing.assert_array_equal(tree["safe"][:, 0], safe_actions(obs, seats)[acting])  # the roots' masks
        removed_below_root += check_trees(learner, tree, seats[g, j])
    assert removed_below_root > 0  # the simulated states after the blast remove moves into its flames
    learner.eval()
    assert not REMOVED[learner.act(obs, seats, acting, env.streams)].any()
    player = learner.greedy_agent()
    player.bind_env(env)
    assert not REMOVED[draws(player, env, 2)].any()
    plain, env = mctsnet_on_trap(False)  # the same check catches the unfiltered search
    plain.start_round(0, B)
    assert (plain.act(env.observations, seats, acting, env.streams) == STOP).mean() > 0.5
    player = plain.greedy_agent()
    player.bind_env(env)
    assert (draws(player, env, 1) == STOP).all()


def test_mctsnet_update_replays_the_masked_search():
    """Training replays a stored tree with its masks: the acting readout again (removed actions at probability
    0, with their masks' lowest finite logit), finite losses and gradients."""
    learner, env = mctsnet_on_trap(True)
    obs, seats, acting = env.observations, team(env.num_games), np.ones((env.num_games, 2), np.bool_)
    g, j = np.nonzero(acting)
    s, safe = seats[g, j], safe_actions(obs, seats)[acting]
    keys = np.column_stack([np.ones(len(g), np.int64), g, np.zeros(len(g), np.int64), s])
    uniforms, stream_seeds, _ = search_draws(0, keys, M)
    res = learner.acting.search.run(env, g, s, np.full(len(g), -1), (uniforms, stream_seeds), safe)
    assert (torch.softmax(res.logits, 1)[torch.from_numpy(~safe)] == 0).all()
    with torch.no_grad():
        logits, value, sim_logp = replay_trees(learner.net, res.tree, torch.device("cpu"))
    torch.testing.assert_close(logits[:, -1], res.logits, rtol=1e-4, atol=1e-5)
    assert (torch.softmax(logits, 2)[torch.from_numpy(~safe)[:, None].expand(-1, M + 1, -1)] == 0).all()
    assert torch.isfinite(sim_logp).all() and (sim_logp < 0).all()
    learner.net.train()
    loss, stats = learner.losses(res.tree, np.full(len(g), UP), np.linspace(-1, 1, len(g)))
    loss.backward()
    learner.net.eval()
    assert np.isfinite(list(stats.values())).all() and np.isfinite(float(loss.detach()))
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in learner.net.parameters())


def test_mctsnet_trains_with_the_filter_through_the_harness():
    overrides = dict(MCTSNET_SMALL, simulations=2, episodes_per_update=2, **ON)
    result = train(TrainSettings("mctsnet", episodes=2, batch_games=2, opponent="random", overrides=overrides,
                                 eval_games=1, eval_batch=1))  # fmt: skip
    learner = result.learner
    assert learner.updates == 1 and learner.description.endswith("; with the action filter")
    assert all(np.isfinite(v) for v in learner.log[0].values()) and learner.log[0]["decisions"] > 4
    assert all(torch.isfinite(p).all() for p in learner.net.parameters())


def test_mctsnet_checkpoints_keep_the_masks_and_load_from_before_the_switch():
    learner, env = mctsnet_on_trap(True)
    acting = np.ones((env.num_games, 2), np.bool_)
    learner.start_round(0, env.num_games)
    learner.act(env.observations, team(env.num_games), acting, env.streams)
    clone = MCTSNetLearner(seed=1, simulations=M, **MCTSNET_SMALL, **ON)
    clone.load_state_dict(learner.state_dict())
    np.testing.assert_array_equal(clone.store.state_dict()["safe"], learner.store.state_dict()["safe"])
    plain, env = mctsnet_on_trap(False)
    plain.start_round(0, env.num_games)
    plain.act(env.observations, team(env.num_games), acting, env.streams)
    state = plain.state_dict()
    del state["config"]["action_filter"]  # as a checkpoint saved before the switch existed
    assert "safe" not in state["store"]
    clone = MCTSNetLearner(seed=1, simulations=M, **MCTSNET_SMALL)
    clone.load_state_dict(state)
    assert clone.store.size == plain.store.size == 8
    with pytest.raises(ValueError, match="differs in action_filter"):
        MCTSNetLearner(seed=1, simulations=M, **MCTSNET_SMALL, **ON).load_state_dict(state)
    with pytest.raises(ValueError, match=r"lacks \['safe'\]"):
        DecisionStore(M, action_filter=True).load_state_dict(state["store"])


def test_mctsnet_filter_off_is_the_default():
    """Two learners, one with the default config and one with the filter off: the same searches, actions, trees
    and update on a real game."""
    default = MCTSNetLearner(seed=2, simulations=2, **MCTSNET_SMALL)
    off = MCTSNetLearner(seed=2, simulations=2, action_filter=False, **MCTSNET_SMALL)
    env = BatchedPommerman(2, auto_reset=False, seeds=[5, 6])
    env.reset()
    seats, acting = team(2), np.ones((2, 2), np.bool_)
    for learner in (default, off):
        learner.bind_env(env)
        learner.start_round(0, 2)
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = default.act(env.observations, seats, acting, env.streams)
        np.testing.assert_array_equal(a, off.act(env.observations, seats, acting, env.streams))
        actions = rng.integers(0, 5, size=(2, 4))
        np.put_along_axis(actions, seats, a, axis=1)
        env.step(actions)
    batch = default.store.get(np.arange(default.store.size))
    assert batch.keys() == off.store.get(np.arange(off.store.size)).keys() and "safe" not in batch
    G = np.linspace(-1, 1, len(batch["executed"]))
    assert default.learn(batch, G) == off.learn(off.store.get(np.arange(off.store.size)), G)
    assert same(params(default.net), params(off.net))
