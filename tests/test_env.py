"""The PettingZoo env: API conformance, spaces, seeding, agreement with the batch, rendering."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils import parallel_to_aec

from magnet.pommerman import BatchedPommerman, parallel_env
from magnet.pommerman.constants import AGENT0, BOMB, FLAMES, FOG, MAX_STEPS, RESULT_NAMES, RESULT_WIN
from magnet.pommerman.env import AGENTS, PommermanParallelEnv
from magnet.pommerman.render import ANSI_CHARS, render_ansi, render_rgb

MAP_KEYS = ("board", "bomb_blast_strength", "bomb_life", "bomb_moving_direction", "flame_life")
# Random play that lays few bombs lives long enough to collect power-ups and kick.
MOVE_HEAVY = np.array([0.196, 0.196, 0.196, 0.196, 0.196, 0.02])


def random_actions(rng: np.random.Generator, p: np.ndarray | None = None) -> dict[str, int]:
    return dict(zip(AGENTS, rng.choice(6, size=4, p=p).tolist(), strict=True))


def play(env: PommermanParallelEnv, rng: np.random.Generator, p: np.ndarray | None = None):
    """Yield (actions, step output) until the game ends."""
    while env.agents:
        actions = random_actions(rng, p)
        yield actions, env.step(actions)


def find_dead_agent_game(seeds=range(200)) -> tuple[int, list[dict[str, int]]]:
    """A seed and action history after which an agent is dead and the game still runs."""
    for seed in seeds:
        env = parallel_env()
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        history = []
        for actions, (_, _, terms, _, infos) in play(env, rng):
            history.append(actions)
            if not any(terms.values()) and not all(info["alive"] for info in infos.values()):
                return seed, history
    raise AssertionError("no game with a dead agent and a running game in the seeds tried")


# -- PettingZoo's own checks ------------------------------------------------


@pytest.mark.parametrize("full", [False, True])
def test_parallel_api(full):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports problems as warnings
        parallel_api_test(parallel_env(full_observability=full), num_cycles=1000)


def test_parallel_seed():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_seed_test(lambda: parallel_env(), num_cycles=200)


def test_aec_conversion():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Inherent to dict observations: the AEC test prefers flat Box/Discrete ones.
        warnings.filterwarnings("ignore", "Observation is not a NumPy array")
        warnings.filterwarnings("ignore", "Observation space for each agent probably should be")
        api_test(parallel_to_aec(parallel_env()), num_cycles=300)


def test_metadata_and_spaces_are_cached():
    env = parallel_env()
    assert env.metadata["name"] == "pommerman_team_v0"
    assert env.metadata["is_parallelizable"] is True
    assert set(env.metadata["render_modes"]) == {"ansi", "rgb_array"}
    assert env.possible_agents == ["agent_0", "agent_1", "agent_2", "agent_3"]
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert env.action_space(a).n == 6
    # One object per agent, so seeding one agent's space leaves the others' streams alone.
    assert env.action_space("agent_0") is not env.action_space("agent_1")


# -- observations -------------------------------------------------------------


@pytest.mark.parametrize("full", [False, True])
def test_observations_lie_in_the_spaces(full):
    env = parallel_env(full_observability=full)
    rng = np.random.default_rng(1)
    seen_kick = seen_blast = seen_bomb = seen_flames = 0
    for game in range(10):
        obs, _ = env.reset(seed=100 + game)
        steps = [obs] + [out[0] for _, out in play(env, rng, MOVE_HEAVY)]
        for o in steps:
            for a in AGENTS:
                space = env.observation_space(a)
                assert space.contains(o[a]), f"{a}: {o[a]} not in {space}"
                seen_kick |= o[a]["can_kick"]
                seen_blast |= o[a]["blast_strength"] > 2
                seen_bomb |= bool((o[a]["bomb_life"] > 0).any())
                seen_flames |= bool((o[a]["flame_life"] > 0).any())
    assert seen_kick and seen_blast and seen_bomb and seen_flames, "the games played did not exercise the spaces"


def test_observation_contents():
    env = parallel_env()
    obs, _ = env.reset(seed=5)
    for i, a in enumerate(AGENTS):
        o = obs[a]
        assert o["teammate"] == AGENT0 + (i + 2) % 4
        assert o["enemies"].tolist() == [AGENT0 + e for e in range(4) if e % 2 != i % 2] + [9]
        assert o["alive"].tolist() == [1, 1, 1, 1]
        assert (o["ammo"], o["blast_strength"], o["can_kick"], o["step_count"]) == (1, 2, 0, 0)
        r, c = o["position"]
        assert o["board"][r, c] == AGENT0 + i
        assert (o["board"] == FOG).any()  # partial observability: a 9x9 window


def test_full_observability_shows_no_fog():
    env = parallel_env(full_observability=True)
    rng = np.random.default_rng(2)
    for game in range(4):
        obs, _ = env.reset(seed=game)
        for o in [obs] + [out[0] for _, out in play(env, rng, MOVE_HEAVY)]:
            for a in AGENTS:
                assert not (o[a]["board"] == FOG).any()
                assert np.array_equal(o[a]["board"], o["agent_0"]["board"])  # everyone sees the true board


def test_observations_are_fresh_arrays():
    env = parallel_env()
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    kept = env.step(random_actions(rng, MOVE_HEAVY))[0]
    snapshot = copy.deepcopy(kept)
    for _ in range(5):
        if env.agents:
            env.step(random_actions(rng, MOVE_HEAVY))
    assert data_equivalence(kept, snapshot), "a later step changed an observation already returned"
    a0, a1 = kept["agent_0"], kept["agent_1"]
    assert not np.shares_memory(a0["alive"], a1["alive"])
    assert not np.shares_memory(a0["enemies"], a1["enemies"])
    # Writing into a returned observation does not reach the game.
    env.reset(seed=3)
    before = env.get_state()
    obs = env.step(dict.fromkeys(AGENTS, 0))[0]
    for o in obs.values():
        for key in MAP_KEYS + ("position", "alive"):
            o[key][...] = 0
    assert env.get_state()["board"] == before["board"]
    assert env.step(dict.fromkeys(AGENTS, 0))[0]["agent_0"]["board"].any()


# -- seeding ------------------------------------------------------------------


def test_same_seed_same_game():
    env1, env2 = parallel_env(), parallel_env()
    obs1, _ = env1.reset(seed=11)
    obs2, _ = env2.reset(seed=11)
    assert data_equivalence(obs1, obs2)
    rng = np.random.default_rng(11)
    while env1.agents:
        actions = random_actions(rng)
        assert data_equivalence(env1.step(actions), env2.step(actions))
    assert not env2.agents


def test_seed_deals_the_batch_board_and_unseeded_reset_continues_the_stream():
    env = parallel_env()
    batch = BatchedPommerman(1, auto_reset=False, seeds=[42])
    for seed in (42, None, None):
        obs, _ = env.reset(seed=seed)
        batch.reset()
        assert np.array_equal(env.get_state()["board"], batch.get_state(0)["board"])
        for i, a in enumerate(AGENTS):
            for k, key in enumerate(MAP_KEYS):
                assert np.array_equal(obs[a][key], batch.observations.maps[0, i, k])
    other, _ = env.reset(seed=43)
    assert not np.array_equal(other["agent_0"]["board"], env.reset(seed=42)[0]["agent_0"]["board"])


def test_unseeded_envs_differ():
    boards = [parallel_env().reset()[0]["agent_0"]["board"] for _ in range(2)]
    assert not np.array_equal(*boards)  # seeded from OS entropy


@pytest.mark.parametrize("seed", [-1, 1.5, True, "7"])
def test_bad_seed(seed):
    with pytest.raises(ValueError, match="seed"):
        parallel_env().reset(seed=seed)


# -- agreement with the engine ----------------------------------------------------


def test_rewards_and_terminations_match_the_batch():
    outcomes = set()
    for seed in range(40):  # random play: mostly wins, a tie (seed 36) when both teams fall together
        env = parallel_env()
        env.reset(seed=seed)
        batch = BatchedPommerman(1, auto_reset=False, seeds=[seed])
        batch.reset()
        rng = np.random.default_rng(seed)
        for actions, (obs, rewards, terms, truncs, infos) in play(env, rng):
            result = batch.step(np.array([[actions[a] for a in AGENTS]]))
            assert [rewards[a] for a in AGENTS] == result.rewards[0].tolist()
            done = bool(result.done[0])
            assert all(t is done for t in terms.values())
            assert not any(truncs.values())
            assert env.agents == ([] if done else list(AGENTS))
            o = batch.observations
            for i, a in enumerate(AGENTS):
                assert np.array_equal(np.stack([obs[a][k] for k in MAP_KEYS]), o.maps[0, i])
                assert obs[a]["position"].tolist() == o.position[0, i].tolist()
                assert infos[a]["alive"] is bool(o.alive[0, i])
                assert infos[a]["result"] == RESULT_NAMES[int(result.result[0])]
            if done:
                outcomes.add(infos["agent_0"]["result"])
                if result.result[0] == RESULT_WIN:
                    team = int(result.winner[0])
                    assert all(info["winners"] == [AGENTS[team], AGENTS[team + 2]] for info in infos.values())
                    assert all(rewards[a] == (1 if i % 2 == team else -1) for i, a in enumerate(AGENTS))
                else:
                    assert all("winners" not in info for info in infos.values())
                    assert all(r == -1 for r in rewards.values())
            else:
                assert all(r == 0 for r in rewards.values())
                assert all(info["result"] == "Incomplete" for info in infos.values())
    assert outcomes == {"Win", "Tie"}


def test_time_out_is_a_terminated_tie():
    env = parallel_env()
    env.reset(seed=0)
    stop = dict.fromkeys(AGENTS, 0)
    for _ in range(MAX_STEPS - 1):
        _, rewards, terms, truncs, _ = env.step(stop)
        assert not any(terms.values()) and all(r == 0 for r in rewards.values())
    obs, rewards, terms, truncs, infos = env.step(stop)
    assert obs["agent_0"]["step_count"] == MAX_STEPS
    assert all(terms.values()) and not any(truncs.values())
    assert rewards == dict.fromkeys(AGENTS, -1)
    assert all(info == {"result": "Tie", "alive": True} for info in infos.values())
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step(stop)


# -- dead agents and bad actions ----------------------------------------------


def test_dead_agents_stay_and_their_actions_are_ignored():
    seed, history = find_dead_agent_game()
    envs = [parallel_env() for _ in range(3)]
    for env in envs:
        env.reset(seed=seed)
        for actions in history:
            out = env.step(actions)
    infos = out[4]
    dead = [a for a in AGENTS if not infos[a]["alive"]]
    assert dead and envs[0].agents == list(AGENTS)  # the dead stay until the game ends
    live = {a: 0 for a in AGENTS if a not in dead}
    outs = [
        envs[0].step({**live, **dict.fromkeys(dead, 5)}),  # a dead agent's bomb does nothing
        envs[1].step(live),  # its action may be left out
        envs[2].step({**live, **dict.fromkeys(dead, None)}),  # or be None
    ]
    assert data_equivalence(outs[0], outs[1]) and data_equivalence(outs[0], outs[2])
    assert envs[0].get_state() == envs[1].get_state() == envs[2].get_state()
    obs, rewards, terms, _, infos = outs[0]
    for a in dead:
        assert a in obs and rewards[a] == 0 and not infos[a]["alive"]
        assert obs[a]["alive"][AGENTS.index(a)] == 0
    if not any(terms.values()):
        assert envs[0].agents == list(AGENTS)


@pytest.mark.parametrize("action", [6, -1, 2.0, "up", True, np.array([1, 2]), np.float32(1)])
def test_bad_action_names_the_agent(action):
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_2"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_2": action, "agent_3": 0})


def test_numpy_actions_are_accepted():
    env = parallel_env()
    env.reset(seed=0)
    env.step({"agent_0": np.int64(1), "agent_1": np.int8(2), "agent_2": np.array(3), "agent_3": 4})
    assert env.get_state()["step_count"] == 1


def test_missing_action_of_a_live_agent():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_3"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_2": 0})
    with pytest.raises(ValueError, match="agent_1"):
        env.step({"agent_0": 0, "agent_1": None, "agent_2": 0, "agent_3": 0})


def test_unknown_agent():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_7"):
        env.step({**dict.fromkeys(AGENTS, 0), "agent_7": 0})


def test_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        parallel_env().step(dict.fromkeys(AGENTS, 0))


# -- rendering ----------------------------------------------------------------


def test_render_ansi():
    env = parallel_env(render_mode="ansi")
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(12):
        env.step(random_actions(rng, MOVE_HEAVY))
    text = env.render()
    assert isinstance(text, str)
    lines = text.splitlines()
    assert lines[0] == "step 12"
    grid = lines[1:12]
    board = np.array(env.get_state()["board"])
    assert [len(line) for line in grid] == [11] * 11
    assert grid == ["".join(ANSI_CHARS[int(v)] for v in row) for row in board]
    for i, agent in enumerate(env.get_state()["agents"]):
        if agent["is_alive"]:
            r, c = agent["position"]
            assert grid[r][c] == str(i)


def test_render_rgb_array():
    env = parallel_env(render_mode="rgb_array")
    env.reset(seed=1)
    first = env.render()
    assert first.shape == (132, 132, 3) and first.dtype == np.uint8
    env.reset(seed=2)
    assert not np.array_equal(first, env.render())


def test_render_without_mode_and_bad_mode():
    env = parallel_env()
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert env.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(render_mode="human")


def test_every_code_is_drawn_distinctly():
    board = np.zeros((11, 11), dtype=np.int8)
    board[0, :11] = np.arange(11)
    board[1, :3] = [11, 12, 13]
    cells = [(0, c) for c in range(11)] + [(1, c) for c in range(3)]
    text = render_ansi(board, legend=False).splitlines()
    chars = [text[r][c] for r, c in cells]
    assert len(set(chars)) == 14 and chars[10:] == ["0", "1", "2", "3"]
    px = 10
    img = render_rgb(board, cell_px=px)
    assert img.shape == (110, 110, 3) and img.dtype == np.uint8
    tiles = [img[r * px : (r + 1) * px, c * px : (c + 1) * px].tobytes() for r, c in cells]
    assert len(set(tiles)) == 14
    colours = [{tuple(p) for p in img[r * px : (r + 1) * px, c * px : (c + 1) * px].reshape(-1, 3)} for r, c in cells]
    assert colours[BOMB] != colours[FLAMES]
    assert len({frozenset(colours[AGENT0 + i]) for i in range(4)}) == 4  # one colour per agent


def test_render_functions_check_the_board():
    with pytest.raises(ValueError, match="shape"):
        render_ansi(np.zeros((10, 11), dtype=np.int8))
    with pytest.raises(ValueError, match="14"):
        render_rgb(np.full((11, 11), 14))
    with pytest.raises(ValueError, match="cell_px"):
        render_rgb(np.zeros((11, 11), dtype=np.int8), cell_px=0)
    # A replay's JSON board (lists of ints) works as well as an array.
    env = parallel_env()
    env.reset(seed=0)
    state = env.get_state()
    assert render_ansi(state["board"], state["agents"]).splitlines()[-4].startswith("0 (team 0): ammo 1")
