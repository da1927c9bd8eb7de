"""API benchmark: status and events latency under 50 concurrent clients while a trial runs,
and how much the trial slows under that load.

    debride bench api [--clients N] [--period S] [--seed S] [--json]

One run, side by side: the same trial (fixed compute charges, so the robot's work is the same)
runs once with nobody asking and once while N clients poll ``GET /api/trials/{id}`` and
``GET /api/trials/{id}/events?after=...``, each every ``--period`` seconds (0.5 s by default,
as the console's page does; 0: as fast as answers come, a stress test whose latency is the
number of clients over the server's throughput). Figures: p50 and p99 latency per endpoint,
requests served, and the trial's wall time under load over its time alone. The server is a
real ``debride serve`` in its own process, on a free port. Targets (issue: speed): status and
events p99 at most 50 ms under 50 polling clients, the trial at most 1.2x slower.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np

from bench.common import finish, parser, say

OP, RE = "bench-operator-token", "bench-researcher-token"
TRIAL = {"arms": 1, "fragments": 6, "profile": "paper", "overrides": ["execution.compute_charge=fixed"]}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """``debride serve`` in a subprocess on a free port, with known tokens (tests use it too)."""

    def __init__(
        self,
        folder: Path,
        calibration: Path | None,
        operator: str = OP,
        researcher: str = RE,
        console: bool = False,
        env: dict[str, str] | None = None,
    ) -> None:
        self.folder, self.calibration = Path(folder), calibration
        self.env = env or {}  # more environment for the server (DEBRIDE_RIG_CACHE=off: calibrate for real)
        self.tokens = (operator, researcher)
        self.port = free_port()
        self.viser_port = free_port() if console else None
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout_s: float = 90.0) -> ServerProcess:
        """Start the server and wait until it answers (a loaded machine's imports and rig can take
        tens of seconds); a server that exits first is reported with the end of its stderr."""
        self.launch()
        assert self.proc is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with {self.proc.returncode}: {self.stderr_tail()}")
            try:
                if self.call("GET", "/api/health")[0] == 200:
                    return self
            except OSError:
                pass
            time.sleep(0.05)
        raise RuntimeError(f"the server did not answer in {timeout_s:.0f} s: {self.stderr_tail()}")

    def stderr_tail(self, chars: int = 2000) -> str:
        """The end of the server's stderr so far (it is written to a file in the folder)."""
        path = self.folder / "server.stderr"
        return path.read_text(errors="replace")[-chars:] if path.exists() else "(no stderr)"

    def launch(self) -> None:
        """Start the server's process, without waiting for it."""
        env = {**os.environ, "DEBRIDE_OPERATOR_TOKEN": self.tokens[0], "DEBRIDE_RESEARCHER_TOKEN": self.tokens[1]}
        env.update(self.env)
        cmd = [
            sys.executable,
            "-m",
            "server.cli",
            "serve",
            "--port",
            str(self.port),
            "--db",
            str(self.folder / "d.sqlite"),
        ]
        if self.calibration is not None:
            cmd += ["--calibration", str(self.calibration)]
        cmd += ["--viser-port", str(self.viser_port)] if self.viser_port is not None else ["--no-console"]
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.folder / "server.stderr", "wb") as err:  # the child keeps its own handle
            self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err)

    def stop(self, sig: int = signal.SIGTERM) -> None:
        assert self.proc is not None
        self.proc.send_signal(sig)
        self.proc.wait(timeout=30)

    def call(self, method: str, path: str, body: object = None, token: str | None = "operator") -> tuple[int, object]:
        """(status, JSON body or text); ``token`` is ``operator``, ``researcher``, None or a literal token."""
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if token is not None:
            value = {"operator": self.tokens[0], "researcher": self.tokens[1]}.get(token, token)
            req.add_header("Authorization", f"Bearer {value}")
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                raw, status, ctype = r.read().decode(), r.status, r.headers.get("content-type", "")
        except urllib.error.HTTPError as e:
            raw, status, ctype = e.read().decode(), e.code, e.headers.get("content-type", "")
        return status, (json.loads(raw) if "json" in ctype else raw)

    def wait_for(self, tid: int, statuses: tuple[str, ...], timeout: float = 600.0) -> dict:  # type: ignore[type-arg]
        t0 = time.time()
        while time.time() - t0 < timeout:
            status, trial = self.call("GET", f"/api/trials/{tid}", token="researcher")
            if status != 200:
                raise RuntimeError(f"GET /api/trials/{tid}: {status} {trial}")
            if trial["status"] in statuses:  # type: ignore[index]
                return trial  # type: ignore[return-value]
            time.sleep(0.1)
        raise TimeoutError(f"trial {tid} did not reach {statuses}")


