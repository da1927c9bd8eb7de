"""The 3D console: the share URL is unreachable, a GUI action without the operator token moves
nothing, and a snapshot is drawn as it was sent."""

from __future__ import annotations

import socket
import time

import msgspec
import numpy as np
import pytest
import viser
from websockets.sync.client import connect

from autonomy.ports import ArmMode
from server.api.auth import Tokens
from server.scene import ConsoleScene, GuardedViser

TOKENS = Tokens("op-token", "re-token")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_viser_port_refuses_the_share_url_request(monkeypatch):
    import viser._viser as vmod

    opened = []
    monkeypatch.setattr(vmod, "ViserTunnel", lambda *a, **k: opened.append(a))  # would dial the public server
    server = GuardedViser("127.0.0.1", _free_port())
    try:
        url = f"ws://127.0.0.1:{server.get_port()}"
        with connect(url, subprotocols=[f"viser-v{viser.__version__}"]) as ws:  # as the browser client does
            ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
            t0 = time.time()
            while server.share_refusals == 0 and time.time() - t0 < 10:
                time.sleep(0.05)
        assert server.share_refusals == 1 and opened == []
        assert server.request_share_url() is None and opened == []  # nor from our side
    finally:
        server.stop()


class FakeSupervisor:
    def __init__(self) -> None:
        self.modes = {"left": ArmMode(), "right": ArmMode()}
        self.set: list[tuple[str, ArmMode]] = []

    def arm_mode(self, arm: str) -> ArmMode:
        return self.modes[arm]

    def set_mode(self, arm: str, mode: ArmMode) -> None:
        self.modes[arm] = mode
        self.set.append((arm, mode))

    items: list = []  # what waits for a person (the scene draws a waiting plan)

    def pending(self) -> list:
        return list(self.items)


class FakeWorker:
    """The worker as teleop sees it: a running trial's supervisor, its config and calibration."""

    def __init__(self) -> None:
        self.supervisor = FakeSupervisor()
        self.config = None
        self.estops: list[str] = []

    def engage_estop(self, by: str) -> None:
        self.estops.append(by)

    def calibration(self):  # noqa: ANN201
        from autonomy.config import RigConfig
        from autonomy.scene import nominal_mount

        class C:
            T_world_rcm = {a: nominal_mount(RigConfig(), a) for a in ("left", "right")}

        return C()


@pytest.fixture
def scene():
    worker = FakeWorker()
    s = ConsoleScene("127.0.0.1", _free_port(), TOKENS, worker)
    try:
        yield s, worker
    finally:
        s.close()


def test_a_console_action_without_the_operator_token_moves_nothing(scene):
    s, worker = scene
    assert "operator token" in s.act(7, "mode", "left", "manual")  # no token entered
    s.set_client_token(7, "re-token")
    assert "researcher role may not" in s.act(7, "mode", "left", "manual")
    assert "researcher role may not" in s.act(7, "target", "left", (0.0, 0.0, 0.03))
    s.set_client_token(7, "guess")
    assert "operator token" in s.act(7, "jaws", "left", True)
    assert "operator token" in s.act(7, "estop", "", True)
    assert worker.supervisor.set == [] and worker.estops == [] and len(s.refused) == 5  # nothing reached the arm
    s.set_client_token(7, "op-token")
    assert s.act(7, "mode", "left", "manual") == "left arm: manual"
    assert "going to" in s.act(7, "target", "left", (0.01, 0.02, 0.03))
    assert "outside the workspace" in s.act(7, "target", "left", (0.5, 0.0, 0.03))  # teleop's own checks...

    modes = [m for _, m in worker.supervisor.set]
    assert [m.mode for m in modes] == ["manual", "manual"] and all(m.by == "operator" for m in modes)
    assert s.act(8, "mode", "right", "manual").startswith("enter the operator token")  # tokens are per client
    assert s.act(7, "estop", "", True) == "e-stop engaged by operator" and worker.estops == ["operator"]


