"""What every benchmark's command line shares: --seed and --json, progress and the final line."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from typing import Any

HELD_OUT = 10_000  # the seed of every bench's held-out range, never tuned on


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


def with_held_out(
    run: Callable[[int, int], dict[str, Any]],
    report: Callable[[dict[str, Any]], str],
    seed: int,
    n: int,
    held_out: int,
    title: str,
) -> tuple[str, dict[str, Any]]:
    """``run(seed, n)`` on the tuning range and ``run(HELD_OUT, held_out)`` apart: both reports
    (the held-out one's ``title`` line named so) and the figures, the held-out ones under ``held_out``."""
    res = run(seed, n)
    text = report(res)
    if held_out:
        held = run(HELD_OUT, held_out)
        text += "\n" + report(held).replace(title, "held-out:", 1)
        res = {**res, "held_out": held}
    return text, res
