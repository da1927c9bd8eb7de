"""The motion lower bound of the paper's greedy allocation against a planned one, per seed, and
the trials' time over each.

    debride bench bound [--seeds A-B] [--held-out N] [--profile P] [--fragments F] [--no-trials] [--json]

Per seed (a scene of ``--fragments``), on the sim's truth: the greedy bound (the arm free first
takes its left-most or right-most fragment, ``motion_lower_bound``), the best split of the
fragments between the arms with each arm's share in its best order (``planned_lower_bound``
with any split: no allocation of these moves can end sooner), and the best split whose shares
do not cross (the one ``execution.allocation=planned`` follows), for two arms and for the left
arm alone; then, unless ``--no-trials``, one trial of the profile per seed with each arm count,
its time over each bound, and where the two-arm trials' time over the greedy bound went (the
looks, planning, each kind of wait, movement beyond each arm's bound). Targets (issue: speed): the two-arm bound of a planned allocation at
least 10% below the greedy one on seeds 0-9, and two arms at least 1.9x faster than one.
Tuning seeds from ``--seeds``, held-out seeds from 10,000, reported apart. With ``--json`` the
last line holds ``greedy_bound_s`` and ``planned_bound_s`` (two-arm means over the tuning seeds).
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

from bench.common import HELD_OUT, finish, parser, say

MIN_CUT = 0.10  # the planned two-arm bound at least this much below the greedy one
MIN_SPEEDUP = 1.9


def seed_range(text: str) -> list[int]:
    """``A-B`` (inclusive) or one seed, as a list; a precise error otherwise."""
    try:
        lo, _, hi = text.partition("-")
        a, b = int(lo), int(hi) if hi else int(lo)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds are A-B or one seed, e.g. 0-9, not {text!r}") from None
    if a < 0 or b < a:
        raise argparse.ArgumentTypeError(f"seeds A-B need 0 <= A <= B, got {text!r}")
    return list(range(a, b + 1))


def _bounds(seed: int, prof: str, fragments: int) -> dict[str, float]:
    """The three bounds for one seed's scene, two arms and one [s]."""
    from autonomy.harness.lower_bound import motion_lower_bound_clocks, planned_lower_bounds
    from autonomy.harness.trial import TrialSpec, park
    from autonomy.kinematics import ARMS
    from autonomy.sim.world import SimWorld

    cfg = TrialSpec(2, fragments, seed, prof, ()).config()
    out: dict[str, float] = {}
    for n, arms in ((2, ARMS), (1, ("left",))):
        world = SimWorld(cfg.sim, seed=seed, faults=cfg.faults)
        for arm in ARMS:
            if arm not in arms:
                park(world, arm)
        clocks = motion_lower_bound_clocks(world, arms, cfg.execution)
        out[f"greedy_{n}"] = max(clocks.values())
        out[f"clocks_{n}"] = clocks  # type: ignore[assignment]
        out[f"planned_{n}"], out[f"uncrossed_{n}"] = planned_lower_bounds(world, arms, cfg.execution)
    return out


def _trials(seed: int, prof: str, fragments: int, calib: Any) -> dict[str, Any]:
    """One trial of the profile with each arm count: its trial seconds, the bound it used, and
    each arm's time by kind (waiting by what it waited for)."""
    from autonomy.harness.trial import TrialSpec, run_trial

    out: dict[str, Any] = {}
    for n in (2, 1):
        r = run_trial(TrialSpec(n, fragments, seed, prof, ("execution.compute_charge=fixed",)), calib)
        out[f"trial_{n}"] = r.sim_seconds
        out[f"removed_{n}"] = r.fragments_removed
        out[f"bound_used_{n}"] = r.motion_lower_bound_s
        out[f"accounts_{n}"] = {
            arm: {"perception": a.perception, "planning": a.planning, "movement": a.movement, "waits": dict(a.waits)}
            for arm, a in r.summary.accounts.items()
        }
        out["allocation"] = r.config.execution.allocation
    return out


