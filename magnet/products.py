"""What a suite can produce: one table the suite checks `produces` against and the report makes the products from.

The table sits below the suites and the reports, so that checking a suite file loads no report (nor pandas or
matplotlib). Each row names a product and what it is made from (the fields of the report's
`magnet.report.inputs.Inputs` its function reads); the report function that makes it claims the row with
`@makes`, so a product is written in one place and listed in another without a second list to keep in step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

Maker = Callable[[Any], list[Path]]  # called with the report's Inputs; the paths it wrote
F = TypeVar("F", bound=Maker)


@dataclass
class Product:
    name: str
    inputs: tuple[str, ...]  # the fields of the report's Inputs that its function reads
    listed: bool = True  # REPORT.md shows its tables under "Tables and figures" (False: a section of its own)
    make: Maker | None = None  # set by `makes` when the report module that writes it is loaded


PRODUCTS: dict[str, Product] = {
    p.name: p
    for p in (
        Product("table1", ("suite", "runs", "budget", "scale", "out")),
        Product("figure-baselines", ("suite", "runs", "budget", "scale", "out")),
        Product("figure-modules", ("runs", "budget", "scale", "out")),
        Product("figure-graph-evaluation", ("runs", "budget", "scale", "out")),
        Product("figure-graph-loss", ("runs", "budget", "scale", "out")),
        Product("figure-graph-vis", ("suite", "budget", "scale", "out", "results")),
        Product("learning-check", ("suite", "runs", "scale", "out")),
        Product("costs", ("suite", "runs", "scale", "out")),
        Product("levels", ("suite", "runs", "budget", "scale", "out"), listed=False),  # REPORT.md's own section
        Product("ladder", ("suite", "runs", "scale", "out")),
        Product("figure-ppo", ("suite", "runs", "budget", "scale", "out", "results")),
        Product("figure-ppo-long", ("suite", "runs", "budget", "scale", "out", "results")),
        Product("update-ratio", ("suite", "runs", "budget", "scale", "out")),
    )
}


def makes(name: str) -> Callable[[F], F]:
    """Claim product `name` for the decorated function: one product, one function."""
    if name not in PRODUCTS:
        raise ValueError(f"unknown product {name!r}; known: {', '.join(PRODUCTS)}")

    def claim(function: F) -> F:
        product = PRODUCTS[name]
        if product.make is not None and product.make is not function:
            raise ValueError(f"product {name!r} is already made by {product.make.__qualname__}")
        product.make = function
        return function

    return claim


def maker(name: str) -> Maker:
    """The function that makes product `name`: the report loads its modules first, so a row nobody claimed is a
    report module missing from that list, not a product to skip."""
    made_by = PRODUCTS[name].make
    if made_by is None:
        raise LookupError(f"product {name!r} has no function: the report module that makes it was not loaded")
    return made_by
