"""Console benchmark: the 3D scene's update rate and the browser's frame rate while a two-arm
trial runs at real-time pace.

    debride bench scene [--seconds S] [--seed S] [--json]

A real ``debride serve`` with its console, a two-arm trial at pace 1, and the viser page open
in headless chromium (software WebGL: no GPU here). Measured over the same seconds, side by
side: snapshots the trial's feed produced, snapshots the scene drew (server side, per wall
second), websocket messages the browser received, and frames the browser drew
(requestAnimationFrame), with the page's own main-thread time per frame.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from bench.api import ServerProcess
from bench.browser import launch
from bench.common import finish, parser, say

COUNT_FRAMES = """
(seconds) => new Promise((done) => {
  const t = [];
  const tick = (now) => { t.push(now); if (now - t[0] < seconds * 1000) requestAnimationFrame(tick); else done(t); };
  requestAnimationFrame(tick);
})
"""


def run(seed: int = 0, seconds: float = 10.0, calibration: Path | None = None) -> dict[str, object]:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as d:
        server = ServerProcess(Path(d), calibration, console=True).start()
        try:
            say("[1/3] warming up (the first trial loads the calibration)")
            _, created = server.call("POST", "/api/trials", {"arms": 1, "fragments": 0, "seed": seed})
            server.wait_for(created["id"], ("done", "failed"))  # type: ignore[index]
            say("[2/3] a two-arm trial at real-time pace, the scene open in chromium")
            body = {"arms": 2, "fragments": 6, "seed": seed, "profile": "fast", "pace": 1.0}
            _, created = server.call("POST", "/api/trials", body)
            tid = created["id"]  # type: ignore[index]
            server.wait_for(tid, ("running",))
            with sync_playwright() as p:
                browser = launch(p)
                page = browser.new_page(viewport={"width": 1280, "height": 800})  # type: ignore[attr-defined]
                messages: list[float] = []
                page.on("websocket", lambda ws: ws.on("framereceived", lambda _f: messages.append(time.perf_counter())))
                page.goto(f"http://127.0.0.1:{server.viser_port}/")
                page.wait_for_timeout(3000)  # connected, the initial scene received
                say(f"[3/3] measuring for {seconds:.0f} s, then {seconds / 2:.0f} s at a quarter of the pixels")
                _, before = server.call("GET", "/api/console", token="researcher")
                t0 = time.perf_counter()
                stamps = page.evaluate(COUNT_FRAMES, seconds)
                t1 = time.perf_counter()
                _, after = server.call("GET", "/api/console", token="researcher")
                page.set_viewport_size({"width": 640, "height": 400})  # is the browser bound by its pixels?
                page.wait_for_timeout(500)
                small = page.evaluate(COUNT_FRAMES, seconds / 2)
                browser.close()  # type: ignore[attr-defined]
            _, trial = server.call("GET", f"/api/trials/{tid}", token="researcher")
            server.call("POST", f"/api/trials/{tid}/cancel")
        finally:
            server.stop()
    gaps = [b - a for a, b in zip(stamps[:-1], stamps[1:])]
    drawn = int(after["frames"]) - int(before["frames"])  # type: ignore[index]
    received = sum(t0 <= m <= t1 for m in messages)
    return {
        "seconds": t1 - t0,
        "scene_updates_hz": drawn / (t1 - t0),
        "scene_rate_hz_reported": float(after["rate_hz"]),  # type: ignore[index]
        "browser_messages_hz": received / (t1 - t0),
        "browser_fps": (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0) if len(stamps) > 1 else 0.0,
        "browser_frame_p95_ms": sorted(gaps)[int(0.95 * (len(gaps) - 1))] if gaps else float("nan"),
        "browser_fps_640x400": (len(small) - 1) / ((small[-1] - small[0]) / 1000.0) if len(small) > 1 else 0.0,
        "trial_status_during": trial["status"],  # type: ignore[index]
    }


def report(r: dict[str, object]) -> str:
    return "\n".join(
        [
            "Console while a two-arm trial runs at real-time pace (server, trial and browser on the same 2 cores;"
            " software WebGL)",
            f"  scene updates drawn (server):   {r['scene_updates_hz']:5.1f} Hz (target >= 30)",
            f"  websocket messages to browser:  {r['browser_messages_hz']:5.1f} per s",
            f"  browser frames drawn, 1280x800: {r['browser_fps']:5.1f} fps, p95 frame {r['browser_frame_p95_ms']:.0f} ms",
            f"  browser frames drawn, 640x400:  {r['browser_fps_640x400']:5.1f} fps"
            f" ({r['browser_fps_640x400'] / max(r['browser_fps'], 1e-9):.1f}x: bound by drawing pixels in software)",
            f"  over {r['seconds']:.1f} s; the trial was {r['trial_status_during']} throughout",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench scene", __doc__)
    p.add_argument("--seconds", type=float, default=10.0, help="how long to measure (default 10)")
    p.add_argument("--calibration", help="calibration file (default out/calibration.json; made if missing)")
    a = p.parse_args(argv)
    if a.seconds <= 0:
        p.error("--seconds must be positive")
    started = time.time()
    r = run(a.seed, a.seconds, Path(a.calibration) if a.calibration else None)
    return finish(report(r), r, a.json, started)


if __name__ == "__main__":
    raise SystemExit(main())
