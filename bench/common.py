"""What every benchmark's command line shares: --seed and --json, progress and the final line."""

from __future__ import annotations

import argparse
import json
import sys
import time


def parser(prog: str, doc: str | None) -> argparse.ArgumentParser:
    """An argument parser with the options every benchmark takes."""
    p = argparse.ArgumentParser(prog=prog, description=(doc or "").split("\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="end with one JSON line of the figures")
    return p


def say(msg: str) -> None:
    """Progress, on stderr so that stdout stays the report."""
    print(msg, file=sys.stderr, flush=True)


def finish(report: str, result: dict[str, object], as_json: bool, started: float | None = None) -> int:
    """Print the report (and how long it took), then the figures as one JSON line if asked."""
    print(report)
    if started is not None:
        print(f"  ({time.time() - started:.0f} s)")
    if as_json:
        print(json.dumps(result))
    return 0
