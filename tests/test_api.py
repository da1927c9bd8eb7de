"""The REST API, driven only over HTTP against a real server (``debride serve`` in a subprocess)."""

import csv
import io
import signal
import sqlite3
import time

import pytest

from bench.api import ServerProcess

OP, RE = "operator-token-for-tests", "researcher-token-for-tests"


def supervise(server, tid, answer, timeout=240.0):
    """Answer every item the trial asks about with ``answer(item)`` until it ends; the trial."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        _, trial = server.call("GET", f"/api/trials/{tid}", token=RE)
        if trial["status"] in ("done", "failed"):  # type: ignore[index]
            return trial
        _, pending = server.call("GET", f"/api/trials/{tid}/pending", token=RE)
        for item in pending["pending"]:  # type: ignore[index]
            answer(item)
        time.sleep(0.05)
    raise TimeoutError(f"trial {tid} did not end")


@pytest.fixture
def server(tmp_path, calibration_file):
    s = ServerProcess(tmp_path, calibration_file, OP, RE).start()
    yield s
    if s.proc is not None and s.proc.poll() is None:
        s.stop()


@pytest.mark.slow
def test_a_scripted_two_arm_trial_from_start_to_export(server):
    status, created = server.call(
        "POST", "/api/trials", {"arms": 2, "fragments": 2, "seed": 3, "profile": "fast", "overrides": []}
    )
    assert status == 201
    tid = created["id"]  # type: ignore[index]
    trial = server.wait_for(tid, ("done", "failed"))
    assert trial["status"] == "done" and trial["progress"] == 1.0
    m = trial["metrics"]
    assert m["fragments_removed"] == 2 and set(m["failures"]) >= {"grasp_failure", "dropoff_failure"}
    status, page = server.call("GET", f"/api/trials/{tid}/events?after=0&limit=5", token=RE)
    assert status == 200 and [e["seq"] for e in page["events"]] == [1, 2, 3, 4, 5]  # type: ignore[index]
    status, rest = server.call("GET", f"/api/trials/{tid}/events?after={page['last_seq']}", token=RE)  # type: ignore[index]
    assert rest["events"][0]["seq"] == 6  # type: ignore[index]
    status, text = server.call("GET", f"/api/export/trials.csv?trials={tid}", token=RE)
    lines = str(text).strip().splitlines()
    assert status == 200 and len(lines) == 2 and lines[1].startswith(f"{tid},")
    status, events_csv = server.call("GET", f"/api/export/events.csv?trials={tid}&profile=fast&arms=2", token=RE)
    assert len(str(events_csv).strip().splitlines()) == 1 + len(page["events"]) + len(rest["events"])  # type: ignore[index]
    status, report = server.call("GET", f"/api/reports/table1?trials={tid}", token=RE)
    assert status == 200 and report["fast, two arms"]["removed"] == 2  # type: ignore[index]
    status, tidy = server.call("GET", f"/api/reports/table1?trials={tid}&format=csv", token=RE)
    rows = {r["figure"]: r for r in csv.DictReader(io.StringIO(str(tidy)))}  # the same object, tidy
    assert status == 200 and float(rows["per_fragment_s"]["value"]) == pytest.approx(
        report["fast, two arms"]["per_fragment_s"]
    )  # type: ignore[index]
    assert rows["fragments_removed"]["value"] == "2" and rows["share_planning"]["group"] == "fast, two arms"
    # Its recording, for a researcher: an MCAP (its magic bytes) that the trial's row names.
    import urllib.request

    assert trial["recording"] == f"recordings/trial-{tid}.mcap"  # type: ignore[index]
    req = urllib.request.Request(f"http://127.0.0.1:{server.port}/api/trials/{tid}/recording.mcap")
    req.add_header("Authorization", f"Bearer {RE}")
    with urllib.request.urlopen(req, timeout=30) as r:
        data = r.read()
    assert data[:5] == b"\x89MCAP" and len(data) > 10_000
    status, missing = server.call("GET", "/api/trials/99999/recording.mcap", token=RE)
    assert status == 404
    status, openapi = server.call("GET", "/openapi.json", token=None)
    assert status == 200 and "/api/trials/{trial_id}/decisions" in openapi["paths"]  # type: ignore[index]


@pytest.mark.slow
def test_a_supervised_trial_runs_only_what_the_api_approves(server):
    status, created = server.call(
        "POST", "/api/trials", {"arms": 1, "fragments": 1, "seed": 5, "profile": "fast", "supervision": "supervised"}
    )
    tid = created["id"]  # type: ignore[index]
    kinds = []

    def approve(item):
        kinds.append(item["kind"])
        status, out = server.call(
            "POST", f"/api/trials/{tid}/decisions", {"pending_id": item["id"], "action": "approve"}
        )
        assert status == 200, out

    trial = supervise(server, tid, approve)
    assert trial["status"] == "done" and trial["metrics"]["fragments_removed"] == 1  # type: ignore[index]
    assert "detections" in kinds and "plan" in kinds
    _, events = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
    reviewed = [e["payload"] for e in events["events"] if e["kind"] == "PlanReviewed"]  # type: ignore[index]
    assert reviewed and all(r["by"] == "operator (api)" and r["action"] == "approve" for r in reviewed)
    # Nothing is pending once it is over, and a decision then is refused.
    status, _ = server.call("POST", f"/api/trials/{tid}/decisions", {"pending_id": 1, "action": "approve"})
    assert status == 409


def test_each_role_may_do_only_its_part(server):
    assert server.call("GET", "/api/trials", token=None)[0] == 401
    assert server.call("GET", "/api/trials", token="not-a-token")[0] == 401
    assert server.call("GET", "/api/trials", token=RE)[0] == 200
    assert server.call("GET", "/api/trials", token=OP)[0] == 200
    for path in ("/api/trials", "/api/estop", "/api/estop/reset", "/api/trials/1/cancel"):
        status, body = server.call("POST", path, {} if path == "/api/trials" else None, token=RE)
        assert status == 403 and "operator" in body["detail"]  # type: ignore[index]
    assert server.call("GET", "/api/export/trials.csv", token=None)[0] == 401


def test_bad_input_is_refused_with_a_reason(server):
    cases = [
        ("POST", "/api/trials", {"arms": "two"}, 422),
        ("POST", "/api/trials", {"arms": 3}, 422),
        ("POST", "/api/trials", {"fragments": 40}, 422),
        ("POST", "/api/trials", {"seed": -1}, 422),
        ("POST", "/api/trials", {"profile": "slow"}, 422),
        ("POST", "/api/trials", {"overrides": ["execution.max_step_m=fast"]}, 422),
        ("POST", "/api/trials", {"surprise": 1}, 422),
        ("POST", "/api/trials", {"manual_arms": ["left", "left"]}, 422),
        ("POST", "/api/trials", {"arms": 1, "manual_arms": ["right"]}, 422),
        ("POST", "/api/trials", {"pace": 0}, 422),
        ("POST", "/api/trials", {"supervision": "sometimes"}, 422),
        ("POST", "/api/trials", {"overrides": ["sim.scene.layout=bogus"]}, 422),  # refused before it queues
        ("POST", "/api/trials", {"overrides": ["x"] * 101}, 422),
        ("GET", "/api/trials/987", None, 404),
        ("GET", "/api/trials/abc", None, 422),
        ("GET", f"/api/trials/{2**64}", None, 422),  # beyond SQLite's integers: bounded, never a 500
        ("GET", f"/api/trials/1/events?after={2**70}", None, 422),
        ("GET", f"/api/trials/1/stream?after={2**70}", None, 422),
        ("GET", f"/api/export/trials.csv?trials=1,{2**64}", None, 422),
        ("POST", "/api/trials/1/labels", {"mode": "grasp_failure", "fragment": 2**64}, 422),
        ("POST", "/api/trials/1/decisions", {"pending_id": 2**64, "action": "approve"}, 422),
        ("GET", "/api/trials/987/events", None, 404),
        ("GET", "/api/trials/1/events?after=-3", None, 422),
        ("POST", "/api/trials/987/cancel", None, 404),
        ("GET", "/api/export/secrets.csv", None, 404),
        ("GET", "/api/export/trials.csv?trials=1,x", None, 422),
        ("GET", "/api/export/trials.csv?since=yesterday", None, 422),
        ("POST", "/api/arms/middle/mode", {"mode": "manual"}, 404),
        ("POST", "/api/arms/left/mode", {"mode": "sideways"}, 422),
        ("POST", "/api/arms/left/mode", {"mode": "manual"}, 409),  # no trial running
        ("POST", "/api/arms/left/target", {"position": [0.5, 0.0, 0.02]}, 422),  # outside the workspace
        ("POST", "/api/arms/left/target", {"position": [0.0, 0.0, 0.02], "speed_mps": -0.01}, 422),
    ]
    for method, path, body, want in cases:
        status, out = server.call(method, path, body)
        assert status == want, (method, path, body, status, out)
        assert isinstance(out, dict) and out.get("detail"), (path, out)


def test_the_estop_latches_until_reset(server):
    status, state = server.call("POST", "/api/estop")
    assert status == 200 and state["engaged"] and state["by"] == "operator"  # type: ignore[index]
    status, out = server.call("POST", "/api/trials", {"arms": 1, "fragments": 1})
    assert status == 409 and "e-stop" in out["detail"]  # type: ignore[index]
    assert server.call("GET", "/api/estop", token=RE)[1]["engaged"]  # type: ignore[index]
    status, state = server.call("POST", "/api/estop/reset")
    assert status == 200 and not state["engaged"]  # type: ignore[index]


@pytest.mark.slow
def test_a_killed_server_loses_nothing_it_reported(server):
    status, created = server.call("POST", "/api/trials", {"arms": 1, "fragments": 6, "seed": 1, "profile": "paper"})
    tid = created["id"]  # type: ignore[index]
    seen: list[dict] = []
    t0 = time.time()
    while len(seen) < 30 and time.time() - t0 < 120:
        _, page = server.call("GET", f"/api/trials/{tid}/events?after={seen[-1]['seq'] if seen else 0}", token=RE)
        seen += page["events"]  # type: ignore[index]
        time.sleep(0.1)
    assert len(seen) >= 30
    server.stop(signal.SIGKILL)  # mid-trial, no chance to tidy up
    time.sleep(1.0)  # the trial's process sees its server gone and ends too
    con = sqlite3.connect(server.folder / "d.sqlite")
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    server.start()
    _, trial = server.call("GET", f"/api/trials/{tid}", token=RE)
    assert trial["status"] == "failed" and "stopped while the trial ran" in trial["error"]  # type: ignore[index]
    _, after = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
    stored = {e["seq"]: e for e in after["events"]}  # type: ignore[index]
    for e in seen:  # every event the API had shown is still there, unchanged
        assert stored[e["seq"]] == e
    time.sleep(1.0)
    _, later = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
    assert len(later["events"]) == len(after["events"])  # nothing writes for the dead server's trial  # type: ignore[index]


def test_people_label_failures_and_note_a_trial(server):
    status, created = server.call("POST", "/api/trials", {"arms": 1, "fragments": 0, "seed": 2})
    tid = created["id"]  # type: ignore[index]
    server.wait_for(tid, ("done", "failed"))
    before = server.call("GET", f"/api/trials/{tid}", token=RE)[1]  # read, and so kept by the read cache
    assert (before["note"], before["notes"], before["labels"]) == (None, 0, [])  # type: ignore[index]
    status, label = server.call(
        "POST",
        f"/api/trials/{tid}/labels",
        {"mode": "grasp_failure", "t": 3.5, "arm": "left", "detail": "seen on video"},
    )
    assert status == 201 and label["source"] == "person" and label["by"] == "operator"  # type: ignore[index]
    assert server.call("POST", f"/api/trials/{tid}/labels", {"mode": "sneezed"})[0] == 422
    assert server.call("POST", f"/api/trials/{tid}/labels", {"mode": "grasp_failure"}, token=RE)[0] == 403
    status, out = server.call("GET", f"/api/trials/{tid}/failures", token=RE)
    assert [f["mode"] for f in out["failures"]] == ["grasp_failure"]  # type: ignore[index]
    assert server.call("POST", f"/api/trials/{tid}/notes", {"text": "lighting changed at 2 s"})[0] == 201
    assert server.call("POST", f"/api/trials/{tid}/notes", {"text": ""})[0] == 422
    _, notes = server.call("GET", f"/api/trials/{tid}/notes", token=RE)
    assert [n["text"] for n in notes["notes"]] == ["lighting changed at 2 s"]  # type: ignore[index]
    # A write through the API is seen at once by the next read (the cache does not hide it).
    after = server.call("GET", f"/api/trials/{tid}", token=RE)[1]
    assert (after["note"], after["notes"], after["labels"]) == ("lighting changed at 2 s", 1, ["grasp_failure"])  # type: ignore[index]
    status, failures_csv = server.call("GET", f"/api/export/failures.csv?trials={tid}", token=RE)
    assert "seen on video" in str(failures_csv) and ",person,operator," in str(failures_csv)


@pytest.mark.slow
def test_a_person_drives_one_arm_while_the_other_works(server):
    status, created = server.call(
        "POST", "/api/trials", {"arms": 2, "fragments": 2, "seed": 8, "profile": "paper", "supervision": "auto"}
    )
    tid = created["id"]  # type: ignore[index]
    server.wait_for(tid, ("running",))
    assert server.call("POST", "/api/arms/right/target", {"position": [0.05, 0.045, 0.03]})[0] == 409  # not manual yet
    assert server.call("POST", "/api/arms/right/mode", {"mode": "manual"})[0] == 200
    fast = {"position": [0.05, 0.045, 0.03], "speed_mps": 0.02}  # the paper profile's limit is 0.01 m/s
    status, out = server.call("POST", "/api/arms/right/target", fast)
    assert status == 422 and "above this trial's limit of 0.0100 m/s" in out["detail"]  # type: ignore[index]
    status, out = server.call("POST", "/api/arms/right/target", {"position": [0.05, 0.045, 0.03], "speed_mps": 0.008})
    assert status == 200, out
    status, out = server.call("POST", "/api/arms/right/target", {"position": [-0.08, 0.08, 0.1]})
    assert status == 422 and "cannot reach" in out["detail"]  # type: ignore[index]
    t0, modes, steps = time.time(), [], []
    while time.time() - t0 < 120 and not (modes and steps):
        server.call("POST", "/api/arms/right/alive")  # the deadman: still driving
        _, events = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
        modes = [e["payload"] for e in events["events"] if e["kind"] == "ModeChanged"]  # type: ignore[index]
        steps = [
            e["payload"]
            for e in events["events"]  # type: ignore[index]
            if e["kind"] == "StepExecuted" and e["payload"]["stage"] == "manual"
        ]
        time.sleep(0.2)
    assert modes and modes[0]["arm"] == "right" and modes[0]["mode"] == "manual" and modes[0]["by"] == "operator"
    assert steps and all(st["duration_s"] >= st["travel_m"] / 0.008 for st in steps)  # under the person's cap
    assert server.call("POST", "/api/arms/right/mode", {"mode": "auto"})[0] == 200  # handed back
    trial = server.wait_for(tid, ("done", "failed"))
    assert trial["status"] == "done"
    assert server.call("POST", f"/api/trials/{tid}/cancel")[0] == 409  # over: nothing to cancel


def test_the_event_stream_sends_every_event_then_the_end(server):
    import urllib.request

    _, created = server.call("POST", "/api/trials", {"arms": 1, "fragments": 0, "seed": 4})
    tid = created["id"]  # type: ignore[index]
    server.wait_for(tid, ("done", "failed"))
    _, stored = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
    req = urllib.request.Request(f"http://127.0.0.1:{server.port}/api/trials/{tid}/stream?after=0")
    req.add_header("Authorization", f"Bearer {RE}")
    ids, kinds = [], []
    with urllib.request.urlopen(req, timeout=30) as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        for raw in r:
            line = raw.decode().rstrip("\n")
            if line.startswith("id: "):
                ids.append(int(line[4:]))
            elif line.startswith("event: "):
                kinds.append(line[7:])
    assert ids == [e["seq"] for e in stored["events"]] and ids  # type: ignore[index]
    assert kinds[-1] == "end"


@pytest.mark.slow
def test_a_question_about_one_arm_leaves_the_other_to_the_person_driving_it(server):
    """Two arms under confirm-plans at pace 4: the left arm's plan stays unanswered while the right
    arm is taken by hand and sent somewhere; it gets there, then the answer comes and the trial ends."""
    body = {"arms": 2, "fragments": 2, "seed": 8, "profile": "fast", "supervision": "confirm-plans", "pace": 4}
    _, created = server.call("POST", "/api/trials", body)
    tid = created["id"]  # type: ignore[index]

    def decide(item, action="approve"):
        body = {"pending_id": item["id"], "action": action}
        assert server.call("POST", f"/api/trials/{tid}/decisions", body)[0] == 200

    def pending():
        return server.call("GET", f"/api/trials/{tid}/pending", token=RE)[1]["pending"]  # type: ignore[index]

    def events(kind):
        _, out = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
        return [e["payload"] for e in out["events"] if e["kind"] == kind]  # type: ignore[index]

    left_plan, t0 = None, time.time()
    while left_plan is None and time.time() - t0 < 120:  # answer all but the left arm's first plan
        for item in pending():
            if item["kind"] == "plan" and item["arm"] == "left":
                left_plan = item
            else:
                decide(item)
        time.sleep(0.05)
    assert left_plan is not None
    assert server.call("POST", "/api/arms/right/mode", {"mode": "manual"})[0] == 200
    status, out = server.call("POST", "/api/arms/right/target", {"position": [0.05, 0.045, 0.03]})
    assert status == 200, out
    steps, t0 = [], time.time()
    while not steps and time.time() - t0 < 120:
        server.call("POST", "/api/arms/right/alive")  # the deadman: still driving
        steps = [e for e in events("StepExecuted") if e["arm"] == "right" and e["stage"] == "manual"]
        time.sleep(0.2)
    assert steps  # the right arm moved by hand ...
    assert [p["id"] for p in pending() if p["arm"] == "left"] == [left_plan["id"]]  # ... while the left one waits
    assert ("right", "manual") in [(m["arm"], m["mode"]) for m in events("ModeChanged")]
    assert not [e for e in events("StepExecuted") if e["arm"] == "left"]
    assert not [r for r in events("PlanReviewed") if r["arm"] == "left"]  # still unanswered
    decide(left_plan)
    assert server.call("POST", "/api/arms/right/mode", {"mode": "auto"})[0] == 200
    trial = supervise(server, tid, decide)
    assert trial["status"] == "done" and trial["metrics"]["fragments_removed"] == 2  # type: ignore[index]
    assert [(m["arm"], m["mode"]) for m in events("ModeChanged")] == [("right", "manual"), ("right", "auto")]
    assert events("StepExecuted")[-1]["t"] > left_plan["t"]


@pytest.mark.slow
def test_a_surgeon_edits_the_detections_and_plans_cannot_be_edited(server):
    _, created = server.call(
        "POST", "/api/trials", {"arms": 1, "fragments": 3, "seed": 6, "profile": "fast", "supervision": "supervised"}
    )
    tid = created["id"]  # type: ignore[index]
    edited = checked_plan = False
    shown = 0

    def answer(item):
        nonlocal edited, checked_plan, shown
        pid = item["id"]
        if item["kind"] == "detections" and not edited and len(item["content"]["positions"]) >= 2:
            n = shown = len(item["content"]["positions"])
            bad = {"pending_id": pid, "action": "edit", "drop": [n]}
            assert server.call("POST", f"/api/trials/{tid}/decisions", bad)[0] == 422
            mixed = {"pending_id": pid, "action": "approve", "drop": [0]}
            assert server.call("POST", f"/api/trials/{tid}/decisions", mixed)[0] == 422
            tissue = item["content"]["p_diseased"]  # the colour's word on each: all diseased in this scene
            assert len(tissue) == n and all(0.9 <= p <= 1.0 for p in tissue)
            both = {"pending_id": pid, "action": "edit", "diseased": [0], "healthy": [0]}
            status, said = server.call("POST", f"/api/trials/{tid}/decisions", both)
            assert status == 422 and "both diseased and healthy" in said["detail"]  # type: ignore[index]
            beyond = {"pending_id": pid, "action": "edit", "healthy": [n]}
            assert server.call("POST", f"/api/trials/{tid}/decisions", beyond)[0] == 422
            body = {"pending_id": pid, "action": "edit", "drop": [n - 1], "add": []}
            assert server.call("POST", f"/api/trials/{tid}/decisions", body)[0] == 200
            edited = True
            return
        if item["kind"] == "plan" and not checked_plan:
            assert server.call("POST", f"/api/trials/{tid}/decisions", {"pending_id": pid, "action": "edit"})[0] == 422
            checked_plan = True
        assert server.call("POST", f"/api/trials/{tid}/decisions", {"pending_id": pid, "action": "approve"})[0] == 200

    trial = supervise(server, tid, answer)
    assert edited and checked_plan and trial["status"] == "done"  # type: ignore[index]
    _, events = server.call("GET", f"/api/trials/{tid}/events?limit=10000", token=RE)
    reviews = [e["payload"] for e in events["events"] if e["kind"] == "DetectionsReviewed"]  # type: ignore[index]
    edits = [r for r in reviews if r["action"] == "edit"]
    assert len(edits) == 1 and len(edits[0]["positions"]) == shown - 1 and edits[0]["by"] == "operator (api)"


@pytest.mark.slow
def test_a_running_trial_stops_on_cancel_and_on_the_estop(server):
    long = {"arms": 1, "fragments": 6, "seed": 1, "profile": "paper"}
    _, first = server.call("POST", "/api/trials", long)
    _, queued = server.call("POST", "/api/trials", long)
    a, b = first["id"], queued["id"]  # type: ignore[index]
    server.wait_for(a, ("running",))
    status, out = server.call("POST", f"/api/trials/{b}/cancel")  # still queued: off the queue at once
    assert status == 200 and out["status"] == "cancelled"  # type: ignore[index]
    assert server.call("POST", f"/api/trials/{a}/cancel")[0] == 200
    trial = server.wait_for(a, ("cancelled", "done", "failed"))
    assert trial["status"] == "cancelled" and trial["error"] == "cancelled"
    assert trial["metrics"]["stop_reason"] == "stopped" and trial["metrics"]["fragments_removed"] < 6
    _, third = server.call("POST", "/api/trials", long)
    c = third["id"]  # type: ignore[index]
    server.wait_for(c, ("running",))
    assert server.call("POST", "/api/estop")[1]["running_trial"] == c  # type: ignore[index]
    trial = server.wait_for(c, ("cancelled", "done", "failed"))
    assert trial["status"] == "cancelled" and trial["error"] == "e-stop by operator"
    assert server.call("POST", "/api/trials", long)[0] == 409  # latched
    server.call("POST", "/api/estop/reset")
    assert server.call("GET", f"/api/trials/{b}", token=RE)[1]["status"] == "cancelled"  # type: ignore[index]


def test_a_trial_by_hand_starts_with_both_arms_manual_and_ends_when_the_surface_is_clear(server):
    body = {"arms": 2, "fragments": 0, "seed": 2, "manual_arms": ["left", "right"]}
    _, created = server.call("POST", "/api/trials", body)
    trial = server.wait_for(created["id"], ("done", "failed"))  # type: ignore[index]
    assert trial["status"] == "done" and trial["manual_arms"] == ["left", "right"]
    assert trial["metrics"]["stop_reason"] == "clear"  # type: ignore[index]
    _, events = server.call("GET", f"/api/trials/{trial['id']}/events?limit=10000", token=RE)
    modes = [e["payload"] for e in events["events"] if e["kind"] == "ModeChanged"]  # type: ignore[index]
    assert {(m["arm"], m["mode"], m["by"]) for m in modes} == {
        ("left", "manual", "operator"),
        ("right", "manual", "operator"),
    }


def test_a_paced_trial_keeps_to_its_multiple_of_real_time(server):
    _, paced = server.call("POST", "/api/trials", {"arms": 1, "fragments": 1, "seed": 4, "pace": 4})
    b = server.wait_for(paced["id"], ("done", "failed"))  # type: ignore[index]
    m = b["metrics"]
    assert b["status"] == "done" and b["pace"] == 4.0
    # Held back to a quarter of its sim time at least: a lower bound (a slow machine only makes
    # it longer; unpaced, this trial takes a fraction of it).
    assert m["wall_seconds"] >= 0.95 * m["sim_seconds"] / 4


def _raw(port: int, head: bytes, body: bytes = b"") -> tuple[int, dict[str, str], bytes]:
    """Send ``head`` and ``body`` on a socket and read the answer (status, headers, body)."""
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=30) as c:
        c.sendall(head + body)
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = c.recv(65536)
            if not chunk:
                break
            data += chunk
        head_out, _, rest = data.partition(b"\r\n\r\n")
        lines = head_out.decode("latin-1").split("\r\n")
        headers = {k.lower(): v.strip() for k, v in (line.split(":", 1) for line in lines[1:] if ":" in line)}
        n = int(headers.get("content-length", "0"))
        while len(rest) < n:
            chunk = c.recv(65536)
            if not chunk:
                break
            rest += chunk
    return int(lines[0].split()[1]), headers, rest


def test_a_body_is_not_read_without_a_token_nor_past_its_limit(server):
    big = 100 * 1024 * 1024
    head = (
        f"POST /api/trials HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        f"Content-Length: {big}\r\n\r\n"
    ).encode()
    status, _, body = _raw(server.port, head, b"{" + b" " * 1000)  # 1 kB of the 100 MB sent: answered anyway
    assert status == 401 and b"token" in body
    authed = head.replace(b"Host:", f"Authorization: Bearer {OP}\r\nHost:".encode())
    status, _, body = _raw(server.port, authed, b"{")
    assert status == 413 and b"at most 1048576 bytes" in body
    chunked = (
        f"POST /api/trials HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {OP}\r\n"
        "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
    ).encode()
    piece = b"%x\r\n%s\r\n" % (65536, b" " * 65536)
    status, _, body = _raw(server.port, chunked, piece * 17 + b"0\r\n\r\n")  # no length given: counted as read
    assert status == 413, body


def test_a_long_url_is_answered_414_not_cut_off(server):
    from server.api.guard import MAX_URL

    for n in (MAX_URL + 1, 500_000):  # past h11's own 16 KiB head too, where it would close on the client
        query = "after=" + "%5D" * (n // 3)
        status, _, body = _raw(
            server.port, f"GET /api/trials/1/events?{query} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode()
        )
        assert status == 414 and f"at most {MAX_URL} bytes".encode() in body
    status, _, _ = _raw(server.port, f"GET /api/health?x={'a' * 4000} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
    assert status == 200


def test_answers_carry_security_headers_and_a_foreign_host_is_refused(server):
    for path in ("/", "/api/health"):
        status, headers, _ = _raw(server.port, f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
        assert status == 200 and headers["x-content-type-options"] == "nosniff"
        assert "frame-ancestors 'none'" in headers["content-security-policy"]
    status, _, body = _raw(server.port, b"GET /api/health HTTP/1.1\r\nHost: evil.example\r\n\r\n")
    assert status == 400 and b"Host" in body


def test_nan_is_refused_and_times_are_utc_with_z(server):
    import urllib.request

    req = urllib.request.Request(
        f"http://127.0.0.1:{server.port}/api/arms/left/target",
        data=b'{"position": [NaN, 0.0, 0.02]}',
        method="POST",
        headers={"Content-Type": "application/json", "Authorization": f"Bearer {OP}"},
    )
    try:
        urllib.request.urlopen(req, timeout=30)
        raise AssertionError("NaN was accepted")
    except urllib.error.HTTPError as e:
        assert e.code == 422
    status, created = server.call("POST", "/api/trials", {"arms": 1, "fragments": 0, "seed": 2})
    _, trial = server.call("GET", f"/api/trials/{created['id']}", token=RE)  # type: ignore[index]
    assert trial["created_at"].endswith("Z")  # type: ignore[index]