@pytest.mark.slow
def test_a_snapshot_is_drawn_as_it_was_sent(scene, calibrated_rig):
    from autonomy.harness.snapshots import Snapshot
    from autonomy.harness.trial import TrialSpec, run_trial

    s, _ = scene
    last: list[Snapshot] = []

    def live(snap) -> None:
        s.update(1, snap)
        if isinstance(snap, Snapshot):
            last[:] = [snap]

    run_trial(TrialSpec(2, 1, 2, "fast", ()), calibrated_rig, live=live)
    assert s.applied >= 5
    for arm in ("left", "right"):
        np.testing.assert_allclose(s._nodes[f"arm_{arm}"].points, np.asarray(last[0].arms[arm].est), atol=1e-6)
        np.testing.assert_allclose(s._nodes[f"ghost_{arm}"].points, np.asarray(last[0].arms[arm].true), atol=1e-6)
    s.update(2, Snapshot(0.0, {}, ()))  # a snapshot of another trial before its scene: ignored
    assert s.applied >= 5


def test_a_drag_out_of_reach_is_brought_back_along_the_line_and_a_request_is_refused():
    from autonomy.kinematics import JointLimits, reach_grasp
    from server import teleop

    worker = FakeWorker()
    worker.supervisor.modes["right"] = ArmMode("manual", None, None, "operator")
    here, far = (0.05, 0.045, 0.03), (-0.08, 0.08, 0.10)  # the right arm cannot reach the far corner
    with pytest.raises(teleop.Refused, match="cannot reach"):
        teleop.drive(worker, "right", far, "operator")
    out = teleop.drive(worker, "right", (0.2, 0.045, 0.03), "operator", clamp_from=here)
    assert "going to (0.0800, 0.0450, 0.0300)" in out  # into the workspace's edge
    out = teleop.drive(worker, "right", far, "operator", clamp_from=here)
    assert "as far as its joint limits allow" in out
    x, y, z = (float(v) for v in out.split("(")[1].split(")")[0].split(","))
    a, b, p = np.array(here), np.array(far), np.array([x, y, z])
    s = float(np.dot(p - a, b - a) / np.dot(b - a, b - a))
    assert 0 < s < 1 and np.linalg.norm(a + s * (b - a) - p) < 1e-3  # on the line of the drag
    T_rcm = worker.calibration().T_world_rcm["right"]

    def reachable(q):
        return reach_grasp("right", T_rcm, q[0], q[1], np.pi / 2, q[2], None, JointLimits()) is not None

    assert reachable(p) and not reachable(a + min(s + 0.01, 1.0) * (b - a))  # as far as it goes, no further
    assert worker.supervisor.modes["right"].target is not None


def test_the_scene_is_behind_the_api_with_a_ticket_and_the_consoles_origin(tmp_path):
    import urllib.error
    import urllib.request

    from websockets.exceptions import InvalidStatus

    from bench.api import ServerProcess

    op, re_ = "operator-token-for-scene", "researcher-token-for-scene"
    server = ServerProcess(tmp_path, None, op, re_, console=True).start()
    try:
        base = f"127.0.0.1:{server.port}"
        _, info = server.call("GET", "/api/console")
        url = info["scene_url"]  # type: ignore[index]
        assert url.startswith("/scene/?ticket=") and op not in url
        assert server.call("GET", "/api/console", token="researcher")[1]["scene_url"] is None  # type: ignore[index]
        with urllib.request.urlopen(f"http://{base}{url}", timeout=30) as r:  # the client page, with its ticket
            assert r.status == 200 and b'<div id="root">' in r.read()
        with pytest.raises(urllib.error.HTTPError) as no_ticket:
            urllib.request.urlopen(f"http://{base}/scene/", timeout=30)
        assert no_ticket.value.code == 401
        sub = [f"viser-v{viser.__version__}"]
        with connect(f"ws://{base}{url}", subprotocols=sub, origin=f"http://{base}") as ws:  # as the page's iframe
            assert len(ws.recv(timeout=30)) > 0  # viser speaks, through the relay
        for target, origin in ((f"ws://{base}{url}", "http://evil.example"), (f"ws://{base}/scene/", f"http://{base}")):
            with pytest.raises(Exception) as refused:  # a foreign page, or no ticket
                with connect(target, subprotocols=sub, origin=origin) as ws:
                    ws.recv(timeout=10)
            assert not isinstance(refused.value, TimeoutError)
        with pytest.raises(InvalidStatus) as direct:  # viser's own port: only the relay gets in
            connect(f"ws://127.0.0.1:{server.viser_port}/", subprotocols=sub)
        assert direct.value.response.status_code == 403
    finally:
        server.stop()


