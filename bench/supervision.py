"""The surgeon's load: decisions per fragment under each supervision mode, the wall time per
fragment against ``auto``, and how soon a question is drawn in the console page.

    debride bench supervision [--trials N] [--delay S] [--modes M,...] [--fragments F]
                              [--calibration PATH] [--json]

A real ``debride serve`` runs two-arm ``fast`` trials at real-time pace, one after another, for
each mode (default: all five). A scripted surgeon answers every question after ``--delay``
seconds (default 1.5, a person's reaction), over the REST calls the page makes: it waits on
``GET /api/trials/{id}/pending?after=...`` and approves with ``POST .../decisions``. Meanwhile the
console page (Playwright driving Debian's chromium, with the researcher's token: it only
watches) records when it first draws each question; the time from the trial asking to the page
drawing it is reported as p50 and p99. Half the trials are on seeds from ``--seed`` (the range
the project was tuned on), half on held-out seeds from 10,000, reported apart. Targets: at most
1.0 decision per fragment under ``per-fragment``; a question visible within 100 ms (p99).
The last line with ``--json`` holds ``decisions_per_fragment`` (``per-fragment``'s) and
``visible_p99_ms``, with every mode's figures.
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import finish, parser, say

MODES = ("auto", "per-fragment", "confirm-detections", "confirm-plans", "supervised")
HELD_OUT = 10_000
OP, RE = "bench-supervision-operator", "bench-supervision-researcher"


class Surgeon(threading.Thread):
    """Answers every question of one trial after ``delay`` seconds, as a person at the console would."""

    def __init__(self, server: Any, tid: int, delay: float) -> None:
        super().__init__(name=f"surgeon-{tid}", daemon=True)
        self.server, self.tid, self.delay = server, tid, delay
        self.decisions = 0
        self.created: dict[int, float] = {}  # question id -> when the trial asked it (Unix time)
        self.done = threading.Event()

    def run(self) -> None:
        version, due = None, {}
        while not self.done.is_set():
            wait = max(0.0, min((t for t in due.values()), default=time.time() + 1.0) - time.time())
            after = "" if version is None else f"?after={version}&wait_s={min(wait, 1.0):.2f}"
            status, out = self.server.call("GET", f"/api/trials/{self.tid}/pending{after}", token="researcher")
            if status != 200:
                time.sleep(0.1)
                continue
            version = out["version"]  # type: ignore[index]
            waiting = {i["id"]: i for i in out["pending"]}  # type: ignore[index]
            for pid, item in waiting.items():
                if pid not in due:
                    self.created[pid] = item["created"]
                    due[pid] = time.time() + self.delay
            for pid in [p for p in due if p not in waiting]:
                del due[pid]  # answered, or withdrawn meanwhile
            for pid in [p for p, t in due.items() if t <= time.time()]:
                code, _ = self.server.call(
                    "POST", f"/api/trials/{self.tid}/decisions", {"pending_id": pid, "action": "approve"}
                )
                self.decisions += code == 200
                del due[pid]
            if version == 0:
                time.sleep(0.1)


def one_trial(server: Any, page: Any, mode: str, seed: int, fragments: int, delay: float) -> dict[str, Any]:
    """One two-arm trial under ``mode`` with the scripted surgeon; its figures."""
    body = {"arms": 2, "fragments": fragments, "seed": seed, "profile": "fast", "supervision": mode, "pace": 1}
    status, created = server.call("POST", "/api/trials", body)
    if status != 201:
        raise RuntimeError(f"the trial was refused: {status} {created}")
    tid = int(created["id"])  # type: ignore[index]
    server.wait_for(tid, ("running", "done", "failed", "cancelled"))
    surgeon = Surgeon(server, tid, delay)
    surgeon.start()
    while True:
        page.wait_for_timeout(250)  # the page runs meanwhile
        _, trial = server.call("GET", f"/api/trials/{tid}", token="researcher")
        if trial["status"] in ("done", "failed", "cancelled"):  # type: ignore[index]
            break
    surgeon.done.set()
    surgeon.join(timeout=5)
    drawn = page.evaluate("() => window.debrideDrawn || {}")
    visible = [drawn[f"{tid}:{pid}"] / 1000 - t for pid, t in surgeon.created.items() if f"{tid}:{pid}" in drawn]
    m = trial.get("metrics") or {}  # type: ignore[union-attr]
    return {
        "mode": mode,
        "seed": seed,
        "range": "held-out" if seed >= HELD_OUT else "tuning",
        "status": trial["status"],  # type: ignore[index]
        "fragments": fragments,
        "removed": m.get("fragments_removed", 0),
        "wall_s": m.get("wall_seconds"),
        "decisions": surgeon.decisions,
        "asked": len(surgeon.created),
        "drawn": len(visible),
        "visible_ms": [round(v * 1e3, 1) for v in visible],
        "collisions": m.get("collisions"),
    }


def summary(rows: list[dict[str, Any]], auto: float | None) -> dict[str, Any]:
    """A mode's figures over its trials (``auto``: its wall seconds per fragment, for the ratio)."""
    done = [r for r in rows if r["status"] == "done"]
    frags = sum(r["fragments"] for r in done)
    removed = sum(r["removed"] for r in done)
    wall = sum(r["wall_s"] or 0.0 for r in done)
    per = wall / removed if removed else None
    vis = [v for r in done for v in r["visible_ms"]]
    return {
        "trials": len(rows),
        "done": len(done),
        "removed": removed,
        "fragments": frags,
        "decisions": sum(r["decisions"] for r in done),
        "decisions_per_fragment": round(sum(r["decisions"] for r in done) / frags, 3) if frags else None,
        "wall_per_fragment_s": None if per is None else round(per, 2),
        "x_auto": None if per is None or not auto else round(per / auto, 2),
        "asked": sum(r["asked"] for r in done),
        "drawn": sum(r["drawn"] for r in done),
        "visible_p50_ms": round(float(np.percentile(vis, 50)), 1) if vis else None,
        "visible_p99_ms": round(float(np.percentile(vis, 99)), 1) if vis else None,
        "collisions": sum(r["collisions"] or 0 for r in done),
    }


