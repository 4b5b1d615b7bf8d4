"""What every product is made from: one object, so that every product function has the same signature and the
table of products (`magnet.products`) can name what each one reads."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..runs import Runs
from ..suite import Budget, Suite


@dataclass(frozen=True)
class Inputs:
    suite: Suite
    runs: Runs  # the suite's stored runs at `scale`
    budget: Budget  # the scale's budget, its note naming the groups' config at this scale (for captions)
    scale: str
    out: Path  # results/<scale>/, where the products are written
    results: Path  # the results folder (a product that reads other units' files: Fig. 4's games, PPO's runs)
