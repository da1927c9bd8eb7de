"""A trial followed live: paced to the wall clock, and seen as snapshots of belief and truth.

The console shows a sim trial as it happens, so that a person can follow it and act. The
:class:`Pacer` holds simulated time to a chosen multiple of the wall clock; a
:class:`LiveFeed` takes typed snapshots (``autonomy.harness.snapshots``) of what the
brain believes (estimated arms, detections, the plans under way, the triangulated points) and,
beside it, the sim's truth (true arms and fragments), for a faint ghost. Both are harness: the
brain is only read, and the sim evolves the same with or without them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from autonomy.geometry import Array
from autonomy.harness.snapshots import (
    ArmSnapshot,
    CameraImages,
    DetectionSnapshot,
    FragmentSnapshot,
    LiveMessage,
    Snapshot,
    StaticScene,
)
from autonomy.kinematics import ARMS, GRASP_OPEN, ArmSide, capsules, tip_positions
from autonomy.surface import coarse

RESYNC_S = 0.25  # behind the wall clock by more than this (a person took their time): start again from now
IMAGE_WIDTH = 320  # camera images in a snapshot [px], JPEG
STATIC_RELIEF_STRIDE = 4  # a cavity's relief, sent to be drawn, every this many nodes (4 mm)


class Pacer:
    """Holds simulated time to ``multiple`` x the wall clock (1.0: real time).

    Called with the sim time [s] as it passes, it sleeps until the wall clock has caught up. When
    the wall clock is ahead (the trial waited for a person), it takes up the pace from there,
    rather than racing to catch up.
    """

    def __init__(
        self,
        multiple: float,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not np.isfinite(multiple) or multiple <= 0:
            raise ValueError(f"a pace is a positive multiple of real time, not {multiple!r}")
        self.multiple, self.clock, self.sleep = float(multiple), clock, sleep
        self._anchor: tuple[float, float] | None = None  # (sim t, wall t) the pace counts from

    def __call__(self, t_sim: float) -> None:
        now = self.clock()
        if self._anchor is None:
            self._anchor = (t_sim, now)
            return
        t0, w0 = self._anchor
        due = w0 + (t_sim - t0) / self.multiple
        if due > now:
            self.sleep(due - now)
        elif now - due > RESYNC_S:
            self._anchor = (t_sim, now)


def _segments(T_world_rcm: Array, q: Array, arm: ArmSide, opening: float) -> Array:
    """The arm's shaft, wrist and two jaws as segments (4, 2, 3) in the world [m]."""
    return np.array([[c.a, c.b] for c in capsules(T_world_rcm, q, arm, opening)])


