"""``debride sweep``: the cartesian product of settings, each cell a set of trials, stored as one
experiment; a table of every cell (mean and 95% interval of each figure) and one chart per figure
against the swept value; ``--resume`` runs only the trials the store does not hold yet."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path
from typing import Any

SPECIAL = ("profile", "arms")  # a grid on these changes the trial itself, not a setting
FIGURES = (  # name, unit, from a trial's metrics
    ("per_fragment_s", "s per fragment", lambda m: m.get("per_fragment_s")),
    ("replans_per_fragment", "plans per fragment", lambda m: m.get("replans_per_fragment")),
    ("failure_modes_per_fragment", "failure modes per fragment", lambda m: _failure_share(m)),
    ("collisions", "collisions per trial", lambda m: m.get("collisions")),
)


def _failure_share(m: dict[str, Any]) -> float | None:
    total = m.get("fragments_total") or 0
    return sum(m.get("failures", {}).values()) / total if total else None


def parse_grid(items: list[str]) -> list[tuple[str, list[str]]]:
    """``K=V1,V2,...`` each, in order; refuses a key twice, a key without values or a bad value."""
    from autonomy.harness.trial import TrialSpec

    grid: list[tuple[str, list[str]]] = []
    for item in items:
        key, eq, values = item.partition("=")
        key = key.strip()
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not eq or not key or not vals:
            raise ValueError(f"--grid takes KEY=V1,V2,... (e.g. execution.max_step_m=0.025,0.05), got {item!r}")
        if key in (k for k, _ in grid):
            raise ValueError(f"--grid names {key} twice: give all its values in one --grid")
        if len(set(vals)) != len(vals):
            raise ValueError(f"--grid {key} names a value twice: {values}")
        for v in vals:
            if key == "profile" and v not in ("paper", "fast"):
                raise ValueError(f"--grid profile takes paper and fast, got {v!r}")
            if key == "arms" and v not in ("1", "2"):
                raise ValueError(f"--grid arms takes 1 and 2, got {v!r}")
            if key not in SPECIAL:
                TrialSpec(2, 1, 0, "fast", (f"{key}={v}",)).config()  # a bad key or value: its own message
        grid.append((key, vals))
    return grid


def cells_of(grid: list[tuple[str, list[str]]]) -> list[dict[str, str]]:
    """Every combination of the grid's values, the first key slowest."""
    return [dict(zip([k for k, _ in grid], combo)) for combo in itertools.product(*[v for _, v in grid])]


def specs_of(cell: dict[str, str], args: argparse.Namespace) -> list[Any]:
    """The trials of one cell: ``--trials`` seeds from ``--seed``, its settings after ``--set``."""
    from autonomy.harness.trial import TrialSpec

    sets = tuple(args.set or ()) + tuple(f"{k}={v}" for k, v in cell.items() if k not in SPECIAL)
    profile, arms = cell.get("profile", args.profile), int(cell.get("arms", args.arms))
    return [TrialSpec(arms, args.fragments, args.seed + k, profile, sets) for k in range(args.trials)]


def _key(arms: int, fragments: int, seed: int, profile: str, overrides: Any) -> tuple:  # type: ignore[type-arg]
    """A trial of a sweep, whatever order its settings were given in."""
    return (int(arms), int(fragments), int(seed), str(profile), tuple(sorted(overrides)))


def experiment_name(grid: list[tuple[str, list[str]]], args: argparse.Namespace) -> str:
    """The sweep's name in the store: ``--name``, or its grid and what every cell shares (at most
    255 characters: a longer one ends in a digest of the whole)."""
    import hashlib

    if args.name:
        name = args.name
    else:
        shared = [f"arms={args.arms}", f"fragments={args.fragments}", f"seed={args.seed}", *(args.set or ())]
        name = "sweep " + "; ".join(f"{k}={','.join(v)}" for k, v in grid) + " | " + " ".join(shared)
    if len(name) > 255:
        name = name[:230] + " #" + hashlib.sha1(name.encode()).hexdigest()[:16]
    return name


