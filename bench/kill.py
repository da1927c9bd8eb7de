"""SIGKILL the server at random moments and check what survives: every event the API had
returned, the database's integrity, no robot process outliving its server, no ended trial
changing afterwards.

Moments: while it starts, while the first trial calibrates the rig (a server with no
calibration), during a trial, and right after a decision is posted. After each kill the server
is started again on the same database and checked: the events seen are all there unchanged,
``PRAGMA integrity_check`` is ok, every robot process of the killed server had ended within
100 ms, and no trial that had ended (or was failed by the restart) changes status later.

    debride bench kill [--n 100] [--seed S] [--calibration FILE] [--json]
"""

from __future__ import annotations

import signal
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.api import ServerProcess
from bench.common import finish, parser, say

ORPHAN_S = 0.1  # a robot process may outlive its server by this much
MOMENTS = ("trial", "decision", "start", "trial", "calibrating")


def _robot_processes(pid: int) -> list[int]:
    """The robot processes (multiprocessing spawns) whose parent is ``pid``."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmd = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == pid and b"spawn_main" in cmd:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _kill(server: ServerProcess) -> tuple[int, float]:
    """SIGKILL the server; (robot processes that outlived it by more than ORPHAN_S, the longest [s])."""
    assert server.proc is not None
    children = _robot_processes(server.proc.pid)
    server.proc.send_signal(signal.SIGKILL)
    t0 = time.monotonic()
    server.proc.wait()
    longest, orphans = 0.0, 0
    for c in children:
        while _alive(c) and time.monotonic() - t0 < 5.0:
            time.sleep(0.002)
        lived = time.monotonic() - t0
        longest = max(longest, lived if _alive(c) is False else 5.0)
        orphans += int(lived > ORPHAN_S or _alive(c))
    return orphans, longest


def _events(server: ServerProcess, tid: int) -> dict[int, dict]:  # type: ignore[type-arg]
    _, page = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token="researcher")
    return {e["seq"]: e for e in page.get("events", [])} if isinstance(page, dict) else {}  # type: ignore[union-attr]


def run(n: int = 100, seed: int = 0, calibration: Path | None = None) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    counts = {"kills": 0, "events_lost": 0, "events_checked": 0, "integrity_failures": 0, "orphans": 0, "rewritten": 0}
    longest = 0.0
    by_moment: dict[str, int] = {}
    ended: dict[int, str] = {}  # every trial that had ended, and how
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        server = ServerProcess(folder, calibration).start()
        for k in range(n):
            moment = MOMENTS[k % len(MOMENTS)]
            seen: dict[int, dict] = {}  # type: ignore[type-arg]
            tid = None
            if moment == "start":
                server.stop(signal.SIGKILL)
                server.launch()  # started, and killed before (or just as) it answers
                time.sleep(float(rng.uniform(0.05, 1.5)))
            elif moment == "calibrating":
                server.stop(signal.SIGKILL)
                bare = ServerProcess(folder, folder / "never-calibrated.json")
                bare.port = server.port
                server = bare.start()
                server.call("POST", "/api/queue/resume")
                _, created = server.call("POST", "/api/trials", {"arms": 2, "fragments": 2, "seed": k})
                tid = int(created["id"])  # type: ignore[index]
                time.sleep(float(rng.uniform(0.5, 6.0)))
            else:
                server.call("POST", "/api/queue/resume")
                body = {"arms": 2, "fragments": 4, "seed": int(seed + k), "profile": "fast", "pace": 4.0}
                if moment == "decision":
                    body["supervision"] = "confirm-plans"
                _, created = server.call("POST", "/api/trials", body)
                tid = int(created["id"])  # type: ignore[index]
                server.wait_for(tid, ("running", "done", "failed"), timeout=120)
                t_end = time.time() + float(rng.uniform(0.5, 6.0))
                while time.time() < t_end:
                    seen.update(_events(server, tid))
                    if moment == "decision":
                        _, pending = server.call("GET", f"/api/trials/{tid}/pending", token="researcher")
                        items = pending.get("pending", []) if isinstance(pending, dict) else []
                        if items:
                            decision = {"pending_id": items[0]["id"], "action": "approve"}
                            server.call("POST", f"/api/trials/{tid}/decisions", decision)
                            seen.update(_events(server, tid))
                            break
                    time.sleep(0.05)
            orphans, lived = _kill(server)
            counts["kills"] += 1
            counts["orphans"] += orphans
            longest = max(longest, lived)
            by_moment[moment] = by_moment.get(moment, 0) + 1
            con = sqlite3.connect(folder / "d.sqlite")
            ok = con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
            con.close()
            counts["integrity_failures"] += int(not ok)
            if moment == "calibrating":  # back to the calibrated server
                server = ServerProcess(folder, calibration)
            server.start()
            stored = _events(server, tid) if tid is not None else {}
            lost = sum(1 for seq, e in seen.items() if stored.get(seq) != e)
            counts["events_lost"] += lost
            counts["events_checked"] += len(seen)
            time.sleep(0.3)  # a late writer, were there one, would write now
            _, listing = server.call("GET", "/api/trials?limit=1000", token="researcher")
            now = {t["id"]: t["status"] for t in listing["trials"]}  # type: ignore[index]
            counts["rewritten"] += sum(1 for i, s in ended.items() if now.get(i) != s)
            if tid is not None and stored and len(_events(server, tid)) != len(stored):
                counts["rewritten"] += 1  # events written to a trial after its server died
            ended.update({i: s for i, s in now.items() if s in ("done", "failed", "cancelled")})
            say(
                f"[{k + 1}/{n}] killed during {moment:11s}: {lost} of {len(seen)} events lost,"
                f" integrity {'ok' if ok else 'FAILED'}, {orphans} orphan(s), robot processes gone in"
                f" {lived * 1e3:.0f} ms"
            )
        server.stop()
    return {**counts, "longest_robot_process_after_kill_ms": longest * 1e3, "by_moment": by_moment}


def report(r: dict[str, object]) -> str:
    return (
        f"Kill: {r['kills']} SIGKILLs of the server ({r['by_moment']})\n"
        f"  events lost {r['events_lost']} of {r['events_checked']} seen; integrity failures"
        f" {r['integrity_failures']}; orphans {r['orphans']} (robot processes gone at most"
        f" {r['longest_robot_process_after_kill_ms']:.0f} ms after their server; target <= 100 ms);"
        f" trials rewritten after they ended {r['rewritten']}"
    )


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench kill", __doc__)
    p.add_argument("--n", type=int, default=100, help="kills (default 100)")
    p.add_argument("--calibration", help="calibration file (default out/calibration.json; made if missing)")
    a = p.parse_args(argv)
    if a.n < 1:
        p.error("--n must be at least 1")
    started = time.time()
    r = run(a.n, a.seed, Path(a.calibration) if a.calibration else None)
    return finish(report(r), r, a.json, started)


if __name__ == "__main__":
    raise SystemExit(main())