def shrink(image: np.ndarray, width: int) -> np.ndarray:
    """An image scaled to ``width`` pixels wide by area averaging (as ``cv2.INTER_AREA``, within a
    grey level of rounding). Halving with linear interpolation averages each 2x2 block exactly,
    at a fifth of INTER_AREA's cost on a full frame, while an even factor is left; the rest is
    INTER_AREA's."""
    h, w = image.shape[:2]
    small = image
    while small.shape[1] % (2 * width) == 0 and small.shape[0] % 2 == 0:  # an even factor is left
        small = cv2.resize(small, (small.shape[1] // 2, small.shape[0] // 2), interpolation=cv2.INTER_LINEAR)
    if small.shape[1] != width:
        small = cv2.resize(small, (width, int(round(h * width / w))), interpolation=cv2.INTER_AREA)
    return small


def jpeg(image: np.ndarray, width: int = IMAGE_WIDTH, quality: int = 70) -> bytes:
    """A camera image (BGR) as a JPEG ``width`` pixels wide (for a view: a snapshot, a question)."""
    ok, buf = cv2.imencode(".jpg", shrink(image, width), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return bytes(buf) if ok else b""


class LiveFeed:
    """Snapshots of a running trial for a live view, handed to ``publish`` (at most ``rate_hz`` per
    second of ``clock``, the wall's by default; a new look's images at most every ``image_gap_s``
    of it). Reads the executor's beliefs and the world's truth; changes neither."""

    def __init__(
        self,
        world: Any,
        executor: Any,
        publish: Callable[[LiveMessage], None],
        rate_hz: float = 30.0,
        clock: Callable[[], float] = time.perf_counter,
        image_gap_s: float = 0.0,
    ) -> None:
        self.world, self.executor, self.publish = world, executor, publish
        self.min_gap_s = 0.8 / rate_hz  # ticks come every 1/rate s give or take: do not drop every other one
        self.clock = clock
        self._last_wall = -np.inf
        self._frame_t: float | None = None
        self._plans: dict[ArmSide, tuple[Any, Array]] = {}  # the plan running and its tips, computed once
        self._steps: dict[ArmSide, tuple[Array, Array]] = {}  # the step under way and its tips
        self.image_gap_s = image_gap_s
        self._image_t = -np.inf
        self._look: tuple[Any, tuple[DetectionSnapshot, ...], Array] | None = None  # the last look, what it saw
        self._fragments: dict[int, tuple[tuple[str, bytes], FragmentSnapshot]] = {}  # by id: status, pose, drawn
        self.busy_s = 0.0  # wall seconds spent taking and publishing snapshots (what following costs)

    def static(self) -> StaticScene:
        """What does not move: the worksurface and receptacle, sent once."""
        scene = self.world.scene
        relief = None if scene.surface is None else coarse(scene.surface, STATIC_RELIEF_STRIDE)
        return StaticScene(tuple(scene.worksurface), scene.receptacle, tuple(self.executor.slots), relief)

    def __call__(self, t_sim: float) -> None:
        now = self.clock()
        if now - self._last_wall < self.min_gap_s:
            return
        self._last_wall = now
        t0 = time.perf_counter()
        self.publish(self.snapshot(t_sim))
        self.busy_s += time.perf_counter() - t0

    def _arm(self, arm: ArmSide) -> ArmSnapshot:
        truth = self.world.truth
        true = np.array([[c.a, c.b] for c in truth.capsules(arm)])
        slot = self.executor.slots.get(arm)
        if slot is None:
            return ArmSnapshot(true)
        drv, est = slot.driver, slot.est
        opening = GRASP_OPEN if slot.jaws_open else drv.grasp()
        # The sim's encoders read by a second reader (own noise), so that the view changes
        # nothing; a real robot's encoders are read without drawing anything.
        raw = getattr(drv, "inner", drv)  # past the executor's encoder guard: the view must not move its state
        q_enc = raw.peek_joints() if hasattr(raw, "peek_joints") else raw.joints()
        believed = _segments(est.T_world_rcm, est.joint_estimate(q_enc), arm, opening)
        plan = None
        if slot.running_plan is not None:
            cached = self._plans.get(arm)
            if cached is None or cached[0] is not slot.running_plan:
                cached = (slot.running_plan, tip_positions(slot.running_plan, arm, est.T_world_rcm))
                self._plans[arm] = cached
            plan = cached[1]
        step = slot.under_way()
        tip = tuple(float(v) for v in believed[1, 1])
        steps = None
        if step is not None:
            kept = self._steps.get(arm)
            if kept is None or kept[0] is not step:  # the same step's tips, worked out once
                kept = (step, tip_positions(step, arm, est.T_world_rcm))
                self._steps[arm] = kept
            steps = kept[1]
        return ArmSnapshot(true, believed, slot.mode, tip, plan, steps)  # type: ignore[arg-type]

    def _fragment(self, fs: Any) -> FragmentSnapshot:
        """A true fragment as drawn, worked out again only when it moved or changed status."""
        T = np.asarray(fs.T_world_fragment)
        key = (fs.status, T.tobytes())
        kept = self._fragments.get(fs.fragment.id)
        if kept is None or kept[0] != key:
            xyz = tuple(float(v) for v in T[:3, 3])
            kept = (key, FragmentSnapshot(fs.fragment.id, xyz, fs.status, _outline(fs), fs.fragment.tissue))  # type: ignore[arg-type]
            self._fragments[fs.fragment.id] = kept
        return kept[1]

    def snapshot(self, t_sim: float) -> Snapshot:
        """Belief and truth now."""
        fragments = tuple(self._fragment(fs) for fs in self.world.truth.fragments())
        look = self.executor.looker.last
        detections = cloud = images = look_t = None
        if look is not None:
            if self._look is None or self._look[0] is not look:  # what a look saw, worked out once
                det = look.detections
                seen = tuple(
                    DetectionSnapshot(tuple(float(v) for v in d.centroid), np.asarray(d.outline))  # type: ignore[arg-type]
                    for d in det.fragments
                )
                self._look = (look, seen, _cloud(det))
            _, detections, cloud = self._look
            look_t = float(look.frame.t)
            if look.frame.t != self._frame_t and look.frame.t - self._image_t >= self.image_gap_s - 1e-9:
                self._frame_t = self._image_t = look.frame.t
                images = CameraImages(jpeg(look.frame.left), jpeg(look.frame.right), float(look.frame.t))
        arms = {arm: self._arm(arm) for arm in ARMS}
        return Snapshot(float(t_sim), arms, fragments, detections, cloud, images, look_t)


def _outline(fs: Any) -> Array:
    """A true fragment's outline in the world x-y plane (N, 2) [m]."""
    T = np.asarray(fs.T_world_fragment)
    pts = np.asarray(fs.fragment.outline, dtype=float)
    return pts @ T[:2, :2].T + T[:2, 3]  # type: ignore[no-any-return]


def _cloud(det: Any) -> Array:
    """The stereo points of the last look (N, 3) [m]: each fragment's triangulated outline at its
    height, and the jaw marks of each gripper seen."""
    pts = []
    for d in det.fragments:
        o = np.asarray(d.outline, dtype=float)
        if len(o):
            pts.append(np.column_stack([o, np.full(len(o), float(d.centroid[2]))]))
    for g in det.grippers.values():
        if g.marks:
            pts.append(np.array(list(g.marks.values()), dtype=float))
    return np.vstack(pts) if pts else np.zeros((0, 3))
