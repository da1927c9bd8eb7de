"""The ``debride`` command line: look at the simulated world, and benchmark it.

debride scene  --seed S [--layout random|packed|edge] [--fragments N] [--json]
debride render --seed S --out DIR [--layout ...] [--fragments N] [--bracket left|right]
debride calibrate [--out FILE] ...
debride trial --arms {1,2} --fragments N --seed S --profile {paper,fast} [--set K=V ...] [--json]
debride experiment --arms 1,2 --trials N --seed S --profile P[,P] --out DIR [--set K=V ...] [--engine local|ray]
debride sweep --grid K=V1,V2 [--grid ...] --trials N [--resume] [--engine local|ray] [experiment's flags]
debride serve [--host H] [--port P] [--viser-port V] [--db PATH]
debride db upgrade [--db PATH]
debride export trials|fragments|failures|events|table1 [--db PATH] [--trials IDS] [--profile P] [--arms N] ...
debride bench world|perception|estimation|planning|api|scene [...]
"""

from __future__ import annotations

import argparse
import sys

from server.cli import bench, export, serve, sweep, trials, world

GROUPS = (world, trials, sweep, serve, export, bench)  # each adds its commands with register(sub)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="debride", description="Supervised autonomous debridement on a simulated Raven II."
    )
    sub = p.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "fragments", 0) is not None and getattr(args, "fragments", 0) < 0:
        parser.error("--fragments must be >= 0")
    from sqlalchemy.exc import OperationalError

    try:
        return int(args.func(args))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OperationalError as e:  # a store that cannot be reached or opened
        print(f"error: the store cannot be opened: {str(e.orig).strip().splitlines()[0]}", file=sys.stderr)
        return 1
    except ConnectionError as e:  # a Ray cluster that cannot be reached
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
