"""Faults the robot survives: two-arm fast trials under each fault alone, at a stated severity,
and all together, beside the same seeds with no fault.

    debride bench faults [--trials N] [--jobs J] [--seed S] [--fragments F] [--only NAME,...]
                         [--calibration PATH] [--json]

Each condition runs ``--trials`` trials (default 4): half on scene seeds from ``--seed`` (the
range the project was tuned on), half on held-out seeds from 10,000, reported apart. Compute
charges are jittered from each trial's seed (``execution.compute_charge=jitter``), so that a
planning budget bites as it would on this machine and every trial replays exactly.
Reported per condition: fragments removed, contacts (arm on arm, on the receptacle, shaft or
wrist on the surface), the least true clearance between the arms, time per fragment against
the same seeds with no fault, the brain's holds and their reasons (stale frames, plans out of
time, doubted looks, estimates reset, arms halted for a fault) and the paper's failure modes.
For the stalled joint and the encoder glitch, how many looks that saw the arm it took to halt it
(for the stall, counted from its first step begun with the joint stalled). Targets: no contact
under any fault; every fragment removed under each camera fault, the planning budget and the
cable slip; the stalled joint and the encoder glitch halt their arm at the first look (the
other arm goes on); under the fragment faults the removals are reported, the paper's failure
modes say where the retries went.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import finish, parser, say

HELD_OUT = 10_000
JITTER = ("execution.compute_charge=jitter", "sim.camera.latency_jitter_s=0.01")
# name: (what, overrides, must every fragment be removed)
CONDITIONS: dict[str, tuple[str, tuple[str, ...], bool]] = {
    "none": ("no fault", (), True),
    "frame_drop": ("30% of frames lost", ("faults.frame_drop_rate=0.3",), True),
    "frame_latency": ("frames 200 ms late (+0-50 ms)", ("faults.frame_latency_s=0.2", "faults.frame_latency_jitter_s=0.05"), True),
    "camera_freeze": ("camera frozen 1 s at 6 s", ("faults.camera_freeze_s=1.0", "faults.camera_freeze_at_s=6"), True),
    "camera_out": ("right camera out 1 s at 6 s", ("faults.camera_out_s=1.0", "faults.camera_out_at_s=6"), True),
    "glare": ("6 glare blobs per image", ("faults.glare_blobs=6",), True),
    "glare_fragment": ("6 glare blobs per image, fragment red", ("faults.glare_blobs=6", "faults.glare_tint=fragment"), True),
    "glare_mark": ("6 glare blobs per image, jaw-mark colours", ("faults.glare_blobs=6", "faults.glare_tint=mark"), True),
    "mark_smear": ("blood over 60% of a left jaw mark", ("faults.mark_smear=0.6",), True),
    "plan_budget": ("20 ms planning budget", ("planning.budget_ms=20",), True),
    "cable_slip": ("left insertion slips 5 mm at 8 s", ("faults.cable_slip_m=0.005", "faults.cable_slip_at_s=8"), True),
    "fragment_slip": ("30% of grasps slip on the lift", ("faults.fragment_slip_rate=0.3",), False),
    "fragment_push": ("30% of grasps push the fragment aside", ("faults.fragment_push_rate=0.3",), False),
    "stall": ("left elbow stalls at 8 s", ("faults.stall_joint=1", "faults.stall_at_s=8"), False),
    "encoder_glitch": ("left shoulder reads 0.5 rad off once at 8 s", ("faults.encoder_glitch_rad=0.5", "faults.encoder_glitch_at_s=8"), False),
}  # fmt: skip
ALL = "all"  # every fault above together
HALTS = {"stall": 8.0, "encoder_glitch": 8.0}  # the faults that halt their arm, and when they strike [s]


def _overrides(name: str) -> tuple[str, ...]:
    if name == ALL:  # one setting per key, the last condition's (glare tinted like the marks)
        merged = {o.split("=")[0]: o for n, (_, sets, _) in CONDITIONS.items() if n != "none" for o in sets}
        return tuple(merged.values())
    return CONDITIONS[name][1]


def run_one(job: tuple[str, int, str, int, str]) -> dict[str, Any]:
    """One trial of a condition, as a row of figures (a crash is a row with its error)."""
    from autonomy.config import SimConfig
    from autonomy.events import ArmFaulted, Looked, StepExecuted
    from autonomy.harness.trial import TrialSpec, run_trial
    from autonomy.perception.calibration import StereoCalibration

    name, seed, rng, fragments, calib_path = job
    row: dict[str, Any] = {"condition": name, "seed": seed, "range": rng}
    try:
        sim = SimConfig()
        calib = StereoCalibration.load(calib_path, f"sim-stereo-{sim.rig.seed}", (sim.camera.width, sim.camera.height))
        result = run_trial(TrialSpec(2, fragments, seed, "fast", (*JITTER, *_overrides(name))), calib)
    except Exception as e:  # noqa: BLE001 - a crash is a finding, reported; the bench goes on
        row["error"] = f"{type(e).__name__}: {e}"
        return row
    m = result.metrics()
    halt_looks = None
    faulted = [e for e in result.events if isinstance(e, ArmFaulted)]
    if faulted and name in HALTS:  # the looks that saw the arm after the fault could show, up to its halt
        f, t0 = faulted[0], HALTS[name]
        steps = [e for e in result.events if isinstance(e, StepExecuted) and e.arm == f.arm]

        def shows(t: float) -> bool:  # a stalled joint shows once a step has begun with it stalled
            return name != "stall" or any(t0 <= e.t_start < t for e in steps)

        seen = [e for e in result.events if isinstance(e, Looked) and f.arm in e.grippers_seen]
        halt_looks = int(sum(t0 <= e.t <= f.t and shows(e.t) for e in seen))
    k = m["contacts_by_kind"]
    row.update(
        {
            "total": m["fragments_total"],
            "removed": m["fragments_removed"],
            "sim_s": m["sim_seconds"],
            "arm_arm": k["arm_arm"],
            "contacts": k["arm_arm"] + k["receptacle"] + k["surface_shaft_wrist"],
            "clearance_m": m["min_clearance_by_kind_m"].get("arm"),
            "labels": m["fault_labels"],
            "failures": {f: n for f, n in m["failures"].items() if n},
            "halt_looks": halt_looks,
            "faulted": [f.why for f in faulted],
            "stop": m["stop_reason"],
            "error": "",
        }
    )
    return row


def summary(rows: list[dict[str, Any]], base: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """A condition's figures over its trials; time per fragment beside the same seeds' baseline."""
    ok = [r for r in rows if not r.get("error")]
    out: dict[str, Any] = {"trials": len(rows), "crashed": len(rows) - len(ok)}
    out["removed"] = int(sum(r["removed"] for r in ok))
    out["total"] = int(sum(r["total"] for r in ok))
    out["contacts"] = int(sum(r["contacts"] for r in ok))
    out["arm_arm"] = int(sum(r["arm_arm"] for r in ok))
    clear = [r["clearance_m"] for r in ok if r["clearance_m"] is not None]
    out["min_clearance_mm"] = round(min(clear) * 1e3, 2) if clear else None
    per = [r["sim_s"] / r["removed"] for r in ok if r["removed"]]
    out["per_fragment_s"] = round(float(np.mean(per)), 2) if per else None
    ratios = [
        (r["sim_s"] / r["removed"]) / (base[r["seed"]]["sim_s"] / base[r["seed"]]["removed"])
        for r in ok
        if r["removed"] and r["seed"] in base and base[r["seed"]].get("removed")
    ]
    out["time_ratio"] = round(float(np.mean(ratios)), 3) if ratios else None
    labels: dict[str, int] = {}
    failures: dict[str, int] = {}
    for r in ok:
        for d, acc in ((r["labels"], labels), (r["failures"], failures)):
            for key, n in d.items():
                acc[key] = acc.get(key, 0) + n
    out["labels"] = {k: v for k, v in labels.items() if v}
    out["failures"] = failures
    looks = [r["halt_looks"] for r in ok if r["halt_looks"] is not None]
    out["halted"] = sum(bool(r["faulted"]) for r in ok)
    out["halt_looks_max"] = max(looks) if looks else None
    return out


def _line(name: str, s: dict[str, Any]) -> str:
    def f(v: Any, spec: str = "") -> str:
        return "-" if v is None else format(v, spec)

    holds = ", ".join(f"{k} {v}" for k, v in s["labels"].items()) or "-"
    halt = f"{s['halted']} halted, {f(s['halt_looks_max'])} look(s)" if s["halted"] else ""
    return (
        f"  {name:<15} {s['trials']:>3} {s['removed']:>4}/{s['total']:<4} {s['contacts']:>4} "
        f"{f(s['min_clearance_mm'], '.2f'):>7} {f(s['per_fragment_s'], '.2f'):>6} {f(s['time_ratio'], '.2f'):>6}  "
        f"{holds} {halt}"
    )


def report(rows: list[dict[str, Any]], names: list[str]) -> tuple[str, dict[str, Any]]:
    """The table (every trial, then each seed range apart) and the figures by condition."""
    head = "  condition       runs removed  hits  arm mm  s/frag  x none  holds (and halts)"
    lines = ["Faults: two-arm fast trials under each fault, beside the same seeds with none", head]
    figures: dict[str, Any] = {}
    for rng in ("all", "tuning", "held-out"):
        sel = [r for r in rows if rng == "all" or r["range"] == rng]
        base = {r["seed"]: r for r in sel if r["condition"] == "none" and not r.get("error")}
        if rng != "all":
            lines.append(f"  -- {rng} seeds")
        figures[rng] = {}
        for name in names:
            s = summary([r for r in sel if r["condition"] == name], base)
            figures[rng][name] = s
            if s["trials"]:
                lines.append(_line(name, s))
    lines.append("  hits: arm on arm, on the receptacle, shaft or wrist on the surface; arm mm: least true clearance")
    for name in names:
        what = "every fault above at once" if name == ALL else CONDITIONS[name][0]
        lines.append(f"  {name}: {what}")
    errors = sorted({r["error"] for r in rows if r.get("error")})
    if errors:
        lines.append("  crashes: " + "; ".join(errors))
    return "\n".join(lines), figures


def targets(figures: dict[str, Any], names: list[str]) -> dict[str, bool]:
    """Each condition's targets: no contact; every fragment removed (or, for a fault that halts
    its arm, the arm halted at the first look that saw it)."""
    out = {}
    for name in names:
        s = figures["all"][name]
        ok = s["contacts"] == 0 and s["crashed"] == 0
        if name in HALTS:
            ok = ok and s["halted"] == s["trials"] and (s["halt_looks_max"] or 0) <= 1
        elif name == ALL or CONDITIONS[name][2]:
            ok = ok and (name == ALL or s["removed"] == s["total"])
        out[name] = ok
    return out


def main(argv: list[str] | None = None) -> int:
    from autonomy.config import profile
    from autonomy.harness.rig_calibration import DEFAULT_CALIBRATION, load_or_calibrate

    p = parser("debride bench faults", __doc__)
    p.add_argument("--trials", type=int, default=4, help="trials per condition, half of them held out (default 4)")
    p.add_argument("--jobs", type=int, default=2, help="trials run at once (default 2)")
    p.add_argument("--fragments", type=int, default=4, help="fragments per trial (default 4)")
    p.add_argument("--only", help="comma-separated conditions (default: all of them, and all together)")
    p.add_argument("--calibration", help="calibration file (made there if missing; default out/calibration.json)")
    args = p.parse_args(argv)
    if args.trials < 1 or args.jobs < 1:
        p.error("--trials and --jobs must be at least 1")
    if not 1 <= args.fragments <= 12:
        p.error("--fragments must be between 1 and 12")
    if not 0 <= args.seed < HELD_OUT:
        p.error(f"--seed must be in 0..{HELD_OUT - 1} (seeds from {HELD_OUT} are held out)")
    known = [*CONDITIONS, ALL]
    names = known if args.only is None else ["none", *[n for n in args.only.split(",") if n != "none"]]
    bad = [n for n in names if n not in known]
    if bad:
        p.error(f"unknown condition(s) {', '.join(bad)}: choose from {', '.join(known)}")
    started = time.time()
    calib_path = Path(args.calibration or DEFAULT_CALIBRATION)
    load_or_calibrate(calib_path, profile("fast"), say)
    seeds = [
        (args.seed + i // 2, "tuning") if i % 2 == 0 else (HELD_OUT + i // 2, "held-out") for i in range(args.trials)
    ]
    jobs = [(n, s, r, args.fragments, str(calib_path)) for n in names for s, r in seeds]
    rows: list[dict[str, Any]] = []
    with ProcessPoolExecutor(args.jobs) as pool:
        try:
            for row in pool.map(run_one, jobs):
                rows.append(row)
                what = row.get("error") or f"{row['removed']}/{row['total']} removed, {row['contacts']} contact(s)"
                say(f"[{len(rows)}/{len(jobs)}] {row['condition']} seed {row['seed']}: {what}")
        except KeyboardInterrupt:
            say(f"stopped: {len(rows)} of {len(jobs)} trials finished; reporting those")
    text, figures = report(rows, names)
    met = targets(figures, names)
    text += "\n  targets met: " + ", ".join(f"{n} {'yes' if ok else 'NO'}" for n, ok in met.items())
    return finish(text, {"conditions": figures, "targets": met}, args.json, started)


if __name__ == "__main__":
    raise SystemExit(main())
