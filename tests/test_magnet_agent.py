"""The MAGnet learner (docs/PROTOCOL.md#magnet): the eight variants build, act, train, save and load; the
two-stage schedule; determinism and bit-for-bit resume; graph recording; the greedy player in real games."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from conftest import learner_step

from magnet.agents import make, names
from magnet.agents.registry import describe
from magnet.harness.checkpoint import from_plain, to_plain
from magnet.harness.play import GameSpec, play_games
from magnet.harness.training import TrainSettings, train
from magnet.model.acting import MAGnetPlayer
from magnet.model.config import SWITCHES, VARIANTS
from magnet.model.events import graph_loss
from magnet.model.graph import NUM_COLS
from magnet.model.learner import MAGnetLearner
from magnet.pommerman import BatchedPommerman

torch.set_num_threads(1)
TINY = {"graph_batch": 4, "batch_size": 4, "warmup_steps": 8, "stage1_episodes": 0, "graph_update_every": 8,
        "ddpg_update_every": 8}  # fmt: skip
NO_UPDATES = {"graph_update_every": 10**6, "warmup_steps": 10**6}


def drive(learner: MAGnetLearner, first: int, steps: int, B: int = 2, seed: int = 0) -> list[dict]:
    """Play `steps` steps of episodes first..first+B-1 (random opponents), as the training harness does:
    act, step, observe (with the dead-agent rule), update; the stats of each update."""
    env = BatchedPommerman(B, auto_reset=False, seeds=[seed * 1000 + first + i for i in range(B)])
    env.reset()
    episode = first + np.arange(B)
    seats = np.array([[0, 2], [1, 3]])[episode % 2]
    opp = np.array([[1, 3], [0, 2]])[episode % 2]
    rng = np.random.default_rng(seed + first)
    learner.start_round(first, B)
    pending = np.zeros((B, 2), bool)
    stats = []
    for _ in range(steps):
        if env.finished.all():
            break
        obs = env.observations
        running = ~env.finished
        may_act = running[:, None] & (obs.alive == 1)
        acted = np.take_along_axis(may_act, seats, axis=1)
        actions = rng.integers(0, 6, size=(B, 4))
        own = learner.act(obs, seats, acted, env.streams)
        if learner.behaviour() is None:
            np.put_along_axis(actions, seats, own, axis=1)
        np.put_along_axis(actions, opp, rng.integers(0, 6, size=(B, 2)), axis=1)
        step, pending = learner_step(env, env.step(actions), seats, running, acted, actions, pending, episode)
        learner.observe(step)
        stats.append(learner.update())
    return stats


def params(learner: MAGnetLearner) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in learner.nets.state_dict().items()}


def same_params(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def roundtrip(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(to_plain(state), buffer)  # the checkpoint's safe form, read as checkpoints are
    buffer.seek(0)
    return from_plain(torch.load(buffer, weights_only=True))


@pytest.mark.parametrize("name", list(VARIANTS))
def test_every_variant_builds_acts_trains_saves_and_loads(name):
    assert name in names() and describe(name).startswith("MAGnet")
    learner = make(name, profile="cpu", seed=1, **TINY)
    assert isinstance(learner, MAGnetLearner)
    c = learner.config
    assert (c.self_attention, c.graph_sharing, c.message_generation) == (
        "sa" in name,
        "gs" in name,
        "mg" in name,
    )
    before = params(learner)
    stats = drive(learner, 0, 8)
    merged = {k: v for s in stats for k, v in s.items()}
    assert {"graph_loss_per_row", "critic_loss", "actor_loss"} <= set(merged)
    assert all(np.isfinite(v) for s in stats for v in s.values())
    after = params(learner)
    changed = {k.split(".")[0] for k in after if not torch.equal(after[k], before[k])}
    assert changed == {"graph", "actor", "critic"}
    clone = make(name, profile="cpu", seed=5, **TINY)
    clone.load_state_dict(roundtrip(learner.state_dict()))
    assert same_params(params(clone), after)
    assert clone.counters == learner.counters and len(clone.store) == len(learner.store)
    with pytest.raises(ValueError, match="fixed by the variant"):
        make(name, graph_sharing=True)


def test_rl_gradients_never_reach_the_graph():
    learner = make("magnet-gs-mg", seed=0, **TINY, ggn_train_in_stage2=False)
    before = params(learner)
    stats = drive(learner, 0, 10)
    assert any("critic_loss" in s for s in stats) and not any("graph_loss_per_row" in s for s in stats)
    after = params(learner)
    assert all(torch.equal(after[k], before[k]) for k in after if k.startswith("graph."))
    assert not all(torch.equal(after[k], before[k]) for k in after if k.startswith("actor."))


def test_stage_one_lets_the_heuristic_play_and_trains_the_graph_only():
    learner = make("magnet", seed=0, **{**TINY, "stage1_episodes": 4})
    assert learner.milestones() == [4]
    stats = drive(learner, 0, 12)
    assert learner.behaviour() == "heuristic" and learner.stage == 1
    assert any("graph_loss_per_row" in s for s in stats) and not any("critic_loss" in s for s in stats)
    assert not learner.store.data["acted"][: len(learner.store)].any()  # no DDPG transitions in stage 1
    # The online curve is Eq. 5 of every graph made while playing (here recomputed from the stored steps).
    d, n = learner.store.data, len(learner.store)
    ready = d["w_ready"][:n]
    t = {k: torch.from_numpy(d[k][:n][ready].astype(np.float32)) for k in ("w", "w_prev")}
    rows = torch.from_numpy(d["rows"][:n][ready])
    events = torch.from_numpy(d["events"][:n][ready])
    loss, _ = graph_loss(t["w"], t["w_prev"], events, rows, torch.tensor([0, 0]), 100.0, 10.0)
    online = learner.curves()["graph_loss"][0]
    assert online["online_rows"] == int(rows.sum())
    assert online["online_loss_per_row"] == pytest.approx(float(loss) * len(rows) / int(rows.sum()), rel=1e-2)
    drive(learner, 4, 8)
    assert learner.behaviour() is None and learner.stage == 2
    curves = learner.curves()
    assert [p["stage"] for p in curves["graph_loss"]] == [1, 2]
    assert curves["graph_loss"][0]["episodes"] == 2 and curves["graph_loss"][0]["graph_loss_per_row"] > 0


def test_cpu_profile_sizes_its_targets_and_warm_up_to_its_runs():
    paper, cpu = make("magnet", profile="paper").config, make("magnet", profile="cpu").config
    assert (paper.tau, paper.warmup_steps, paper.ddpg_update_every) == (1e-3, 10_000, 1)
    assert (cpu.tau, cpu.warmup_steps, cpu.ddpg_update_every) == (0.01, 1_000, 4)
    assert (1 - cpu.tau) ** 200 < 0.15  # 200 updates leave under 15% of the initial weights in the targets


def test_epsilon_and_warm_up():
    learner = make("magnet", seed=0, stage1_episodes=100, total_episodes=1100)
    assert learner.epsilon(100) == 1.0 and learner.epsilon(150) == pytest.approx(0.55)
    assert learner.epsilon(200) == pytest.approx(0.1) and learner.epsilon(5000) == pytest.approx(0.1)
    paper = make("magnet", profile="paper")
    assert paper.epsilon(50_000 + 5_000) == pytest.approx(0.55)
    warm = make("magnet", seed=0, stage1_episodes=0, **NO_UPDATES)
    drive(warm, 0, 5)
    d = warm.store.data
    acted = d["acted"][: len(warm.store)]
    y = d["y"][: len(warm.store)][acted]
    assert len(y) and np.all(y.max(axis=-1) == 1)  # every warm-up action is a uniformly random one-hot


@pytest.mark.parametrize("name", ["magnet", "magnet-gs-mg", "magnet-sa-gs-mg"])
def test_ddpg_turns_the_greedy_actor_to_the_rewarded_action(name):
    """A one-step bandit on real stored states (every transition terminal, +1 for laying a bomb, -1 for any
    other action): DDPG's critic learns it and the greedy actor turns to the bomb, so its updates climb Q."""
    bomb = 5
    learner = make(name, seed=0, **{**TINY, **NO_UPDATES, "batch_size": 32})
    drive(learner, 0, 60, B=2, seed=3)  # uniformly random actions: every action is tried
    d, n = learner.store.data, len(learner.store)
    d["terminal"][:n] = d["done"][:n]
    d["reward"][:n] = np.where(d["y"][:n].argmax(axis=-1) == bomb, 1.0, -1.0)
    candidates = learner._transition_candidates()
    states = np.unique(candidates // 2)
    acting = torch.from_numpy(d["acted"][states])  # a dead teammate's column is no transition: not measured

    def bombing() -> float:
        maps, scal, seats, planes, w = learner._decision_inputs(states)
        with torch.no_grad():
            greedy = learner._logits(learner.actor, maps, scal, seats, planes, w).argmax(-1).cpu()
        return float((greedy[acting] == bomb).float().mean())

    assert acting.sum() >= 20 and bombing() < 0.5
    for _ in range(120):  # both actors turn within 40 updates
        learner._ddpg_update(candidates)
    assert bombing() >= 0.9


def test_dead_agent_transitions_end_terminal_with_the_team_reward():
    learner = make("magnet", seed=0, **{**TINY, **NO_UPDATES})
    drive(learner, 0, 800, B=2, seed=3)  # random play: games end early
    d, n = learner.store.data, len(learner.store)
    done, terminal, acted = d["done"][:n], d["terminal"][:n], d["acted"][:n]
    assert np.array_equal(done, acted)  # every transition of finished games completed
    assert terminal.sum() == 4  # one terminal transition per learner and game
    assert set(np.unique(d["reward"][:n][terminal])) <= {-1.0, 1.0}
    assert not d["reward"][:n][~terminal].any()


@pytest.mark.parametrize("name", ["magnet-sa-gs-mg", "magnet"])
def test_same_seed_same_run_and_bit_for_bit_resume(name):
    a, b = make(name, seed=3, **TINY), make(name, seed=3, **TINY)
    sa, sb = drive(a, 0, 8), drive(b, 0, 8)
    assert sa == sb and same_params(params(a), params(b))
    resumed = make(name, seed=3, **TINY)
    resumed.load_state_dict(roundtrip(a.state_dict()))
    s1, s2 = drive(a, 2, 4), drive(resumed, 2, 4)
    assert s1 == s2 and any(s for s in s1)
    assert same_params(params(a), params(resumed))
    assert np.array_equal(a.store.data["w"], resumed.store.data["w"])


def test_recorded_graphs():
    learner = make("magnet-sa-mg", seed=0, **{**TINY, **NO_UPDATES, "stage1_episodes": 10})
    learner.record_graphs(True)
    drive(learner, 0, 5)
    drive(learner, 2, 3)
    recs = learner.take_graphs()
    assert [(r["slot"], r["episode"], len(r["step"])) for r in recs] == [(0, 0, 5), (1, 1, 5), (0, 2, 3), (1, 3, 3)]
    r = recs[2]
    assert r["weights"].shape == (3, 2, NUM_COLS) and r["types"].shape == (3, 2, NUM_COLS)
    assert r["step"].tolist() == [0, 1, 2] and r["seats"] == [0, 2]
    assert r["columns"].tolist() == [[0, 2, 1, 3], [2, 0, 1, 3]]  # GS-: each row's own agent first
    assert np.all(r["weights"][:, :, 0] == 0) and np.all(r["types"][:, :, 0] == 0)
    assert learner.take_graphs() == []


def test_each_slot_keeps_its_own_game_when_games_end_apart():
    """Once some games of a batch have ended, the others' frames must still come from their own slots."""
    learner = make("magnet", seed=0, **{**TINY, **NO_UPDATES, "stage1_episodes": 10})
    B = 3
    drive(learner, 0, 800, B=B)  # stage 1: drive's actions come from its own generator alone
    env = BatchedPommerman(B, auto_reset=False, seeds=list(range(B)))
    env.reset()
    seats = np.array([[0, 2], [1, 3], [0, 2]])
    opp = np.array([[1, 3], [0, 2], [1, 3]])
    rng = np.random.default_rng(0)
    seen = {g: [env.observations.position[g, seats[g]].copy()] for g in range(B)}
    while not env.finished.all():
        running = ~env.finished
        actions = rng.integers(0, 6, size=(B, 4))
        np.put_along_axis(actions, opp, rng.integers(0, 6, size=(B, 2)), axis=1)
        env.step(actions)
        for g in np.flatnonzero(running):
            seen[g].append(env.observations.position[g, seats[g]].copy())
    lengths = {len(v) for v in seen.values()}
    assert len(lengths) > 1  # the games do end apart
    d = learner.store.data
    for g in range(B):
        chain, pos = [], g  # a round's first entries are its slots' t = 0, in slot order
        while pos != -1:
            chain.append(d["scalars"][pos, :, 0:2].copy())
            pos = int(d["next"][pos])
        assert len(chain) == len(seen[g])
        assert np.array_equal(np.stack(chain), np.stack(seen[g])), g


def test_greedy_player_plays_whole_games_deterministically():
    learner = make("magnet-gs-mg", seed=2, **TINY)
    games = [GameSpec(i, 100 + i, "02" if i % 2 == 0 else "13") for i in range(4)]
    player = learner.greedy_agent()
    assert isinstance(player, MAGnetPlayer) and not player.uses_game_stream
    player.record_graphs(True)
    first = play_games(player, make("random"), games, batch_size=4)
    graphs = player.take_graphs()
    assert len(graphs) == 4 and sum(len(g["step"]) for g in graphs) > 4
    again = play_games(learner.greedy_agent(), make("random"), games, batch_size=2)
    assert [r["length"] for r in first] == [r["length"] for r in again]
    assert [r["winner"] for r in first] == [r["winner"] for r in again]
    assert all(r["error"] is None for r in first)


def test_trains_through_the_harness(tmp_path):
    small = {"graph_batch": 4, "batch_size": 4, "warmup_steps": 2, "graph_update_every": 16, "ddpg_update_every": 4}
    settings = TrainSettings("magnet", episodes=1, graph_episodes=1, batch_games=1, eval_games=2, eval_every=2,
                             eval_start=0, opponent="random", overrides=small)  # fmt: skip
    result = train(settings, out=tmp_path / "run")
    assert isinstance(result.learner, MAGnetLearner)
    assert result.learner.counters["graph_updates"] > 0 and result.learner.counters["ddpg_updates"] > 0
    assert (tmp_path / "run" / "curve_graph_loss.parquet").exists()
    assert result.curve["episodes"].tolist() == [0, 2]


def test_graphs_fed_back_are_bounded():
    learner = make("magnet-gs", seed=0, **{**TINY, **NO_UPDATES}, graph_clip=0.05)
    drive(learner, 0, 3)
    w = learner.store.data["w"][: len(learner.store)]
    assert np.abs(w).max() <= 0.05 and np.abs(learner.w_last).max() <= 0.05


def test_switch_names():
    assert SWITCHES == ("self_attention", "graph_sharing", "message_generation")
    with pytest.raises(ValueError, match="unknown config key"):
        make("magnet", no_such_key=1)
