"""A trial's recording in MCAP with Foxglove's well-known schemas, written while it runs.

Channels (timestamps in trial seconds from the Unix epoch's start, so that 0 s is the trial's start):

* ``/camera/left``, ``/camera/right`` (``foxglove.CompressedImage``, JPEG): the looks' images, at
  most ``image_hz`` per trial second;
* ``/tf`` (``foxglove.FrameTransforms``): each arm's gripper as the brain believes it
  (``<arm>_believed``) and as it truly is (``<arm>_true``), in the frame ``world``;
* ``/scene/static`` (``foxglove.SceneUpdate``, once at 0 s): the worksurface and receptacle;
  ``/scene/arms``: both arms' capsules, believed and true, when they move; ``/scene/plans``:
  each plan's and step's tip path, when they change; ``/scene/fragments``: the true fragments and
  the detections, at each new look. Apart, so that a player that seeks (Foxglove takes the last
  message of each topic before the time sought) has each whole;
* ``/stereo_points`` (``foxglove.PointCloud``): the last look's triangulated points;
* ``/events`` (``foxglove.Log``): every event as its kind and JSON fields, ``/questions`` the
  questions put to a person and their answers apart;
* ``/debride/view`` (JSON): the console page's own view of each snapshot (``server.live_view``)
  and the sim's truth beside it (``truth``: the arms, and the fragments at a new look), the
  static scene first, for a replay in the console's page and 3D scene. A view leaves out what
  has not changed since the one before (a look's detections, fragments and points; an arm's
  ``plan`` and ``step``), which ``server.replay`` carries on.

The file is flushed (a chunk ends) at least every ``flush_s`` wall seconds, so that a crash loses
at most that much; what is written before is readable by any MCAP reader.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.events import Event
from autonomy.geometry import quat_wxyz
from autonomy.harness.snapshots import ArmSnapshot, LiveMessage, Snapshot, StaticScene, TrialEnded
from server.jsonable import plain
from server.live_view import static_of, view_of

# A person's answers, and what put the question: the reviews, a faulty arm's question, a hand-over.
QUESTION_KINDS = {
    "DetectionsReviewed",
    "PlanReviewed",
    "ArmFaulted",
    "FaultAnswered",
    "ModeChanged",
    "SupervisionChanged",
}
Line = tuple[Sequence[Sequence[float]], str, float, Sequence[float]]  # points, "strip" or "loop", width [m], RGBA
CHANNELS = (
    "/camera/left",
    "/camera/right",
    "/tf",
    "/scene/static",
    "/scene/arms",
    "/scene/plans",
    "/scene/fragments",
    "/stereo_points",
    "/events",
    "/questions",
    "/debride/view",
)


def _rounded(a: Any) -> Any:
    """An array as nested lists to 0.01 mm (None stays None): a view's JSON, small."""
    return None if a is None else np.round(np.asarray(a, dtype=float), 5).tolist()


def _same(a: Any, b: Any) -> bool:
    """Whether two optional arrays hold the same values (both None counts)."""
    if a is None or b is None:
        return a is b
    return a is b or (np.shape(a) == np.shape(b) and np.array_equal(a, b))


def _ns(t: float) -> int:
    return max(int(round(float(t) * 1e9)), 0)


