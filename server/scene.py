"""The 3D console (viser): the robot, the worksurface and what the robot believes, live.

Runs in the server's process on a port of this machine only, behind the API's door
(``server.api.scene_door``): a browser reaches it at the API's ``/scene/``. The static geometry (the
worksurface, the receptacle) is sent once; after that each frame moves a few nodes: each
arm's shaft, wrist and jaws at their estimated pose and, faint, at their true pose (sim
only), the plans under way with the current step bright, the detections, the true fragments,
the stereo points and the camera images. All of one frame goes in one viser batch.

Viser's share-URL request would open a public tunnel to this port: it is refused. The GUI
moves an arm only for a client that has entered the operator's token, and then through
``server.teleop``, the same checks as the REST API.
"""

from __future__ import annotations

import functools
import threading
import time
from collections import deque
from typing import Any

import cv2
import numpy as np
import viser

from autonomy.harness.snapshots import DetectionSnapshot, LiveMessage, Snapshot, StaticScene, TrialEnded
from server import teleop
from server.api.auth import Tokens

ARM_COLOURS = {"left": (40, 170, 90), "right": (200, 150, 30)}  # the jaw marks' colours, roughly
GHOST = (190, 190, 200)
SHAFT = (110, 110, 120)


class GuardedViser(viser.ViserServer):
    """A viser server whose share-URL tunnel cannot be opened, by a client's request or ours."""

    def __init__(self, host: str, port: int) -> None:
        self.share_refusals = 0
        super().__init__(host=host, port=port, label="debride console", verbose=False)
        self.gui.configure_theme(show_share_button=False, control_width="medium", show_logo=False)
        self.scene.set_up_direction("+z")
        cam = self.initial_camera  # from the front and above, as the stereo cameras look [m]
        cam.position, cam.look_at, cam.up = (0.0, -0.19, 0.16), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)
        cam.near, cam.far = 0.01, 10.0

    def request_share_url(self, verbose: bool = True) -> str | None:
        """Refused: a share URL is a public tunnel into the surgical console."""
        self.share_refusals += 1
        return None


def _segments(caps: np.ndarray) -> np.ndarray:
    return np.asarray(caps, dtype=np.float32).reshape(4, 2, 3)


def _polyline(points: np.ndarray) -> np.ndarray:
    """Line segments (N-1, 2, 3) through points (N, 3)."""
    p = np.asarray(points, dtype=np.float32)
    if len(p) < 2:
        return np.zeros((1, 2, 3), np.float32) + (p[:1] if len(p) else 0.0)
    return np.stack([p[:-1], p[1:]], axis=1)


def _set_points(node: Any, points: np.ndarray, colour: tuple[int, int, int]) -> None:
    """New points (or segments) for a one-colour node: viser keeps a colour per point, so the
    colours are sent again only when the count changes."""
    if node.points.shape != points.shape:
        node.colors = np.broadcast_to(np.array(colour, np.uint8), points.shape).copy()
    node.points = points


PLAN = {"left": (120, 200, 150), "right": (230, 200, 120)}
STEP = (230, 40, 40)
WAITING = (200, 40, 200)  # a plan waiting for a person's approval: a colour of its own
TRUE_FRAGMENT = (240, 150, 150)
TRUE_HEALTHY = (120, 200, 140)  # healthy tissue: green, so that it never reads as something to take
CLOUD = (30, 30, 220)


