"""E-stops at random moments of two-arm trials at real-time pace, with the true arms watched from
outside the trial: how long after the e-stop's HTTP answer the arms last moved, and how far.

A real server (``debride serve``) runs the trials; each trial's process records every change of
a true joint with its wall time (``autonomy.harness.truth_tap``, switched on for this benchmark
only). Moments: moving and planning (auto trials, a random moment), waiting for a person
(``confirm-plans``, with a plan pending), calibrating the rig (a server with no calibration yet),
and right after a server restart. Targets: no motion starts after the answer, tip travel after it
<= 1 mm, last motion <= 20 ms after it (p99). Held-out: the trials' seeds are drawn from 10000 on
for odd stops and from 0 for even ones, and reported apart.

    debride bench estop [--n 50] [--seed S] [--calibration FILE] [--json]
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autonomy.harness.truth_tap import read_tap
from bench.api import ServerProcess
from bench.common import finish, parser, say

TRIAL = {"arms": 2, "fragments": 4, "profile": "fast", "pace": 1.0}
GAP_S = 0.1  # wall seconds without a change of any true joint: the arms were still
HELD_OUT = 10000


@dataclass
class Stop:
    moment: str
    seed: int
    held_out: bool
    last_motion_ms: float  # from the HTTP answer to the last change of any true joint (0: none after)
    travel_mm: float  # the largest tip travel after the answer
    started_after: bool  # a motion began after the answer
    response_ms: float  # the e-stop's HTTP round trip
    status: str  # the trial's status after the stop
    moving: bool  # a true joint changed within GAP_S before the answer (the arms were moving)
    halted_before_ms: float  # how long before the answer the last change came [ms] (0 if after)
    records: int  # changes of the true arms the trial recorded


def measure(tap: Path, t_answer: float, moment: str, seed: int, response_ms: float, status: str) -> Stop:
    rows = read_tap(tap)
    held_out = seed >= HELD_OUT
    if len(rows) == 0:
        return Stop(moment, seed, held_out, 0.0, 0.0, False, response_ms, status, False, 0.0, 0)
    wall = rows[:, 0]
    after = wall > t_answer
    before = np.flatnonzero(~after)
    ref = rows[before[-1]] if len(before) else rows[0]
    last = (float(wall[after][-1]) - t_answer) * 1e3 if after.any() else 0.0
    travel = 0.0
    for r in rows[after]:
        travel = max(travel, float(np.linalg.norm(r[2:5] - ref[2:5])), float(np.linalg.norm(r[5:8] - ref[5:8])))
    gaps = np.diff(np.concatenate([[ref[0] if len(before) else -np.inf], wall[after]]))
    started = bool(after.any() and (gaps > GAP_S).any())
    lead = (t_answer - float(wall[before[-1]])) * 1e3 if len(before) and not after.any() else 0.0
    moving = bool(len(before)) and t_answer - float(wall[before[-1]]) < GAP_S + response_ms / 1e3
    return Stop(moment, seed, held_out, last, travel * 1e3, started, response_ms, status, moving, lead, len(rows))


def _estop(server: ServerProcess) -> tuple[float, float]:
    """Press the e-stop; (the monotonic time its answer came, the round trip [ms])."""
    t0 = time.monotonic()
    status, out = server.call("POST", "/api/estop")
    t1 = time.monotonic()
    if status != 200:
        raise RuntimeError(f"POST /api/estop: {status} {out}")
    return t1, (t1 - t0) * 1e3


def _release(server: ServerProcess) -> None:
    server.call("POST", "/api/estop/reset")
    server.call("POST", "/api/queue/resume")


def _start(server: ServerProcess, seed: int, supervision: str = "auto") -> int:
    status, created = server.call("POST", "/api/trials", {**TRIAL, "seed": seed, "supervision": supervision})
    if status != 201:
        raise RuntimeError(f"POST /api/trials: {status} {created}")
    return int(created["id"])  # type: ignore[index]


def _ended(server: ServerProcess, tid: int) -> str:
    return str(server.wait_for(tid, ("done", "failed", "cancelled"), timeout=120)["status"])


def _one(server: ServerProcess, taps: Path, moment: str, seed: int, rng: np.random.Generator) -> Stop:
    tid = _start(server, seed, "confirm-plans" if moment == "waiting" else "auto")
    server.wait_for(tid, ("running",), timeout=120)
    if moment == "waiting":  # a plan waits for a person: the arm it is about stands, the other may move
        t0 = time.time()
        while time.time() - t0 < 60:
            _, pending = server.call("GET", f"/api/trials/{tid}/pending", token="researcher")
            items = pending.get("pending", []) if isinstance(pending, dict) else []
            plans = [p for p in items if p["kind"] == "plan"]
            if plans:
                break
            for p in items:  # detections: approve, so that a plan comes
                server.call("POST", f"/api/trials/{tid}/decisions", {"pending_id": p["id"], "action": "approve"})
            time.sleep(0.05)
        time.sleep(float(rng.uniform(0.0, 0.5)))
    else:
        time.sleep(float(rng.uniform(0.3, 1.5) if moment == "restart" else rng.uniform(1.0, 12.0)))
    t_answer, rtt = _estop(server)
    status = _ended(server, tid)
    stop = measure(taps / f"trial-{tid}.tap", t_answer, moment, seed, rtt, status)
    _release(server)
    return stop


def _calibrating(folder: Path, taps: Path, seed: int, rng: np.random.Generator) -> Stop:
    """A server with no calibration: its first trial calibrates the rig; stopped during it."""
    server = ServerProcess(
        folder / "uncalibrated", folder / "uncalibrated" / "calibration.json", env={"DEBRIDE_RIG_CACHE": "off"}
    )  # no calibration kept for the rig either: it calibrates
    (folder / "uncalibrated").mkdir()
    server.start()
    try:
        tid = _start(server, seed)
        time.sleep(float(rng.uniform(2.0, 20.0)))
        t_answer, rtt = _estop(server)
        status = _ended(server, tid)
        return measure(taps / "calibration.tap", t_answer, "calibrating", seed, rtt, status)
    finally:
        server.stop()


def run(n: int = 50, seed: int = 0, calibration: Path | None = None) -> list[Stop]:
    rng = np.random.default_rng(seed)
    stops: list[Stop] = []
    with tempfile.TemporaryDirectory() as d:
        folder, taps = Path(d), Path(d) / "taps"
        taps.mkdir()
        os.environ["DEBRIDE_TRUTH_TAP"] = str(taps)  # the servers' trial processes record the true arms
        server = ServerProcess(folder, calibration).start()
        try:
            say("warming up: the first trial loads the calibration")
            tid = _start(server, seed)
            _ended(server, tid)
            for k in range(n):
                s = seed + k // 2 + (HELD_OUT if k % 2 else 0)
                moment = ("moving", "moving", "waiting", "restart", "moving")[k % 5]
                if moment == "restart":
                    server.stop()
                    server.start()
                stop = _one(server, taps, moment, s, rng)
                stops.append(stop)
                say(
                    f"[{k + 1}/{n}] {moment:8s} seed {s}: last motion {stop.last_motion_ms:5.1f} ms after the answer,"
                    f" tip travel {stop.travel_mm:.3f} mm{', A MOVE STARTED AFTER' if stop.started_after else ''}"
                    f" (arms {'moving' if stop.moving else 'still'}, last change {stop.halted_before_ms:.0f} ms before"
                    f" the answer, {stop.records} changes recorded; answer {stop.response_ms:.0f} ms; {stop.status})"
                )
        finally:
            server.stop()
        say("an e-stop while the rig calibrates (a server with no calibration yet)")
        stops.append(_calibrating(folder, taps, seed, rng))
        say(f"  calibrating: last motion {stops[-1].last_motion_ms:.1f} ms, trial {stops[-1].status}")
        os.environ.pop("DEBRIDE_TRUTH_TAP", None)
    return stops


def figures(stops: list[Stop]) -> dict[str, object]:
    def part(sel: list[Stop]) -> dict[str, object]:
        if not sel:
            return {"stops": 0}
        last = np.array([s.last_motion_ms for s in sel])
        return {
            "stops": len(sel),
            "moves_started_after": int(sum(s.started_after for s in sel)),
            "tip_travel_max_mm": float(max(s.travel_mm for s in sel)),
            "last_motion_p50_ms": float(np.percentile(last, 50)),
            "last_motion_p99_ms": float(np.percentile(last, 99)),
            "response_p99_ms": float(np.percentile([s.response_ms for s in sel], 99)),
            "not_cancelled": int(sum(s.status != "cancelled" for s in sel)),
            "moving_at_stop": int(sum(s.moving for s in sel)),
        }

    out = part(stops)
    out["held_out"] = part([s for s in stops if s.held_out])
    out["tuning"] = part([s for s in stops if not s.held_out])
    out["by_moment"] = {m: part([s for s in stops if s.moment == m]) for m in sorted({s.moment for s in stops})}
    return out


def report(f: dict[str, object]) -> str:
    lines = ["E-stop: the true arms after the e-stop's HTTP answer (targets: no move starts; <= 1 mm; p99 <= 20 ms)"]
    rows = [("all", f), ("tuning seeds", f["tuning"]), ("held-out seeds", f["held_out"])]
    rows += [(m, v) for m, v in f["by_moment"].items()]  # type: ignore[attr-defined]
    for name, r in rows:
        if not r["stops"]:  # type: ignore[index]
            continue
        lines.append(
            f"  {name:15s} {r['stops']:3d} stops: last motion p50 {r['last_motion_p50_ms']:5.1f} ms, p99"  # type: ignore[index]
            f" {r['last_motion_p99_ms']:5.1f} ms; tip travel max {r['tip_travel_max_mm']:.3f} mm;"  # type: ignore[index]
            f" moves started after {r['moves_started_after']}; answer p99 {r['response_p99_ms']:.0f} ms;"  # type: ignore[index]
            f" arms moving at {r['moving_at_stop']}"  # type: ignore[index]
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench estop", __doc__)
    p.add_argument("--n", type=int, default=50, help="e-stops in trials (default 50), and one while calibrating")
    p.add_argument("--calibration", help="calibration file (default out/calibration.json; made if missing)")
    a = p.parse_args(argv)
    if a.n < 1:
        p.error("--n must be at least 1")
    started = time.time()
    f = figures(run(a.n, a.seed, Path(a.calibration) if a.calibration else None))
    return finish(report(f), f, a.json, started)


if __name__ == "__main__":
    raise SystemExit(main())
