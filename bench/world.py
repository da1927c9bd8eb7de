"""World benchmark: render time per stereo pair, raw-kinematics error, error against travel.

    debride bench world [--seed S] [--renders N] [--moves M] [--json] [--plot PNG]

Figures are measured in one run, side by side with their targets. With --json the last line is
one JSON object. Rendering is timed on one core (OpenCV's thread pool set to one thread).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from autonomy.sim.error_stats import TRAVEL_CM, raw_errors, travel_errors
from autonomy.sim.world import SimWorld
from bench.common import finish, parser, say

RENDER_TARGET_MS = 30.0


def render_times(seed: int, renders: int) -> np.ndarray:
    """Seconds per stereo pair over scenes of the given seed, arms in view."""
    cv2.setNumThreads(1)
    world = SimWorld(seed=seed)
    world.render()  # warm-up
    times = []
    for _ in range(renders):
        t0 = time.perf_counter()
        world.render()
        times.append(time.perf_counter() - t0)
    return np.array(times)


def run(seed: int = 0, renders: int = 50, moves: int = 60) -> dict[str, object]:
    say(f"[1/3] timing {renders} stereo renders")
    t = render_times(seed, renders)
    say(f"[2/3] raw kinematic error at {moves} configurations per arm")
    pos, ang = raw_errors(samples=moves, seed=seed)
    pos_reg, _ = raw_errors(samples=moves, seed=seed, registered=True)
    say(f"[3/3] error against travel over {moves} moves per arm")
    travel = travel_errors(moves=moves, seed=seed)
    return {
        "seed": seed,
        "render_ms_median": float(np.median(t) * 1e3),
        "render_ms_p95": float(np.percentile(t, 95) * 1e3),
        "render_target_ms": RENDER_TARGET_MS,
        "raw_tip_error_mm": float(pos.mean() * 1e3),
        "raw_tip_error_registered_mm": float(pos_reg.mean() * 1e3),
        "raw_orientation_error_deg": float(np.degrees(ang.mean())),
        "travel_cm": [0.0, *TRAVEL_CM],
        "tip_error_since_start_mm": [0.0] + [travel[d] * 1e3 for d in TRAVEL_CM],
    }


def report(res: dict[str, object]) -> str:
    r = res
    lines = [
        "world benchmark",
        f"  render, one stereo pair 1280x960 (one core): median {r['render_ms_median']:.1f} ms, p95 {r['render_ms_p95']:.1f} ms"
        f"  (target <= {RENDER_TARGET_MS:.0f} ms: {r['render_ms_median'] / RENDER_TARGET_MS:.2f} of it)",
        f"  raw kinematics vs truth: {r['raw_tip_error_mm']:.1f} mm, {r['raw_orientation_error_deg']:.1f} deg mean"
        f" (nominal mount; {r['raw_tip_error_registered_mm']:.1f} mm with the bases registered; Mahler et al. 2014: 26 mm, 20.6 deg)",
        "  tip error change since the start of a move (bases registered; paper's MPC step 2.5 cm):",
    ]
    travel = r["tip_error_since_start_mm"]
    assert isinstance(travel, list)
    ref = travel[1]
    for d, e in zip(r["travel_cm"], travel):  # type: ignore[call-overload]
        ratio = f"  ({e / ref:.1f}x the 2.5 cm figure)" if d > 2.5 else ""
        lines.append(f"    after {d:5.1f} cm: {e:5.2f} mm{ratio}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench world", __doc__)
    p.add_argument("--renders", type=int, default=50, help="stereo pairs to time (default 50)")
    p.add_argument("--moves", type=int, default=60, help="moves per arm for the error statistics (default 60)")
    p.add_argument("--plot", metavar="PNG", help="write a chart of the error against travel")
    a = p.parse_args(argv)
    if a.renders < 1 or a.moves < 1:
        p.error("--renders and --moves must be at least 1")
    res = run(a.seed, a.renders, a.moves)
    if a.plot:
        from bench.plot import line_chart

        line_chart(
            a.plot,
            "Tip error change since the last look (cables; bases registered)",
            "travel since the start of the move [cm]",
            "error [mm]",
            [("raw kinematics, exact at the start", res["travel_cm"], res["tip_error_since_start_mm"])],  # type: ignore[list-item]
            band=(0.0, 2.0),
        )
        say(f"wrote {a.plot}")
    return finish(report(res), res, a.json)


if __name__ == "__main__":
    raise SystemExit(main())