def interval(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% interval (Student's t; 0 for a single value)."""
    from scipy import stats

    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)


def cell_table(
    grid: list[tuple[str, list[str]]], cells: list[dict[str, str]], metrics: dict[int, list[dict[str, Any]]]
) -> tuple[str, list[dict[str, Any]]]:
    """Each cell's figures (mean +- 95% interval over its trials), as text and as rows."""
    keys = [k for k, _ in grid]
    head = "  ".join(f"{k:>22s}" for k in keys) + "  trials  " + "  ".join(f"{f[1]:>26s}" for f in FIGURES)
    lines, rows = [head], []
    for ci, cell in enumerate(cells):
        ms = metrics.get(ci, [])
        row: dict[str, Any] = {**cell, "trials": len(ms)}
        text = []
        for name, _, get in FIGURES:
            vals = [float(v) for v in (get(m) for m in ms) if v is not None]
            mean, half = interval(vals) if vals else (math.nan, math.nan)
            row[name], row[f"{name}_ci95"] = mean, half
            text.append(f"{mean:>17.3f} +- {half:<6.3f}")
        rows.append(row)
        lines.append("  ".join(f"{cell[k]:>22s}" for k in keys) + f"  {len(ms):6d}  " + "  ".join(text))
    return "\n".join(lines), rows


def charts(grid: list[tuple[str, list[str]]], rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """One chart per figure against the first numeric swept key, a line for each combination of
    the other keys (none numeric: against the cell's index)."""
    from bench.plot import line_chart

    def number(v: str) -> float | None:
        try:
            return float(v)
        except ValueError:
            return None

    numeric = [k for k, vals in grid if all(number(v) is not None for v in vals)]
    x_key = numeric[0] if numeric else None
    paths = []
    for name, unit, _ in FIGURES:
        series: dict[str, tuple[list[float], list[float]]] = {}
        for k, row in enumerate(rows):
            others = ", ".join(f"{key}={row[key]}" for key, _ in grid if key != x_key) or name
            x = number(row[x_key]) if x_key else float(k)
            if x is None or not math.isfinite(row[name]):
                continue
            xs, ys = series.setdefault(others, ([], []))
            xs.append(x)  # type: ignore[arg-type]
            ys.append(row[name])
        if not series:
            continue
        path = out / f"sweep-{name}.png"
        line_chart(str(path), f"{unit} against {x_key or 'cell'}", x_key or "cell", unit,
                   [(label, xs, ys) for label, (xs, ys) in series.items()])  # fmt: skip
        paths.append(path)
    return paths


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run a grid of settings as one experiment; print every cell, draw the charts."""
    from server.cli.trials import _run_all, _store, experiment_jobs, write_outputs

    if args.trials < 1 or args.jobs < 1:
        print("error: --trials and --jobs must be at least 1", file=sys.stderr)
        return 2
    if args.resume and args.no_db:
        print("error: --resume finds the trials already run in the database: not with --no-db", file=sys.stderr)
        return 2
    if args.address and args.engine != "ray":
        print("error: --address names a Ray cluster: use it with --engine ray", file=sys.stderr)
        return 2
    try:
        grid = parse_grid(args.grid)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cells = cells_of(grid)
    name = experiment_name(grid, args)
    planned = [(ci, s) for ci, cell in enumerate(cells) for s in specs_of(cell, args)]
    stored = {} if args.no_db else _stored(args.db, name)
    if stored and not args.resume:
        print(
            f"error: the store holds {len(stored)} trials of {name!r}: add --resume to run only what is missing,"
            " or give the sweep another --name",
            file=sys.stderr,
        )
        return 2
    todo = [(ci, s) for ci, s in planned if _key(s.arms, s.fragments, s.seed, s.profile, s.overrides) not in stored]
    print(
        f"sweep {name!r}: {len(cells)} cells x {args.trials} trials = {len(planned)};"
        f" {len(planned) - len(todo)} already stored, {len(todo)} to run",
        file=sys.stderr,
    )
    got: dict[int, object] = {}
    interrupted = False
    keep = _store(args, experiment=name)
    if todo:
        jobs = experiment_jobs([s for _, s in todo], args)
        if jobs is None:
            return 1
        got, interrupted = _run_all(jobs, keep, args.jobs, args.engine, args.address)
    metrics: dict[int, list[dict[str, Any]]] = {}
    ids: list[int] = []
    if not args.no_db:
        for key, (tid, m) in _stored(args.db, name).items():
            for ci, s in planned:
                if _key(s.arms, s.fragments, s.seed, s.profile, s.overrides) == key:
                    metrics.setdefault(ci, []).append(m)
                    ids.append(tid)
                    break
    else:
        for k, r in got.items():
            if not isinstance(r, tuple):
                metrics.setdefault(todo[k][0], []).append(r.metrics())  # type: ignore[attr-defined]
    text, rows = cell_table(grid, cells, metrics)
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "cells.json").write_text(json.dumps({"experiment": name, "cells": rows}, indent=1, default=float))
    written = write_outputs(args, out, got, ids) + charts(grid, rows, out) + [out / "cells.json"]
    for p in written:
        print(f"wrote {p}")
    crashed = sum(isinstance(r, tuple) for r in got.values())
    if interrupted:
        print("interrupted: run it again with --resume for the rest", file=sys.stderr)
        return 130
    return 1 if crashed else 0


def _stored(db: str, name: str) -> dict[tuple, tuple[int, dict[str, Any]]]:  # type: ignore[type-arg]
    """The experiment's finished trials in the store, by (arms, fragments, seed, profile, overrides)."""
    from sqlalchemy import select

    from server.db import open_db
    from server.models import Trial

    _, factory = open_db(db)
    with factory() as s:
        q = select(Trial).where(Trial.experiment == name, Trial.status == "done").order_by(Trial.id)
        return {
            _key(t.arms, t.fragments, t.seed, t.profile, t.overrides): (t.id, t.metrics or {}) for t in s.scalars(q)
        }


def register(sub: Any) -> None:
    from server.cli.trials import _db_flags, engine_flags

    p = sub.add_parser("sweep", help="a grid of settings as one experiment: a table of cells and charts")
    p.add_argument(
        "--grid", action="append", required=True, metavar="K=V1,V2",
        help="a setting and its values (repeat for a cartesian product); profile and arms too",
    )  # fmt: skip
    p.add_argument("--trials", type=int, default=10, help="trials per cell (default 10)")
    p.add_argument("--arms", type=int, choices=(1, 2), default=2, help="arms, unless swept (default 2)")
    p.add_argument("--fragments", type=int, default=6, help="fragments per trial (default 6)")
    p.add_argument("--seed", type=int, default=0, help="first seed of every cell (default 0)")
    p.add_argument("--profile", choices=("paper", "fast"), default="fast", help="profile, unless swept (default fast)")
    p.add_argument("--set", action="append", metavar="K=V", help="a setting for every trial")
    p.add_argument("--out", default="out/sweep", help="folder for trials.csv, cells.json and the charts")
    p.add_argument("--jobs", type=int, default=1, help="trials run at once (default 1)")
    p.add_argument("--calibration", help="calibration file (default out/calibration.json)")
    p.add_argument("--name", help="the experiment's name in the store (default: the grid and what the cells share)")
    p.add_argument("--resume", action="store_true", help="run only the trials the store does not hold yet")
    engine_flags(p)
    _db_flags(p, "every trial, with its events, as it ends,")
    p.set_defaults(func=cmd_sweep)
