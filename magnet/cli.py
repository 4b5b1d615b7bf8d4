"""The `magnet-bench` command line."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="magnet-bench", description="Pommerman MARL reproducibility benchmark")
    sub = parser.add_subparsers(dest="command", required=True)
    conf = sub.add_parser("conformance", help="check the engine against recorded reference transitions")
    conf.add_argument("paths", nargs="+")
    bench = sub.add_parser("bench", help="speed benchmarks (writes results/bench/)")
    bench.add_argument("names", nargs="*")
    bench.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    if args.command == "conformance":
        from .pommerman.conformance import main as conformance_main

        return conformance_main(args.paths)
    if args.command == "bench":
        from .bench.__main__ import main as bench_main

        return bench_main(args.names + (["--quick"] if args.quick else []))
    parser.error(f"unknown command {args.command}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