def test_a_plan_waiting_for_approval_is_drawn_in_its_own_colour_and_labelled(scene):
    """The 3D scene draws each plan that waits for a person (its jaw path, in WAITING's colour,
    labelled) and says what waits; an answered one goes."""
    from autonomy.harness.snapshots import ArmSnapshot, Snapshot, StaticScene
    from autonomy.scene import Receptacle
    from server.scene import WAITING
    from server.supervision import Pending

    s, worker = scene
    s.update(
        1,
        StaticScene((-0.15, 0.15, -0.12, 0.12), Receptacle((0.0, -0.04), (0.06, 0.04), 0.02, 0.003), ("left", "right")),
    )
    tips = np.array([[0.0, 0.0, 0.05], [0.01, 0.0, 0.04], [0.02, 0.005, 0.03]])
    worker.supervisor.items = [Pending(3, "plan", "left", 4.0, {"tips": tips.tolist()})]
    seg = np.zeros((4, 2, 3))
    arms = {a: ArmSnapshot(seg, seg, "auto", (0.0, 0.0, 0.05)) for a in ("left", "right")}
    s.update(1, Snapshot(4.0, arms, ()))
    line, label = s._nodes["waiting_left"], s._nodes["waiting_label_left"]
    assert line.visible and label.visible and not s._nodes["waiting_right"].visible
    np.testing.assert_allclose(line.points, np.stack([tips[:-1], tips[1:]], axis=1), atol=1e-6)
    assert tuple(line.colors[0, 0]) == WAITING and "waiting for approval" in label.text
    assert "Waiting for you:** plan (left)" in s.status.content
    worker.supervisor.items = []  # answered
    s.update(1, Snapshot(4.1, arms, ()))
    assert not line.visible and not label.visible and "Waiting" not in s.status.content


@pytest.mark.slow
def test_a_past_trial_is_drawn_at_a_scrubbed_time_where_its_recording_had_it(scene, calibrated_rig, tmp_path):
    """A replay in the 3D scene: at each time asked, the arms (believed, and the ghost of the
    truth) stand where the live feed had them in the snapshot recorded then; a trial that starts
    takes the scene back, and a replay waits until it ends."""
    from autonomy.harness.snapshots import Snapshot, StaticScene, TrialEnded
    from autonomy.harness.trial import TrialSpec, run_trial
    from server.recording import TrialRecorder
    from server.replay import Recording

    s, _ = scene
    fed: list[Snapshot] = []

    class Keeping(TrialRecorder):
        def live(self, msg) -> None:  # noqa: ANN001
            if isinstance(msg, Snapshot):
                fed.append(msg)
            super().live(msg)

    rec = Keeping(tmp_path / "r.mcap")
    run_trial(TrialSpec(2, 2, 3, "fast", ("execution.compute_charge=fixed",)), calibrated_rig, recorder=rec)
    rec.close()
    recording = Recording(tmp_path / "r.mcap")
    static = recording.static_scene()
    assert isinstance(static, StaticScene) and static.arms == ("left", "right")
    drawn = 0
    for t in (0.0, 2.3, 7.9, recording.duration_s / 2, recording.duration_s + 5.0):
        snap = recording.snapshot_at(t)
        assert s.replay(7, static, snap, recording.duration_s) and s.replaying == 7
        then = [f for f in fed if f.t <= t + 1e-9][-1] if t >= fed[0].t else fed[0]
        assert snap.t == pytest.approx(then.t, abs=1e-9)
        for arm in ("left", "right"):
            np.testing.assert_allclose(s._nodes[f"arm_{arm}"].points, np.asarray(then.arms[arm].est), atol=1e-5)
            np.testing.assert_allclose(s._nodes[f"ghost_{arm}"].points, np.asarray(then.arms[arm].true), atol=1e-5)
            assert not s._gizmos[arm].visible
        on_surface = sum(f.status == "surface" for f in then.fragments_true)
        assert (len(s._nodes["fragments_true"].points) > 1) == (on_surface > 0)
        drawn += 1
    assert "Replay of trial 7" in s.status.content and drawn == 5
    s.update(8, static)  # a trial starts: the scene is its own again
    assert s.replaying is None and not s.replay(7, static, recording.snapshot_at(1.0), recording.duration_s)
    s.update(8, TrialEnded("done"))
    assert s.replay(7, static, recording.snapshot_at(1.0), recording.duration_s)