def gap_parts(row: dict[str, Any], n: int) -> dict[str, float]:
    """Where a trial's time over its greedy bound went [s], averaged over its arms: the looks,
    the planning, each kind of wait, movement beyond each arm's own bound, less the bound's own
    idle (the time an arm of the bound stands done before the other). Sums to trial - bound."""
    accounts, clocks, bound = row[f"accounts_{n}"], row[f"clocks_{n}"], row[f"greedy_{n}"]
    parts: dict[str, float] = {}
    for arm, a in accounts.items():
        for key, v in (("looks", a["perception"]), ("planning", a["planning"])):
            parts[key] = parts.get(key, 0.0) + v / len(accounts)
        for why, v in a["waits"].items():
            parts[f"waiting: {why}"] = parts.get(f"waiting: {why}", 0.0) + v / len(accounts)
        extra = a["movement"] - clocks.get(arm, 0.0)
        parts["movement beyond the bound"] = parts.get("movement beyond the bound", 0.0) + extra / len(accounts)
    parts["the bound's own idle"] = -(bound - sum(clocks.get(arm, 0.0) for arm in accounts) / len(accounts))
    return parts


def _summary(rows: list[dict[str, Any]], trials: bool) -> tuple[list[str], dict[str, Any]]:
    """Means over the rows and the lines that print them."""

    def mean(key: str) -> float:
        return statistics.mean(r[key] for r in rows)

    fig: dict[str, Any] = {
        "greedy_bound_s": mean("greedy_2"),
        "planned_bound_s": mean("planned_2"),
        "uncrossed_bound_s": mean("uncrossed_2"),
        "greedy_bound_1_s": mean("greedy_1"),
        "planned_bound_1_s": mean("planned_1"),
    }
    fig["cut"] = 1 - fig["planned_bound_s"] / fig["greedy_bound_s"]
    fig["bound_speedup_greedy"] = fig["greedy_bound_1_s"] / fig["greedy_bound_s"]
    fig["bound_speedup_planned"] = fig["planned_bound_1_s"] / fig["planned_bound_s"]
    lines = [
        f"    bounds, two arms: greedy {fig['greedy_bound_s']:.2f} s, planned {fig['planned_bound_s']:.2f} s"
        f" ({fig['cut'] * 100:.1f}% below), planned without crossing {fig['uncrossed_bound_s']:.2f} s"
        f" ({(1 - fig['uncrossed_bound_s'] / fig['greedy_bound_s']) * 100:.1f}% below)",
        f"    bounds, one arm: greedy {fig['greedy_bound_1_s']:.2f} s, planned (best order)"
        f" {fig['planned_bound_1_s']:.2f} s; two arms over one, by the bounds: greedy"
        f" {fig['bound_speedup_greedy']:.2f}x, planned {fig['bound_speedup_planned']:.2f}x",
    ]
    if trials:
        fig["trial_s"], fig["trial_1_s"] = mean("trial_2"), mean("trial_1")
        fig["speedup"] = fig["trial_1_s"] / fig["trial_s"]
        fig["over_greedy"] = fig["trial_s"] / fig["greedy_bound_s"]
        fig["over_planned"] = fig["trial_s"] / fig["planned_bound_s"]
        fig["over_greedy_1"] = fig["trial_1_s"] / fig["greedy_bound_1_s"]
        fig["over_planned_1"] = fig["trial_1_s"] / fig["planned_bound_1_s"]
        gaps = [gap_parts(r, 2) for r in rows]
        keys = sorted({k for g in gaps for k in g}, key=lambda k: -abs(sum(g.get(k, 0.0) for g in gaps)))
        fig["gap_parts_s"] = {k: statistics.mean(g.get(k, 0.0) for g in gaps) for k in keys}
        over = fig["trial_s"] - fig["greedy_bound_s"]
        lines.append(
            f"    two arms' time over the greedy bound, {over:.2f} s ({over / fig['greedy_bound_s']:.3f} of it), by part"
            " (mean of the arms): "
            + ", ".join(f"{k} {v:+.2f}" for k, v in fig["gap_parts_s"].items() if abs(v) >= 0.005)
        )
        lines.append(
            f"    trials ({rows[0]['allocation']} allocation): two arms {fig['trial_s']:.2f} s, over the greedy bound"
            f" {fig['over_greedy']:.3f}, over the planned {fig['over_planned']:.3f}; one arm"
            f" {fig['trial_1_s']:.2f} s, {fig['over_greedy_1']:.3f} / {fig['over_planned_1']:.3f};"
            f" two arms over one {fig['speedup']:.2f}x"
        )
    return lines, fig


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench bound", __doc__)
    p.add_argument("--seeds", type=seed_range, default=list(range(10)), help="tuning seeds A-B (default 0-9)")
    p.add_argument("--held-out", type=int, default=3, help="held-out seeds from 10,000 (default 3)")
    p.add_argument("--profile", choices=("paper", "fast"), default="fast")
    p.add_argument("--fragments", type=int, default=6)
    p.add_argument("--no-trials", action="store_true", help="the bounds only (seconds, no trials)")
    a = p.parse_args(argv)
    if a.held_out < 0 or not 1 <= a.fragments <= 12:
        p.error("--held-out must be at least 0 and --fragments 1 to 12 (the planned bound is an exact search)")
    calib = None
    if not a.no_trials:
        from autonomy.config import profile
        from autonomy.harness.rig_calibration import load_or_calibrate

        calib = load_or_calibrate(None, profile(a.profile), say)
    started = time.time()
    seeds = [("tuning", s) for s in a.seeds] + [("held-out", HELD_OUT + k) for k in range(a.held_out)]
    rows: list[dict[str, Any]] = []
    lines = [
        f"Motion lower bounds, {a.profile}, {a.fragments} fragments: greedy (the paper's allocation) against planned",
        "  seed   two arms: greedy  planned  uncrossed   one arm: greedy  planned"
        + ("   trials: two arms  one arm" if not a.no_trials else ""),
    ]
    for k, (range_, seed) in enumerate(seeds):
        row: dict[str, Any] = {"range": range_, "seed": seed, **_bounds(seed, a.profile, a.fragments)}
        if calib is not None:
            row.update(_trials(seed, a.profile, a.fragments, calib))
        rows.append(row)
        line = (
            f"  {seed:5d}   {row['greedy_2']:15.2f}  {row['planned_2']:7.2f}  {row['uncrossed_2']:9.2f}"
            f"   {row['greedy_1']:14.2f}  {row['planned_1']:7.2f}"
        )
        if calib is not None:
            line += f"   {row['trial_2']:16.2f}  {row['trial_1']:7.2f}"
        lines.append(line)
        say(f"[{k + 1}/{len(seeds)}] {range_} seed {seed}")
    figures: dict[str, Any] = {}
    for range_ in ("tuning", "held-out"):
        sel = [r for r in rows if r["range"] == range_]
        if not sel:
            continue
        more, fig = _summary(sel, calib is not None)
        figures[range_] = fig
        lines.append(f"  {range_} seeds ({sel[0]['seed']}-{sel[-1]['seed']}):")
        lines += more
    tuning = figures.get("tuning", {})
    for range_, fig in figures.items():
        cut_ok = fig["cut"] >= MIN_CUT
        lines.append(
            f"targets, {range_}: planned bound >= {MIN_CUT * 100:.0f}% below greedy: {'met' if cut_ok else 'NOT met'}"
            f" ({fig['cut'] * 100:.1f}%)"
            + (
                f"; two arms >= {MIN_SPEEDUP}x one: {'met' if fig['speedup'] >= MIN_SPEEDUP else 'NOT met'}"
                f" ({fig['speedup']:.2f}x)"
                if "speedup" in fig
                else ""
            )
        )
    result = {
        "greedy_bound_s": tuning.get("greedy_bound_s"),
        "planned_bound_s": tuning.get("planned_bound_s"),
        "figures": figures,
        "rows": rows,
    }
    return finish("\n".join(lines), result, a.json, started)
