"""python -m magnet.bench [NAME...]: run speed benchmarks, print and store them."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from ..provenance import provenance
from . import BENCHMARKS, ON_REQUEST


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m magnet.bench", description=__doc__)
    parser.add_argument(
        "names", nargs="*", default=list(BENCHMARKS), help=f"benchmarks to run {BENCHMARKS}; also {ON_REQUEST}"
    )
    parser.add_argument("--out", default="results/bench", help="folder for the JSON results")
    parser.add_argument("--quick", action="store_true", help="shorter timings (for a smoke check)")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in BENCHMARKS + ON_REQUEST]
    if unknown:
        parser.error(f"unknown benchmark {unknown[0]!r}; known: {', '.join(BENCHMARKS + ON_REQUEST)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.names:
        module = importlib.import_module(f"magnet.bench.{name}")
        figures = module.run(quick=args.quick)
        record = {"benchmark": name, **provenance(), "figures": figures}
        print(module.table(figures))
        path = out / f"{name}.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(record, indent=2) + "\n")
        tmp.replace(path)
        print(f"-> {path}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
