"""The Pommerman team-mode game: a batched, compiled engine bit-exact with the reference."""

from .batch import BatchedPommerman, Observations, StepResult
from .rng import GameStreams, game_seed

__all__ = ["BatchedPommerman", "GameStreams", "Observations", "StepResult", "game_seed", "parallel_env"]


def parallel_env(**kwargs):
    """The PettingZoo ParallelEnv of one game (see `magnet.pommerman.env`)."""
    from .env import PommermanParallelEnv

    return PommermanParallelEnv(**kwargs)