def report(rows: list[dict[str, Any]], modes: list[str], delay: float) -> tuple[str, dict[str, Any]]:
    lines = [
        f"Supervision: two-arm fast trials at real-time pace, a scripted surgeon answering after {delay:g} s",
        "  mode                 runs removed  decisions  per frag  wall s/frag  x auto  visible p50/p99 ms",
    ]
    figures: dict[str, Any] = {}
    for rng in ("all", "tuning", "held-out"):
        sel = [r for r in rows if rng == "all" or r["range"] == rng]
        auto = summary([r for r in sel if r["mode"] == "auto"], None)["wall_per_fragment_s"]
        figures[rng] = {}
        if rng != "all":
            lines.append(f"  -- {rng} seeds")
        for mode in modes:
            s = summary([r for r in sel if r["mode"] == mode], auto)
            figures[rng][mode] = s
            if not s["trials"]:
                continue

            def f(v: Any, spec: str = "") -> str:
                return "-" if v is None else format(v, spec)

            lines.append(
                f"  {mode:<20} {s['trials']:>4} {s['removed']:>3}/{s['fragments']:<4} {s['decisions']:>9}"
                f" {f(s['decisions_per_fragment'], '.2f'):>9} {f(s['wall_per_fragment_s'], '.2f'):>12}"
                f" {f(s['x_auto'], '.2f'):>7}  {f(s['visible_p50_ms'], '.0f')}/{f(s['visible_p99_ms'], '.0f')}"
                f" ({s['drawn']}/{s['asked']} drawn)"
            )
    lines.append(
        "  decisions: the surgeon's answers (a mode asks what it asks; auto asks nothing); visible: asked -> drawn"
    )
    return "\n".join(lines), figures


def main(argv: list[str] | None = None) -> int:
    from playwright.sync_api import sync_playwright

    from autonomy.config import profile
    from autonomy.harness.rig_calibration import DEFAULT_CALIBRATION, load_or_calibrate
    from bench.api import ServerProcess
    from bench.browser import launch

    p = parser("debride bench supervision", __doc__)
    p.add_argument("--trials", type=int, default=2, help="trials per mode, half of them held out (default 2)")
    p.add_argument("--delay", type=float, default=1.5, help="the surgeon's delay before each answer [s] (default 1.5)")
    p.add_argument("--fragments", type=int, default=4, help="fragments per trial (default 4)")
    p.add_argument("--modes", help=f"comma-separated modes (default: {','.join(MODES)})")
    p.add_argument("--calibration", help="calibration file (made there if missing; default out/calibration.json)")
    args = p.parse_args(argv)
    modes = args.modes.split(",") if args.modes else list(MODES)
    bad = [m for m in modes if m not in MODES]
    if bad:
        p.error(f"--modes: no mode {', '.join(bad)}; choose from {', '.join(MODES)}")
    if args.trials < 1 or not 1 <= args.fragments <= 12 or not 0 <= args.delay <= 30:
        p.error("--trials must be at least 1, --fragments 1-12, --delay 0-30 s")
    if not 0 <= args.seed < HELD_OUT:
        p.error(f"--seed must be in 0..{HELD_OUT - 1} (seeds from {HELD_OUT} are held out)")
    started = time.time()
    calib_path = Path(args.calibration) if args.calibration else DEFAULT_CALIBRATION
    load_or_calibrate(calib_path, profile("fast"), say)
    half = (args.trials + 1) // 2
    seeds = [args.seed + k for k in range(half)] + [HELD_OUT + args.seed + k for k in range(args.trials - half)]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as folder:
        server = ServerProcess(Path(folder), calib_path, OP, RE, console=True).start()
        try:
            with sync_playwright() as pw:
                browser = launch(pw)
                page = browser.new_page(viewport={"width": 1400, "height": 1200})  # type: ignore[attr-defined]
                page.on("pageerror", lambda e: say(f"  the page: {e}"))
                page.goto(f"http://127.0.0.1:{server.port}/")
                page.fill("#token", RE)
                page.dispatch_event("#token", "change")
                page.wait_for_selector("#role.researcher")
                for mode in modes:
                    for seed in seeds:
                        row = one_trial(server, page, mode, seed, args.fragments, args.delay)
                        rows.append(row)
                        say(
                            f"[{len(rows)}/{len(modes) * len(seeds)}] {mode} seed {seed}: {row['removed']}/{row['fragments']}"
                            f" removed, {row['decisions']} decisions, {row['drawn']}/{row['asked']} drawn"
                        )
                browser.close()  # type: ignore[attr-defined]
        finally:
            server.stop()
    text, figures = report(rows, modes, args.delay)
    pf = figures["all"].get("per-fragment", {})
    vis = [v for r in rows for v in r["visible_ms"]]
    result = {
        "decisions_per_fragment": pf.get("decisions_per_fragment"),
        "visible_p99_ms": round(float(np.percentile(vis, 99)), 1) if vis else None,
        "visible_p50_ms": round(float(np.percentile(vis, 50)), 1) if vis else None,
        "delay_s": args.delay,
        "modes": figures,
        "trials": rows,
    }
    return finish(text, result, args.json, started)