def gripper_pose(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The gripper's frame from an arm's segments (shaft, wrist, jaw 1, jaw 2; (4, 2, 3) [m]):
    origin at the jaws' base, x along the jaws, y from jaw 2's tip to jaw 1's, z = x cross y.
    Returns (origin (3,), quaternion (x, y, z, w)). In plain floats: it runs for every arm of
    every recorded snapshot, where numpy's per-call cost on 3-vectors is most of the work."""
    (_, _), (w0, w1), (a0, a1), (b0, b1) = np.asarray(segments, dtype=float).tolist()
    x = [a1[k] - a0[k] + b1[k] - b0[k] for k in range(3)]
    x = _unit(x)
    y = [a1[k] - b1[k] for k in range(3)]
    along = sum(x[k] * y[k] for k in range(3))
    y = [y[k] - x[k] * along for k in range(3)]
    if math.sqrt(sum(v * v for v in y)) < 1e-6:  # jaws closed: the wrist's axis fixes the turn about x instead
        y = _cross([w1[k] - w0[k] for k in range(3)], x)
    y = _unit(y)
    z = _cross(x, y)
    R = np.array([[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]])
    qw, qx, qy, qz = quat_wxyz(R)
    return np.array(a0), np.array([qx, qy, qz, qw])


def _unit(v: list[float]) -> list[float]:
    n = max(math.sqrt(sum(c * c for c in v)), 1e-12)
    return [c / n for c in v]


def _cross(a: list[float], b: list[float]) -> list[float]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


class TrialRecorder:
    """Writes one trial's MCAP: hand it the live feed's messages (``live``) and the events
    (``emit``, an EventSink); ``close`` at the end (also on a crash: what came is kept)."""

    def __init__(self, path: Path | str, image_hz: float = 2.0, flush_s: float = 1.0) -> None:
        import foxglove
        from foxglove import channels as ch
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        if not image_hz >= 0:
            raise ValueError(f"image_hz must be 0 (no images) or positive, got {image_hz}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.image_gap_s = 1.0 / image_hz if image_hz > 0 else np.inf
        self.flush_s = flush_s
        self._ctx = foxglove.Context()
        self._writer = foxglove.open_mcap(
            str(self.path),
            allow_overwrite=True,
            context=self._ctx,
            # lz4: compresses in half of zstd's time, for a file 1.4x the size (1 MB a six-fragment trial)
            writer_options=MCAPWriteOptions(profile="", compression=MCAPCompression.Lz4, compression_threads=0),
        )
        c = self._ctx
        self._images = {side: ch.CompressedImageChannel(f"/camera/{side}", context=c) for side in ("left", "right")}
        self._tf = ch.FrameTransformsChannel("/tf", context=c)
        self._scenes = {
            part: ch.SceneUpdateChannel(f"/scene/{part}", context=c)
            for part in ("static", "arms", "plans", "fragments")
        }
        self._cloud = ch.PointCloudChannel("/stereo_points", context=c)
        self._events = ch.LogChannel("/events", context=c)
        self._questions = ch.LogChannel("/questions", context=c)
        # The page's own view (its map, a replay): the static scene once, then each snapshot, as JSON.
        view = foxglove.Schema(name="debride.View", encoding="jsonschema", data=json.dumps({"type": "object"}).encode())
        self._view = foxglove.Channel("/debride/view", schema=view, message_encoding="json", context=c)
        self._last_image_t = -np.inf
        self._last_flush = time.monotonic()
        self._look_t: float | None = float("nan")  # no snapshot yet: the first is a new look
        self._sent_arms: dict[str, np.ndarray] = {}  # the capsules last sent, by entity name
        self._sent_plans: dict[str, tuple[Any, Any]] = {}  # by arm: the plan and step last sent
        self.counts: dict[str, int] = dict.fromkeys(CHANNELS, 0)
        self.closed = False

        self.error: str | None = None  # why the recording stopped early, if it did
        self.emit_s = 0.0  # wall seconds spent recording events (the snapshots are timed by their feed)

    # ---- the live feed --------------------------------------------------------------------
    def live(self, msg: LiveMessage) -> None:
        """One message of the trial's recorded feed (``run_trial(recorder=...)``); the trial's end
        closes the file. A failure to record (a full disk) ends the recording, never the trial."""
        if self.closed:
            return
        if isinstance(msg, TrialEnded):
            self.close()
            return
        try:
            self._live(msg)
            self._maybe_flush()
        except Exception as e:  # noqa: BLE001 - the trial goes on unrecorded; the reason is kept
            self._failed(e)

    def _live(self, msg: LiveMessage) -> None:
        if isinstance(msg, StaticScene):
            self._scene("static", self._static_entities(msg), 0.0)
            self._log(self._view, {"static": static_of(msg)}, 0.0, "/debride/view")
        elif isinstance(msg, Snapshot):
            self._snapshot(msg)

    def _snapshot(self, s: Snapshot) -> None:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

        ts = self._stamp(s.t)
        transforms = []
        for arm, a in s.arms.items():
            for which, seg in (("true", a.true), ("believed", a.est)):
                if seg is None:
                    continue
                p, q = gripper_pose(np.asarray(seg))
                transforms.append(
                    FrameTransform(
                        timestamp=ts,
                        parent_frame_id="world",
                        child_frame_id=f"{arm}_{which}",
                        translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                        rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
                    )
                )
        self._log(self._tf, FrameTransforms(transforms=transforms), s.t, "/tf")
        look = s.look_t != self._look_t  # a new look since the last snapshot: what it saw, and the fragments then
        self._look_t = s.look_t
        plans = self._plans(s)  # the arms whose plan or step changed, with their paths drawn
        self._log(self._view, self._view_of(s, look, plans), s.t, "/debride/view")
        self._scene("arms", self._arms(s), s.t)
        self._scene("plans", list(plans.values()), s.t)
        if look:
            self._scene("fragments", self._fragments(s), s.t)
        if look and s.cloud is not None and len(s.cloud):
            self._log(self._cloud, self._point_cloud(s.t, np.asarray(s.cloud, dtype=np.float32)), s.t, "/stereo_points")
        if (
            s.images is not None
            and np.isfinite(self.image_gap_s)
            and s.images.t - self._last_image_t >= self.image_gap_s - 1e-9
        ):
            from foxglove.messages import CompressedImage

            self._last_image_t = s.images.t
            for side, data in (("left", s.images.left), ("right", s.images.right)):
                img = CompressedImage(
                    timestamp=self._stamp(s.images.t), frame_id=f"camera_{side}", data=data, format="jpeg"
                )
                self._log(self._images[side], img, s.images.t, f"/camera/{side}")

    # ---- the events -----------------------------------------------------------------------
    def emit(self, event: Event) -> None:
        """One event of the trial: a ``Log`` on ``/events`` (and ``/questions`` for a question or
        answer); a failure ends the recording, never the trial."""
        if self.closed:
            return
        t0 = time.perf_counter()
        try:
            self._emit(event)
            self._maybe_flush()
        except Exception as e:  # noqa: BLE001
            self._failed(e)
        self.emit_s += time.perf_counter() - t0

    def _failed(self, e: Exception) -> None:
        self.error = f"{type(e).__name__}: {e}"
        print(f"debride: the recording {self.path} stopped: {self.error}", file=sys.stderr)
        self.close()

    def _emit(self, event: Event) -> None:
        from foxglove.messages import Log, LogLevel

        kind = type(event).__name__
        fields = plain(event)
        level = (
            LogLevel.Warning if kind in ("SafetyTripped", "ArmFaulted", "SightDoubted", "FrameStale") else LogLevel.Info
        )
        name = fields.get("arm") if isinstance(fields.get("arm"), str) else "trial"
        msg = Log(timestamp=self._stamp(event.t), level=level, message=f"{kind} {json.dumps(fields)}", name=name)
        self._log(self._events, msg, event.t, "/events")
        if kind in QUESTION_KINDS:
            self._log(self._questions, msg, event.t, "/questions")

    def close(self) -> None:
        """End the file (its summary and index); safe to call twice, and never raises (what was
        flushed stays readable)."""
        if not self.closed:
            self.closed = True
            try:
                self._writer.close()
            except Exception as e:  # noqa: BLE001
                self.error = self.error or f"{type(e).__name__}: {e}"

    # ---- helpers --------------------------------------------------------------------------
    def _log(self, channel: Any, msg: Any, t: float, topic: str) -> None:
        channel.log(msg, log_time=_ns(t))
        self.counts[topic] += 1

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_s:
            self._last_flush = now
            self._writer.flush()

    @staticmethod
    def _stamp(t: float) -> Any:
        from foxglove.messages import Timestamp

        ns = _ns(t)
        return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def _scene(self, part: str, entities: list[Any], t: float) -> None:
        """The entities that changed, as one ``SceneUpdate`` on ``/scene/<part>`` (none: nothing sent)."""
        from foxglove.messages import SceneUpdate

        if entities:
            self._log(self._scenes[part], SceneUpdate(entities=entities), t, f"/scene/{part}")

    def _view_of(self, s: Snapshot, look: bool, paths_of: Collection[str]) -> dict[str, Any]:
        """The page's view of a snapshot, with the sim's truth beside it for a replay's 3D scene
        (the arms every time; the fragments at a new look, and an arm's plan and step when they
        changed, kept by the reader until the next)."""
        view = view_of(s, paths_of)
        if not look:  # the same look's detections as the last view's: the reader carries them on
            del view["detections"]
        truth: dict[str, Any] = {"arms": {arm: _rounded(a.true) for arm, a in s.arms.items()}}
        if look:
            truth["fragments"] = [
                {"outline": _rounded(f.outline), "z": float(f.xyz[2])}
                | ({"tissue": f.tissue} if f.tissue != "diseased" else {})
                for f in s.fragments_true
                if f.status == "surface"
            ]
            truth["cloud"] = None if s.cloud is None else _rounded(s.cloud)
        view["truth"] = truth
        return view

    def _static_entities(self, s: StaticScene) -> list[Any]:
        x0, x1, y0, y1 = s.worksurface
        surface = [(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)]
        walls = []
        for centre, size in s.receptacle.walls():
            c, h = np.asarray(centre), np.asarray(size) / 2
            walls.append(
                [
                    tuple(c + np.array([sx, sy, h[2]]) * [h[0], h[1], 1])
                    for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
                ]
            )
        return [
            self._entity(0.0, "worksurface", [(surface, "loop", 0.001, (0.6, 0.6, 0.6, 1.0))]),
            self._entity(0.0, "receptacle", [(w, "loop", 0.002, (0.3, 0.3, 0.8, 1.0)) for w in walls]),
        ]

    def _arms(self, s: Snapshot) -> list[Any]:
        """The arms' capsules, true and believed, those that moved since they were last sent."""
        out = []
        for arm, a in s.arms.items():
            for which, seg, color in (
                ("true", a.true, (0.5, 0.5, 0.5, 0.5)),
                ("believed", a.est, (0.1, 0.6, 0.9, 1.0)),
            ):
                name = f"{arm}/{which}"
                last = self._sent_arms.get(name)
                if seg is None or (last is not None and np.array_equal(last, seg)):
                    continue
                self._sent_arms[name] = np.array(seg)
                out.append(self._arm(s.t, name, seg, color))
        return out

    def _plans(self, s: Snapshot) -> dict[str, Any]:
        """Each arm's plan and step drawn, by arm, for those where either changed (by value: a
        snapshot may come pickled)."""
        out: dict[str, Any] = {}
        for arm, a in s.arms.items():
            last = self._sent_plans.get(arm)
            if last is None or not (_same(last[0], a.plan) and _same(last[1], a.step)):
                self._sent_plans[arm] = (a.plan, a.step)
                out[arm] = self._paths(s.t, arm, a)
        return out

    def _fragments(self, s: Snapshot) -> list[Any]:
        """The true fragments on the surface and the last look's detections."""
        frags = [
            (
                [(float(x), float(y), f.xyz[2]) for x, y in np.asarray(f.outline)],
                "loop",
                0.0007,
                (0.8, 0.2, 0.2, 1.0) if f.tissue == "diseased" else (0.45, 0.8, 0.55, 1.0),  # healthy: green
            )
            for f in s.fragments_true
            if f.status == "surface"
        ]
        out = [self._entity(s.t, "fragments/true", frags)]
        dets = [
            (
                [(float(x), float(y), d.centroid[2]) for x, y in np.asarray(d.outline)],
                "loop",
                0.0007,
                (0.1, 0.8, 0.2, 1.0),
            )
            for d in s.detections or ()
        ]
        out.append(self._entity(s.t, "fragments/detected", dets))
        return out

    def _arm(self, t: float, name: str, segments: np.ndarray, color: tuple[float, ...]) -> Any:
        seg = np.asarray(segments)
        widths = (0.0034, 0.0026, 0.0026, 0.0026)  # the capsules' diameters, about [m]
        return self._entity(t, name, [([tuple(s[0]), tuple(s[1])], "strip", w, color) for s, w in zip(seg, widths)])

    def _paths(self, t: float, arm: str, a: ArmSnapshot) -> Any:
        lines = []
        if a.plan is not None and len(a.plan) > 1:
            lines.append(([tuple(p) for p in np.asarray(a.plan)], "strip", 0.0005, (0.9, 0.7, 0.1, 1.0)))
        if a.step is not None and len(a.step) > 1:
            lines.append(([tuple(p) for p in np.asarray(a.step)], "strip", 0.0008, (0.9, 0.3, 0.1, 1.0)))
        return self._entity(t, f"{arm}/plan", lines)

    def _entity(self, t: float, name: str, lines: Sequence[Line]) -> Any:
        from foxglove.messages import Color, LinePrimitive, LinePrimitiveLineType, Point3, SceneEntity

        kinds = {"strip": LinePrimitiveLineType.LineStrip, "loop": LinePrimitiveLineType.LineLoop}
        prims = [
            LinePrimitive(
                type=kinds[k],
                thickness=w,
                scale_invariant=False,
                points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts],
                color=Color(r=c[0], g=c[1], b=c[2], a=c[3]),
            )
            for pts, k, w, c in lines
        ]
        return SceneEntity(timestamp=self._stamp(t), frame_id="world", id=name, lines=prims)

    def _point_cloud(self, t: float, pts: np.ndarray) -> Any:
        from foxglove.messages import PackedElementField, PackedElementFieldNumericType, PointCloud

        fields = [
            PackedElementField(name=n, offset=4 * k, type=PackedElementFieldNumericType.Float32)
            for k, n in enumerate("xyz")
        ]
        return PointCloud(
            timestamp=self._stamp(t), frame_id="world", point_stride=12, fields=fields, data=pts[:, :3].tobytes()
        )