def _run_trial(server: ServerProcess, seed: int) -> tuple[int, float]:
    status, created = server.call("POST", "/api/trials", {**TRIAL, "seed": seed})
    if status != 201:
        raise RuntimeError(f"POST /api/trials: {status} {created}")
    tid = int(created["id"])  # type: ignore[index]
    server.wait_for(tid, ("running", "done", "failed"))
    return tid, time.time()


def _client(
    server: ServerProcess, tid: int, stop: threading.Event, out: dict[str, list[float]], period: float, phase: float
) -> None:
    last = 0
    stop.wait(phase)  # the clients' polls spread over the period, as pages opened at different times
    while not stop.is_set():
        round_start = time.perf_counter()
        t0 = time.perf_counter()
        server.call("GET", f"/api/trials/{tid}", token="researcher")
        out["status"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        _, page = server.call("GET", f"/api/trials/{tid}/events?after={last}&limit=200", token="researcher")
        out["events"].append(time.perf_counter() - t0)
        last = int(page.get("last_seq", last)) if isinstance(page, dict) else last
        if period > 0:
            stop.wait(max(period - (time.perf_counter() - round_start), 0.0))


def run(seed: int = 0, clients: int = 50, calibration: Path | None = None, period: float = 0.5) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as d:
        server = ServerProcess(Path(d), calibration).start()
        try:
            say("[1/3] warming up (the first trial loads the calibration)")
            tid, _ = _run_trial(server, seed)
            server.wait_for(tid, ("done", "failed"))
            say("[2/3] the trial alone")
            tid, _ = _run_trial(server, seed)
            alone = server.wait_for(tid, ("done", "failed"))
            say(f"[3/3] the same trial with {clients} clients polling")
            tid, _ = _run_trial(server, seed)
            stop = threading.Event()
            lat: dict[str, list[float]] = {"status": [], "events": []}
            threads = [
                threading.Thread(
                    target=_client, args=(server, tid, stop, lat, period, period * k / clients), daemon=True
                )
                for k in range(clients)
            ]
            for th in threads:
                th.start()
            loaded = server.wait_for(tid, ("done", "failed"))
            stop.set()
            for th in threads:
                th.join(timeout=30)
        finally:
            server.stop()
    t_alone = float(alone["metrics"]["wall_seconds"])  # type: ignore[index]
    t_loaded = float(loaded["metrics"]["wall_seconds"])  # type: ignore[index]
    same = alone["metrics"]["sim_seconds"] == loaded["metrics"]["sim_seconds"]  # type: ignore[index]
    out: dict[str, object] = {
        "clients": clients,
        "period_s": period,
        "trial_alone_s": t_alone,
        "trial_loaded_s": t_loaded,
    }
    out["slowdown"] = t_loaded / t_alone
    out["same_trial"] = bool(same)
    for k, v in lat.items():
        a = np.array(v) * 1e3
        out[f"{k}_p50_ms"] = float(np.percentile(a, 50))
        out[f"{k}_p99_ms"] = float(np.percentile(a, 99))
        out[f"{k}_requests"] = len(v)
    return out


def report(r: dict[str, object]) -> str:
    lines = [
        f"API under load: {r['clients']} clients polling"
        + (f" every {r['period_s']:g} s" if r["period_s"] else " as fast as answers come")
        + " while a trial runs (on the same 2 cores as the server and the trial)"
    ]
    for k in ("status", "events"):
        lines.append(
            f"  {k:7s} p50 {r[f'{k}_p50_ms']:7.1f} ms   p99 {r[f'{k}_p99_ms']:7.1f} ms   ({r[f'{k}_requests']} requests)"
        )
    lines.append(
        f"  trial wall time: alone {r['trial_alone_s']:.1f} s, under load {r['trial_loaded_s']:.1f} s"
        f" ({r['slowdown']:.2f}x); same trial both times: {'yes' if r['same_trial'] else 'NO'}"
    )
    ok = max(r["status_p99_ms"], r["events_p99_ms"]) <= 50 and r["slowdown"] <= 1.2  # type: ignore[operator]
    lines.append(f"targets: p99 <= 50 ms and the trial <= 1.2x slower: {'met' if ok else 'NOT met'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench api", __doc__)
    p.add_argument("--clients", type=int, default=50, help="concurrent clients (default 50)")
    p.add_argument("--period", type=float, default=0.5, help="seconds between a client's polls (default 0.5; 0: none)")
    p.add_argument("--calibration", help="calibration file (default out/calibration.json; made if missing)")
    a = p.parse_args(argv)
    if a.clients < 1:
        p.error("--clients must be at least 1")
    if not 0 <= a.period <= 60:
        p.error("--period must be 0 to 60 seconds")
    started = time.time()
    r = run(a.seed, a.clients, Path(a.calibration) if a.calibration else None, a.period)
    return finish(report(r), r, a.json, started)


if __name__ == "__main__":
    raise SystemExit(main())