def test_healthy_tissue_is_drawn_apart_live_and_in_a_replay(scene, calibrated_rig, tmp_path):
    """A trial among healthy tissue: the 3D scene draws the healthy fragments on a node of their
    own (as many outline segments as their outlines have edges) and the diseased ones on theirs;
    the recording keeps each one's tissue, so a replay draws them the same."""
    from autonomy.harness.snapshots import Snapshot
    from autonomy.harness.trial import TrialSpec, run_trial
    from server.recording import TrialRecorder
    from server.replay import Recording

    s, _ = scene
    first: list[Snapshot] = []

    class Keeping(TrialRecorder):
        def live(self, msg) -> None:  # noqa: ANN001
            if isinstance(msg, Snapshot) and not first:
                first.append(msg)
            super().live(msg)

    rec = Keeping(tmp_path / "h.mcap")
    run_trial(
        TrialSpec(2, 1, 4, "fast", ("sim.scene.healthy=2", "execution.compute_charge=fixed")),
        calibrated_rig,
        recorder=rec,
    )
    rec.close()
    snap = first[0]
    edges = {t: sum(len(f.outline) for f in snap.fragments_true if f.tissue == t) for t in ("diseased", "healthy")}
    assert edges["healthy"] > 0 and edges["diseased"] > 0
    from autonomy.harness.snapshots import TrialEnded

    recording = Recording(tmp_path / "h.mcap")
    s.update(1, recording.static_scene())  # a trial's scene first, then its snapshot
    s.update(1, snap)
    assert len(s._nodes["fragments_healthy"].points) == edges["healthy"]
    assert len(s._nodes["fragments_true"].points) == edges["diseased"]
    again = recording.snapshot_at(snap.t)
    assert sorted(f.tissue for f in again.fragments_true) == sorted(
        f.tissue for f in snap.fragments_true if f.status == "surface"
    )
    s.update(1, TrialEnded("done"))  # a replay waits for the live trial to end
    assert s.replay(9, recording.static_scene(), again, recording.duration_s)
    assert len(s._nodes["fragments_healthy"].points) == edges["healthy"]


def test_a_cavity_is_drawn_as_its_relief_and_a_recording_keeps_it(scene):
    """A cavity's static scene draws the worksurface as the relief's mesh (its heights where the
    relief has them); the page's static view carries the relief, and reads back the same."""
    from autonomy.config import SceneConfig
    from autonomy.harness.snapshots import StaticScene
    from autonomy.sim.scene_gen import generate_scene
    from autonomy.surface import coarse
    from server.live_view import relief_from, static_of

    s, _ = scene
    cav = generate_scene(SceneConfig(surface="cavity"), 3)
    relief = coarse(cav.surface, 4)
    s.update(1, StaticScene(cav.worksurface, cav.receptacle, ("left", "right"), relief))
    mesh = s._nodes["surface"]
    v = np.asarray(mesh.vertices)
    assert len(v) == relief.z.size and np.ptp(v[:, 2]) > 0.02
    np.testing.assert_allclose(v[:, 2], cav.surface.height(v[:, :2]), atol=1e-6)
    back = relief_from(static_of(StaticScene(cav.worksurface, cav.receptacle, ("left",), relief))["relief"])
    np.testing.assert_allclose(back.z, relief.z, atol=5e-5)
    assert (back.x0, back.y0, back.step) == (relief.x0, relief.y0, relief.step)
    s.update(2, StaticScene(cav.worksurface, cav.receptacle, ("left", "right")))  # a flat one next: no mesh
    assert "surface" not in s._nodes
