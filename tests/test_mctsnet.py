"""MCTSNet (docs/PROTOCOL.md#mctsnet): state copies, the search tree against a literal one-node-at-a-time search,
the replay of stored trees, determinism, training through the harness, save and load."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from baselines.heuristic import HeuristicAgent
from baselines.mctsnet import (
    PROFILES,
    MCTSNet,
    MCTSNetLearner,
    Search,
    planes_e4,
    replay_trees,
    search_draws,
    seed_streams,
    simulation_outcomes,
)
from magnet.agents import describe, make
from magnet.agents.encodings import encode_e4
from magnet.agents.random import RandomAgent
from magnet.harness.play import play_games
from magnet.harness.training import TrainSettings, evaluation_games, train
from magnet.pommerman import BatchedPommerman
from magnet.pommerman.constants import A_ALIVE, WOOD

# A small network: the tree, the losses and the bookkeeping do not depend on the layer widths.
SMALL = dict(
    embed_channels=8, embed_blocks=1, sim_channels=8, sim_blocks=1, memory=16, readout_hidden=16,
    backup_hidden=16, fc_blocks=1,
)  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _midgame(num_games: int = 3, steps: int = 12, seed: int = 11) -> BatchedPommerman:
    env = BatchedPommerman(num_games, seed=seed, auto_reset=False)
    env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        env.step(rng.integers(0, 5, size=(num_games, 4)))  # no bombs: everyone survives
    assert not env.finished.any() and (env.agents[:, :, 2] == 1).all()
    env.step(np.full((num_games, 4), 5))  # a bomb under every agent, two steps from exploding at the search
    for _ in range(8):
        env.step(np.zeros((num_games, 4), np.int64))
    return env


# -- state copies ------------------------------------------------------------------


def test_copy_games_copies_everything_a_game_steps_with():
    env = _midgame(4, steps=20, seed=3)
    other = BatchedPommerman(9, seed=5, auto_reset=False)
    other.copy_games(env, [1, 3], [6, 2])
    assert other.get_state(6) == env.get_state(1) and other.get_state(2) == env.get_state(3)
    assert (other.mt[6] == env.mt[1]).all() and other.mt_pos[6] == env.mt_pos[1]
    same = BatchedPommerman(4, seed=0, auto_reset=False)
    same.copy_games(env, np.arange(4), np.arange(4))
    same.copy_games(same, [1], [0])  # within one batch
    rng = np.random.default_rng(0)
    agents = [HeuristicAgent(4), HeuristicAgent(9)]
    for _ in range(60):
        if env.finished[[1, 3]].any():
            break
        a = rng.integers(0, 6, size=(4, 4))
        b = np.zeros((9, 4), np.int64)
        b[6], b[2] = a[1], a[3]
        # heuristic draws come from the copied streams: same draws on both sides
        h_env = agents[0].act(env.observations, np.array([[0]] * 4), np.ones((4, 1), bool), env.streams)
        h_other = agents[1].act(other.observations, np.array([[0]] * 9), np.eye(9, dtype=bool)[[6, 2]].any(0)[:, None],
                                other.streams)  # fmt: skip
        assert h_env[1, 0] == h_other[6, 0] and h_env[3, 0] == h_other[2, 0]
        env.step(a)
        other.step(b)
        for g, d in ((1, 6), (3, 2)):
            assert other.get_state(d) == env.get_state(g)
            assert (other.observations.maps[d] == env.observations.maps[g]).all()
    assert same.get_state(0) == same.get_state(1)
    with pytest.raises(ValueError, match="observability"):
        BatchedPommerman(1, full_observability=True).copy_games(env, [0], [0])
    with pytest.raises(ValueError, match="source games"):
        other.copy_games(env, [0, 1], [0])


# -- the search against a literal reading of docs/PROTOCOL.md#mctsnet-search ----------


def _sample(p, u):
    total = 0.0
    for x in p:
        total += x
    x, acc, last = u * total, 0.0, 0
    for a, q in enumerate(p):
        if q > 0:
            last, acc = a, acc + q
            if x < acc:
                return a
    return last


@torch.no_grad()
def reference_tree(net: MCTSNet, env, game, seat, prev, uniforms, seeds, M):
    """One tree, node by node: each expansion on its own 1-game engine loaded from the parent's state."""
    others = [s for s in range(4) if s != seat]

    def new_node(one, action, reward, terminal, memory):
        planes, one_hot = encode_e4(one.observations, np.array([[seat]]), np.array([[action]]))
        x, a = torch.from_numpy(planes[:, 0]), torch.from_numpy(one_hot[:, 0])
        return {
            "state": one.get_state(0), "stream": (one.mt[0].copy(), int(one.mt_pos[0])), "action": action,
            "reward": reward, "terminal": terminal, "memory": memory, "children": {}, "h": net.embed(x, a)[0],
            "p": torch.softmax(net.sim_logits(x, a), 1)[0].double().numpy(), "planes": planes[0, 0],
        }  # fmt: skip

    root_state = env.get_state(game)
    root_state["items"] = []  # docs/PROTOCOL.md#mctsnet-search: the items hidden under wood are removed
    one = BatchedPommerman(1, auto_reset=False)
    one.set_state(0, root_state)
    empty = (np.zeros((4, 6), np.int64), np.zeros(4, np.int64), np.zeros(4, np.int64))
    nodes = [new_node(one, prev, 0.0, False, empty)]
    paths = []
    for m in range(M):
        node, path = 0, [0]
        for d in range(M + 1):
            if nodes[node]["terminal"]:
                break
            a = _sample(nodes[node]["p"], uniforms[m, d])
            if a in nodes[node]["children"]:
                node = nodes[node]["children"][a]
                path.append(node)
                continue
            parent = nodes[node]
            one = BatchedPommerman(1, auto_reset=False)
            one.set_state(0, parent["state"])
            seed_streams(one.mt, one.mt_pos, np.array([0]), np.array([seeds[m]], np.uint64))
            model = HeuristicAgent(1)
            model.recent[0], model.nrecent[0], model.prev_dir[0] = (x.copy() for x in parent["memory"])
            joint = np.zeros((1, 4), np.int64)
            joint[0, seat] = a
            for s in others:  # the teammate and both opponents: the heuristic, one seat at a time in seat order
                if one.agents[0, s, 2]:
                    joint[0, s] = model.act(one.observations, np.array([[s]]), np.ones((1, 1), bool), one.streams)[0, 0]
            res = one.step(joint)
            terminal = bool(res.done[0]) or not one.agents[0, seat, 2]
            memory = (model.recent[0].copy(), model.nrecent[0].copy(), model.prev_dir[0].copy())
            nodes.append(new_node(one, a, float(res.rewards[0, seat]), terminal, memory))
            parent["children"][a] = len(nodes) - 1
            path.append(len(nodes) - 1)
            break
        paths.append(path)
        for i in range(len(path) - 2, -1, -1):  # back up, leaf to root
            p, c = nodes[path[i]], nodes[path[i + 1]]
            one_hot = torch.nn.functional.one_hot(torch.tensor([c["action"]]), 6).float()
            p["h"] = net.backup(p["h"][None], c["h"][None], torch.tensor([c["reward"]]), one_hot)[0]
    logits, value = net.readout(nodes[0]["h"][None])
    return nodes, paths, logits[0], value[0]


