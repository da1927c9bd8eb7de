"""What recording a trial costs: the same seeds run with and without the MCAP recorder, in one
run, each seed several times each way in mirrored order (plain, recorded, recorded, plain: the
machine's drift and load fall on both alike; one run of each varies by +-6% here), their wall
and CPU times and the recordings' sizes.

    debride bench recording [--trials N] [--held-out H] [--repeats R] [--arms A] [--fragments F] [--profile P] [--seed S] [--json]

Targets (issue: every trial recorded): at most 5% slower with the recording (wall time, all seeds
of a range together, each seed's least run each way, as ``timeit`` takes the least: the load of a
shared machine only ever adds time, by up to 10% a run here; the sums and the CPU time of the
process are printed beside it); a six-fragment trial's file under 20 MB. Tuning seeds from ``--seed``, held-out seeds from 10,000, reported apart.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import HELD_OUT, finish, parser, say

MAX_SLOWDOWN = 1.05
MAX_MB = 20.0


def _pair(spec: Any, calib: Any, folder: Path, recorded_first: bool, repeats: int) -> dict[str, float]:
    """One seed without and with the recorder, ``repeats`` times each in mirrored order (ABBA...,
    so that a drift of the machine's speed falls on both alike): summed wall and CPU seconds, and
    the recording's megabytes."""
    from autonomy.harness.trial import run_trial
    from server.recording import TrialRecorder

    out: dict[str, float] = {
        "plain_s": 0.0,
        "recorded_s": 0.0,
        "plain_cpu_s": 0.0,
        "recorded_cpu_s": 0.0,
        "own_s": 0.0,  # the recorder's own time inside the recorded trials (timed around its calls)
        "plain_min_s": float("inf"),  # the least wall of one run each way: the load of a shared machine only adds
        "recorded_min_s": float("inf"),
    }
    order = [recorded_first, not recorded_first]
    for k in range(repeats):
        for recorded in order if k % 2 == 0 else order[::-1]:
            path = folder / f"seed{spec.seed}.mcap"
            rec = TrialRecorder(path, spec.config().recording.image_hz) if recorded else None
            t0, c0 = time.perf_counter(), time.process_time()
            result = run_trial(spec, calib, recorder=rec)
            m = result.metrics()
            if rec is not None:
                rec.close()
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            out["recorded_s" if recorded else "plain_s"] += wall
            out["recorded_cpu_s" if recorded else "plain_cpu_s"] += cpu
            key = "recorded_min_s" if recorded else "plain_min_s"
            out[key] = min(out[key], wall)
            if recorded:
                out["own_s"] += result.recording_wall_s
                out["mb"] = path.stat().st_size / 1e6
                out["sim_s"] = float(m["sim_seconds"])
    return out


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench recording", __doc__)
    p.add_argument("--trials", type=int, default=6, help="tuning seeds (default 6)")
    p.add_argument("--held-out", type=int, default=3, help="held-out seeds from 10,000 (default 3)")
    p.add_argument("--arms", type=int, choices=(1, 2), default=2)
    p.add_argument("--fragments", type=int, default=6)
    p.add_argument("--profile", choices=("paper", "fast"), default="fast")
    p.add_argument("--repeats", type=int, default=3, help="runs of each seed, each way, in mirrored order (default 3)")
    a = p.parse_args(argv)
    if a.trials < 1 or a.held_out < 0 or a.repeats < 1:
        p.error("--trials and --repeats must be at least 1 and --held-out at least 0")
    from autonomy.config import profile
    from autonomy.harness.rig_calibration import load_or_calibrate
    from autonomy.harness.trial import TrialSpec

    calib = load_or_calibrate(None, profile(a.profile), say)
    started = time.time()
    seeds = [("tuning", a.seed + k) for k in range(a.trials)] + [("held-out", HELD_OUT + k) for k in range(a.held_out)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (range_, seed) in enumerate(seeds):
            spec = TrialSpec(a.arms, a.fragments, seed, a.profile, ("execution.compute_charge=fixed",))
            row = {"range": range_, "seed": seed, **_pair(spec, calib, Path(tmp), k % 2 == 1, a.repeats)}
            rows.append(row)
            say(
                f"[{k + 1}/{len(seeds)}] {range_} seed {seed}: {row['plain_s']:.2f} s, recorded {row['recorded_s']:.2f} s"
                f" ({a.repeats} runs each), {row['mb']:.2f} MB"
            )
    lines = [
        f"Recording's cost, {a.profile}, {a.arms} arm(s), {a.fragments} fragments (fixed compute charges;"
        f" each seed {a.repeats}x each way, mirrored order)"
    ]
    figures: dict[str, Any] = {}
    for range_ in ("tuning", "held-out"):
        sel = [r for r in rows if r["range"] == range_]
        if not sel:
            continue
        ratio = sum(r["recorded_s"] for r in sel) / sum(r["plain_s"] for r in sel)
        least = sum(r["recorded_min_s"] for r in sel) / sum(r["plain_min_s"] for r in sel)
        per = statistics.median(r["recorded_s"] / r["plain_s"] for r in sel)
        mb = max(r["mb"] for r in sel)
        rate = statistics.mean(r["mb"] / r["sim_s"] for r in sel)
        cpu = sum(r["recorded_cpu_s"] for r in sel) / sum(r["plain_cpu_s"] for r in sel)
        own = sum(r["own_s"] for r in sel) / sum(r["recorded_s"] for r in sel)
        figures[range_] = {
            "slowdown": least,
            "mean_slowdown": ratio,
            "median_slowdown": per,
            "cpu_ratio": cpu,
            "own_share": own,
            "max_mb": mb,
            "mb_per_trial_s": rate,
        }
        lines.append(
            f"  {range_:8s} {len(sel)} seeds: wall {sum(r['plain_s'] for r in sel):.1f} s plain, "
            f"{sum(r['recorded_s'] for r in sel):.1f} s recorded: {least:.3f}x by each way's least run ({ratio:.3f}x by"
            f" the sums, median {per:.3f}x; CPU {cpu:.3f}x); "
            f"file at most {mb:.2f} MB ({rate * 1000:.0f} kB per trial second); the recorder's own calls"
            f" {own * 100:.1f}% of the recorded trials' wall"
        )
    ok = all(f["slowdown"] <= MAX_SLOWDOWN and f["max_mb"] <= MAX_MB for f in figures.values())
    lines.append(f"targets: at most {MAX_SLOWDOWN:.2f}x and {MAX_MB:.0f} MB: {'met' if ok else 'NOT met'}")
    own_ok = all(f["own_share"] <= MAX_SLOWDOWN - 1 for f in figures.values())
    lines.append(
        f"  the recorder's own share (timed inside the trial, steadier than the wall ratio) at most"
        f" {(MAX_SLOWDOWN - 1) * 100:.0f}%: {'met' if own_ok else 'NOT met'}"
    )
    return finish("\n".join(lines), {"figures": figures, "rows": rows, "met": ok}, a.json, started)