class ConsoleScene:
    """The live 3D view of the running trial, and the gizmos a person drives a manual arm with."""

    def __init__(self, host: str, port: int, tokens: Tokens, worker: Any, door: Any = None) -> None:
        """``door``: a ``server.api.scene_door.Door`` whose secret viser then requires of every
        request (the API's relay has it; no page can send it). None: viser answers anyone (tests)."""
        self.tokens, self.worker = tokens, worker
        if door is None:
            self.viser = GuardedViser(host, port)
        else:
            from server.api.scene_door import viser_behind

            with viser_behind(door):
                self.viser = GuardedViser(host, port)
        self.port = self.viser.get_port()
        self._lock = threading.Lock()
        self._tokens: dict[int, str] = {}  # client id -> the token that client entered
        self.refused: list[str] = []  # GUI actions refused (no operator token), newest last
        self.applied = 0  # snapshots drawn
        self._times: deque[float] = deque(maxlen=120)  # wall times of the last snapshots drawn
        self._trial: int | None = None
        self._live = False  # a trial runs: the 3D scene is its, and a replay waits
        self._replaying = False  # the scene shows a past trial from its recording
        self.replay_t: float | None = None  # ... at this trial time [s]
        self._built = False
        self._arms: list[str] = []
        self._modes: dict[str, str] = {}
        self._detections: list[Any] = []
        self._detection_nodes: list[Any] = []
        self._nodes: dict[str, Any] = {}
        self._gizmos: dict[str, Any] = {}
        self._tips: dict[str, tuple[float, float, float]] = {}  # each arm's estimated jaws, last drawn
        self._build_gui()
        self.viser.on_client_connect(self._client_connected)
        self.viser.on_client_disconnect(self._client_left)

    # ---- GUI ---------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.viser.gui
        self.status = gui.add_markdown("**No trial running.**")
        self.selected = gui.add_markdown("")
        blank = np.zeros((240, 320, 3), np.uint8)
        self.image_left = gui.add_image(blank, label="left camera", format="jpeg")
        self.image_right = gui.add_image(blank, label="right camera", format="jpeg")

    def _client_connected(self, client: Any) -> None:
        stop = client.gui.add_button("E-STOP", color="red", hint="stop the running trial; latched until reset")
        stop.on_click(lambda e: self.act(e.client_id, "estop", "", True))
        box = client.gui.add_text("Operator token", "", hint="needed to move an arm from here")
        box.on_update(lambda e: self._tokens.__setitem__(e.client_id, e.target.value.strip()))
        for arm in ("left", "right"):
            take = client.gui.add_button(f"Take the {arm} arm", hint="drive it with the gizmo at its jaws")
            give = client.gui.add_button(f"Hand the {arm} arm back")
            close = client.gui.add_button(f"{arm}: close jaws")
            opened = client.gui.add_button(f"{arm}: open jaws")
            take.on_click(lambda e, a=arm: self.act(e.client_id, "mode", a, "manual"))
            give.on_click(lambda e, a=arm: self.act(e.client_id, "mode", a, "auto"))
            close.on_click(lambda e, a=arm: self.act(e.client_id, "jaws", a, True))
            opened.on_click(lambda e, a=arm: self.act(e.client_id, "jaws", a, False))

    def _client_left(self, client: Any) -> None:
        self._tokens.pop(client.client_id, None)

    def set_client_token(self, client_id: int, token: str) -> None:
        self._tokens[client_id] = token

    def act(self, client_id: int | None, what: str, arm: str, value: Any) -> str:
        """A GUI action by a client: allowed only with the operator's token, then checked by teleop."""
        token = self._tokens.get(client_id, "") if client_id is not None else ""
        role = self.tokens.role_of(token) if token else None
        if role != "operator":
            why = "enter the operator token first" if role is None else f"the {role} role may not move an arm"
            self.refused.append(f"{what} {arm}: {why}")
            self._notify(client_id, "Refused", why)
            return why
        try:
            if what == "estop":
                self.worker.engage_estop(role)
                message = f"e-stop engaged by {role}"
            elif what == "mode":
                message = teleop.set_mode(self.worker, arm, value, role)
            elif what == "jaws":
                message = teleop.set_jaws(self.worker, arm, bool(value), role)
            else:  # a gizmo's drag: brought back into the workspace and the arm's reach
                here = self._tips.get(arm)
                message = teleop.drive(self.worker, arm, tuple(value), role, clamp_from=here)
        except teleop.Refused as e:
            self.refused.append(f"{what} {arm}: {e.detail}")
            self._notify(client_id, "Refused", e.detail)
            return e.detail
        return message

    def _notify(self, client_id: int | None, title: str, body: str) -> None:
        client = self.viser.get_clients().get(client_id) if client_id is not None else None
        if client is not None:
            client.add_notification(title, body, auto_close_seconds=4.0, color="red")

    # ---- scene -------------------------------------------------------------------------------------
    def update(self, trial_id: int, snap: LiveMessage) -> None:
        """Draw one snapshot of the running trial (``autonomy.harness.live.LiveFeed``)."""
        with self._lock:
            if isinstance(snap, StaticScene):
                self._live, self._replaying = True, False
                self._static(trial_id, snap)
                return
            if isinstance(snap, TrialEnded):
                if trial_id == self._trial and not self._replaying:
                    self._live = False
                    self.status.content = f"**Trial {trial_id}** ended: {snap.status}"
                    for gizmo in self._gizmos.values():
                        gizmo.visible = False
                return
            if not self._built or trial_id != self._trial or self._replaying:
                return
            with self.viser.atomic():
                self._pose(snap)
            self.applied += 1
            self._times.append(time.perf_counter())

    def replay(self, trial_id: int, static: StaticScene, snap: Snapshot, duration_s: float) -> bool:
        """Draw a past trial at one time of its recording (``server.replay``). Refused (False)
        while a trial runs: the running trial keeps the 3D scene; it takes it back when one starts."""
        with self._lock:
            if self._live:
                return False
            if not self._replaying or trial_id != self._trial:
                self._static(trial_id, static)
                self._replaying = True
            with self.viser.atomic():
                self._pose(snap)
                for gizmo in self._gizmos.values():
                    gizmo.visible = False  # a past trial's arm is not driven
            self.status.content = f"**Replay of trial {trial_id}** · t = {snap.t:.1f} s of {duration_s:.1f} s"
            self.replay_t = snap.t
            return True

    @property
    def replaying(self) -> int | None:
        """The trial the scene replays (None: it shows the live one, or nothing)."""
        return self._trial if self._replaying else None

    def rate_hz(self) -> float:
        """Snapshots drawn per wall second, over the last ones."""
        t = list(self._times)
        return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 2 and t[-1] > t[0] else 0.0

    def _static(self, trial_id: int, snap: StaticScene) -> None:
        sc = self.viser.scene
        for node in [*self._nodes.values(), *self._detection_nodes, *self._gizmos.values()]:
            node.remove()
        self._nodes, self._detection_nodes, self._gizmos, self._detections = {}, [], {}, []
        self._trial, self._arms, self._modes = trial_id, list(snap.arms), {}
        x0, x1, y0, y1 = snap.worksurface
        if snap.surface is None:
            sc.add_box(
                "/surface", color=(245, 245, 245), dimensions=(x1 - x0, y1 - y0, 0.002),
                position=((x0 + x1) / 2, (y0 + y1) / 2, -0.001),
            )  # fmt: skip
        else:  # a cavity: its relief as a shaded mesh
            vertices, faces = snap.surface.triangles()
            self._nodes["surface"] = sc.add_mesh_simple(
                "/surface", vertices.astype(np.float32), faces.astype(np.uint32), color=(235, 228, 222), side="double"
            )
        r = snap.receptacle
        (cx, cy), (sx, sy), h, w = r.centre, r.size, r.wall_height, r.wall_thickness
        for i, (px, py, dx, dy) in enumerate(
            [(cx, cy - sy / 2 - w / 2, sx + 2 * w, w), (cx, cy + sy / 2 + w / 2, sx + 2 * w, w),
             (cx - sx / 2 - w / 2, cy, w, sy), (cx + sx / 2 + w / 2, cy, w, sy)]
        ):  # fmt: skip
            sc.add_box(f"/receptacle/wall{i}", color=(90, 110, 160), dimensions=(dx, dy, h), position=(px, py, h / 2))
        zero = np.zeros((4, 2, 3), np.float32)
        colours = lambda c: np.array([SHAFT, SHAFT, c, c], np.uint8)[:, None, :].repeat(2, 1)  # noqa: E731
        for arm in ("left", "right"):
            self._nodes[f"ghost_{arm}"] = sc.add_line_segments(
                f"/truth/{arm}", zero, np.array(GHOST, np.uint8), thickness=0.004
            )
            if arm in self._arms:
                self._nodes[f"arm_{arm}"] = sc.add_line_segments(
                    f"/belief/{arm}", zero, colours(ARM_COLOURS[arm]), thickness=0.004
                )
                self._nodes[f"plan_{arm}"] = sc.add_line_segments(
                    f"/plans/{arm}/plan", zero[:1], PLAN[arm], thickness=0.001
                )
                self._nodes[f"step_{arm}"] = sc.add_line_segments(f"/plans/{arm}/step", zero[:1], STEP, thickness=0.002)
                self._nodes[f"waiting_{arm}"] = sc.add_line_segments(
                    f"/questions/{arm}/plan", zero[:1], WAITING, thickness=0.003, visible=False
                )
                self._nodes[f"waiting_label_{arm}"] = sc.add_label(
                    f"/questions/{arm}/label", f"{arm}: waiting for approval", visible=False
                )
                gizmo = sc.add_transform_controls(
                    f"/teleop/{arm}", scale=0.03, disable_rotations=True, visible=False,
                    translation_limits=teleop.WORKSPACE_M,
                )  # fmt: skip
                gizmo.on_update(functools.partial(self._dragged, arm=arm))
                self._gizmos[arm] = gizmo
        self._nodes["fragments_true"] = sc.add_line_segments(
            "/truth/fragments", zero[:1], TRUE_FRAGMENT, thickness=0.0015
        )
        self._nodes["fragments_healthy"] = sc.add_line_segments(  # healthy tissue, to leave: drawn apart
            "/truth/healthy", zero[:1], TRUE_HEALTHY, thickness=0.0015
        )
        self._nodes["cloud"] = sc.add_point_cloud(
            "/belief/cloud", np.zeros((1, 3), np.float32), CLOUD, point_size=0.0012
        )
        self._built = True
        self.status.content = f"**Trial {trial_id}** starting"

    def _dragged(self, event: Any, *, arm: str) -> None:
        if getattr(event, "phase", "end") != "end":
            return  # the arm is sent where the person lets go, not along every pixel of the drag
        self.act(event.client_id, "target", arm, tuple(float(v) for v in event.target.position))

    def _pose(self, snap: Snapshot) -> None:
        modes = []
        for arm, entry in snap.arms.items():
            self._nodes[f"ghost_{arm}"].points = _segments(entry.true)
            if arm not in self._arms or entry.est is None or entry.tip is None:
                continue
            self._nodes[f"arm_{arm}"].points = _segments(entry.est)
            self._tips[arm] = entry.tip
            modes.append(f"{arm}: {entry.mode}")
            if entry.mode != self._modes.get(arm):  # the gizmo appears at the jaws when a person takes the arm
                self._modes[arm] = entry.mode
                self._gizmos[arm].position = entry.tip
                self._gizmos[arm].visible = entry.mode == "manual" and not self._replaying
            if entry.plan is not None or self._replaying:  # live, the last plan stays drawn until the next
                plan = entry.plan if entry.plan is not None else np.zeros((1, 3))
                _set_points(self._nodes[f"plan_{arm}"], _polyline(plan), PLAN[arm])
            step = entry.step if entry.step is not None else np.zeros((1, 3))
            _set_points(self._nodes[f"step_{arm}"], _polyline(step), STEP)
        for tissue, node, colour in (
            ("diseased", "fragments_true", TRUE_FRAGMENT),
            ("healthy", "fragments_healthy", TRUE_HEALTHY),
        ):
            outlines = [np.column_stack([f.outline, np.full(len(f.outline), f.xyz[2] + 0.0005)])  # on its base
                        for f in snap.fragments_true if f.status == "surface" and f.tissue == tissue]  # fmt: skip
            # None left on the surface: one point, drawn as nothing (the last ones must not stay drawn)
            segs = np.vstack([_polyline(np.vstack([o, o[:1]])) for o in outlines]) if outlines else np.zeros((1, 2, 3))
            _set_points(self._nodes[node], segs.astype(np.float32), colour)
        if snap.detections is not None:
            self._show_detections(snap.detections)
        if snap.cloud is not None and len(snap.cloud):
            _set_points(self._nodes["cloud"], np.asarray(snap.cloud, np.float32), CLOUD)
        if snap.images is not None:
            for jpeg, handle in ((snap.images.left, self.image_left), (snap.images.right, self.image_right)):
                img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                if img is not None:
                    handle.image = img[:, :, ::-1]
        asked = self._questions()
        self.status.content = f"**Trial {self._trial}** · t = {snap.t:.1f} s · " + " · ".join(modes) + asked

    def _questions(self) -> str:
        """Draw each plan that waits for approval in its own colour, labelled; say what waits."""
        sup = getattr(self.worker, "supervisor", None)
        items = sup.pending() if sup is not None and hasattr(sup, "pending") else []
        waiting = {p.arm: p for p in items if p.kind == "plan" and p.content.get("tips")}
        for arm in self._arms:
            line, label = self._nodes.get(f"waiting_{arm}"), self._nodes.get(f"waiting_label_{arm}")
            if line is None or label is None:
                continue
            item = waiting.get(arm)
            if item is not None:
                tips = np.asarray(item.content["tips"], dtype=float)
                _set_points(line, _polyline(tips), WAITING)
                label.position = tuple(float(v) for v in tips[-1] + (0.0, 0.0, 0.006))
            line.visible = label.visible = item is not None
        if not items:
            return ""
        what = ", ".join(f"{p.kind} ({p.arm})" for p in items)
        return f"  \n**Waiting for you:** {what}: answer in the page"

    def _show_detections(self, detections: tuple[DetectionSnapshot, ...]) -> None:
        centroids = [tuple(round(v, 4) for v in d.centroid) for d in detections]
        if centroids == self._detections:
            return  # unchanged since the last look: nothing to send
        self._detections = centroids
        for node in self._detection_nodes:
            node.remove()
        self._detection_nodes = []
        for i, c in enumerate(centroids):
            node = self.viser.scene.add_icosphere(
                f"/belief/detections/{i}", radius=0.003, color=(220, 30, 30), position=c
            )
            node.on_click(functools.partial(self._select, i, c))
            self._detection_nodes.append(node)

    def _select(self, i: int, c: tuple[float, ...], _event: Any) -> None:
        self.selected.content = _describe(i, c)

    def close(self) -> None:
        self.viser.stop()


def _describe(i: int, c: tuple[float, ...]) -> str:
    return f"Detection {i}: ({c[0] * 1e3:.1f}, {c[1] * 1e3:.1f}, {c[2] * 1e3:.1f}) mm"