def _search(M=6, seed=4, overrides=SMALL):
    learner = MCTSNetLearner(seed=seed, simulations=M, **overrides)
    env = _midgame()
    games = np.array([0, 0, 2, 1])
    seats = np.array([0, 2, 3, 1])
    prev = np.array([-1, 5, 2, 0])
    keys = np.column_stack([np.ones(4, np.int64), games, np.zeros(4, np.int64), seats])
    uniforms, stream_seeds, _ = search_draws(seed, keys, M)
    search = Search(learner.net, M, torch.device("cpu"))
    res = search.run(env, games, seats, prev, (uniforms, stream_seeds))
    return learner, env, search, res, (games, seats, prev, uniforms, stream_seeds)


def test_search_builds_the_tree_of_the_spec():
    M = 6
    learner, env, search, res, (games, seats, prev, uniforms, stream_seeds) = _search(M)
    tree = res.tree
    assert (tree["n_nodes"] >= 2).all() and (tree["n_nodes"] <= M + 1).all()
    deaths = 0
    for t in range(len(games)):
        nodes, paths, logits, value = reference_tree(
            learner.net, env, games[t], seats[t], prev[t], uniforms[t], stream_seeds[t], M
        )
        n = len(nodes)
        assert tree["n_nodes"][t] == n
        for k, node in enumerate(nodes):  # node states, edges, rewards, terminal flags, stored inputs
            slot = t * (M + 1) + k
            assert search.env.get_state(slot) == node["state"]
            if k:  # the models' streams: seeded from the search's draws, then drawn from as the reference does
                assert (search.env.mt[slot] == node["stream"][0]).all() and search.env.mt_pos[slot] == node["stream"][1]
            assert tree["action"][t, k] == node["action"]
            assert tree["reward"][t, k] == node["reward"]
            assert tree["terminal"][t, k] == node["terminal"]
            for a in range(6):
                assert res.children[t, k, a] == node["children"].get(a, -1)
            stored = planes_e4(tree["maps"][t, k : k + 1], tree["position"][t, k : k + 1])[0]
            np.testing.assert_array_equal(stored, node["planes"])
            torch.testing.assert_close(res.memory[t, k], node["h"], rtol=1e-4, atol=1e-5)
        for m, path in enumerate(paths):  # visited nodes of every simulation, hence its backups
            assert tree["path_len"][t, m] == len(path)
            assert tree["paths"][t, m, : len(path)].tolist() == path
        torch.testing.assert_close(res.logits[t], logits, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(res.value[t], value, rtol=1e-4, atol=1e-5)
        deaths += sum(node["terminal"] for node in nodes)
        assert not nodes[0]["state"]["items"]  # nothing hidden under wood in the search's model
        assert not search.env.items[t * (M + 1) : t * (M + 1) + n].any()
    assert env.items[games].any() and (env.board[games] == WOOD).any()  # the true state has hidden items
    assert deaths > 0  # the bombs laid before the search end some of its branches


def test_replaying_a_stored_tree_reproduces_the_acting_readout_and_trains_end_to_end():
    learner, env, search, res, _ = _search(M=4)
    net = learner.net
    net.eval()
    logits, value, sim_logp = replay_trees(net, res.tree, torch.device("cpu"))
    torch.testing.assert_close(logits[:, -1], res.logits, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(value, res.value, rtol=1e-4, atol=1e-5)
    assert logits.shape == (4, 5, 6) and sim_logp.shape == (4, 4)
    assert (sim_logp < 0).all()  # every simulation made at least one policy decision at the root
    # end to end (docs/PROTOCOL.md#mctsnet-training): the losses reach readout, backups, embedding and simulation policy
    net.train()
    loss, stats = learner.losses(res.tree, np.array([0, 1, 2, 3]), np.array([1.0, -1.0, 0.5, -0.5]))
    loss.backward()
    net.eval()
    for part in (net.policy_head, net.value_head, net.backup_mlp, net.embedding.stem, net.sim_head, net.sim_tower):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
    assert np.isfinite(list(stats.values())).all()


def test_anytime_credit_is_the_discounted_loss_decrease():
    learner, env, search, res, _ = _search(M=3)
    net = learner.net
    executed, G = np.array([1, 2, 3, 4]), np.array([1.0, -1.0, 1.0, -1.0])
    with torch.no_grad():
        logits, value, sim_logp = replay_trees(net, res.tree, torch.device("cpu"))
        logp = torch.log_softmax(logits, 2)
        lpa = logp[torch.arange(4), :, torch.from_numpy(executed)]  # [4, M+1]
        adv = torch.tensor(G, dtype=torch.float32) - value
        loss_m = -(adv[:, None] * lpa)
        r = loss_m[:, :-1] - loss_m[:, 1:]
        R = torch.stack([r[:, 0] + 0.5 * r[:, 1] + 0.25 * r[:, 2], r[:, 1] + 0.5 * r[:, 2], r[:, 2]], 1)
        H = -(logp[:, -1].exp() * logp[:, -1]).sum(1)
        expected = (-(adv * lpa[:, -1]) - 0.01 * H + 0.5 * (value - torch.tensor(G, dtype=torch.float32)) ** 2).sum()
        expected = expected - (R * sim_logp).sum()
        loss, _ = learner.losses(res.tree, executed, G)
    torch.testing.assert_close(loss, expected)


# -- determinism ----------------------------------------------------------------------


def test_search_results_do_not_depend_on_the_batch():
    env = _midgame()
    seats = np.array([[0, 2], [1, 3], [0, 2]])
    full = MCTSNetLearner(seed=7, **SMALL)
    full.bind_env(env)
    full.start_round(10, 3)
    a_full = full.act(env.observations, seats, np.ones((3, 2), bool), env.streams)
    alone = MCTSNetLearner(seed=7, **SMALL)
    alone.bind_env(env)
    alone.start_round(10, 3)
    only = np.zeros((3, 2), bool)
    only[1, 1] = True
    a_alone = alone.act(env.observations, seats, only, env.streams)
    assert a_alone[1, 1] == a_full[1, 1] and (a_alone[~only] == 0).all()
    t_full, t_alone = full.store.get(np.arange(6)), alone.store.get(np.arange(1))
    for key in ("n_nodes", "action", "paths", "reward", "maps"):
        np.testing.assert_array_equal(t_full[key][3], t_alone[key][0])
    again = MCTSNetLearner(seed=7, **SMALL)
    again.bind_env(env)
    again.start_round(10, 3)
    np.testing.assert_array_equal(again.act(env.observations, seats, np.ones((3, 2), bool), env.streams), a_full)
    other_seed = MCTSNetLearner(seed=8, **SMALL)
    other_seed.bind_env(env)
    other_seed.start_round(10, 3)
    other_seed.act(env.observations, seats, np.ones((3, 2), bool), env.streams)
    assert not np.array_equal(other_seed.store.get(np.arange(6))["paths"], t_full["paths"])
    # the greedy player: the same for any batch, never touching the learner
    player = full.greedy_agent()
    player.bind_env(env)
    g_full = player.act(env.observations, seats, np.ones((3, 2), bool), env.streams)
    player2 = full.greedy_agent()
    player2.bind_env(env)
    g_alone = player2.act(env.observations, seats, only, env.streams)
    assert g_alone[1, 1] == g_full[1, 1]
    assert full.store.size == 6
    with pytest.raises(RuntimeError, match="bind_env"):
        MCTSNetLearner(seed=7, **SMALL).act(env.observations, seats, only, env.streams)


# -- training, save and load --------------------------------------------------------


def _params(learner):
    return [p.detach().clone() for p in learner.net.state_dict().values()]


def test_one_update_after_b_complete_episodes_through_the_harness():
    overrides = dict(SMALL, simulations=2, episodes_per_update=3)
    before = _params(MCTSNetLearner(seed=0, **overrides))
    result = train(
        TrainSettings(
            "mctsnet", episodes=3, batch_games=3, opponent="random", overrides=overrides, eval_games=1, eval_batch=1
        )
    )
    learner = result.learner
    assert learner.updates == 1 and learner.store.size == 0 and not learner.completed
    stats = learner.log[0]
    assert stats["episodes"] == 3 and stats["decisions"] > 6
    assert all(np.isfinite(v) for v in stats.values())
    after = _params(learner)
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    assert abs(stats["mean_return"]) <= 1


def test_save_and_load_resume_bit_for_bit_with_unlearned_episodes_stored(tmp_path):
    """Checkpoints at round boundaries hold half a batch of stored, unlearned episodes: resuming must keep them."""
    overrides = dict(SMALL, simulations=2, episodes_per_update=4)
    settings = dict(episodes=4, batch_games=2, eval_every=2, eval_games=1, eval_batch=1, opponent="random",
                    overrides=overrides, seed=3)  # fmt: skip
    whole = train(TrainSettings("mctsnet", **settings), out=tmp_path / "whole")
    part = train(TrainSettings("mctsnet", **settings), out=tmp_path / "part", stop_after=2)
    assert part.learner.updates == 0 and part.learner.store.size > 0 and len(part.learner.completed) == 2
    resumed = train(TrainSettings("mctsnet", **settings), out=tmp_path / "part", resume=True)
    assert whole.learner.updates == resumed.learner.updates == 1
    assert whole.learner.log == resumed.learner.log
    for x, y in zip(_params(whole.learner), _params(resumed.learner), strict=True):
        assert torch.equal(x, y)
    assert whole.episodes.equals(resumed.episodes)
    copy = MCTSNetLearner(seed=3, **overrides)
    copy.load_state_dict(part.learner.state_dict())
    for k, v in part.learner.store.state_dict().items():
        np.testing.assert_array_equal(copy.store.state_dict()[k], v)
    with pytest.raises(ValueError, match="another MCTSNet config"):
        MCTSNetLearner(seed=3, **dict(overrides, simulations=3)).load_state_dict(part.learner.state_dict())


def test_profiles_registry_and_network_sizes():
    assert PROFILES["paper"].simulations == 10 and PROFILES["cpu"].simulations == 4
    assert PROFILES["paper"].episodes_per_update == 8 and PROFILES["cpu"].episodes_per_update == 4  # cpu: departure
    learner = make("mctsnet", profile="paper", seed=0)
    assert isinstance(learner, MCTSNetLearner) and learner.config.simulations == 10
    net = learner.net

    def count(*modules):
        return sum(p.numel() for m in modules for p in m.parameters())

    assert abs(count(net.embedding) - 1.25e6) < 0.01e6  # 7 conv 64 + 3 FC 128
    assert abs(count(net.sim_tower, net.sim_head) - 0.57e6) < 0.01e6  # 5 conv 32 + 3 FC 128
    assert abs(count(net.backup_mlp) - 0.05e6) < 0.001e6
    assert len([m for m in net.embedding.modules() if isinstance(m, torch.nn.Conv2d)]) == 7
    assert len([m for m in net.sim_tower.modules() if isinstance(m, torch.nn.Conv2d)]) == 5
    assert "full-state" in describe("mctsnet") and "model-based" in describe("mctsnet")


def test_greedy_games_do_not_depend_on_the_evaluation_batch():
    games = evaluation_games(0, 2)
    records = []
    for batch in (1, 2):
        player = MCTSNetLearner(seed=5, **dict(SMALL, simulations=1)).greedy_agent()
        records.append(play_games(player, RandomAgent(), games, batch_size=batch))
    assert records[0] == records[1] and all(r["error"] is None for r in records[0])


def test_the_search_scores_a_dead_searcher_by_the_tasks_reward_rule():
    """On a task that rewards each seat by its own survival (escape), a simulated node where the searcher died
    scores -1 even when its team won; otherwise it scores the game's reward."""
    env = BatchedPommerman(2, auto_reset=False, seeds=[3, 4])
    env.reset()
    agents = env.agents.copy()
    agents[:, 0, A_ALIVE] = 0  # seat 0 dead in both games, its teammate (seat 2) alive
    rewards = np.array([[1, -1, 1, -1], [0, 0, 0, 0]], dtype=np.int64)  # game 0 won by seat 0's team, 1 running
    done = np.array([True, False])
    dst, seats = np.array([0, 1, 0]), np.array([0, 0, 2])
    for own, expected in ((False, [1.0, 0.0, 1.0]), (True, [-1.0, -1.0, 1.0])):
        reward, terminal = np.empty(3, np.float32), np.empty(3, np.bool_)
        simulation_outcomes(dst, seats, rewards, done, agents, np.zeros((2, 4), np.int64), reward, terminal, own)
        assert reward.tolist() == expected and terminal.tolist() == [True, True, True]
    learner = make("mctsnet", profile="cpu", seed=0, simulations=2)
    learner.reward_rule(True)
    assert learner.acting.search.own_outcome and learner.greedy_agent().acting.search.own_outcome
