"""The seed tree (magnet.harness.seeding): every purpose's seeds, pinned to their SeedSequence, and the manifest text.

The values are pinned literally: results, checkpoints and the smoke reference depend on them, so a change of
derivation must fail here before it shows up as a regression somewhere far away.
"""

from __future__ import annotations

import numpy as np
import pytest

from magnet.agents.learning import seed_sequence
from magnet.harness import seeding
from magnet.harness.tournament import tournament_games
from magnet.harness.training import TrainSettings, evaluation_games, rival_settings


def _word(root: int, *key: int) -> int:
    return int(np.random.SeedSequence(root, spawn_key=key).generate_state(1, np.uint64)[0])


def test_purposes_are_distinct_and_the_learners_streams_use_theirs():
    assert len(set(seeding.PURPOSES.values())) == len(seeding.PURPOSES)
    assert seed_sequence(4, 2, 7).spawn_key == (seeding.LEARNER, 2, 7)
    with pytest.raises(ValueError, match="purpose"):
        seeding.game_seeds(0, seeding.LEARNER, 0, [0])  # a learner's stream is no game seed


@pytest.mark.parametrize("root", [0, 7, 2**40 + 3])
def test_each_purpose_derives_its_documented_spawn_key(root):
    assert seeding.training_seeds(root, range(3, 6)) == [_word(root, 2, 0, e) for e in range(3, 6)]
    assert seeding.evaluation_seeds(root, 4) == [_word(root, 3, 0, i) for i in range(4)]
    assert seeding.tournament_seeds(root, 5, 4) == [_word(root, 1, 5, i) for i in range(4)]
    assert seeding.rival_seed(root) == _word(root, 2, 1) >> 1
    # the harness's lists use them
    assert [g.seed for g in evaluation_games(root, 4)] == seeding.evaluation_seeds(root, 4)
    assert [g.seed for g in tournament_games(root, 4, pairing=5)] == seeding.tournament_seeds(root, 5, 4)
    rival = rival_settings(TrainSettings(agent="dqn", episodes=1, seed=root, opponent="dqn", opponent_learns=True))
    assert rival.seed == seeding.rival_seed(root)


def test_pinned_values():
    assert seeding.evaluation_seeds(seeding.EVALUATION_ROOT, 2) == [12316853675961987140, 4241026050460643818]
    assert seeding.training_seeds(0, [0]) == [10538587653167847819]
    assert seeding.tournament_seeds(0, 0, 1) == [4666184472375527826]
    assert seeding.rival_seed(0) == 5118172827221114505
    assert seeding.run_seeds(5, 3) == [5, 6, 7]


def test_manifest_seed_text():
    assert seeding.training_seed_text(5, 3) == {
        "root": 5,
        "training_games": "SeedSequence(root, spawn_key=(2, 0, episode))",
        "evaluation_games": "SeedSequence(3, spawn_key=(3, 0, game))",
    }
    assert seeding.tournament_seed_text(9, 2) == {
        "root": 9,
        "rule": "game i: numpy SeedSequence(root, spawn_key=(seed_purpose, pairing, i)), 64-bit state word",
        "seed_purpose": 1,
        "pairing": 2,
    }
