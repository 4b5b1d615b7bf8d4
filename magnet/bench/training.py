"""Training speed of the learners, one process: environment steps per second and where the time goes.

For DQN and MADDPG: the networks' own forward and training-step times,
acting throughput on a batch of 64 games, and training against the heuristic
team through the harness's own round loop (`magnet.harness.rounds.TrainingRound`),
timed phase by phase by the loop's own clock (the learner's act / observe /
update, the heuristic's acts, the engine's step), with the learner's encoding
and forward functions wrapped inside them (the rest of the loop is the
harness's bookkeeping, `loop_rest`).
For PPO: training against the heuristic team through the same loop, with
and without the action filter, on 64 games a round (as PPO's suites) and on
256, and two smaller configurations with the filter on 256 (`SMALL_PPO`, and `SHARED_PPO` with one torso for
policy and value, docs/PROTOCOL.md#ppo-throughput),
beside the target of 20,000 team steps per second on one core; its act
is split into the encoding, the action filter and the networks' forwards, its
update into the rollout's batch (GAE) and the epochs of minibatch steps.
Untimed warm-up rounds come first, with the learner's warm-up lowered to what
they stored, so the timed rounds learn at the profile's rate throughout (DQN:
one gradient step per 4 trainee transitions; MADDPG: one update of 1024 per
100 environment steps; PPO: one round, its update included, then one update
per round); the overrides are recorded. The harness figure is
`magnet.harness.training.train` end to end on the same settings. Torch runs
on one thread, so every figure is for one core.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager

import numpy as np
import torch

from ..agents import Agent, Learner, make
from ..harness.rounds import LEARNER_SEATS, TrainingRound, round_teams
from ..harness.seeding import training_seeds
from ..harness.training import TrainSettings, train
from ..model.config import VARIANTS
from ..pommerman import BatchedPommerman
from .heuristic import mid_game
from .timing import Timers, patched

# docs/PROTOCOL.md#cost-estimates (2-core Xeon, 2 threads). DQN: forward 1.0 ms at batch 1, train step 30 ms at batch
# 32; about 1,200 DQN episodes per hour with batch-1 acting. MADDPG: actor forward 0.09 ms at batch 1, train step 4.7 ms
# (actor) and 5.1 ms (critic) at batch 1024, per learner; per episode: "engine-bound".
SPEC = {
    "dqn": {"forward_ms_b1": 1.0, "train_step_ms_b32": 30.0, "episodes_per_hour": 1200},
    "maddpg": {"actor_forward_ms_b1": 0.09, "actor_train_step_ms_b1024": 4.7, "critic_train_step_ms_b1024": 5.1},
}
CLOCKS = ("wall", "cpu")
# The project's aim for PPO: team steps per second consumed by training against the heuristic team on one core
# (acting, the heuristic, the engine and the updates together). Measured here, never asserted in a test.
PPO_TARGET = 20_000
# A smaller PPO configuration, timed beside the cpu profile: a quarter of its update's arithmetic.
SMALL_PPO = {"hidden": (64, 64), "epochs": 2}
SHARED_PPO = {**SMALL_PPO, "shared_torso": True}  # the same with one torso for policy and value
# What a PPO act and update are split into: {label: function timed inside the phase}.
PPO_ACT = {"encoding": "flat_numerators", "action_filter": "acting_safe", "forward": "heads"}  # heads: both networks
PPO_UPDATE = {"rollout_batch": "batch", "learn": "learn"}


def best_ms(fn: Callable[[], object], repeats: int) -> dict:
    """Best wall and best CPU time of one call of fn, in milliseconds (after one warm-up call)."""
    fn()
    wall = cpu = float("inf")
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - w)
        cpu = min(cpu, time.process_time() - c)
    return {"wall": 1e3 * wall, "cpu": 1e3 * cpu}


@contextmanager
def one_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


# The config key that holds each learner's warm-up (team steps or transitions before the first update).
WARMUP_KEY = {"dqn": "learning_starts", "maddpg": "warmup", **{name: "warmup_steps" for name in VARIANTS}}


def learner_round(agent: str, batch: int, stage: int | None = None, profile: str = "cpu", device: str = "cpu",
                  seed: int = 0) -> tuple[Learner, TrainingRound]:  # fmt: skip
    """A fresh learner with its warm-up set to 0 (its first steps learn at the profile's rates) and the harness's
    training round of `batch` games against the heuristic team; `stage` 1 or 2 for a MAGnet variant."""
    overrides = {WARMUP_KEY[agent]: 0} if agent in WARMUP_KEY else {}
    if agent in VARIANTS:
        overrides["stage1_episodes"] = 10**9 if stage == 1 else 0
    torch.manual_seed(seed)
    learner = make(agent, profile=profile, seed=seed, device=device, **overrides)
    env = BatchedPommerman(batch, auto_reset=False)
    return learner, TrainingRound(env, round_teams((learner, make("heuristic")), 0, batch, {}))


def play_rounds(learner: Learner, opponent: Agent, env: BatchedPommerman, first: int, rounds: int,
                timers: Timers | None = None, seed: int = 0) -> dict:  # fmt: skip
    """`rounds` training rounds of `env.num_games` episodes from episode `first`, played by the harness's
    `TrainingRound`, the learner's team against `opponent`; with `timers`, the loop's phases are timed."""
    n = env.num_games
    transitions = 0
    observe = learner.observe

    def counted(step) -> None:
        nonlocal transitions
        transitions += int(step.acted.sum())
        observe(step)

    steps = 0
    learner.observe = counted
    try:
        for r in range(rounds):
            start = first + r * n
            rnd = TrainingRound(env, round_teams((learner, opponent), start, n, {}))
            seeds = training_seeds(seed, range(start, start + n))
            _, got = rnd.play(start, n, seeds, clock=None if timers is None else timers.part)
            steps += got
    finally:
        del learner.observe
    return {"steps": steps, "transitions": transitions, "next": first + rounds * n}


def split(seconds: dict[str, float], total: float, act: dict[str, str], update: dict[str, str]) -> dict:
    """Seconds per part of the training loop: the learner's act split into `act` = {label: function timed inside
    it} (its encoding, its networks' forwards) and `act_rest` (exploration, bookkeeping), its update likewise into
    `update` and `update_rest`, and `loop_rest` the harness's own work (transitions, records, slot masks)."""
    s = seconds

    def inside(phase: str, functions: dict[str, str]) -> dict[str, float]:
        timed = {label: s[f"{phase}.{fn}"] for label, fn in functions.items()}
        return timed | {f"{phase}_rest": s[phase] - sum(timed.values())}

    parts = {
        "engine": s["engine"],
        "heuristic": s["agents"],  # the other team's acts: the heuristic's
        **inside("act", act),
        "observe": s["observe"],
        **inside("update", update),
    }
    parts["loop_rest"] = total - sum(parts.values())
    return {k: round(v, 4) for k, v in parts.items()}


def _acting(learner: Learner, repeats: int, forward_b128: dict, encode: Callable) -> dict:
    """Acting on 64 games mid-game (learners on 0/2 and 1/3 alternately): training and greedy act, encoding."""
    B = 64
    env = mid_game(B, 20)
    obs = env.observations
    seats = LEARNER_SEATS[np.arange(B) % 2]
    acting = np.ones((B, 2), dtype=np.bool_)
    learner.start_round(0, B)
    figures = {"act_train_ms_b64": best_ms(lambda: learner.act(obs, seats, acting, env.streams), repeats)}
    greedy = learner.greedy_agent()
    figures["act_greedy_ms_b64"] = best_ms(lambda: greedy.act(obs, seats, acting, env.streams), repeats)
    figures["encode_ms_b64"] = best_ms(lambda: encode(obs, seats), repeats)
    figures["act_train_steps_per_s_b64"] = {k: B / (figures["act_train_ms_b64"][k] / 1e3) for k in CLOCKS}
    figures["act_over_forward_b128"] = {k: figures["act_train_ms_b64"][k] / forward_b128[k] for k in CLOCKS}
    return figures


def _training(trainer: Learner, env: BatchedPommerman, first: int, rounds: int, patches: list, overrides: dict,
              count: Callable[[], int], split_args: tuple) -> dict:  # fmt: skip
    """The timed training rounds against the heuristic team, from episode `first`."""
    timers = Timers()
    before = count()
    with ExitStack() as stack:
        for target, names in patches:
            stack.enter_context(patched(target, names, timers))
        with timers.timing("total"):
            got = play_rounds(trainer, make("heuristic"), env, first, rounds, timers)
    episodes = rounds * env.num_games
    total = {k: getattr(timers, k)["total"] for k in CLOCKS}
    steps = got["steps"]
    return {
        "batch_games": env.num_games,
        "episodes": episodes,
        "overrides": overrides,
        "game_steps": steps,
        "learner_transitions": got["transitions"],
        "updates": count() - before,
        "mean_episode_length": steps / episodes,
        "seconds": {k: round(total[k], 3) for k in CLOCKS},
        "game_steps_per_s": {k: steps / total[k] for k in CLOCKS},
        "episodes_per_hour": {k: 3600 * episodes / total[k] for k in CLOCKS},
        "seconds_by_part": {k: split(getattr(timers, k), total[k], *split_args) for k in CLOCKS},
    }


def _harness(agent: str, batch_games: int, episodes: int, overrides: dict, note: str) -> dict:
    """`train` end to end (evaluation kept to one game, so it hardly counts)."""
    cpu = time.process_time()
    result = train(TrainSettings(agent=agent, episodes=episodes, batch_games=batch_games, eval_games=1,
                                 opponent="heuristic", overrides=overrides))  # fmt: skip
    cpu = time.process_time() - cpu
    return {
        "batch_games": batch_games,
        "episodes": episodes,
        "overrides": overrides,
        "game_steps": result.steps,
        "seconds": {"wall": round(result.seconds, 3), "cpu": round(cpu, 3)},
        "game_steps_per_s": {"wall": result.steps / result.seconds, "cpu": result.steps / cpu},
        "note": note,
    }


def dqn_figures(quick: bool) -> dict:
    """DQN's figures (wall and CPU time for each); call it inside `one_thread()`."""
    from baselines import dqn

    repeats = 3 if quick else 10
    learner = dqn.DQNLearner(profile="cpu", seed=0)
    net = learner.q
    figures: dict = {"profile": "cpu", "torch_threads": torch.get_num_threads(), "spec": SPEC["dqn"]}

    # the network alone: forward (eval mode, no gradients)
    with torch.no_grad():
        for b in (1, 128):
            x, a = torch.rand(b, 4, 11, 11), torch.zeros(b, 6)
            figures[f"forward_ms_b{b}"] = best_ms(lambda x=x, a=a: net(x, a), repeats)

    # training act: theta for the trainees, theta_fixed for the teammates (two forwards of 64); greedy: one of 128
    prev = np.full((64, 2), -1)
    figures |= _acting(learner, repeats, figures["forward_ms_b128"], lambda obs, seats: dqn.encode_e4(obs, seats, prev))

    # the training loop: warm-up rounds fill the replay, then timed rounds
    batch_games, rounds = (8, 1) if quick else (16, 2)
    overrides = {"learning_starts": 256, "total_episodes": 1000}
    trainer = dqn.DQNLearner(profile="cpu", seed=0, **overrides)
    opponent = make("heuristic")
    env = BatchedPommerman(batch_games, auto_reset=False)
    first = 0
    while trainer.replay.added < overrides["learning_starts"]:  # untimed: learning is on when the clock starts
        first = play_rounds(trainer, opponent, env, first, 1)["next"]
    # one gradient step (forward with batch statistics, target forward, backward, Adam) on the first learner
    batch = trainer.replay.get(np.arange(learner.config.batch_size))
    figures["train_step_ms_b32"] = best_ms(lambda: learner.gradient_step(batch), repeats)
    figures["training"] = _training(
        trainer, env, first, rounds, [(dqn, ["encode_e4", "greedy_actions"])], overrides,
        lambda: trainer.gradient_steps,
        ({"encoding": "encode_e4", "forward": "greedy_actions"}, {"update_encoding": "encode_e4"}),
    )  # fmt: skip
    note = "includes the warm-up round before learning starts and the 1-game evaluations"
    figures["harness"] = _harness("dqn", batch_games, 2 * batch_games, {"learning_starts": 256}, note)
    return figures


def maddpg_figures(quick: bool) -> dict:
    """MADDPG's figures (wall and CPU time for each); call it inside `one_thread()`."""
    from baselines import maddpg

    repeats = 3 if quick else 10
    learner = maddpg.MADDPGLearner(profile="cpu", seed=0)
    figures: dict = {"profile": "cpu", "torch_threads": torch.get_num_threads(), "spec": SPEC["maddpg"]}

    # the actors alone (both learners in one batched pass; member k takes its learner's seats)
    with torch.no_grad():
        for per_learner in (1, 64):
            x = torch.rand(2, per_learner, 372)
            figures[f"actor_forward_ms_b{2 * per_learner}"] = best_ms(lambda x=x: learner.actor(x), repeats)

    # acting: E_flat of all four seats, both actors, Gumbel samples, replay bookkeeping
    every_seat = lambda obs, seats: maddpg.flat_numerators(obs, np.broadcast_to(np.arange(4), (len(seats), 4)))  # noqa: E731
    figures |= _acting(learner, repeats, figures["actor_forward_ms_b128"], every_seat)

    # the training loop: a warm-up round fills the replay (no update yet), then timed rounds
    batch_games, rounds = (8, 1) if quick else (16, 4)
    trainer = maddpg.MADDPGLearner(profile="cpu", seed=0)
    env = BatchedPommerman(batch_games, auto_reset=False)
    first = play_rounds(trainer, make("heuristic"), env, 0, 1)["next"]
    overrides = {"warmup": len(trainer.replay)}
    trainer.config = dataclasses.replace(trainer.config, **overrides)
    ready = trainer.replay.data["ready"][: len(trainer.replay)]
    probe = maddpg.MADDPGLearner(profile="cpu", seed=1)
    probe.replay.load_state_dict(trainer.replay.state_dict())
    figures["update_ms_b1024"] = best_ms(lambda: probe._update_once(ready), repeats)
    figures["update_sampling_ms_b1024"] = best_ms(lambda: probe._batch(ready), repeats)
    patches = [(maddpg, ["flat_numerators"]), (maddpg.EnsembleMLP, ["forward"]), (maddpg.MADDPGLearner, ["_batch"])]
    figures["training"] = _training(
        trainer, env, first, rounds, patches, overrides, lambda: trainer.updates,
        ({"encoding": "flat_numerators", "forward": "forward"}, {"update_sampling": "_batch"}),
    )  # fmt: skip
    figures["harness"] = _harness("maddpg", batch_games, batch_games * (rounds + 1), overrides,
                                  "includes the first round (no update until warmup is reached) and the 1-game "
                                  "evaluations")  # fmt: skip
    return figures


def ppo_figures(quick: bool) -> dict:
    """PPO's training throughput against the heuristic team, with and without the action filter, on the 64 games
    a round PPO's suites play and on 256; call it inside `one_thread()`. A team step is one step of the learner's
    team in one game (the loop's `game_steps`: one learner team per game)."""
    figures: dict = {"profile": "cpu", "torch_threads": torch.get_num_threads(), "target_team_steps_per_s": PPO_TARGET}
    plan = [(64, 1)] if quick else [(64, 4), (256, 1)]  # (games per round, timed rounds); in full, 256 episodes each
    figures["training"] = [ppo_training(games, rounds, on) for games, rounds in plan for on in (False, True)]
    if not quick:  # the smaller configurations of docs/PROTOCOL.md#ppo-throughput, whose update costs a quarter
        figures["training"] += [ppo_training(256, 1, True, **config) for config in (SMALL_PPO, SHARED_PPO)]
    figures["harness"] = _harness("ppo", 64, 128, {}, "includes the first round and the 1-game evaluations")
    return figures


def ppo_training(batch_games: int, rounds: int, action_filter: bool, **config) -> dict:
    """One untimed round (its update included), then `rounds` timed rounds of PPO against the heuristic team
    (`config` overrides the cpu profile)."""
    from baselines import ppo

    overrides = ({"action_filter": True} if action_filter else {}) | config
    trainer = ppo.PPOLearner(profile="cpu", seed=0, **overrides)
    env = BatchedPommerman(batch_games, auto_reset=False)
    first = play_rounds(trainer, make("heuristic"), env, 0, 1)["next"]
    patches = [(ppo, ["flat_numerators", "acting_safe"]), (trainer, ["heads"]),
               (ppo.Rollout, ["batch"]), (ppo.PPOLearner, ["learn"])]  # fmt: skip
    t = _training(trainer, env, first, rounds, patches, overrides, lambda: trainer.updates, (PPO_ACT, PPO_UPDATE))
    t["seconds_by_phase"] = {k: _phases(t["seconds_by_part"][k]) for k in CLOCKS}
    t["target_met"] = {k: t["game_steps_per_s"][k] >= PPO_TARGET for k in CLOCKS}
    return t


def _phases(parts: dict) -> dict:
    """A PPO split (`split`'s parts) as the loop's phases: PPO's act (encoding and action filter included), its
    observe and update, the heuristic's acts, the engine's step and the rest of the loop."""
    act = sum(parts[k] for k in [*PPO_ACT, "act_rest"])
    update = sum(parts[k] for k in [*PPO_UPDATE, "update_rest"])
    keep = ("heuristic", "engine", "loop_rest")
    return {"act": round(act, 4), "observe": parts["observe"], "update": round(update, 4)} | {k: parts[k] for k in keep}


def run(quick: bool = False) -> dict:
    load = os.getloadavg()[0]
    with one_thread():
        figures = {"dqn": dqn_figures(quick), "maddpg": maddpg_figures(quick), "ppo": ppo_figures(quick)}
    return {**figures, "load_average_before": load, "load_average_after": os.getloadavg()[0]}


def _header(title: str) -> str:
    return f"{title:<46}  {'cpu':>10}  {'wall':>10}"


def _rows(rows: list[tuple[str, dict, str]]) -> list[str]:
    return [f"  {name:<44}  {v['cpu']:>10,.2f}  {v['wall']:>10,.2f}  {note}" for name, v, note in rows]


def _loop(t: dict, what: str) -> list[str]:
    lines = [
        f"  training loop: {t['episodes']} episodes, {t['game_steps']:,} game-steps, {t['updates']:,} {what} "
        f"(overrides {t['overrides']})"
    ]
    for part in t["seconds_by_part"]["cpu"]:
        cells = []
        for clock in ("cpu", "wall"):
            seconds, total = t["seconds_by_part"][clock][part], t["seconds"][clock]
            cells.append(f"{seconds:>8.2f} s {100 * seconds / total:5.1f}%")
        lines.append(f"    {part:<16} " + "   ".join(cells))
    return lines


def dqn_table(d: dict) -> str:
    """The DQN section of the table (cpu and wall columns)."""
    t, spec = d["training"], d["spec"]
    rows = [
        ("network forward, batch 1 (ms)", d["forward_ms_b1"], f"spec §8: {spec['forward_ms_b1']}"),
        ("network forward, batch 128 (ms)", d["forward_ms_b128"], ""),
        ("training step, batch 32 (ms)", d["train_step_ms_b32"], f"spec §8: {spec['train_step_ms_b32']}"),
        ("training act, 64 games x 2 seats (ms)", d["act_train_ms_b64"], ""),
        ("greedy act, 64 games x 2 seats (ms)", d["act_greedy_ms_b64"], ""),
        ("  E_4 encoding of those 128 seats (ms)", d["encode_ms_b64"], ""),
        ("training act / forward at batch 128", d["act_over_forward_b128"], "aim <= 2"),
        ("acting only, B=64 (game-steps/s)", d["act_train_steps_per_s_b64"], ""),
        (f"training vs heuristic, B={t['batch_games']} (game-steps/s)", t["game_steps_per_s"], ""),
        ("training, episodes per hour", t["episodes_per_hour"], f"spec §8.1: {spec['episodes_per_hour']:,}"),
        (f"harness train(), B={d['harness']['batch_games']} (game-steps/s)", d["harness"]["game_steps_per_s"], ""),
    ]
    return "\n".join([_header("DQN (cpu profile)"), *_rows(rows), *_loop(t, "gradient steps")])


def maddpg_table(d: dict) -> str:
    """The MADDPG section of the table (cpu and wall columns)."""
    t, spec = d["training"], d["spec"]
    rows = [
        ("actors' forward, 1 game x 2 seats (ms)", d["actor_forward_ms_b2"], f"spec §8: {spec['actor_forward_ms_b1']}"),
        ("actors' forward, 64 games x 2 seats (ms)", d["actor_forward_ms_b128"], ""),
        ("update, minibatch 1024, both learners (ms)", d["update_ms_b1024"],
         f"spec §8: 2 x ({spec['actor_train_step_ms_b1024']} + {spec['critic_train_step_ms_b1024']})"),
        ("  sampling + decoding that minibatch (ms)", d["update_sampling_ms_b1024"], ""),
        ("training act, 64 games x 2 seats (ms)", d["act_train_ms_b64"], ""),
        ("greedy act, 64 games x 2 seats (ms)", d["act_greedy_ms_b64"], ""),
        ("  E_flat encoding, 64 games x 4 seats (ms)", d["encode_ms_b64"], ""),
        ("training act / forward at batch 128", d["act_over_forward_b128"], "aim <= 2"),
        ("acting only, B=64 (game-steps/s)", d["act_train_steps_per_s_b64"], ""),
        (f"training vs heuristic, B={t['batch_games']} (game-steps/s)", t["game_steps_per_s"], ""),
        ("training, episodes per hour", t["episodes_per_hour"], ""),
        (f"harness train(), B={d['harness']['batch_games']} (game-steps/s)", d["harness"]["game_steps_per_s"], ""),
    ]  # fmt: skip
    return "\n".join([_header("MADDPG (cpu profile)"), *_rows(rows), *_loop(t, "updates")])


def ppo_table(d: dict) -> str:
    """The PPO section of the table: team steps per second beside the target, and the split of each run."""
    target = d["target_team_steps_per_s"]

    def name(t: dict) -> str:
        config = {k: v for k, v in t["overrides"].items() if k != "action_filter"}
        shown = "".join(f", {k} {list(v) if isinstance(v, tuple) else v}" for k, v in config.items())
        return f"PPO{' + filter' if t['overrides'].get('action_filter') else ''}{shown}, B={t['batch_games']}"

    def verdict(met: dict) -> str:
        return f"target {target:,}: " + ", ".join(f"{k} {'met' if met[k] else 'not met'}" for k in ("cpu", "wall"))

    rows = [(f"training, {name(t)} (team-steps/s)", t["game_steps_per_s"], verdict(t["target_met"]))
            for t in d["training"]]  # fmt: skip
    h = d["harness"]
    rows.append((f"harness train(), B={h['batch_games']} (team-steps/s)", h["game_steps_per_s"], ""))
    lines = [_header("PPO (cpu profile)"), *_rows(rows)]
    for t in d["training"]:
        cpu, total = t["seconds_by_phase"]["cpu"], t["seconds"]["cpu"]
        shares = ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in cpu.items())
        lines += [f"  {name(t)}: mean episode {t['mean_episode_length']:.0f} steps; cpu time by phase: {shares}",
                  *_loop(t, "updates")]  # fmt: skip
    return "\n".join(lines)


def table(f: dict) -> str:
    return "\n".join([
        "Training speed, one process, torch on one thread "
        f"(load average {f['load_average_before']:.1f} before, {f['load_average_after']:.1f} after)",
        "cpu = this process's CPU time, wall = elapsed; on a busy machine cpu is the fairer figure",
        "-" * 90,
        dqn_table(f["dqn"]),
        "",
        maddpg_table(f["maddpg"]),
        "",
        ppo_table(f["ppo"]),
    ])  # fmt: skip
