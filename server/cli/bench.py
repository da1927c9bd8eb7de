"""``debride bench NAME``: run a benchmark of ``bench/`` (each has ``main(argv)``)."""

from __future__ import annotations

import argparse

BENCHMARKS = (
    "world",
    "perception",
    "estimation",
    "planning",
    "api",
    "scene",
    "safety",
    "estop",
    "kill",
    "faults",
    "supervision",
    "fidelity",
    "recording",
    "sweep",
    "bound",
)  # each bench/<name>.py has main(argv)


def cmd_bench(args: argparse.Namespace) -> int:
    import importlib

    main_of = importlib.import_module(f"bench.{args.what}").main
    return int(main_of(args.rest))


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add this module's commands to the ``debride`` parser."""
    b = sub.add_parser("bench", help="run a benchmark", add_help=True)
    b.add_argument("what", choices=BENCHMARKS, help="which benchmark")
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see debride bench world --help)")
    b.set_defaults(func=cmd_bench)
